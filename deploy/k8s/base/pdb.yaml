# Voluntary disruptions (node drains, cluster upgrades) take at most one server pod at a time.
# maxUnavailable rather than minAvailable so a 1-replica dev deployment can still be drained.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: ffhflow-server
  labels:
    app.kubernetes.io/name: ffhflow-service
    app.kubernetes.io/component: server
spec:
  maxUnavailable: 1
  # a pod that is not ready (stuck loading) never blocks a drain
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels:
      app.kubernetes.io/name: ffhflow-service
      app.kubernetes.io/component: server
