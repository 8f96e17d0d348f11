# 3 replicas, preferably on 3 different nodes (preferred, not required: the HPA may scale past
# the node count), and spread over zones where the cluster has them.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ffhflow-server
spec:
  replicas: 3
  template:
    spec:
      affinity:
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels:
                    app.kubernetes.io/name: ffhflow-service
                    app.kubernetes.io/component: server
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: topology.kubernetes.io/zone
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: ffhflow-service
              app.kubernetes.io/component: server
