"""The training loop of the four models (lvm, cnf, cvae, evaluator).

One loop for every kind: the optimiser of the config (AdamW or Adam, ffhflow-method.md
sections 5 and 7), the batch size of the config, the lvm's beta ramp (inside
``FFHFlowLVM.losses`` via ``kl_weight(step)``), a progress line on stderr, a CSV log, periodic
validation on the held-out ``similar`` split, and checkpoints written atomically:

* ``last.pt``: the model checkpoint (:func:`~service.training.models.save_checkpoint` format,
  so it exports as is) plus a ``training`` entry with the optimiser, scheduler and torch RNG
  state; a run with the same ``--out`` resumes from it and continues exactly as if never
  interrupted (the batches are a pure function of seed and step, see
  :mod:`service.training.data`);
* ``best.pt``: the model with the lowest validation ``select`` metric so far;
* ``step_<N>.pt`` every ``ckpt_every`` steps.

``select`` is the validation loss with the lvm's beta held at the schedule's end, so that it
is comparable across the ramp (the raw loss grows with beta); for the other kinds it is the
loss. The evaluator also gets FFHNet's ReduceLROnPlateau (factor 0.2, patience 3) and early
stopping after 7 validations without improvement (section 7).
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor, nn

from service.geometry.bps import DEFAULT_RADIUS, DEFAULT_SEED, load_basis, make_basis
from service.hand.joints import JOINT_NAMES_15
from service.training.config import EvaluatorConfig, OptimizerConfig, config_to_dict
from service.training.data import (
    TRAIN_SPLIT,
    VALIDATION_SPLIT,
    BpsCache,
    EpochIndex,
    EvaluatorDataset,
    GraspDataset,
    basis_digest,
    build_bps_cache,
    check_extra_grasps,
    dataset_digest,
    load_grasp_table,
)
from service.training.models import (
    CVAE,
    AnyConfig,
    AnyModel,
    Evaluator,
    FFHFlowCNF,
    FFHFlowLVM,
    bps_size,
    build_model,
    kl_weight,
    save_checkpoint,
)

STATE_FORMAT = "ffhflow-train-state/1"
LAST = "last.pt"
BEST = "best.pt"
LOG_FILE = "log.csv"
EVALUATOR_EPOCHS = 40
"""Default length of evaluator training when its config has ``steps: 0`` (section 7)."""
PLATEAU_FACTOR, PLATEAU_PATIENCE, EARLY_STOP_PATIENCE = 0.2, 3, 7
"""FFHNet's evaluator schedule, counted in validations (section 7)."""

Status = Literal["done", "time_budget", "interrupted", "early_stop"]
Dataset = GraspDataset | EvaluatorDataset


