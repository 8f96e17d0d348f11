# Prod: 3 server pods spread over nodes (HPA 3..12), immutable image tags.
#   kubectl apply -k deploy/k8s/overlays/prod
# Set newName to your registry (e.g. registry.example.com/ffhflow-service) and newTag to the
# release you pushed; never deploy :latest to prod (serving conventions section 7).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: ffhflow
resources:
  - namespace.yaml
  - ../../base
patches:
  - path: server-patch.yaml
  - path: hpa-patch.yaml
  - path: sim-worker-patch.yaml
images:
  - name: ffhflow-service
    newTag: "0.1.0"
  - name: ffhflow-service-sim
    newTag: "0.1.0"
