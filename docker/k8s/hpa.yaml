# CPU-bound service: scale on CPU, 70 % of the request (1 core per pod).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: facesynth
  labels:
    app.kubernetes.io/name: facesynth
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: facesynth
  minReplicas: 3
  maxReplicas: 12
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      # a pod is ready within seconds (the bundle is in the image), so scale up at once
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