@dataclass(frozen=True)
class TrainOptions:
    """How to run one training (the model itself comes from its config).

    Attributes:
        data: Dataset folder (``dataset.json``).
        out: Run folder: ``log.csv``, ``last.pt``, ``best.pt``, ``step_<N>.pt``.
        steps: Total optimiser steps (None: the config's; an evaluator config's 0 means 40
            epochs). A resumed run continues up to this many.
        batch_size: Overrides the config's batch size.
        max_minutes: Wall-clock budget of this invocation; when spent, the loop writes
            ``last.pt`` and stops (resume later with the same command).
        threads: ``torch.set_num_threads``; None leaves torch's default.
        seed: Seeds the model initialisation, dropout, latent noise and the data order.
        val_every: Validate (and maybe write ``best.pt``) every this many steps; 0 = only at
            the end.
        ckpt_every: Write ``step_<N>.pt`` and ``last.pt`` every this many steps.
        log_every: Progress line and a ``train`` CSV row (window means) every this many steps.
        val_examples: At most this many validation examples (the first of epoch 0).
        cache_dir: BPS cache folder (None: :func:`~service.training.data.default_cache_dir`).
        workers: Threads that build the BPS cache.
        basis: A ``.npy`` basis to train with (None: the seeded default ball basis).
        voxel_size: Optional voxel reduction before BPS encoding [m] (None: exact).
        resume: Continue from ``out/last.pt`` when it exists.
        progress: Write the progress lines to stderr.
        init_from: A model checkpoint (``best.pt``, ``step_<N>.pt``) whose weights start a
            *new* run (a fresh optimiser, schedule and step count: a warm start, e.g. to
            continue at a lower learning rate, with the lvm's beta ramp set to start where the
            first run ended); its architecture (the config less ``optimizer`` and
            ``kl_schedule``) and BPS basis must match.
            Ignored when the run resumes from its own ``last.pt``.
        extra_grasps: Datasets of the same object set whose executed grasps are added to
            ``data``'s, object by object (views and the BPS cache stay ``data``'s): e.g. the
            on-policy grasps of ``ffhflow datagen --sampler-model``. Their digests join the
            resume check and the checkpoint metadata.
        min_robustness: Train on ``data``'s successes whose robust fraction (``ffhflow
            robustness``) is at least this only (None: all); recorded in the resume check
            and the checkpoint metadata.
    """

    data: Path
    out: Path
    steps: int | None = None
    batch_size: int | None = None
    max_minutes: float | None = None
    threads: int | None = None
    seed: int = 0
    val_every: int = 1000
    ckpt_every: int = 5000
    log_every: int = 50
    val_examples: int = 4096
    cache_dir: Path | None = None
    workers: int = 1
    basis: Path | None = None
    voxel_size: float | None = None
    resume: bool = True
    progress: bool = True
    init_from: Path | None = None
    extra_grasps: tuple[Path, ...] = ()
    min_robustness: float | None = None


@dataclass
class TrainResult:
    """What a call to :func:`train` did."""

    status: Status
    step: int
    """Steps done in total (this call and the runs it resumed)."""
    steps: int
    """The target."""
    last: Path
    best: Path | None
    best_select: float | None
    seconds: float
    """Wall time of this call."""
    resumed_from: int | None = None
    validation: dict[str, float] = field(default_factory=dict)
    """The last validation means."""


# ------------------------------------------------------------------------ helpers


def _say(text: str, enabled: bool = True) -> None:
    if enabled:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()


def make_optimizer(model: nn.Module, config: OptimizerConfig) -> torch.optim.Optimizer:
    """AdamW or Adam with the config's learning rate, betas and weight decay."""
    kind = torch.optim.AdamW if config.name == "adamw" else torch.optim.Adam
    return kind(
        model.parameters(),
        lr=config.lr,
        betas=config.betas,
        weight_decay=config.weight_decay,
    )


def make_datasets(
    model: AnyModel,
    cache: BpsCache,
    data: Path,
    *,
    seed: int,
    extra_grasps: Sequence[Path] = (),
    min_robustness: float | None = None,
) -> tuple[Dataset, Dataset]:
    """The training (``train``) and validation (``similar``) example sets of the model
    (``extra_grasps``, ``min_robustness``: see :class:`TrainOptions`)."""
    wanted = {TRAIN_SPLIT, VALIDATION_SPLIT}
    objects = [o for o, s in zip(cache.object_ids, cache.splits, strict=True) if s in wanted]
    param = getattr(model, "param", None)
    joint_names = param.joint_names if param is not None else JOINT_NAMES_15
    table = load_grasp_table(
        data, objects, joint_names=joint_names, extra=extra_grasps, min_robustness=min_robustness
    )
    if isinstance(model, Evaluator):
        hard = model.config.hard_negatives
        return (
            EvaluatorDataset(cache, table, split=TRAIN_SPLIT, hard_negatives=hard, seed=seed),
            EvaluatorDataset(cache, table, split=VALIDATION_SPLIT, hard_negatives=hard, seed=seed),
        )
    return (
        GraspDataset(cache, table, split=TRAIN_SPLIT, param=param, seed=seed),
        GraspDataset(cache, table, split=VALIDATION_SPLIT, param=param, seed=seed),
    )


