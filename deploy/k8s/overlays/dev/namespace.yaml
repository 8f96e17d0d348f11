apiVersion: v1
kind: Namespace
metadata:
  name: ffhflow-dev
  labels:
    app.kubernetes.io/part-of: ffhflow-service
