apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: facesynth
  labels:
    app.kubernetes.io/name: facesynth
spec:
  minAvailable: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: facesynth
  # a pod that is not ready serves nothing: let a drain evict it (Kubernetes >= 1.27)
  unhealthyPodEvictionPolicy: AlwaysAllow
