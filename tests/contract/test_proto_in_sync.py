"""The committed gRPC stubs are what ``grpc_tools.protoc`` makes of the committed ``.proto``.

The command is the one in ``service/protocol/grpc/converters.py``'s docstring; when this test
fails, run it and commit the result.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROTO_ROOT = ROOT / "service/protocol/grpc/proto"
GENERATED = ROOT / "service/protocol/grpc/_generated"
PROTO = PROTO_ROOT / "ffhflow/v1/grasp.proto"
FILES = ("grasp_pb2.py", "grasp_pb2.pyi", "grasp_pb2_grpc.py")


def regenerate(out: Path) -> Path:
    protoc = pytest.importorskip("grpc_tools.protoc")
    import grpc_tools

    well_known = Path(grpc_tools.__file__).parent / "_proto"
    rc = protoc.main(
        [
            "grpc_tools.protoc",
            f"-I{PROTO_ROOT}",
            f"-I{well_known}",
            f"--python_out={out}",
            f"--pyi_out={out}",
            f"--grpc_python_out={out}",
            str(PROTO),
        ]
    )
    assert rc == 0, "protoc failed"
    stub = out / "ffhflow/v1/grasp_pb2_grpc.py"
    text = stub.read_text()
    stub.write_text(
        re.sub(r"(?m)^from ffhflow\.v1 import grasp_pb2", "from . import grasp_pb2", text)
    )
    return out / "ffhflow/v1"


def test_generated_stubs_match_the_proto(tmp_path: Path) -> None:
    fresh = regenerate(tmp_path)
    for name in FILES:
        committed = (GENERATED / "ffhflow/v1" / name).read_text()
        assert (fresh / name).read_text() == committed, (
            f"{name} is stale: regenerate with the command in service/protocol/grpc/converters.py"
        )


def test_generated_package_imports() -> None:
    from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2, grasp_pb2_grpc

    assert grasp_pb2.DESCRIPTOR.package == "ffhflow.v1"
    assert set(grasp_pb2.DESCRIPTOR.services_by_name["GraspService"].methods_by_name) == {
        "Generate",
        "Evaluate",
        "SubmitValidation",
        "GetValidation",
        "ListModels",
    }
    assert hasattr(grasp_pb2_grpc, "GraspServiceStub")
