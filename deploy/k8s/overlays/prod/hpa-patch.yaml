apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: ffhflow-server
spec:
  minReplicas: 3
  maxReplicas: 12