def model_losses(
    model: AnyModel,
    dataset: Dataset,
    index: EpochIndex,
    *,
    step: int,
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """The model's ``losses(...)`` on the examples ``index`` of ``dataset``."""
    if isinstance(dataset, EvaluatorDataset):
        assert isinstance(model, Evaluator)
        eb = dataset.batch(index)
        grasp = eb.pose_with_joints() if model.config.joints else eb.pose
        return model.losses(eb.bps, grasp, eb.labels, step=step)
    batch = dataset.batch(index)
    if isinstance(model, FFHFlowLVM):
        assert batch.vector is not None
        return model.losses(batch.bps, batch.vector, step=step, generator=generator)
    if isinstance(model, FFHFlowCNF):
        assert batch.vector is not None
        return model.losses(batch.bps, batch.vector, step=step)
    assert isinstance(model, CVAE)
    return model.losses(
        batch.bps,
        batch.rotations,
        batch.translations,
        batch.joints,
        step=step,
        generator=generator,
    )


@torch.no_grad()
def loss_terms(model: AnyModel, dataset: Dataset) -> list[str]:
    """Names of the model's loss terms, from one eval-mode call on two examples.

    Eval mode and a private generator: no ActNorm initialisation, no BN statistics update and
    no draw from the global RNG, so probing does not change what training does.
    """
    was_training = model.training
    model.eval()
    try:
        index = dataset.step_index(0, 2)
        generator = torch.Generator().manual_seed(0)
        return list(model_losses(model, dataset, index, step=0, generator=generator))
    finally:
        model.train(was_training)


def selection_metric(model: AnyModel, terms: Mapping[str, float]) -> float:
    """The validation number ``best.pt`` minimises (see the module docstring)."""
    if isinstance(model, FFHFlowLVM):
        beta = kl_weight(model.config.kl_schedule.steps, model.config.kl_schedule)
        return terms["grasp_nll"] + beta * (terms["kl_nll"] - terms["kl_ent"])
    return terms["loss"]


def _scalars(losses: Mapping[str, Tensor]) -> dict[str, float]:
    return {name: float(value.detach()) for name, value in losses.items()}


@torch.no_grad()
def validate(
    model: AnyModel, dataset: Dataset, *, batch_size: int, max_examples: int, seed: int, step: int
) -> dict[str, float]:
    """Example-weighted means of every loss term over the fixed validation examples.

    Eval mode (BN running statistics, no dropout); latent noise from a generator seeded
    with ``seed`` on every call, so the number only changes with the weights; the global RNG
    is not touched. Returns ``{}`` when the split has no examples.
    """
    if len(dataset) == 0:
        return {}
    was_training = model.training
    model.eval()
    generator = torch.Generator().manual_seed(seed)
    sums: dict[str, float] = {}
    count = 0
    try:
        for index in dataset.fixed_batches(batch_size, max_examples):
            terms = _scalars(model_losses(model, dataset, index, step=step, generator=generator))
            for name, value in terms.items():
                sums[name] = sums.get(name, 0.0) + value * len(index)
            count += len(index)
    finally:
        model.train(was_training)
    means = {name: value / count for name, value in sums.items()}
    means["select"] = selection_metric(model, means)
    return means


def _atomic_torch_save(payload: dict[str, Any], path: Path) -> None:
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(payload, temporary)
    os.replace(temporary, path)


def write_model_checkpoint(
    path: Path,
    model: AnyModel,
    *,
    basis: np.ndarray,
    step: int,
    metadata: dict[str, Any],
    training: dict[str, Any] | None = None,
) -> Path:
    """A :func:`save_checkpoint` file, written atomically, optionally with a ``training``
    entry (ignored by :func:`load_checkpoint`)."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.model.tmp")
    save_checkpoint(temporary, model, basis=basis, step=step, metadata=metadata)
    if training is None:
        os.replace(temporary, path)
        return path
    payload = torch.load(temporary, map_location="cpu", weights_only=True)
    payload["training"] = training
    _atomic_torch_save(payload, path)
    temporary.unlink()
    return path


# ------------------------------------------------------------------------ logging


class CsvLog:
    """``log.csv``: one row per train window and per validation.

    Columns: ``step``, ``split`` (``train`` / ``similar``), ``wall_s`` (training seconds,
    summed over resumed runs), ``lr``, ``examples`` (seen so far), then every loss term and
    ``select``. A resumed run first drops the rows written after its checkpoint.
    """

    def __init__(self, path: Path, terms: list[str], *, resume_step: int | None) -> None:
        self.path = path
        self.columns = ["step", "split", "wall_s", "lr", "examples", *terms]
        if resume_step is not None and path.is_file():
            with path.open(newline="") as handle:
                reader = csv.DictReader(handle)
                if reader.fieldnames:
                    self.columns = list(reader.fieldnames)
                rows = [row for row in reader if int(row["step"]) <= resume_step]
            self._rewrite(rows)
        else:
            self._rewrite([])

    def _rewrite(self, rows: list[dict[str, str]]) -> None:
        temporary = self.path.with_name(f".{self.path.name}.tmp")
        with temporary.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, self.columns)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(temporary, self.path)

    def write(self, row: Mapping[str, Any]) -> None:
        with self.path.open("a", newline="") as handle:
            writer = csv.DictWriter(handle, self.columns, extrasaction="ignore", restval="")
            writer.writerow({k: _format(v) for k, v in row.items()})


def _format(value: Any) -> Any:
    return f"{value:.6g}" if isinstance(value, float) else value


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def progress_line(
    *, kind: str, step: int, steps: int, terms: Mapping[str, float], rate: float, eta: float
) -> str:
    """``lvm [#####-----]  50% step 100/200 loss 1.23 grasp_nll 1.2 3.4 it/s ETA 0:00:29``."""
    width = 20
    done = min(width, int(width * step / max(steps, 1)))
    shown = " ".join(f"{k} {v:.4g}" for k, v in terms.items() if k not in ("beta",))
    return (
        f"{kind} [{'#' * done}{'-' * (width - done)}] {100 * step / max(steps, 1):3.0f}% "
        f"step {step}/{steps} {shown} {rate:.2f} it/s ETA {_clock(eta)}"
    )


# ------------------------------------------------------------------------ the loop


class _StopFlag:
    """SIGINT / SIGTERM request a clean stop after the current step (main thread only)."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)


def _resolve_steps(options: TrainOptions, config: AnyConfig, train_size: int, batch: int) -> int:
    if options.steps is not None:
        return options.steps
    if config.optimizer.steps > 0:
        return config.optimizer.steps
    return max(1, math.ceil(EVALUATOR_EPOCHS * train_size / batch))


def _basis(options: TrainOptions, config: AnyConfig) -> tuple[np.ndarray, dict[str, Any]]:
    if options.basis is not None:
        basis = load_basis(options.basis)
        return basis, {"bps_seed": None, "bps_radius": None, "bps_file": str(options.basis)}
    basis = make_basis(bps_size(config), radius=DEFAULT_RADIUS, seed=DEFAULT_SEED)
    return basis, {"bps_seed": DEFAULT_SEED, "bps_radius": DEFAULT_RADIUS}


@dataclass
class _Progress:
    """The mutable part of a run that ``last.pt`` carries besides weights and optimiser."""

    step: int = 0
    elapsed_s: float = 0.0
    best_select: float | None = None
    """Lowest validation ``select`` (any validation): ``best.pt``."""
    plateau_best: float | None = None
    """Lowest ``select`` of the scheduled validations: the evaluator's early stopping."""
    bad_validations: int = 0
    skipped_steps: int = 0
    """Steps whose loss or gradient was not finite: the update was skipped."""


def learning_rate_at(step: int, config: OptimizerConfig, total_steps: int) -> float:
    """The scheduled learning rate of optimiser step ``step`` (0-based).

    Linear warm-up from ``lr / warmup_steps`` to ``lr`` over the first ``warmup_steps``
    steps, then constant or a cosine decay to ``lr * min_lr_ratio`` at ``total_steps``. A
    pure function of the step, so a resumed run follows the same schedule exactly.
    """
    if config.warmup_steps > 0 and step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    if config.schedule == "constant":
        return config.lr
    span = max(1, total_steps - config.warmup_steps)
    progress = min(1.0, max(0.0, (step - config.warmup_steps) / span))
    floor = config.lr * config.min_lr_ratio
    return floor + (config.lr - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


class _Run:
    """One invocation of :func:`train`: set up (or resume), loop, checkpoint."""

    def __init__(self, config: AnyConfig, options: TrainOptions) -> None:
        self.started = time.monotonic()
        self.config, self.options = config, options
        self.out = Path(options.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.say = options.progress
        self.batch_size = options.batch_size or config.optimizer.batch_size
        self.last_path = self.out / LAST
        payload = self._load_last()
        self.resumed_from: int | None = None
        if payload is not None:
            self.basis = payload["basis"].numpy().astype(np.float32)
            saved = json.loads(payload["metadata"])
            bps_meta = {k: saved.get(k) for k in ("bps_seed", "bps_radius", "bps_file")}
        else:
            self.basis, bps_meta = _basis(options, config)
        data_sha = dataset_digest(options.data)
        check_extra_grasps(options.data, options.extra_grasps)
        extra_shas = [dataset_digest(path) for path in options.extra_grasps]
        self.expected = {
            "config": config_to_dict(config),
            "dataset_digest": data_sha,
            "basis_sha256": basis_digest(self.basis),
            "seed": options.seed,
            "batch_size": self.batch_size,
            "voxel_size": options.voxel_size,
        }
        if extra_shas:  # absent otherwise, so runs from before the option still resume
            self.expected["extra_grasps_digests"] = extra_shas
        if options.min_robustness is not None:  # likewise
            self.expected["min_robustness"] = options.min_robustness
        if payload is not None:
            _check_resumable(payload, self.expected, self.last_path)
        cache = build_bps_cache(
            options.data,
            self.basis,
            cache_dir=options.cache_dir,
            voxel_size=options.voxel_size,
            workers=options.workers,
            progress=self._cache_progress,
        )
        self.model = build_model(config)
        self.train_set, self.val_set = make_datasets(
            self.model,
            cache,
            options.data,
            seed=options.seed,
            extra_grasps=options.extra_grasps,
            min_robustness=options.min_robustness,
        )
        if len(self.train_set) == 0:
            raise ValueError(f"{options.data}: no {config.kind} examples in split {TRAIN_SPLIT!r}")
        self.steps = _resolve_steps(options, config, len(self.train_set), self.batch_size)
        self.optimizer = make_optimizer(self.model, config.optimizer)
        self.scheduler = (
            torch.optim.lr_scheduler.ReduceLROnPlateau(
                self.optimizer, mode="min", factor=PLATEAU_FACTOR, patience=PLATEAU_PATIENCE
            )
            if isinstance(config, EvaluatorConfig)
            else None
        )
        self.progress = _Progress()
        initialised_from = None
        if payload is not None:
            self._restore(payload)
        elif options.init_from is not None:
            initialised_from = self._warm_start(Path(options.init_from))
        self.model.train()
        self.metadata: dict[str, Any] = {
            "data_id": f"{Path(options.data).resolve().name}@{data_sha[:12]}",
            "data_commit": os.environ.get("FFHFLOW_DATA_COMMIT"),
            "code_commit": os.environ.get("FFHFLOW_CODE_COMMIT"),
            **bps_meta,
            "bps_sha256": self.expected["basis_sha256"],
            "bps_voxel_size": options.voxel_size,
            "dataset_digest": data_sha,
            "seed": options.seed,
            "batch_size": self.batch_size,
            "train_examples": len(self.train_set),
            "val_examples": min(len(self.val_set), options.val_examples),
            "torch": torch.__version__,
        }
        if extra_shas:
            self.metadata["extra_grasps"] = [
                f"{Path(path).resolve().name}@{sha[:12]}"
                for path, sha in zip(options.extra_grasps, extra_shas, strict=True)
            ]
        if options.min_robustness is not None:
            self.metadata["min_robustness"] = options.min_robustness
        if payload is not None:  # a resumed warm start keeps its provenance
            initialised_from = json.loads(payload.get("metadata", "{}")).get("init_from")
        if initialised_from is not None:
            self.metadata["init_from"] = initialised_from
        self.terms = loss_terms(self.model, self.train_set)
        self.log = CsvLog(
            self.out / LOG_FILE,
            [*self.terms, "select"],
            resume_step=self.progress.step if payload is not None else None,
        )
        self.validation: dict[str, float] = {}
        self.status: Status = "done"

    # -- setup

    def _load_last(self) -> dict[str, Any] | None:
        if not (self.options.resume and self.last_path.is_file()):
            return None
        payload: dict[str, Any] = torch.load(self.last_path, map_location="cpu", weights_only=True)
        return payload

    def _restore(self, payload: dict[str, Any]) -> None:
        state = payload["training"]
        self.model.load_state_dict(payload["state_dict"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.scheduler is not None and state.get("scheduler") is not None:
            self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        self.progress = _Progress(**json.loads(state["progress"]))
        self.progress.step = int(payload["step"])
        self.resumed_from = self.progress.step
        _say(
            f"resuming {self.config.kind} from {self.last_path} at step {self.progress.step}",
            self.say,
        )

    def _warm_start(self, path: Path) -> dict[str, Any]:
        """Load the weights of checkpoint ``path`` (same model config and basis) into the
        fresh model; returns its provenance for the metadata."""
        data = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(data, dict) or "state_dict" not in data or "config" not in data:
            raise ValueError(f"--init-from {path}: not a model checkpoint")
        # The architecture must match; how it is trained (optimiser, the lvm's beta ramp) may
        # change: that is the point of a warm start.
        training_only = {"optimizer", "kl_schedule"}
        saved = {k: v for k, v in json.loads(data["config"]).items() if k not in training_only}
        ours = {k: v for k, v in config_to_dict(self.config).items() if k not in training_only}
        if saved != ours:
            raise ValueError(f"--init-from {path}: its model config differs from --config's")
        if basis_digest(data["basis"].numpy()) != self.expected["basis_sha256"]:
            raise ValueError(f"--init-from {path}: trained with another BPS basis")
        self.model.load_state_dict(data["state_dict"])
        step = int(data["step"])
        _say(f"warm start of {self.config.kind} from {path} (its step {step})", self.say)
        return {"path": str(path), "step": step, "metadata": json.loads(data["metadata"])}

    def _cache_progress(self, done: int, total: int) -> None:
        if done == total or done % 1000 < 20:
            _say(f"bps cache: {done}/{total} views", self.say)

    # -- pieces

    def wall(self) -> float:
        return self.progress.elapsed_s + time.monotonic() - self.started

    def _row(self, split: str, values: Mapping[str, float]) -> None:
        step = self.progress.step
        self.log.write(
            {
                "step": step,
                "split": split,
                "wall_s": self.wall(),
                "lr": self.optimizer.param_groups[0]["lr"],
                "examples": step * self.batch_size,
                **values,
            }
        )

    def save(
        self, path: Path, *, training: bool = False, extra: Mapping[str, Any] | None = None
    ) -> None:
        """A model checkpoint at the current step; ``training`` adds the resume state."""
        state = None
        if training:
            progress = _Progress(**{**self.progress.__dict__, "elapsed_s": self.wall()})
            state = {
                "format": STATE_FORMAT,
                "optimizer": self.optimizer.state_dict(),
                "scheduler": None if self.scheduler is None else self.scheduler.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "progress": json.dumps(progress.__dict__),
                "expected": json.dumps(self.expected),
            }
        write_model_checkpoint(
            path,
            self.model,
            basis=self.basis,
            step=self.progress.step,
            metadata={**self.metadata, **(extra or {})},
            training=state,
        )

    @property
    def _scheduled_lr(self) -> bool:
        optimizer = self.config.optimizer
        return self.scheduler is None and (
            optimizer.schedule != "constant" or optimizer.warmup_steps > 0
        )

    def train_step(self, step: int) -> dict[str, float]:
        optimizer_config = self.config.optimizer
        if self._scheduled_lr:
            lr = learning_rate_at(step, optimizer_config, self.steps)
            for group in self.optimizer.param_groups:
                group["lr"] = lr
        index = self.train_set.step_index(step, self.batch_size)
        self.optimizer.zero_grad(set_to_none=True)
        losses = model_losses(self.model, self.train_set, index, step=step)
        finite = bool(torch.isfinite(losses["loss"]))
        if finite:
            torch.autograd.backward(losses["loss"])
            if optimizer_config.grad_clip_norm is not None:
                # A non-finite norm means an inf/NaN gradient: skip rather than poison Adam.
                norm = torch.nn.utils.clip_grad_norm_(
                    self.model.parameters(), optimizer_config.grad_clip_norm
                )
                finite = bool(torch.isfinite(norm))
        if finite:
            self.optimizer.step()
        else:
            self.progress.skipped_steps += 1
        self.progress.step = step + 1
        return _scalars(losses)

    def run_validation(self, *, scheduled: bool) -> None:
        """Validate; ``best.pt`` on improvement. Only scheduled validations (every
        ``val_every``) drive the evaluator's plateau schedule and early stopping, so a run
        that ended off-schedule and was resumed trains exactly like an uninterrupted one."""
        p = self.progress
        self.validation = validate(
            self.model,
            self.val_set,
            batch_size=self.batch_size,
            max_examples=self.options.val_examples,
            seed=self.options.seed + 1,
            step=p.step,
        )
        if not self.validation:
            return
        select = self.validation["select"]
        self._row(VALIDATION_SPLIT, self.validation)
        improved = p.best_select is None or select < p.best_select
        if improved:
            p.best_select = select
            extra = {"validation": self.validation, "validation_step": p.step}
            self.save(self.out / BEST, extra=extra)
        if scheduled and self.scheduler is not None:
            self.scheduler.step(select)
            if p.plateau_best is None or select < p.plateau_best:
                p.plateau_best, p.bad_validations = select, 0
            else:
                p.bad_validations += 1
            if p.bad_validations >= EARLY_STOP_PATIENCE:
                self.status = "early_stop"
        shown = " ".join(f"{k} {v:.4g}" for k, v in self.validation.items() if k != "beta")
        _say(f"validation step {p.step}: {shown}{' (best)' if improved else ''}", self.say)

    def _scheduled(self, every: int) -> bool:
        return every > 0 and self.progress.step % every == 0

    # -- the loop

    def run(self) -> TrainResult:
        o, kind = self.options, self.config.kind
        _say(
            f"train {kind} ({self.config.size}): {len(self.train_set)} {TRAIN_SPLIT} / "
            f"{len(self.val_set)} {VALIDATION_SPLIT} examples per epoch, batch "
            f"{self.batch_size}, steps {self.progress.step} -> {self.steps}",
            self.say,
        )
        deadline = self.started + 60.0 * o.max_minutes if o.max_minutes is not None else None
        window: dict[str, float] = {}
        window_steps, window_start = 0, time.monotonic()
        with _StopFlag() as stop:
            while self.progress.step < self.steps:
                for name, value in self.train_step(self.progress.step).items():
                    window[name] = window.get(name, 0.0) + value
                window_steps += 1
                step = self.progress.step
                if step % o.log_every == 0 or step == self.steps:
                    now = time.monotonic()
                    self._log_window(window, window_steps, now - window_start, deadline)
                    window, window_steps, window_start = {}, 0, now
                if self._scheduled(o.val_every) and step < self.steps:
                    self.run_validation(scheduled=True)
                if self._scheduled(o.ckpt_every):
                    self.save(self.out / f"step_{step:07d}.pt")
                    if step < self.steps:
                        self.save(self.last_path, training=True)
                if self.status != "done":
                    break
                if stop.requested:
                    self.status = "interrupted"
                    break
                if deadline is not None and time.monotonic() >= deadline and step < self.steps:
                    self.status = "time_budget"
                    break
            if self.status == "done":
                self.run_validation(scheduled=self._scheduled(o.val_every))
            self.save(self.last_path, training=True)
        if not (self.out / BEST).is_file():  # no validation examples: best is the last
            self.save(self.out / BEST)
        skipped = self.progress.skipped_steps
        note = f" ({skipped} non-finite steps skipped)" if skipped else ""
        _say(f"{kind}: {self.status} at step {self.progress.step}/{self.steps}{note}", self.say)
        return TrainResult(
            status=self.status,
            step=self.progress.step,
            steps=self.steps,
            last=self.last_path,
            best=self.out / BEST,
            best_select=self.progress.best_select,
            seconds=time.monotonic() - self.started,
            resumed_from=self.resumed_from,
            validation=self.validation,
        )

    def _log_window(
        self, window: Mapping[str, float], count: int, seconds: float, deadline: float | None
    ) -> None:
        means = {k: v / count for k, v in window.items()}
        means["select"] = selection_metric(self.model, means)
        self._row(TRAIN_SPLIT, means)
        rate = count / max(seconds, 1e-9)
        eta = (self.steps - self.progress.step) / rate
        if deadline is not None:
            eta = min(eta, max(0.0, deadline - time.monotonic()))
        line = progress_line(
            kind=self.config.kind,
            step=self.progress.step,
            steps=self.steps,
            terms={k: means[k] for k in self.terms},
            rate=rate,
            eta=eta,
        )
        _say(line, self.say)


def train(config: AnyConfig, options: TrainOptions) -> TrainResult:
    """Train ``config``'s model on ``options.data`` into ``options.out``, resuming from
    ``out/last.pt`` when it exists (and ``options.resume``).

    Seeds torch's global RNG (model initialisation, dropout, latent noise) with
    ``options.seed``; the data order comes from numpy Generators seeded per epoch
    (:mod:`service.training.data`), so there is no numpy global state to save.

    Raises:
        ValueError: ``out/last.pt`` belongs to another config, dataset, basis, seed, batch
            size or voxel size; or the training split has no examples.
    """
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    torch.manual_seed(options.seed)
    return _Run(config, options).run()


def _check_resumable(payload: dict[str, Any], expected: dict[str, Any], path: Path) -> None:
    state = payload.get("training")
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise ValueError(f"{path}: has no training state; use another --out")
    saved = json.loads(state["expected"])
    # a key written only when set (extra_grasps_digests) counts on either side: absent = unset
    for key in dict.fromkeys([*expected, *saved]):
        if saved.get(key) != expected.get(key):
            raise ValueError(
                f"{path}: cannot resume: {key} differs from the saved run "
                "(use another --out or the same settings)"
            )
