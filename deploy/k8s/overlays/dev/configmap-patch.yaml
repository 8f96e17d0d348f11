# 1 CPU: worker_threads x intra_op_threads = 1 x 1 (serving conventions section 6).
apiVersion: v1
kind: ConfigMap
metadata:
  name: ffhflow-server
data:
  FFHFLOW_WORKER_THREADS: "1"
  FFHFLOW_MAX_IN_FLIGHT: "2"
  FFHFLOW_LOG_LEVEL: debug
