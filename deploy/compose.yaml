# One machine: the grasp server, the sim worker and Redis for their queue.
#   docker compose -f deploy/compose.yaml up --build -d
#   curl -fsS localhost:8000/v2/health/ready
# Settings are the same FFHFLOW_* keys as deploy/k8s/base/configmap.yaml (service/config.py).
# Set FFHFLOW_API_KEYS in the shell or an .env file next to this file to require bearer tokens.
name: ffhflow

x-hardening: &hardening
  read_only: true
  tmpfs:
    - /tmp
  security_opt:
    - no-new-privileges:true
  cap_drop:
    - ALL

services:
  server:
    <<: *hardening
    build:
      context: ..
      dockerfile: Dockerfile
      target: runtime
    image: ffhflow-service:latest
    command: ["serve"]
    ports:
      - "8000:8000"
      - "8001:8001"
    environment:
      FFHFLOW_HOST: "0.0.0.0"
      FFHFLOW_HTTP_PORT: "8000"
      FFHFLOW_GRPC_PORT: "8001"
      FFHFLOW_MODEL_STORE: /app/model_store
      FFHFLOW_WORKER_THREADS: "2"
      FFHFLOW_INTRA_OP_THREADS: "1"
      FFHFLOW_INTER_OP_THREADS: "1"
      FFHFLOW_MAX_IN_FLIGHT: "4"
      FFHFLOW_DRAIN_TIMEOUT_S: "30"
      FFHFLOW_SIM_QUEUE_URL: redis://redis:6379/0
      FFHFLOW_SIM_QUEUE_NAME: ffhflow_sim
      FFHFLOW_LOG_LEVEL: info
      FFHFLOW_API_KEYS: ${FFHFLOW_API_KEYS:-}
      OMP_NUM_THREADS: "1"
    cpus: 2
    mem_limit: 2g
    # SIGTERM -> not ready + drain up to FFHFLOW_DRAIN_TIMEOUT_S (30 s), then SIGKILL at 40 s
    stop_grace_period: 40s
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request, sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/v2/health/live', timeout=2).status != 200)"
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 60s
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  sim-worker:
    <<: *hardening
    build:
      context: ..
      dockerfile: Dockerfile
      target: sim
    image: ffhflow-service-sim:latest
    command:
      - sim-worker
      - --queue
      - redis://redis:6379/0
      - --queue-name
      - ffhflow_sim
      - --workers
      - "2"
      - --drain
      - "30"
    environment:
      OMP_NUM_THREADS: "1"
    # the image's HEALTHCHECK probes the REST port, which the worker does not serve
    healthcheck:
      disable: true
    cpus: 2
    mem_limit: 2g
    stop_grace_period: 40s
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  redis:
    image: redis:7.2
    command:
      - redis-server
      - --appendonly
      - "yes"
      - --appendfsync
      - everysec
      - --dir
      - /data
      - --maxmemory
      - 256mb
      - --maxmemory-policy
      - noeviction
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 5
    restart: unless-stopped

volumes:
  redis-data:
