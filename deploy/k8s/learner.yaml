# The learner (hosts the zenoh router) on a GPU node, and the Service actors and evaluator connect to.
# A Job: a finished run ends (a Deployment would restart it forever); a crashed or evicted pod is retried and
# continues from the newest checkpoint (--service.resume auto). One pod only: the run has one learner (use
# --ranks R for data-parallel learners in this pod).
apiVersion: batch/v1
kind: Job
metadata:
  name: nav-learner
  labels: {app: navfleet, role: learner}
spec:
  parallelism: 1
  completions: 1
  backoffLimit: 20                  # retries of a failed pod; each resumes
  template:
    metadata:
      labels: {app: navfleet, role: learner}
    spec:
      restartPolicy: OnFailure
      initContainers:
        - name: dataset                 # build the paper's splits once onto the shared volume; dataset.json is
          image: navfleet:latest        # written last, so a half-built folder (a killed pod) is built again
          command: ["sh", "-c", "test -f /runs/data/dataset.json || nav-dataset build --out /runs/data --preset paper --jobs 4"]
          volumeMounts: [{name: runs, mountPath: /runs}]
      containers:
        - name: learner
          image: navfleet:gpu           # CUDA torch (deploy/Dockerfile, --build-arg TORCH_INDEX=...cu128): --device cuda
          # sh -c only to use the navfleet-zenoh Secret when it exists (usr/pwd + ACL, TLS optional; made by
          # python -m nav_common.transport.security make-k8s-secret; without it the router has no auth)
          command: ["sh", "-c"]
          args:
            - >-
              f=/etc/navfleet/zenoh/learner-router.json5;
              if [ -f "$f" ]; then export NAVFLEET_ZENOH_CONFIG="$f"; fi;
              exec nav-learner --service.endpoint tcp/0.0.0.0:7447 --service.out "/runs/$NAVFLEET_RUN"
              --service.resume auto --episode_file /runs/data/train/train.json.gz --total_env_steps 100000000
              --device cuda --torch_threads 4 --service.checkpoint_every 50 --no-progress
          env:
            - name: NAVFLEET_RUN          # read by nav-learner (--service.run); NAVFLEET_CONNECT is not passed:
              valueFrom:                  # this pod hosts the router
                configMapKeyRef: {name: navfleet, key: NAVFLEET_RUN}
            - {name: OMP_WAIT_POLICY, value: PASSIVE}
          ports: [{containerPort: 7447, name: zenoh}]
          readinessProbe:               # the Service sends actors here only once the router listens
            tcpSocket: {port: zenoh}
            initialDelaySeconds: 5
            periodSeconds: 5
          resources:
            requests: {cpu: "4", memory: 16Gi}
            limits: {nvidia.com/gpu: 1}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: zenoh, mountPath: /etc/navfleet/zenoh, readOnly: true}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: navfleet-runs}
        - name: zenoh
          secret: {secretName: navfleet-zenoh, optional: true}
---
apiVersion: v1
kind: Service
metadata:
  name: nav-learner
spec:
  selector: {app: navfleet, role: learner}
  ports: [{name: zenoh, port: 7447, targetPort: 7447}]
