# syntax=docker/dockerfile:1
# Multi-stage build: wheels are built once, the runtime image installs only the `serve` tier
# (onnxruntime, fcl, FastAPI, gRPC) from them. torch is never installed in the runtime image;
# the `sim` target adds PyBullet for the sim worker.
ARG PYTHON_IMAGE=python:3.11.7-slim-bookworm

FROM ${PYTHON_IMAGE} AS wheels
WORKDIR /src
COPY pyproject.toml README.md ./
COPY requirements/constraints.txt requirements/constraints.txt
COPY service service
RUN pip wheel --no-cache-dir --wheel-dir /wheels -c requirements/constraints.txt ".[serve,sim]"

FROM ${PYTHON_IMAGE} AS runtime
# libgomp: onnxruntime's OpenMP; libgl/glib: not needed (no rendering on the serving path).
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 10001 ffhflow
COPY --from=wheels /wheels /wheels
RUN pip install --no-cache-dir --no-index --find-links /wheels "ffhflow-service[serve]" \
    && python -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('torch') is not None)"
WORKDIR /app
COPY model_store model_store
USER ffhflow
ENV FFHFLOW_MODEL_STORE=/app/model_store \
    OMP_NUM_THREADS=1 \
    PYTHONUNBUFFERED=1
EXPOSE 8000 8001
# Liveness through the OIP route; readiness (models loaded and warmed up) is /v2/health/ready.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD python -c "import urllib.request, sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/v2/health/live', timeout=2).status != 200)"
ENTRYPOINT ["ffhflow"]
CMD ["serve", "--model-store", "/app/model_store"]

FROM runtime AS sim
USER root
RUN pip install --no-cache-dir --no-index --find-links /wheels "ffhflow-service[serve,sim]"
USER ffhflow
