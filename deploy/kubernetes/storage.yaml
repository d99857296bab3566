# Candidate artifacts (policy, curve, rollout, result.json) and the persistent JAX compilation cache.
# Trainer pods write where the orchestrator reads, so every pod mounts this one volume: it must be
# ReadWriteMany (NFS, CephFS, EFS, Filestore, Azure Files, ...). Set storageClassName to such a class.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: d2c-data
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 200Gi
