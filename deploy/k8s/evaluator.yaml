# The evaluator: every checkpoint of the run once, in step order, on the unseen pairs; it learns of new ones
# from the learner's announcements (NAVFLEET_CONNECT, NAVFLEET_RUN) and from the shared folder, and resumes
# after a restart from /runs/<run>/eval/state-*.json. The init container waits for the learner to make the run
# folder (nav-eval refuses a folder that does not exist, so it would otherwise crash-loop until then).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nav-eval
  labels: {app: navfleet, role: evaluator}
spec:
  replicas: 1
  selector:
    matchLabels: {app: navfleet, role: evaluator}
  template:
    metadata:
      labels: {app: navfleet, role: evaluator}
    spec:
      initContainers:
        - name: wait-for-run
          image: navfleet:latest
          command: ["sh", "-c", "until test -d \"/runs/$NAVFLEET_RUN\"; do echo waiting for /runs/$NAVFLEET_RUN; sleep 10; done"]
          envFrom:
            - configMapRef: {name: navfleet}
          volumeMounts: [{name: runs, mountPath: /runs}]
      containers:
        - name: evaluator
          image: navfleet:latest
          command: ["sh", "-c"]
          args:
            - >-
              f=/etc/navfleet/zenoh/evaluator.json5;
              if [ -f "$f" ]; then export NAVFLEET_ZENOH_CONFIG="$f"; fi;
              exec nav-eval --dataset /runs/data --split unseen_pairs --watch "/runs/$NAVFLEET_RUN"
              --workers 4 --no-progress
          envFrom:
            - configMapRef: {name: navfleet}
          resources:
            requests: {cpu: "4", memory: 8Gi}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: zenoh, mountPath: /etc/navfleet/zenoh, readOnly: true}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: navfleet-runs}
        - name: zenoh
          secret: {secretName: navfleet-zenoh, optional: true}
