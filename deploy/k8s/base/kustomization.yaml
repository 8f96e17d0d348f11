# Base of the grasp service: the REST + gRPC server (Deployment, Service, HPA, PDB, settings),
# the PyBullet sim worker and the Redis queue they share. Apply an overlay, not the base:
#   kubectl apply -k deploy/k8s/overlays/prod
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
  - sim-worker.yaml
  - redis.yaml
