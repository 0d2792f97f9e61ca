# Simulator actors, CPU only: a Job of N parallel pods (no completions: the Job is done when they exit 0, which
# they do when the learner tells them to stop at the end of the run; a crashed pod is restarted). Change N with
#   kubectl patch job nav-actor -p '{"spec":{"parallelism":16}}'
# Each pod runs one worker per CPU it requests; worker ids carry the pod name, so they are unique across pods
# and restarts.
apiVersion: batch/v1
kind: Job
metadata:
  name: nav-actor
  labels: {app: navfleet, role: actor}
spec:
  parallelism: 8
  backoffLimit: 100                 # actors come and go; the learner's barrier copes
  template:
    metadata:
      labels: {app: navfleet, role: actor}
    spec:
      restartPolicy: OnFailure
      containers:
        - name: actor
          image: navfleet:latest
          # --run and --connect come from NAVFLEET_RUN / NAVFLEET_CONNECT (the ConfigMap); sh -c only to use
          # the zenoh Secret when it exists (make-k8s-secret)
          command: ["sh", "-c"]
          args:
            - >-
              f=/etc/navfleet/zenoh/actor.json5;
              if [ -f "$f" ]; then export NAVFLEET_ZENOH_CONFIG="$f"; fi;
              exec nav-actor --workers 16 --id-prefix "$POD_NAME-w" --device cpu --connect-timeout 600
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          envFrom:
            - configMapRef: {name: navfleet}
          resources:
            requests: {cpu: "16", memory: 16Gi}
            limits: {cpu: "16", memory: 24Gi}
          volumeMounts: [{name: zenoh, mountPath: /etc/navfleet/zenoh, readOnly: true}]
      volumes:
        - name: zenoh
          secret: {secretName: navfleet-zenoh, optional: true}
