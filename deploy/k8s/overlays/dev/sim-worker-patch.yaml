apiVersion: apps/v1
kind: Deployment
metadata:
  name: ffhflow-sim-worker
spec:
  template:
    spec:
      containers:
        - name: sim-worker
          # a strategic-merge patch replaces the whole args list
          args:
            - sim-worker
            - --queue
            - redis://redis:6379/0
            - --queue-name
            - ffhflow_sim
            - --workers
            - "1"
            - --drain
            - "30"
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
            limits:
              cpu: "1"
              memory: 1Gi
