apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: ffhflow-server
spec:
  minReplicas: 1
  maxReplicas: 2
