#!/usr/bin/env bash
# Regenerate the client's gRPC stubs from its copy of the service's .proto
# (tests/clients/test_proto_copy.py checks the copy is byte-identical and the stubs fresh).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-../../.venv/bin/python}
cp ../../service/protocol/grpc/proto/ffhflow/v1/grasp.proto ffhflow_client/proto/ffhflow/v1/grasp.proto
G=ffhflow_client/_generated
"$PY" -m grpc_tools.protoc -I ffhflow_client/proto \
    --python_out=$G --pyi_out=$G --grpc_python_out=$G \
    ffhflow_client/proto/ffhflow/v1/grasp.proto
sed -i 's/^from ffhflow\.v1 import grasp_pb2/from . import grasp_pb2/' $G/ffhflow/v1/grasp_pb2_grpc.py
