# One shared volume for the run folder (checkpoints, logs) and the dataset: the learner writes, the
# evaluator reads. ReadWriteMany needs a storage class that offers it (NFS, CephFS, EFS, Filestore, ...).
#   kubectl apply -f deploy/k8s/          # storage, learner (+ Service), actors, evaluator
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: navfleet-runs
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 50Gi
---
# The run id and router address every pod reads (nav_common/cli/env.py): change NAVFLEET_RUN per run.
apiVersion: v1
kind: ConfigMap
metadata:
  name: navfleet
data:
  NAVFLEET_RUN: ppo-k8s-1
  NAVFLEET_CONNECT: tcp/nav-learner:7447
