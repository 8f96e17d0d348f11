"""Fit the view ranker (:mod:`service.pipeline.view_ranking`) and add it to a model version.

Data: every collision-free candidate of label-free benchmark runs on *train* objects, each
with its simulated label and its features (``python -m benchmarks.ranker_features``, which
regenerates each scene's candidates through the served pipeline and computes
:func:`~service.pipeline.view_ranking.geometry_features` and
:func:`~service.pipeline.view_ranking.local_features`). The JSON holds, per set, a list of
trials; each trial has ``labels`` (K,), ``features`` (K, 21), ``local`` (K, 29; files made
before feature set 2 lack it), ``evaluator`` (K,), ``grasp_ll`` (K,), ``fingers`` (K,) and
``above_top_m`` (K,), in the method's order. A ranker is fitted on one feature set
(:data:`~service.pipeline.view_ranking.FEATURE_SETS`), whose names go into the manifest.

Loss: within each trial, a softmax over the candidates' scores; the loss is minus the mean
log-probability of the trial's lifting candidates (trials without one carry no signal for the
order and are left out). The protocol executes the first grasp of a view's order, so the
order within a view is what is learned, not an absolute probability.

The network: standardisation (the training data's mean and spread, baked into the graph),
then one hidden tanh layer (or none: a linear scorer); with ``members`` > 1, that many such
networks fitted with consecutive seeds and their scores averaged (an ensemble: the fit's
seed-to-seed spread, 58.7–61.8 % cross-validated over five seeds, is larger than most
differences between settings). Exported as the ``view_ranker`` graph: ``features`` (batch,
F) float32 -> ``score`` (batch,) float32.
"""

from __future__ import annotations

import datetime as dt
import json
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from service.geometry.bps import sha256_file
from service.pipeline.closing import ClosingRule
from service.pipeline.view_ranking import (
    GEOMETRY_FEATURES,
    LOCAL_FEATURES,
    VIEW_RANKER_GRAPH,
    feature_names,
    view_features,
)
from service.training.export import (
    BATCH,
    MANIFEST_FILE,
    OPSET,
    GraphSpec,
    TensorSpec,
    check_graph,
    export_graph,
)

TRIALS_PER_BATCH = 64


@dataclass(frozen=True)
class RankerConfig:
    """Hyper-parameters of the view ranker's fit.

    Attributes:
        hidden: Width of the hidden tanh layer; 0 = a linear scorer.
        l2: Adam weight decay.
        steps: Optimiser steps (batches of :data:`TRIALS_PER_BATCH` trials).
        lr: Adam learning rate.
        seed: Seeds the initialisation and the batches (member ``i``: ``seed + i``).
        members: Networks fitted and averaged (1: a single network).
    """

    hidden: int = 32
    l2: float = 1e-3
    steps: int = 3000
    lr: float = 1e-2
    seed: int = 0
    members: int = 1


@dataclass(frozen=True)
class Trial:
    """One view's checked candidates: (K, F) features and their K simulated labels."""

    features: np.ndarray
    labels: tuple[str, ...]

    @property
    def lifted(self) -> np.ndarray:
        """(K,) bool: the candidate lifted the object (label ``success``)."""
        return np.array([label == "success" for label in self.labels], dtype=bool)


def trial_from_record(record: Mapping[str, Any], rule: ClosingRule, version: int = 1) -> Trial:
    """A :class:`Trial` of feature set ``version`` from one saved trial (one without a view
    has no candidates: a failure for every order)."""
    width = len(feature_names(version))
    labels = record["labels"]
    if not labels:
        return Trial(features=np.zeros((0, width), np.float32), labels=())
    geometry = _columns(record, "features", len(labels), len(GEOMETRY_FEATURES))
    local = backoff = None
    if version >= 2:
        local = _columns(record, "local", len(labels), len(LOCAL_FEATURES))
    if version >= 3:  # runs of a model without a back-off saved none: nothing moved
        backoff = np.asarray(record.get("backoff_m", np.zeros(len(labels))), dtype=np.float64)
        if backoff.shape != (len(labels),):
            raise ValueError(f"backoff_m: {backoff.shape}, expected ({len(labels)},)")
    passes = rule.passes(record["fingers"], record["above_top_m"])
    features = view_features(
        geometry, record["evaluator"], record["grasp_ll"], passes, local, backoff
    )
    return Trial(features=features, labels=tuple(labels))


def _columns(record: Mapping[str, Any], key: str, rows: int, width: int) -> np.ndarray:
    if key not in record:
        raise ValueError(f"{key}: missing (a features file made before this feature set)")
    values = np.asarray(record[key], dtype=np.float64).reshape(rows, -1)
    if values.shape[1] != width:
        raise ValueError(f"{key}: {values.shape[1]} columns, expected {width}")
    return values


def load_trials(
    path: Path, sets: Sequence[str], rule: ClosingRule, version: int = 1
) -> list[Trial]:
    """The trials of ``sets`` in a ``benchmarks.ranker_features`` file, in file order, with
    the features of feature set ``version``."""
    return trials_of(json.loads(Path(path).read_text()), sets, rule, version)


