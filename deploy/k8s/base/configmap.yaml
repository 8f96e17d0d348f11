# Settings of the grasp server: every key is a ServiceSettings field (service/config.py) as
# FFHFLOW_<FIELD>; the server reads them once at start, so restart the Deployment after a
# change (kubectl rollout restart deployment/ffhflow-server). API keys are NOT here: they go in
# the optional Secret ffhflow-server-secrets (key FFHFLOW_API_KEYS), see deploy/README.md.
apiVersion: v1
kind: ConfigMap
metadata:
  name: ffhflow-server
  labels:
    app.kubernetes.io/name: ffhflow-service
    app.kubernetes.io/component: server
data:
  # where to listen (the container ports, probes and Service use the same numbers)
  FFHFLOW_HOST: "0.0.0.0"
  FFHFLOW_HTTP_PORT: "8000"
  FFHFLOW_GRPC_PORT: "8001"
  # models: baked into the image at /app/model_store (Dockerfile, target runtime)
  FFHFLOW_MODEL_STORE: /app/model_store
  # limits (serving conventions section 3)
  FFHFLOW_MAX_REQUEST_BYTES: "67108864"
  FFHFLOW_MAX_POINTS: "100000"
  FFHFLOW_MAX_SAMPLES: "1000"
  # concurrency for a 2-CPU pod (section 6): worker_threads x intra_op_threads <= cores
  FFHFLOW_WORKER_THREADS: "2"
  FFHFLOW_INTRA_OP_THREADS: "1"
  FFHFLOW_INTER_OP_THREADS: "1"
  FFHFLOW_MAX_IN_FLIGHT: "4"
  FFHFLOW_RETRY_AFTER_S: "1"
  # lifecycle (section 4): below terminationGracePeriodSeconds minus the preStop sleep
  FFHFLOW_DRAIN_TIMEOUT_S: "30"
  # sim validation through the Redis queue (redis.yaml); the sim-worker uses the same URL
  FFHFLOW_SIM_QUEUE_URL: redis://redis:6379/0
  FFHFLOW_SIM_QUEUE_NAME: ffhflow_sim
  FFHFLOW_SIM_REQUIRED: "false"
  # logging
  FFHFLOW_LOG_LEVEL: info
  FFHFLOW_LOG_JSON: "true"
