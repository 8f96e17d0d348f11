# Dev: one small server pod (1 CPU, so 1 worker thread), one sim worker process, debug logs,
# images as built locally (:latest).  kubectl apply -k deploy/k8s/overlays/dev
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: ffhflow-dev
resources:
  - namespace.yaml
  - ../../base
patches:
  - path: server-patch.yaml
  - path: hpa-patch.yaml
  - path: configmap-patch.yaml
  - path: sim-worker-patch.yaml
