"""``ffhflow-client`` end to end against real servers: output files, one-line errors, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ffhflow_client.cli import main
from ffhflow_client.errors import EXIT_CODES

from tests.clients.test_clouds import KINDS, write_cloud
from tests.protocol.conftest import Running


@pytest.mark.parametrize("kind", KINDS)
def test_generate_reads_every_format(
    real_server: Running,
    cloud: np.ndarray,
    tmp_path: Path,
    kind: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = write_cloud(tmp_path, kind, cloud[:500])
    out = tmp_path / "out.json"
    rc = main(
        [
            "generate",
            str(path),
            "--frame-id",
            "camera",
            "--top-k",
            "2",
            "--num-samples",
            "6",
            "--seed",
            "5",
            "--json",
            str(out),
            "--url",
            real_server.http_url,
        ]
    )
    assert rc == 0, capsys.readouterr().err
    answer = json.loads(out.read_text())
    assert len(answer["grasps"]) == 2 and answer["frame_id"] == "camera"
    assert "g1" in capsys.readouterr().out


def test_generate_png_json_and_grpc(
    real_server: Running, cloud: np.ndarray, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cloud_file = write_cloud(tmp_path, "f32", cloud)
    png, unc = tmp_path / "grasps.png", tmp_path / "uncertainty.png"
    rc = main(
        [
            "generate",
            str(cloud_file),
            "--frame-id",
            "camera_color_optical_frame",
            "--top-k",
            "4",
            "--seed",
            "1",
            "--num-samples",
            "20",
            "--json",
            str(tmp_path / "rest.json"),
            "--png",
            str(png),
            "--uncertainty-png",
            str(unc),
            "--url",
            real_server.http_url,
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert png.stat().st_size > 20_000 and unc.stat().st_size > 10_000
    assert real_server.grpc_target is not None
    rc = main(
        [
            "generate",
            str(cloud_file),
            "--frame-id",
            "camera_color_optical_frame",
            "--top-k",
            "4",
            "--seed",
            "1",
            "--num-samples",
            "20",
            "--json",
            str(tmp_path / "grpc.json"),
            "--grpc",
            real_server.grpc_target,
        ]
    )
    assert rc == 0, capsys.readouterr().err
    rest = json.loads((tmp_path / "rest.json").read_text())
    over_grpc = json.loads((tmp_path / "grpc.json").read_text())
    np.testing.assert_allclose(
        [g["palm_pose"]["position"] for g in rest["grasps"]],
        [g["palm_pose"]["position"] for g in over_grpc["grasps"]],
        atol=1e-6,
    )
    # evaluate the grasps of a generate answer
    rc = main(
        [
            "evaluate",
            str(cloud_file),
            "--frame-id",
            "camera_color_optical_frame",
            "--grasps",
            str(tmp_path / "rest.json"),
            "--json",
            str(tmp_path / "ev.json"),
            "--url",
            real_server.http_url,
        ]
    )
    assert rc == 0
    assert len(json.loads((tmp_path / "ev.json").read_text())["results"]) == 4


def test_models_health_and_validate_submit(
    real_server: Running, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["models", "--url", real_server.http_url, "--json", str(tmp_path / "m.json")]) == 0
    assert "ffhflow-lvm v1" in capsys.readouterr().out
    assert json.loads((tmp_path / "m.json").read_text())[0]["limits"]["max_points"] == 100_000
    assert main(["models", "ffhflow-lvm", "--url", real_server.http_url]) == 0
    assert main(["health", "--url", real_server.http_url]) == 0
    assert "ready=True" in capsys.readouterr().out
    grasps = tmp_path / "grasps.json"
    grasps.write_text(
        json.dumps([{"palm_pose": {"matrix": np.eye(4).tolist()}, "joint_positions": [0.0] * 15}])
    )
    rc = main(
        [
            "validate",
            "--grasps",
            str(grasps),
            "--object",
            "YcbMustardBottle",
            "--no-wait",
            "--job-id",
            "cli-job-1",
            "--url",
            real_server.http_url,
        ]
    )
    assert rc == 0 and "job cli-job-1: queued" in capsys.readouterr().out


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_server_errors_are_one_line_with_distinct_exit_codes(
    real_server: Running, tmp_path: Path, cloud: np.ndarray, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = cloud[:20].copy()
    bad[2] = np.nan
    nan_file = write_cloud(tmp_path, "f32", bad)
    rc = main(
        [
            "generate",
            str(nan_file),
            "--frame-id",
            "camera",
            "--url",
            real_server.http_url,
            "--request-id",
            "cli-nan",
        ]
    )
    line = one_line(capsys.readouterr().err)
    assert rc == 5
    assert line.startswith("ffhflow-client: invalid_point_cloud (400): ")
    assert "field=" in line and "request_id=cli-nan" in line
    assert real_server.grpc_target is not None
    rc = main(
        ["generate", str(nan_file), "--frame-id", "camera", "--grpc", real_server.grpc_target]
    )
    assert rc == 5 and "invalid_point_cloud (INVALID_ARGUMENT)" in one_line(capsys.readouterr().err)
    rc = main(
        [
            "generate",
            str(write_cloud(tmp_path, "npy", cloud)),
            "--frame-id",
            "camera",
            "--model",
            "nope",
            "--url",
            real_server.http_url,
        ]
    )
    assert rc == 8 and "model_not_found (404)" in one_line(capsys.readouterr().err)
    rc = main(["models", "--url", "http://127.0.0.1:9", "--retries", "0"])
    assert rc == 20 and "connection_error" in one_line(capsys.readouterr().err)
    missing = tmp_path / "missing.ply"
    rc = main(["generate", str(missing), "--frame-id", "camera", "--url", real_server.http_url])
    assert rc == 2 and "no such file" in one_line(capsys.readouterr().err)
    codes = [code for code, _ in EXIT_CODES]
    assert len(codes) == len(set(codes)), "exit codes must be distinct"


def test_console_script_runs_as_a_subprocess(real_server: Running, tmp_path: Path) -> None:
    script = Path(sys.executable).parent / "ffhflow-client"
    assert script.exists(), "pip install -e clients/python (make venv) installs the script"
    done = subprocess.run(
        [str(script), "health", "--url", real_server.http_url],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0 and "live=True ready=True" in done.stdout
    empty = tmp_path / "empty.f32"
    empty.write_bytes(b"")
    failed = subprocess.run(
        [
            str(script),
            "generate",
            str(empty),
            "--frame-id",
            "camera",
            "--url",
            real_server.http_url,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert failed.returncode == 5
    assert failed.stderr.count("\n") == 1 and "invalid_point_cloud" in failed.stderr
    helped = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert "exit codes:" in helped.stdout and "invalid_point_cloud" in helped.stdout
