# Simulator actors: scale with `kubectl scale deployment nav-actor --replicas N`. Each pod runs one worker per
# CPU it requests; worker ids carry the pod name, so they are unique across replicas and restarts.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nav-actor
  labels: {app: navfleet, role: actor}
spec:
  replicas: 8
  selector:
    matchLabels: {app: navfleet, role: actor}
  template:
    metadata:
      labels: {app: navfleet, role: actor}
    spec:
      containers:
        - name: actor
          image: navfleet:latest
          command: ["nav-actor"]
          # --run and --connect come from NAVFLEET_RUN / NAVFLEET_CONNECT (the ConfigMap)
          args: ["--workers", "16", "--id-prefix", "$(POD_NAME)-w", "--connect-timeout", "600"]
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          envFrom:
            - configMapRef: {name: navfleet}
          resources:
            requests: {cpu: "16", memory: 16Gi}
            limits: {cpu: "16", memory: 24Gi}