def trials_of(
    saved: Mapping[str, Any], sets: Sequence[str], rule: ClosingRule, version: int = 1
) -> list[Trial]:
    """:func:`load_trials` of an already read features file (it is tens of MB: read it once
    and take several selections of it)."""
    if tuple(saved.get("feature_names", ())) != GEOMETRY_FEATURES:
        raise ValueError("features file: its feature_names are not GEOMETRY_FEATURES")
    if version >= 2 and tuple(saved.get("local_feature_names", ())) != LOCAL_FEATURES:
        raise ValueError("features file: its local_feature_names are not LOCAL_FEATURES")
    return [
        trial_from_record(record, rule, version)
        for name in sets
        for record in saved["trials"][name]
    ]


class ViewRanker(nn.Module):
    """Standardise, then score: (batch, F) -> (batch,)."""

    mean: Tensor
    scale: Tensor

    def __init__(self, mean: np.ndarray, std: np.ndarray, hidden: int) -> None:
        super().__init__()
        width = len(mean)
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
        self.register_buffer("scale", torch.tensor(1.0 / std, dtype=torch.float32))
        self.net: nn.Module = (
            nn.Linear(width, 1)
            if hidden == 0
            else nn.Sequential(nn.Linear(width, hidden), nn.Tanh(), nn.Linear(hidden, 1))
        )

    def forward(self, features: Tensor) -> Tensor:
        out: Tensor = self.net((features - self.mean) * self.scale).squeeze(-1)
        return out

    @classmethod
    def average(cls, members: Sequence[ViewRanker]) -> ViewRanker:
        """One ranker whose score is the mean of ``members``' (which share the
        standardisation: fitted on the same trials)."""
        if len(members) == 1:
            return members[0]
        first = members[0]
        model = cls(first.mean.numpy(), np.ones(len(first.mean)), 0)
        model.scale.copy_(first.scale)  # the members' own float32 buffers, bit for bit
        model.net = _Average([m.net for m in members])
        model.eval()
        return model


class _Average(nn.Module):
    """The mean of several networks' outputs."""

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = torch.stack([member(x) for member in self.members]).mean(dim=0)
        return out


def _padded(trials: Sequence[Trial]) -> tuple[Tensor, Tensor, Tensor]:
    """(T, K, F) features, (T, K) lift labels and (T, K) validity mask, zero-padded."""
    width = max(len(t.lifted) for t in trials)
    features = np.zeros((len(trials), width, trials[0].features.shape[1]), dtype=np.float32)
    lifted = np.zeros((len(trials), width), dtype=np.float32)
    valid = np.zeros((len(trials), width), dtype=bool)
    for i, trial in enumerate(trials):
        k = len(trial.lifted)
        features[i, :k], lifted[i, :k], valid[i, :k] = trial.features, trial.lifted, True
    return torch.from_numpy(features), torch.from_numpy(lifted), torch.from_numpy(valid)


def within_view_loss(scores: Tensor, lifted: Tensor, valid: Tensor) -> Tensor:
    """Mean over trials of minus the mean log-softmax of each trial's lifting candidates."""
    logp = torch.log_softmax(scores.masked_fill(~valid, -1e9), dim=1)
    per_trial = -(logp * lifted).sum(dim=1) / lifted.sum(dim=1)
    return per_trial.mean()


def fit(trials: Sequence[Trial], config: RankerConfig) -> ViewRanker:
    """A :class:`ViewRanker` fitted on the trials that have at least one lifting candidate
    (``config.members`` networks, averaged)."""
    if config.members < 1:
        raise ValueError(f"members: must be >= 1, got {config.members}")
    useful = [t for t in trials if t.lifted.any()]
    if not useful:
        raise ValueError("trials: none has a lifting candidate")
    stacked = np.vstack([t.features for t in trials]).astype(np.float64)
    std = stacked.std(axis=0)
    mean, std = stacked.mean(axis=0), np.where(std > 1e-6, std, 1.0)
    padded = _padded(useful)
    members = [_fit_one(padded, mean, std, config, config.seed + i) for i in range(config.members)]
    return ViewRanker.average(members)


def _fit_one(
    padded: tuple[Tensor, Tensor, Tensor],
    mean: np.ndarray,
    std: np.ndarray,
    config: RankerConfig,
    seed: int,
) -> ViewRanker:
    """One network fitted with ``seed`` (its initialisation and its batches)."""
    model = ViewRanker(mean, std, config.hidden)
    torch.manual_seed(seed)
    for layer in model.net.modules():
        if isinstance(layer, nn.Linear):
            layer.reset_parameters()
    features, lifted, valid = padded
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.l2)
    generator = torch.Generator().manual_seed(seed)
    model.train()
    for _ in range(config.steps):
        batch = torch.randint(
            len(features), (min(TRIALS_PER_BATCH, len(features)),), generator=generator
        )
        loss = within_view_loss(model(features[batch]), lifted[batch], valid[batch])
        optimiser.zero_grad()
        torch.autograd.backward(loss)
        optimiser.step()
    model.eval()
    return model


