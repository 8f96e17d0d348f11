"""``ffhflow eval-sim``: the simulation benchmark (``docs/evaluation.md``).

::

    ffhflow eval-sim run --method heuristic --method ffhflow-lvm --objects similar \\
        --objects novel [--objects-root data/objects] [--limit N] --model-store model_store \\
        --trials 20 --workers 2 --seed 0 [--trial KEY=VALUE ...] --out results/DIR
    ffhflow eval-sim report RESULTS... --out docs/evaluation_assets
    ffhflow eval-sim choose-epsilon RESULTS... --model-store model_store --model NAME
    ffhflow eval-sim compare RESULTS... --method A --method B [--out FILE.md]
    ffhflow eval-sim compare RUN_A RUN_B --method M --across-runs
    ffhflow eval-sim temperature --model NAME@V --to VERSION --grasp-temperature T
        [--prior-temperature T] [--model-store model_store] [--to-store DIR] [--note TEXT]

``run`` resumes: objects whose file in ``OUT/objects`` was made with the same settings and
models are skipped. Exit codes: 0 done; 1 some objects failed (re-run to retry them); 2 bad
arguments; 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from service.errors import GraspServiceError, InvalidInput


def _derive_arguments(parser: argparse.ArgumentParser) -> None:
    """The source and target of a command that derives a model version (same files)."""
    parser.add_argument("--model", required=True, help="NAME@VERSION (or NAME: latest)")
    parser.add_argument("--model-store", type=Path, default=Path("model_store"))
    parser.add_argument("--to", required=True, help="the new numeric version")
    parser.add_argument(
        "--to-store", type=Path, default=None, help="store of the new version (default: the same)"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``run``, ``report``, ``choose-epsilon``, ``compare`` and ``temperature``."""
    sub = parser.add_subparsers(dest="eval_command", required=True, metavar="ACTION")
    run = sub.add_parser("run", help="run the benchmark", description="run the benchmark")
    run.add_argument(
        "--method",
        action="append",
        required=True,
        help="heuristic or a model name in the store (repeat for several)",
    )
    run.add_argument(
        "--objects",
        action="append",
        required=True,
        help="similar, novel, train, ycb or a folder of objects (repeat for several)",
    )
    run.add_argument("--objects-root", type=Path, default=Path("data/objects"))
    run.add_argument("--limit", type=int, default=None, help="first N objects of each set")
    run.add_argument("--model-store", type=Path, default=Path("model_store"))
    run.add_argument("--trials", type=int, default=20, help="trials per object (20)")
    run.add_argument("--samples", type=int, default=100, help="grasps per method (100)")
    run.add_argument("--top", type=int, default=20, help="collision-free grasps tried (20)")
    run.add_argument(
        "--label-random",
        type=int,
        default=4,
        help="random candidates per trial and method simulated for the threshold analysis",
    )
    run.add_argument(
        "--label-free",
        action="store_true",
        help="simulate every collision-free candidate (about 3x the simulation): adds the "
        "oracle variant, the best any ranking of the samples could do",
    )
    run.add_argument(
        "--trial",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a lift-test setting other than the default (repeat; e.g. friction=1.0, "
        "lift_time_s=2.0; the fields of service.sim.trial.TrialSettings)",
    )
    run.add_argument("--workers", type=int, default=2)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--out", type=Path, required=True)
    run.add_argument("--quiet", action="store_true", help="no progress line")
    run.set_defaults(_action=_run)

    report = sub.add_parser(
        "report", help="tables and PNGs from results", description="tables and PNGs"
    )
    report.add_argument("results", nargs="+", type=Path, help="results.json files or folders")
    report.add_argument("--out", type=Path, required=True)
    report.set_defaults(_action=_report)

    choose = sub.add_parser(
        "choose-epsilon",
        help="pick ε on 'similar' trials and write it to the model's manifest",
        description="pick ε on 'similar' trials and write it to the model's manifest",
    )
    choose.add_argument("results", nargs="+", type=Path)
    choose.add_argument("--model-store", type=Path, default=Path("model_store"))
    choose.add_argument("--model", required=True)
    choose.add_argument("--version", default=None, help="default: the latest")
    choose.add_argument("--dry-run", action="store_true", help="print, do not write")
    choose.set_defaults(_action=_choose)

    compare = sub.add_parser(
        "compare",
        help="two methods trial by trial on the same scenes (McNemar, evaluator AUROC)",
        description="two methods trial by trial on the same scenes (McNemar, evaluator AUROC)",
    )
    compare.add_argument("results", nargs="+", type=Path, help="results files (merged)")
    compare.add_argument("--method", action="append", required=True, help="exactly two: A then B")
    compare.add_argument(
        "--variant",
        action="append",
        default=None,
        help="ranking of each method, in --method order (default: the served one; e.g. "
        "eps=0.9, evaluator, no_ranking)",
    )
    compare.add_argument(
        "--across-runs",
        action="store_true",
        help="exactly two results files: the first --method of the first run against the "
        "second (or the same) --method of the second run, e.g. one model under two lift tests",
    )
    compare.add_argument("--out", type=Path, default=None, help="also write the Markdown here")
    compare.set_defaults(_action=_compare)

    temperature = sub.add_parser(
        "temperature",
        help="derive a model version with other sampling temperatures (same files)",
        description="derive a model version with other sampling temperatures: the files are "
        "copied byte for byte, the manifest gets the temperatures and a derived_from entry",
    )
    _derive_arguments(temperature)
    temperature.add_argument("--grasp-temperature", type=float, default=1.0)
    temperature.add_argument("--prior-temperature", type=float, default=1.0)
    temperature.add_argument("--note", default=None, help="why (recorded in sampling.tuned)")
    temperature.set_defaults(_action=_temperature)

    closing = sub.add_parser(
        "closing",
        help="derive a model version with a closing check in its served order (same files)",
        description="derive a model version whose served order puts the collision-free grasps "
        "that pass the closing check first (service.pipeline.closing): the files are copied "
        "byte for byte, the manifest gets ranking.closing and a derived_from entry",
    )
    _derive_arguments(closing)
    closing.add_argument(
        "--min-fingers", type=int, default=4, help="fingers that must touch the cloud (4)"
    )
    closing.add_argument(
        "--reach-margin",
        type=float,
        default=0.01,
        help="[m] how far the grasp centre may lie above the highest observed point (0.01)",
    )
    closing.add_argument("--no-reach", action="store_true", help="no reach test")
    closing.add_argument("--note", default=None, help="why (recorded in ranking.closing.tuned)")
    closing.set_defaults(_action=_closing)

    backoff = sub.add_parser(
        "backoff",
        help="derive a model version that backs colliding samples off until free (same files)",
        description="derive a model version whose colliding samples are moved back along their "
        "approach axis, step by step, to their first collision-free placement "
        "(service.pipeline.backoff): the files are copied byte for byte, the manifest gets "
        "ranking.backoff and a derived_from entry",
    )
    _derive_arguments(backoff)
    backoff.add_argument("--step", type=float, default=0.005, help="[m] per try (0.005)")
    backoff.add_argument("--max", type=float, default=0.02, help="[m] largest back-off (0.02)")
    backoff.add_argument("--note", default=None, help="why (recorded in ranking.backoff.tuned)")
    backoff.set_defaults(_action=_backoff)


def _run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from service.data.datagen_cli import EtaPrinter
    from service.evaluation.objects import resolve_objects
    from service.evaluation.report import build_report
    from service.evaluation.runner import EvalSettings, run_benchmark
    from service.sim.trial import TrialSettings

    try:
        trial = TrialSettings(**parse_overrides(args.trial, option="--trial"))
        settings = EvalSettings(
            seed=args.seed,
            trials=args.trials,
            num_samples=args.samples,
            top=args.top,
            label_random=args.label_random,
            label_free=args.label_free,
            trial=trial,
        )
    except ValidationError as error:
        first = error.errors()[0]
        sys.stderr.write(f"ffhflow eval-sim: {first['loc'][-1]}: {first['msg']}\n")
        return 2
    objects = []
    for spec in args.objects:
        objects += resolve_objects(spec, objects_root=args.objects_root, limit=args.limit)
    report = run_benchmark(
        objects,
        args.method,
        model_store=args.model_store,
        out_dir=args.out,
        settings=settings,
        workers=args.workers,
        progress=None if args.quiet else EtaPrinter(sys.stderr),
    )
    build_report([report.results], args.out)
    sys.stdout.write(
        f"{len(report.evaluated)} objects evaluated, {len(report.skipped)} already done, "
        f"{len(report.failed)} failed, in {report.seconds:.1f} s; "
        f"{args.out / 'results.json'}, {args.out / 'report.md'}\n"
    )
    for object_id, message in report.failed.items():
        sys.stderr.write(f"ffhflow eval-sim: {object_id} failed: {message}\n")
    return 1 if report.failed else 0


def parse_overrides(pairs: list[str], *, option: str) -> dict[str, Any]:
    """``["friction=1.0", "table=false"]`` -> ``{"friction": 1.0, "table": False}``.

    Values are read as JSON (numbers, ``true`` / ``false``), else kept as text; the
    settings model then validates names and values.

    Raises:
        InvalidInput: A pair without ``=`` or a key given twice, naming ``option``.
    """
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InvalidInput(f"{option}: expected KEY=VALUE, got {pair!r}", field=option)
        if key in overrides:
            raise InvalidInput(f"{option}: {key} given twice", field=option)
        try:
            overrides[key] = json.loads(text)
        except json.JSONDecodeError:
            overrides[key] = text
    return overrides


def _report(args: argparse.Namespace) -> int:
    from service.evaluation.report import build_report
    from service.evaluation.runner import load_results

    results = [load_results(path) for path in args.results]
    build_report(results, args.out)
    sys.stdout.write(f"{args.out / 'report.md'}\n")
    return 0


def _choose(args: argparse.Namespace) -> int:
    from service.evaluation.epsilon import choose_epsilon, write_epsilon
    from service.evaluation.methods import method_directory, split_method
    from service.evaluation.runner import load_results
    from service.runtime.manifest import load_manifest

    results = [load_results(path) for path in args.results]
    model, pinned = split_method(args.model)  # NAME@VERSION: the method as the run named it
    if pinned is not None and args.version and args.version != pinned:
        sys.stderr.write(f"--version {args.version} contradicts --model {args.model}\n")
        return 2
    version = pinned or args.version
    directory = method_directory(f"{model}@{version}" if version else model, args.model_store)
    current = float(load_manifest(directory).ranking.epsilon)
    choice = choose_epsilon(results, args.model, current=current)
    for eps, rate in sorted(choice.rates.items()):
        marker = "  <- chosen" if eps == choice.epsilon else ""
        sys.stdout.write(f"eps={eps:.1f}  {rate.cell()}{marker}\n")
    if args.dry_run:
        return 0
    path = write_epsilon(
        args.model_store,
        model,
        choice,
        version=directory.name,
        sources=[str(p) for p in args.results],
    )
    sys.stdout.write(f"epsilon {choice.epsilon:.1f} written to {path}\n")
    return 0


def _derive_block(
    args: argparse.Namespace, block: dict[str, Any], changed: str
) -> tuple[Path, Path]:
    """Derive version ``args.to`` of ``args.model`` with the manifest block at ``changed`` (a
    dotted path: ``sampling``, ``ranking.closing``) set to ``block`` and ``args.note`` as its
    ``tuned.note``; the new manifest's path and the source's folder."""
    from service.evaluation.manifest_edit import derive_version
    from service.evaluation.methods import method_directory

    source = method_directory(args.model, args.model_store)
    target = (args.to_store or args.model_store) / source.parent.name / args.to
    if args.note:
        block = {**block, "tuned": {"note": args.note}}
    *parents, leaf = changed.split(".")

    def edit(data: dict[str, Any]) -> None:
        node = data
        for key in parents:
            node = node[key]
        node[leaf] = block

    return derive_version(source, target, edit, changed=changed), source


def _temperature(args: argparse.Namespace) -> int:
    block = {
        "prior_temperature": args.prior_temperature,
        "grasp_temperature": args.grasp_temperature,
    }
    path, source = _derive_block(args, block, "sampling")
    sys.stdout.write(
        f"{path}: prior temperature {args.prior_temperature:g}, grasp temperature "
        f"{args.grasp_temperature:g} (files of {source})\n"
    )
    return 0


def _closing(args: argparse.Namespace) -> int:
    margin = None if args.no_reach else args.reach_margin
    block = {"min_fingers": args.min_fingers, "reach_margin_m": margin}
    path, source = _derive_block(args, block, "ranking.closing")
    reach = "no reach test" if margin is None else f"reach margin {margin:g} m"
    sys.stdout.write(
        f"{path}: closing check, at least {args.min_fingers} fingers, {reach} (files of {source})\n"
    )
    return 0


def _backoff(args: argparse.Namespace) -> int:
    block = {"step_m": args.step, "max_m": args.max}
    path, source = _derive_block(args, block, "ranking.backoff")
    sys.stdout.write(
        f"{path}: colliding samples backed off in steps of {args.step:g} m up to "
        f"{args.max:g} m (files of {source})\n"
    )
    return 0


def _compare(args: argparse.Namespace) -> int:
    from service.evaluation.compare import across_runs, compare_markdown
    from service.evaluation.runner import load_results

    methods = list(args.method)
    if args.across_runs and len(methods) == 1:
        methods *= 2  # one method, two runs
    if len(methods) != 2:
        sys.stderr.write(f"--method: give exactly two methods, got {len(methods)}\n")
        return 2
    variants = args.variant or ["default", "default"]
    if len(variants) != 2:
        sys.stderr.write(f"--variant: give one per method (two), got {len(variants)}\n")
        return 2
    if args.across_runs and len(args.results) != 2:
        sys.stderr.write(f"--across-runs: give exactly two results, got {len(args.results)}\n")
        return 2
    results = [load_results(path) for path in args.results]
    a, b = methods
    try:
        if args.across_runs:
            results, b = across_runs(results[0], results[1], a, b)
        text = compare_markdown(
            results, a, b, (variants[0], variants[1]), across_physics=args.across_runs
        )
    except ValueError as error:
        sys.stderr.write(f"ffhflow eval-sim compare: {error}\n")
        return 2
    sys.stdout.write(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


def run(args: argparse.Namespace) -> int:
    """Dispatch to the action; returns the exit code."""
    try:
        return int(args._action(args))
    except GraspServiceError as error:
        sys.stderr.write(f"ffhflow eval-sim: {error.message}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(
            "\nffhflow eval-sim: interrupted; finished objects are kept, run the same command "
            "again to resume\n"
        )
        return 130
