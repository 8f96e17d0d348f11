apiVersion: v1
kind: Namespace
metadata:
  name: ffhflow
  labels:
    app.kubernetes.io/part-of: ffhflow-service