def served_success(trial: Trial, order: Sequence[int], top: int = 20) -> bool:
    """The benchmark's protocol on a labelled view: the first of the top ``top`` candidates
    in ``order`` that the simulator could place (label not ``collision``) lifts."""
    for position in list(order)[:top]:
        if trial.labels[position] != "collision":
            return trial.labels[position] == "success"
    return False


def served_rate(model: ViewRanker | None, trials: Sequence[Trial], top: int = 20) -> float:
    """Success [%] over ``trials`` when each is served in the model's order (None: in the
    given order, the method's)."""
    wins = 0
    for trial in trials:
        if model is None:
            order = np.arange(len(trial.labels))
        else:
            order = np.argsort(-scores(model, trial), kind="stable")
        wins += served_success(trial, order.tolist(), top)
    return 100.0 * wins / len(trials) if trials else float("nan")


def cross_validated(
    trials: Sequence[Trial], config: RankerConfig, *, folds: int = 5, group: int = 5
) -> float:
    """Served success [%] on held-out trials: ``folds`` folds over blocks of ``group``
    consecutive trials (one object's views, so a fold holds out whole objects)."""
    fold_of = [(i // group) % folds for i in range(len(trials))]
    wins = 0.0
    for k in range(folds):
        train = [t for t, f in zip(trials, fold_of, strict=True) if f != k]
        held = [t for t, f in zip(trials, fold_of, strict=True) if f == k]
        wins += served_rate(fit(train, config), held) * len(held)
    return wins / len(trials)


def scores(model: ViewRanker, trial: Trial) -> np.ndarray:
    """(K,) the model's scores of one trial's candidates."""
    with torch.no_grad():
        out: np.ndarray = model(torch.from_numpy(trial.features)).numpy()
    return out


def graph_spec(model: ViewRanker) -> GraphSpec:
    """The ``view_ranker`` graph's export description (its width is the model's)."""
    return GraphSpec(
        VIEW_RANKER_GRAPH,
        model,
        (TensorSpec("features", (BATCH, len(model.mean))),),
        (TensorSpec("score", (BATCH,)),),
        "View ranker: per-grasp features (ranking.view_ranker.features) -> score "
        "(higher = served first among the view's collision-free grasps)",
    )


def add_view_ranker(
    model: ViewRanker,
    source_dir: Path,
    out_dir: Path,
    *,
    config: RankerConfig,
    training: Mapping[str, Any],
    version: int = 1,
    opset: int = OPSET,
) -> dict[str, Any]:
    """A new model version ``out_dir``: ``source_dir``'s files byte for byte plus the
    ``view_ranker`` graph (replacing the source's when it has one: a refit,
    ``derived_from.replaced``), and ``ranking.view_ranker`` in the manifest with the names of
    feature set ``version``
    (:func:`service.evaluation.manifest_edit.derive_version`, which validates the manifest
    and verifies every file before the version appears).

    Raises:
        FileExistsError: ``out_dir`` exists (versions are immutable).
        ValueError: The source has no closing check (the ranker reads its verdict), or the
            model's width is not feature set ``version``'s.
        ModelLoadError: A source file fails its checksum.
        InvalidInput: The new manifest does not validate, or ``out_dir`` is not a version
            folder of the source's model.
        RuntimeError: The exported graph fails verification.
    """
    from service.evaluation.manifest_edit import derive_version

    source, out = Path(source_dir), Path(out_dir)
    if out.exists():
        raise FileExistsError(f"{out} exists (versions are immutable)")
    if json.loads((source / MANIFEST_FILE).read_text())["ranking"].get("closing") is None:
        raise ValueError("source_dir: the model has no ranking.closing, which the ranker reads")
    names = feature_names(version)
    if len(names) != len(model.mean):
        raise ValueError(
            f"version: the model's {len(model.mean)} inputs are not feature set {version}"
        )
    spec = graph_spec(model)
    with tempfile.TemporaryDirectory() as scratch:
        graph = Path(scratch) / spec.file
        export_graph(spec, graph, opset=opset)
        check_graph(spec, graph)

        def edit(data: dict[str, Any]) -> None:
            data["created_utc"] = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
            # A refit replaces the source's ranker graph; else the graph is new.
            key = "replaced" if spec.name in data["graphs"] else "added"
            data["derived_from"][key] = [spec.name]
            data["files"][spec.file] = sha256_file(graph)
            data["graphs"][spec.name] = {
                "file": spec.file,
                "description": spec.description,
                "inputs": [t.to_dict() for t in spec.inputs],
                "outputs": [t.to_dict() for t in spec.outputs],
            }
            data["ranking"]["view_ranker"] = {
                "graph": spec.name,
                "features": list(names),
                "hidden": config.hidden,
                "l2": config.l2,
                "steps": config.steps,
                "lr": config.lr,
                "seed": config.seed,
                "members": config.members,
                "training": dict(training),
            }
            data["exporter"]["view_ranker"] = {"torch": torch.__version__, "opset": opset}

        derive_version(source, out, edit, changed="ranking.view_ranker", added={spec.file: graph})
    manifest: dict[str, Any] = json.loads((out / MANIFEST_FILE).read_text())
    return manifest
