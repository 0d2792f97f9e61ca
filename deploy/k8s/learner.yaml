# The learner (hosts the zenoh router) on a GPU node, and the Service actors and evaluator connect to.
# One replica only: the run has one learner (use --ranks R for data-parallel learners in this pod).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nav-learner
  labels: {app: navfleet, role: learner}
spec:
  replicas: 1
  strategy: {type: Recreate}        # never two learners of one run; a restart resumes from the checkpoint
  selector:
    matchLabels: {app: navfleet, role: learner}
  template:
    metadata:
      labels: {app: navfleet, role: learner}
    spec:
      initContainers:
        - name: dataset                 # build the paper's splits once onto the shared volume
          image: navfleet:latest
          command: ["sh", "-c", "test -d /runs/data/train || nav-dataset build --out /runs/data --preset paper --jobs 4"]
          volumeMounts: [{name: runs, mountPath: /runs}]
      containers:
        - name: learner
          image: navfleet:latest        # docker build -f deploy/Dockerfile -t navfleet .
          # sh -c only to add --service.resume once the run has a checkpoint (a rescheduled pod continues it)
          command: ["sh", "-c"]
          args:
            - >-
              exec nav-learner --service.endpoint tcp/0.0.0.0:7447 --service.out /runs/$NAVFLEET_RUN
              --episode_file /runs/data/train/train.json.gz --total_env_steps 100000000
              --service.checkpoint_every 50 --no-progress
              $(test -d /runs/$NAVFLEET_RUN/checkpoints && echo --service.resume)
          env:
            - name: NAVFLEET_RUN          # read by nav-learner (--service.run); NAVFLEET_CONNECT is not passed:
              valueFrom:                  # this pod hosts the router
                configMapKeyRef: {name: navfleet, key: NAVFLEET_RUN}
          ports: [{containerPort: 7447, name: zenoh}]
          resources:
            requests: {cpu: "4", memory: 16Gi}
            limits: {nvidia.com/gpu: 1}
          volumeMounts: [{name: runs, mountPath: /runs}]
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: navfleet-runs}
---
apiVersion: v1
kind: Service
metadata:
  name: nav-learner
spec:
  selector: {app: navfleet, role: learner}
  ports: [{name: zenoh, port: 7447, targetPort: 7447}]
