"""``ffhflow-client``: the grasp service from the command line (REST by default, or gRPC).

Commands: ``generate``, ``evaluate``, ``validate``, ``models``, ``health``. Server errors
are printed as one line on stderr and give a distinct exit code per error class (listed at
the end of ``--help``; ``ffhflow_client.errors.EXIT_CODES``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ffhflow_client._common import RetryPolicy, Timeout
from ffhflow_client.clouds import SUFFIXES, CloudFormatError, read_cloud
from ffhflow_client.errors import EXIT_CODES, GraspClientError, ValidationFailed
from ffhflow_client.types import GenerateResult, GraspInput, ModelInfo

USAGE_ERROR = 2

_EPILOG = "exit codes:\n" + "\n".join(f"  {code:>3}  {text}" for code, text in EXIT_CODES)


def _common(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("server")
    group.add_argument(
        "--url",
        default=os.environ.get("FFHFLOW_URL", "http://localhost:8000"),
        help="REST base URL (env FFHFLOW_URL; default http://localhost:8000)",
    )
    group.add_argument(
        "--grpc",
        metavar="HOST:PORT",
        default=os.environ.get("FFHFLOW_GRPC_TARGET"),
        help="use gRPC at this target instead of REST (env FFHFLOW_GRPC_TARGET)",
    )
    group.add_argument(
        "--api-key",
        default=os.environ.get("FFHFLOW_API_KEY"),
        help="bearer token (env FFHFLOW_API_KEY)",
    )
    group.add_argument("--timeout", type=float, default=60.0, help="read timeout [s] (60)")
    group.add_argument("--connect-timeout", type=float, default=5.0, help="connect timeout [s]")
    group.add_argument("--retries", type=int, default=2, help="retries on 429/503/UNAVAILABLE")
    group.add_argument("--request-id", help="x-request-id to send (default: a fresh one)")


def _cloud_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("cloud", type=Path, help=f"point cloud file ({', '.join(SUFFIXES)})")
    parser.add_argument(
        "--frame-id",
        required=True,
        help="frame of the points, e.g. camera_color_optical_frame (required)",
    )
    parser.add_argument("--model", help="model name (default: the server's)")
    parser.add_argument("--model-version", help="model version (default: latest)")


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ffhflow-client",
        description="Client of the FFHFlow grasp service (DLR-HIT Hand II).",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    gen = commands.add_parser(
        "generate",
        help="ranked grasps for a cloud file",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _cloud_args(gen)
    gen.add_argument("--top-k", type=int, help="grasps returned (server default 20)")
    gen.add_argument("--num-samples", type=int, help="grasps sampled (server default 100)")
    gen.add_argument("--seed", type=int, help="sampling seed (same seed, same grasps)")
    gen.add_argument("--epsilon", type=float, help="evaluator weight of the score, [0, 1]")
    gen.add_argument("--expand-joints", action="store_true", help="also the 20 joints")
    gen.add_argument(
        "--transport", choices=("binary", "json"), default="binary", help="REST body (binary)"
    )
    gen.add_argument("--json", type=Path, dest="json_out", help="write the answer as JSON")
    gen.add_argument("--png", type=Path, help="draw the cloud and the top grasps (PNG)")
    gen.add_argument("--png-top-k", type=int, default=5, help="grasps drawn in --png (5)")
    gen.add_argument("--uncertainty-png", type=Path, help="draw the object's uncertainty (PNG)")
    _common(gen)

    ev = commands.add_parser("evaluate", help="score grasps from a JSON file on a cloud")
    _cloud_args(ev)
    ev.add_argument(
        "--grasps",
        type=Path,
        required=True,
        help="JSON: a generate answer (its 'grasps'), or a list of {palm_pose, joint_positions}",
    )
    ev.add_argument("--json", type=Path, dest="json_out", help="write the answer as JSON")
    _common(ev)

    val = commands.add_parser("validate", help="submit a lift test and wait for it")
    val.add_argument("--grasps", type=Path, required=True, help="JSON grasps (as for evaluate)")
    val.add_argument("--object", required=True, help="registered object id, e.g. YcbMustardBottle")
    val.add_argument("--frame-id", default="object", help="frame of the grasps (object)")
    val.add_argument(
        "--object-from-frame",
        help="16 comma-separated numbers: pose of --frame-id in the object frame",
    )
    val.add_argument("--top-k", type=int, help="test only the first K grasps")
    val.add_argument("--job-id", help="client-chosen job id (idempotent)")
    val.add_argument("--no-wait", action="store_true", help="submit only, print the job id")
    val.add_argument("--wait-timeout", type=float, default=300.0, help="seconds to wait (300)")
    val.add_argument("--json", type=Path, dest="json_out", help="write the job as JSON")
    _common(val)

    models = commands.add_parser("models", help="served models (hand, joints, limits)")
    models.add_argument("name", nargs="?", help="one model (latest version)")
    models.add_argument("--json", type=Path, dest="json_out", help="write as JSON")
    _common(models)

    health = commands.add_parser("health", help="liveness and readiness (exit 12 if not ready)")
    _common(health)
    return parser


def _client(args: argparse.Namespace) -> Any:
    timeout = Timeout(connect=args.connect_timeout, read=args.timeout)
    retry = RetryPolicy(max_retries=args.retries)
    if args.grpc:
        from ffhflow_client.grpc import GrpcGraspClient

        return GrpcGraspClient(args.grpc, api_key=args.api_key, timeout=timeout, retry=retry)
    from ffhflow_client.http import GraspClient

    return GraspClient(args.url, api_key=args.api_key, timeout=timeout, retry=retry)


def _write_json(path: Path | None, data: Any) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1) + "\n")


def _load_grasps(path: Path) -> list[GraspInput]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise CloudFormatError(f"{path}: not a readable JSON file ({error})") from error
    items = data.get("grasps", data) if isinstance(data, dict) else data
    if not isinstance(items, list):
        raise CloudFormatError(f"{path}: expected a list of grasps or a generate answer")
    grasps = []
    for i, item in enumerate(items):
        try:
            pose = item["palm_pose"]
            matrix = pose.get("matrix")
            grasps.append(
                GraspInput(
                    joint_positions=tuple(float(v) for v in item["joint_positions"]),
                    matrix=None if matrix is None else tuple(tuple(r) for r in matrix),
                    position=None if matrix is not None else tuple(pose["position"]),
                    quaternion_xyzw=None if matrix is not None else tuple(pose["quaternion_xyzw"]),
                    joint_names=None
                    if item.get("joint_names") is None
                    else tuple(item["joint_names"]),
                )
            )
        except (KeyError, TypeError, AttributeError) as error:
            raise CloudFormatError(f"{path}: grasp {i}: needs palm_pose and joint_positions") from (
                error
            )
    return grasps


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _summary(result: GenerateResult, out: TextIO) -> None:
    obj = result.object
    pct = _fmt(obj.ood_percentile, ".1f")
    shape = (
        ""
        if obj.shape_percentile is None
        else f"shape percentile {obj.shape_percentile:.1f} "
        f"(distance {_fmt(obj.shape_distance_m, '.4f')} m)  "
    )
    source = "" if obj.ood_source is None else f" (by {obj.ood_source})"
    out.write(
        f"{result.model.name} v{result.model.version}  request {result.request_id}  "
        f"frame {result.frame_id}  {len(result.grasps)} grasps  "
        f"total {result.timings.get('total', float('nan')):.1f} ms\n"
        f"object: log-likelihood {_fmt(obj.prior_log_likelihood, '.2f')}  OOD percentile {pct}  "
        f"{shape}out_of_distribution {obj.out_of_distribution}{source}\n"
    )
    out.write("rank id     score  success  view_cert  position [m]              quaternion_xyzw\n")
    for g in result.grasps:
        position = " ".join(f"{v:+.3f}" for v in g.position)
        quaternion = " ".join(f"{v:+.3f}" for v in g.quaternion_xyzw)
        out.write(
            f"{g.rank:>4} {g.id:<6} {g.scores.score:.3f}  "
            f"{_fmt(g.scores.evaluator_success_prob, '.3f'):>7}    "
            f"{_fmt(g.scores.view_certainty, '.3f'):>7}    {position}   {quaternion}\n"
        )


def _call_options(args: argparse.Namespace) -> dict[str, Any]:
    return {} if not args.request_id else {"request_id": args.request_id}


def _generate(args: argparse.Namespace, client: Any, out: TextIO) -> int:
    cloud = read_cloud(args.cloud)
    options: dict[str, Any] = {
        "top_k": args.top_k,
        "num_samples": args.num_samples,
        "seed": args.seed,
        "epsilon": args.epsilon,
        "model": args.model,
        "model_version": args.model_version,
        "expand_joints": args.expand_joints,
        **_call_options(args),
    }
    if not args.grpc:
        options["transport"] = args.transport
    result: GenerateResult = client.generate(cloud, frame_id=args.frame_id, **options)
    _summary(result, out)
    _write_json(args.json_out, result.to_dict())
    if args.png is not None:
        from ffhflow_client.pictures import draw_grasps

        draw_grasps(cloud, result, args.png, top_k=args.png_top_k)
        out.write(f"wrote {args.png}\n")
    if args.uncertainty_png is not None:
        from ffhflow_client.pictures import draw_object_uncertainty

        info = _model_of(client, result.model.name, result.model.version)
        draw_object_uncertainty(result, info, args.uncertainty_png)
        out.write(f"wrote {args.uncertainty_png}\n")
    return 0


def _model_of(client: Any, name: str, version: str) -> ModelInfo | None:
    for model in client.list_models():
        if model.name == name and model.version == version:
            return model  # type: ignore[no-any-return]
    return None


def _evaluate(args: argparse.Namespace, client: Any, out: TextIO) -> int:
    cloud = read_cloud(args.cloud)
    grasps = _load_grasps(args.grasps)
    result = client.evaluate(
        cloud,
        grasps,
        frame_id=args.frame_id,
        model=args.model,
        model_version=args.model_version,
        **_call_options(args),
    )
    out.write(f"{result.model.name} v{result.model.version}  request {result.request_id}\n")
    out.write("index  success  grasp_log_likelihood  in_collision\n")
    for r in result.results:
        hit = "-" if r.collision is None else str(r.collision.in_collision)
        out.write(
            f"{r.index:>5}  {_fmt(r.evaluator_success_prob, '.3f'):>7}  "
            f"{_fmt(r.grasp_log_likelihood, '.3f'):>20}"
            f"          {hit}\n"
        )
    _write_json(args.json_out, result.to_dict())
    return 0


def _validate(args: argparse.Namespace, client: Any, out: TextIO) -> int:
    grasps = _load_grasps(args.grasps)
    if args.top_k is not None:
        grasps = grasps[: args.top_k]
    matrix = None
    if args.object_from_frame:
        try:
            matrix = np.array([float(v) for v in args.object_from_frame.split(",")]).reshape(4, 4)
        except ValueError as error:
            raise CloudFormatError("--object-from-frame: expected 16 numbers") from error
    job = client.submit_validation(
        grasps,
        object=args.object,
        frame_id=args.frame_id,
        job_id=args.job_id,
        object_from_frame=matrix,
        **_call_options(args),
    )
    out.write(f"job {job.job_id}: {job.state}\n")
    if not args.no_wait:
        job = client.wait_validation(job.job_id, timeout_s=args.wait_timeout)
        for r in job.results:
            reason = f" ({r.reason})" if r.reason else ""
            out.write(f"grasp {r.index}: {r.label}, lifted {r.lift_height_m:.3f} m{reason}\n")
        out.write(f"job {job.job_id}: {job.state} after {job.attempts} attempt(s)\n")
    _write_json(args.json_out, job.to_dict())
    return 0


def _models(args: argparse.Namespace, client: Any, out: TextIO) -> int:
    models = [client.get_model(args.name)] if args.name else list(client.list_models())
    for m in models:
        limits = m.limits
        out.write(
            f"{m.name} v{m.version} ({m.kind}) ready={m.ready} hand={m.hand} "
            f"grasp_frame={m.grasp_frame} epsilon={m.epsilon:g} "
            f"max_points={limits.max_points if limits else '?'}"
            + (f" versions={','.join(m.versions)}" if m.versions else "")
            + (f" error={m.error}" if m.error else "")
            + "\n"
        )
    _write_json(args.json_out, [m.to_dict() for m in models])
    return 0


def _health(args: argparse.Namespace, client: Any, out: TextIO) -> int:
    status = client.health(**_call_options(args))
    reason = f" ({status.reason})" if status.reason else ""
    out.write(f"live={status.live} ready={status.ready}{reason}\n")
    return 0 if status.ready else 12


_COMMANDS = {
    "generate": _generate,
    "evaluate": _evaluate,
    "validate": _validate,
    "models": _models,
    "health": _health,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (see ``--help``)."""
    args = make_parser().parse_args(argv)
    err = sys.stderr
    try:
        with _client(args) as client:
            return _COMMANDS[args.command](args, client, sys.stdout)
    except CloudFormatError as error:
        err.write(f"ffhflow-client: error: {str(error).splitlines()[0]}\n")
        return USAGE_ERROR
    except ValidationFailed as error:
        err.write(f"ffhflow-client: {error.one_line()}\n")
        return error.exit_code
    except GraspClientError as error:
        err.write(f"ffhflow-client: {error.one_line()}\n")
        return error.exit_code
    except ImportError as error:
        err.write(f"ffhflow-client: error: {error}\n")
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
