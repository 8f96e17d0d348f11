"""``python -m loadtests``: open-loop load tests of the grasp service with a budget verdict.

Commands:

- ``run --scenario NAME``: one scenario of the budgets file (or a bare kind), flags override
  its settings.
- ``standard``: every scenario of the budgets file, in order (``loadtests/budgets.toml``:
  about two minutes).
- ``record``: ``standard`` with ``loadtests/budgets_control_loop.toml``: a rate sweep for
  the highest rate with p99 ≤ 50 ms, an overload step past it and a 5-minute soak at 70 %
  of it (about 8 minutes), the figures of docs/benchmarks.md "Load tests".

Without ``--url`` the command starts its own server (``python -m service serve`` with
``--model-store``) on free loopback ports, waits for readiness and stops it at the end.
Exit code: 0 when every scenario is within budget, 1 when one is not, 2 for a refused
target, a server that would not start or bad arguments.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import os
import shlex
import sys
from pathlib import Path

from loadtests.budgets import (
    CONTROL_LOOP_BUDGETS,
    DEFAULT_BUDGETS,
    ScenarioConfig,
    load_budgets,
)
from loadtests.report import RunInfo, console_summary, write_report
from loadtests.scenarios import Endpoints, ScenarioResult, Session, run_scenario
from loadtests.server import ServerStartError, SpawnedServer
from loadtests.targets import LoopbackError

ROOT = Path(__file__).resolve().parents[1]


def _common(parser: argparse.ArgumentParser, *, budgets: Path, out: str) -> None:
    parser.add_argument(
        "--budgets", type=Path, default=budgets, help=f"budgets TOML (default {budgets.name})"
    )
    parser.add_argument(
        "--url", help="REST base URL of a running server; omitted = start one (loopback)"
    )
    parser.add_argument(
        "--grpc-target",
        help="gRPC host:port (default: the --url host, port 8001; with a spawned server its port)",
    )
    parser.add_argument("--no-grpc", action="store_true", help="skip gRPC scenarios")
    parser.add_argument(
        "--model-store",
        type=Path,
        default=ROOT / "model_store",
        help="model store of the spawned server (default model_store/)",
    )
    parser.add_argument("--api-key", default=os.environ.get("FFHFLOW_LOADTEST_API_KEY"))
    parser.add_argument(
        "--server-pid", type=int, help="pid of a running server (soak RSS from /proc)"
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="permit a non-loopback target (a load test is a denial-of-service tool)",
    )
    parser.add_argument("--out", type=Path, default=Path(out), help=f"report folder ({out})")
    parser.add_argument(
        "--only", help="comma-separated scenario names to run (default: all in the file)"
    )


def make_parser() -> argparse.ArgumentParser:
    """The ``python -m loadtests`` parser."""
    parser = argparse.ArgumentParser(
        prog="python -m loadtests", description=__doc__.split("\n\n")[0] if __doc__ else None
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="one scenario")
    _common(run, budgets=DEFAULT_BUDGETS, out="out/loadtest-run")
    run.add_argument(
        "--scenario", required=True, help="scenario name in the budgets file, or a kind"
    )
    run.add_argument("--protocol", choices=("rest", "grpc"))
    run.add_argument("--rate", type=float, help="requests per second")
    run.add_argument("--duration", type=float, dest="duration_s", help="measured window [s]")
    run.add_argument("--warmup", type=float, dest="warmup_s", help="warm-up [s]")
    run.add_argument("--points", type=int, dest="num_points", help="points per cloud")
    run.add_argument("--samples", type=int, dest="num_samples", help="grasps per request")
    run.add_argument("--top-k", type=int, dest="top_k")
    run.add_argument("--max-in-flight", type=int, dest="max_in_flight", help="client cap")
    run.add_argument("--timeout", type=float, dest="timeout_s", help="client deadline [s]")
    run.add_argument("--evaluate-fraction", type=float, dest="evaluate_fraction")
    run.add_argument("--rates", help="sweep steps, comma-separated req/s")
    run.add_argument("--poisson", action="store_true", default=None, help="Poisson arrivals")
    standard = sub.add_parser("standard", help="every scenario of the budgets file (~2 min)")
    _common(standard, budgets=DEFAULT_BUDGETS, out="out/loadtest")
    record = sub.add_parser(
        "record", help="sweep + overload + 5-minute soak for docs/benchmarks.md (~8 min)"
    )
    _common(record, budgets=CONTROL_LOOP_BUDGETS, out="out/loadtest-record")
    return parser


def _selected(args: argparse.Namespace) -> list[str]:
    budgets = load_budgets(args.budgets)
    if args.command == "run":
        return [args.scenario]
    names = list(budgets.scenarios)
    if args.only:
        wanted = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in wanted if n not in budgets.scenarios]
        if unknown:
            raise KeyError(f"--only: unknown scenarios {unknown} (have {names})")
        names = [n for n in names if n in wanted]
    return names


def _configs(args: argparse.Namespace) -> list[ScenarioConfig]:
    budgets = load_budgets(args.budgets)
    configs = []
    for name in _selected(args):
        config = budgets.scenario(name)
        if args.command == "run":
            rates = None
            if args.rates:
                rates = tuple(float(r) for r in args.rates.split(","))
            config = config.with_overrides(
                protocol=args.protocol,
                rate=args.rate,
                duration_s=args.duration_s,
                warmup_s=args.warmup_s,
                num_points=args.num_points,
                num_samples=args.num_samples,
                top_k=args.top_k,
                max_in_flight=args.max_in_flight,
                timeout_s=args.timeout_s,
                evaluate_fraction=args.evaluate_fraction,
                rates=rates,
                poisson=args.poisson,
            )
        if args.no_grpc and config.protocol == "grpc":
            continue
        configs.append(config)
    return configs


def _say(text: str, *, error: bool = False) -> None:
    stream = sys.stderr if error else sys.stdout
    stream.write(text + "\n")
    stream.flush()


async def _run_all(configs: list[ScenarioConfig], endpoints: Endpoints) -> list[ScenarioResult]:
    session = Session()
    for config in configs:
        _say(f"running {config.name} ({config.kind}, {config.protocol}) ...")
        await run_scenario(config, endpoints, session)
    return session.results


def _default_grpc(url: str) -> str:
    from loadtests.targets import url_host

    host = url_host(url)
    return f"[{host}]:8001" if ":" in host else f"{host}:8001"


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit code (module docstring)."""
    args = make_parser().parse_args(argv)
    try:
        configs = _configs(args)
    except (KeyError, ValueError, OSError) as error:
        _say(f"loadtests: {error}", error=True)
        return 2
    if not configs:
        _say("loadtests: no scenario selected", error=True)
        return 2
    command = "python -m loadtests " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)
    )
    started = dt.datetime.now().astimezone()
    load_before = os.getloadavg()
    server: SpawnedServer | None = None
    try:
        if args.url is None:
            server = SpawnedServer(args.model_store, log_path=args.out / "server.log")
            _say(f"starting the server ({args.model_store}) ...")
            server.start()
            endpoints = Endpoints(
                url=server.url,
                grpc_target=None if args.no_grpc else server.grpc_target,
                api_key=args.api_key,
                server_pid=server.pid,
            )
            server_text = f"spawned `python -m service serve --model-store {args.model_store}`"
        else:
            endpoints = Endpoints(
                url=args.url,
                grpc_target=None if args.no_grpc else (args.grpc_target or _default_grpc(args.url)),
                api_key=args.api_key,
                server_pid=args.server_pid,
                allow_remote=args.allow_remote,
            )
            server_text = "already running"
        endpoints.check()
        results = asyncio.run(_run_all(configs, endpoints))
    except LoopbackError as error:
        _say(f"loadtests: {error}", error=True)
        return 2
    except ServerStartError as error:
        _say(f"loadtests: {error}", error=True)
        return 2
    finally:
        if server is not None:
            code = server.stop()
            _say(f"server stopped (exit code {code})")
    info = RunInfo(
        command=command,
        budgets=str(args.budgets),
        url=endpoints.url,
        grpc_target=endpoints.grpc_target,
        started=started,
        load_before=load_before,
        load_after=os.getloadavg(),
        server=server_text,
    )
    paths = write_report(results, info, args.out)
    _say(console_summary(results))
    _say(f"report: {paths['report']}  plot: {paths['plot']}")
    return 0 if all(r.verdict.passed for r in results) else 1
