"""The client distribution stands alone: no server or heavy imports, its own .proto copy."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CLIENT = ROOT / "clients/python"
SERVER_PROTO = ROOT / "service/protocol/grpc/proto/ffhflow/v1/grasp.proto"
CLIENT_PROTO = CLIENT / "ffhflow_client/proto/ffhflow/v1/grasp.proto"
GENERATED = CLIENT / "ffhflow_client/_generated/ffhflow/v1"
FORBIDDEN = ("torch", "onnxruntime", "fcl", "service", "pybullet")


def test_importing_the_sdk_loads_no_server_or_heavy_module() -> None:
    code = (
        "import json, sys\n"
        "import ffhflow_client, ffhflow_client.grpc, ffhflow_client.pictures, ffhflow_client.cli\n"
        "import ffhflow_client.hand, ffhflow_client.clouds\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})\n"
        "print(json.dumps({'bad': bad, 'file': ffhflow_client.__file__}))\n"
    )
    # run outside the repository so that `service` is not importable from the cwd
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=CLIENT, capture_output=True, text=True, check=True
    )
    report = json.loads(out.stdout)
    assert report["bad"] == []
    assert Path(report["file"]).resolve().is_relative_to(CLIENT.resolve())


def test_proto_copy_is_byte_identical() -> None:
    assert CLIENT_PROTO.read_bytes() == SERVER_PROTO.read_bytes(), (
        "clients/python/ffhflow_client/proto is stale: run clients/python/tools/generate_stubs.sh"
    )


def test_generated_stubs_are_fresh(tmp_path: Path) -> None:
    protoc = pytest.importorskip("grpc_tools.protoc")
    import grpc_tools

    well_known = Path(grpc_tools.__file__).parent / "_proto"
    rc = protoc.main(
        [
            "grpc_tools.protoc",
            f"-I{CLIENT / 'ffhflow_client/proto'}",
            f"-I{well_known}",
            f"--python_out={tmp_path}",
            f"--pyi_out={tmp_path}",
            f"--grpc_python_out={tmp_path}",
            str(CLIENT_PROTO),
        ]
    )
    assert rc == 0
    fresh = tmp_path / "ffhflow/v1"
    stub = fresh / "grasp_pb2_grpc.py"
    stub.write_text(
        re.sub(
            r"(?m)^from ffhflow\.v1 import grasp_pb2", "from . import grasp_pb2", stub.read_text()
        )
    )
    for name in ("grasp_pb2.py", "grasp_pb2.pyi", "grasp_pb2_grpc.py"):
        assert (fresh / name).read_text() == (GENERATED / name).read_text(), (
            f"{name} is stale: run clients/python/tools/generate_stubs.sh"
        )


def test_client_and_server_stubs_coexist_in_one_process() -> None:
    from ffhflow_client._generated.ffhflow.v1 import grasp_pb2 as client_pb

    from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as server_pb

    message = client_pb.GenerateRequest(frame_id="camera", top_k=3)
    assert server_pb.GenerateRequest.FromString(message.SerializeToString()).top_k == 3
