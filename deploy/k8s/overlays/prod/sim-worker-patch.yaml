apiVersion: apps/v1
kind: Deployment
metadata:
  name: ffhflow-sim-worker
spec:
  replicas: 2
