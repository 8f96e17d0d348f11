# Scale the server on CPU: inference is CPU-bound and each pod requests 2 CPUs, so 70 % of the
# request leaves headroom before requests queue into FFHFLOW_MAX_IN_FLIGHT and 503s.
# Scale-down is slow (5 min window) so a brief lull does not throw away warmed-up pods.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: ffhflow-server
  labels:
    app.kubernetes.io/name: ffhflow-service
    app.kubernetes.io/component: server
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: ffhflow-server
  minReplicas: 2
  maxReplicas: 6
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
