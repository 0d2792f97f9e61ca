# The evaluator: every checkpoint of the run once, in step order, on the unseen pairs; it learns of new ones
# from the learner's announcements (NAVFLEET_CONNECT, NAVFLEET_RUN) and from the shared folder, and resumes
# after a restart from /runs/<run>/eval/state-*.json.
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
      containers:
        - name: evaluator
          image: navfleet:latest
          command: ["nav-eval"]
          args: ["--dataset", "/runs/data", "--split", "unseen_pairs", "--watch", "/runs/$(NAVFLEET_RUN)",
                 "--workers", "4", "--no-progress"]
          envFrom:
            - configMapRef: {name: navfleet}
          resources:
            requests: {cpu: "4", memory: 8Gi}
          volumeMounts: [{name: runs, mountPath: /runs}]
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: navfleet-runs}
