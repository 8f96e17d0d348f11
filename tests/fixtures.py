"""Test-time model factories: tiny real models exported to a model store (guideline 14).

:func:`tiny_model_store` builds FFHFlow-lvm (and optionally -cnf) plus an evaluator with the
training code's configs shrunk to a few thousand parameters, initialises them on random
tensors (by default one gradient-free forward pass, which is all the flows' data-dependent
ActNorm layers need; optionally a few optimiser steps) and exports them with
:func:`service.training.export.export_model` into ``root/ffhflow-lvm/1`` (and
``root/ffhflow-cnf/1``). It needs torch and onnx (the train extra); the fixtures skip cleanly
without them.

:func:`shared_tiny_store` builds the store once per test session (both ``tests/runtime`` and
``tests/pipeline`` use it); tests that modify a store copy it first.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

TINY_BPS = 64
TINY_LATENT = 6
LVM_NAME = "ffhflow-lvm"
CNF_NAME = "ffhflow-cnf"
CVAE_NAME = "ffhnet-cvae"
_SHARED: dict[str, Path] = {}


def _train(model: Any, loss_fn: Any, steps: int) -> Any:
    """``steps`` Adam steps; with 0 steps one forward pass in train mode, without gradients,
    which is all the flows' data-initialised ActNorm layers need (and much faster: no
    optimiser import, no backward)."""
    torch = pytest.importorskip("torch")
    model.train()
    if steps == 0:
        with torch.no_grad():
            loss_fn(0)
        return model.eval()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    for step in range(steps):
        optimizer.zero_grad()
        loss_fn(step)["loss"].backward()
        optimizer.step()
    return model.eval()


def _batch(n: int, m: int, seed: int) -> tuple[Any, Any, Any, Any]:
    torch = pytest.importorskip("torch")

    g = torch.Generator().manual_seed(seed)
    bps = 0.02 + 0.1 * torch.rand(n, m, generator=g)
    euler = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([6.0, 3.0, 6.0])
    translations = (torch.rand(n, 3, generator=g) - 0.5) * 0.2
    joints = 0.1 + torch.rand(n, 15, generator=g) * 0.5
    return bps, euler, translations, joints


def tiny_model_store(
    root: str | Path,
    *,
    kinds: Sequence[str] = ("lvm",),
    steps: int = 0,
    epsilon: float | None = None,
    calibration: dict[str, Any] | None = None,
    verify: bool = False,
) -> Path:
    """Export tiny models into ``root/<name>/1`` and return ``root``.

    Arguments:
        root: The model store folder (created).
        kinds: ``"lvm"``, ``"cnf"`` and/or ``"cvae"``; each is exported with the same tiny
            evaluator.
        steps: Optimiser steps on random tensors; 0 = one gradient-free forward pass, which
            initialises the ActNorm layers (the weights stay random: timing and plumbing
            tests need no training).
        epsilon: Ranking weight written to the manifests (None = the exporter's placeholder).
        calibration: Uncertainty block (None = the exporter's placeholder).
        verify: Run the exporter's onnxruntime parity check (slower; tests/training does it).
    """
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from service.geometry.bps import make_basis
    from service.training import config as cfg
    from service.training import export as ex
    from service.training import models as mdl
    from service.training import representation as rep

    root = Path(root)
    torch.manual_seed(0)
    flow = cfg.FlowConfig(num_blocks=2, width=16, num_residual_blocks=1)
    extractor = cfg.ExtractorConfig(bps_size=TINY_BPS, hidden=32, inner=16, feature_dim=8)
    basis = make_basis(TINY_BPS, seed=5)
    meta = {"data_id": "random-tensors", "data_commit": "none", "code_commit": "test"}
    bps, euler, t, joints = _batch(64, TINY_BPS, 0)

    evaluator = mdl.Evaluator(
        cfg.EvaluatorConfig(size="tiny", bps_size=TINY_BPS, hidden=32, inner=16)
    )
    pose = mdl.grasp_features(rep.euler_sxyz_to_matrix(euler), t)
    labels = (torch.arange(64) % 2).float()
    if steps:
        _train(evaluator, lambda s: evaluator.losses(bps, pose, labels), steps)
    evaluator_ckpt = mdl.Checkpoint(evaluator, basis, steps, meta)

    for kind in kinds:
        model: Any
        if kind == "lvm":
            model = mdl.FFHFlowLVM(
                cfg.LVMConfig(
                    size="tiny",
                    extractor=extractor,
                    latent_dim=TINY_LATENT,
                    prior_flow=flow,
                    grasp_flow=flow,
                    posterior=cfg.PosteriorConfig(hidden=32, inner=16, out=8),
                )
            )
            name = LVM_NAME
        elif kind == "cnf":
            model = mdl.FFHFlowCNF(cfg.CNFConfig(size="tiny", extractor=extractor, flow=flow))
            name = CNF_NAME
        elif kind == "cvae":
            model = mdl.CVAE(cfg.CVAEConfig(size="tiny", bps_size=TINY_BPS, hidden=32, inner=16))
            name = CVAE_NAME
        else:
            raise ValueError(f"kinds: unknown kind {kind!r}")
        if kind == "cvae":
            rotations = rep.euler_sxyz_to_matrix(euler)
            _train(model, lambda s, m=model, r=rotations: m.losses(bps, r, t, joints), steps)
        else:
            vector = rep.vector_from_pose(euler, t, joints, model.param)
            _train(model, lambda s, m=model, v=vector: m.losses(bps, v, step=s), steps)
        ex.export_model(
            mdl.Checkpoint(model, basis, steps, meta),
            root / name / "1",
            evaluator_checkpoint=evaluator_ckpt,
            epsilon=epsilon,
            calibration=calibration,
            overwrite=True,
            verify=verify,
        )
    return root


def shared_tiny_store(factory: pytest.TempPathFactory) -> Path:
    """The session's tiny store (lvm and cnf), built on first use; treat it as read-only."""
    if "root" not in _SHARED:
        _SHARED["root"] = tiny_model_store(factory.mktemp("tiny_model_store"), kinds=("lvm", "cnf"))
    return _SHARED["root"]


def copy_store(source: Path, destination: Path) -> Path:
    """A writable copy of a model store (for tests that corrupt or edit files)."""
    shutil.copytree(source, destination)
    return destination


def sphere_cloud(
    num_points: int = 3000,
    *,
    radius: float = 0.04,
    centre: Sequence[float] = (0.05, -0.02, 0.6),
    seed: int = 0,
) -> np.ndarray:
    """(N, 3) float32 points on a sphere in a camera frame (a simple synthetic object)."""
    rng = np.random.default_rng(seed)
    directions = rng.standard_normal((num_points, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return (radius * directions + np.asarray(centre)).astype(np.float32)


def mustard_view(ycb_dir: Path) -> dict[str, Any]:
    """A rendered partial view of the YCB mustard bottle on a table, in the camera frame:
    ``points`` (N, 3) float32 [m], ``T_world_camera`` (4, 4) and ``table`` (a point on the
    table and its upward normal, both in the camera frame)."""
    from service.geometry.camera import camera_poses_around
    from service.geometry.render import load_object_mesh, place_on_table, render_partial_view

    mesh = load_object_mesh(ycb_dir / "YcbMustardBottle" / "model.urdf")
    placed, T_world_object = place_on_table(mesh, yaw=0.4, xy=(0.05, 0.0))
    T_world_camera = camera_poses_around(placed.bounds.mean(axis=0), 1, seed=3)[0]
    rendered = render_partial_view(mesh, T_world_camera, T_world_object=T_world_object, seed=3)
    assert len(rendered.points_camera) > 500
    T_camera_world = np.linalg.inv(T_world_camera)
    table_normal_camera = T_camera_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    table_point_camera = T_camera_world[:3, 3]  # the world origin lies on the table
    return {
        "points": rendered.points_camera.astype(np.float32),
        "T_world_camera": T_world_camera,
        "table": (table_point_camera, table_normal_camera),
    }


def derive_cli(command: str, store: Path, *extra: str) -> int:
    """``ffhflow eval-sim COMMAND --model <tiny lvm>@1 --model-store STORE EXTRA...``: the
    commands that derive a model version (``temperature``, ``closing``); the exit code."""
    from service.cli import main

    args = ["eval-sim", command, "--model", f"{LVM_NAME}@1", "--model-store", str(store)]
    return main([*args, *extra])


def add_closing_version(store: Path) -> Path:
    """Version 2 of the store's tiny lvm: version 1's files with a closing check (one finger,
    no reach test, so the tiny model's grasps both pass and fail), derived the way
    ``ffhflow eval-sim closing`` derives one. Returns the version folder."""
    from service.evaluation.manifest_edit import derive_version

    def edit(data: dict[str, Any]) -> None:
        data["ranking"]["closing"] = {"min_fingers": 1, "reach_margin_m": None}

    target = store / LVM_NAME / "2"
    derive_version(store / LVM_NAME / "1", target, edit, changed="ranking.closing")
    return target


def synthetic_views(
    count: int, seed: int, *, collisions: bool = False, version: int = 1
) -> list[Any]:
    """``count`` synthetic labelled views (:class:`service.training.view_ranker.Trial`) of 30
    random candidates each, with the width of feature set ``version``: a candidate lifts when
    its fourth feature exceeds 1 (about one in six); with ``collisions`` one candidate per
    view is labelled ``collision`` (skipped by the protocol). Needs torch (the train extra);
    skips without it."""
    pytest.importorskip("torch")
    from service.pipeline.view_ranking import FEATURE_SETS
    from service.training import view_ranker as vr  # imports torch (training only)

    rng = np.random.default_rng(seed)
    views = []
    for _ in range(count):
        features = rng.normal(size=(30, len(FEATURE_SETS[version]))).astype(np.float32)
        labels = ["success" if x > 1.0 else "lost_contact" for x in features[:, 3]]
        if collisions:
            labels[int(rng.integers(30))] = "collision"
        views.append(vr.Trial(features=features, labels=tuple(labels)))
    return views


def add_synthetic_view_ranker(
    source: Path, out: Path, *, views: int = 20, seed: int = 2, version: int = 1
) -> Any:
    """Version ``out``: ``source`` (a version with ``ranking.closing``) plus a small view
    ranker (:mod:`service.training.view_ranker`) of feature set ``version``, fitted on
    :func:`synthetic_views`. The ranker is arbitrary but real: an exported graph the served
    pipeline runs. Returns the fitted torch module. Needs torch and onnx (the train extra);
    skips without them."""
    pytest.importorskip("onnx")
    trials = synthetic_views(views, seed, version=version)
    from service.training import view_ranker as vr

    config = vr.RankerConfig(hidden=8, steps=50)
    model = vr.fit(trials, config)
    vr.add_view_ranker(
        model,
        source,
        out,
        config=config,
        training={"note": "synthetic views (test)"},
        version=version,
    )
    return model


def box_cloud(
    half_extents: Sequence[float], *, num_points: int = 3000, seed: int = 0
) -> np.ndarray:
    """(N, 3) float32 points on the surface of an axis-aligned box centred at (0, 0, 0.6)."""
    rng = np.random.default_rng(seed)
    half = np.asarray(half_extents, dtype=np.float64)
    points = rng.uniform(-half, half, size=(num_points, 3))
    axis = rng.integers(3, size=num_points)
    points[np.arange(num_points), axis] = half[axis] * rng.choice([-1.0, 1.0], size=num_points)
    return (points + np.array([0.0, 0.0, 0.6])).astype(np.float32)


def add_shape_bank_version(source: Path, out: Path, *, dims: int = 8) -> Path:
    """Version ``out``: ``source`` plus a shape bank (:mod:`service.training.shape_bank`)
    of real BPS codes of spheres of radius 3-6 cm (8 objects, 3 noisy views each), encoded
    with ``source``'s own basis. A sphere of that size is then familiar, a long thin box
    novel. Needs no torch."""
    from service.evaluation.calibration import PERCENTILES
    from service.geometry.bps import BpsEncoder, load_basis
    from service.pipeline.encoding import encode_cloud
    from service.runtime.manifest import load_manifest
    from service.training import shape_bank as sb

    manifest = load_manifest(source)
    encoder = BpsEncoder(load_basis(source / manifest.bps.file), voxel_size=manifest.bps.voxel_size)
    codes, ids = [], []
    for index, radius in enumerate(np.linspace(0.03, 0.06, 8)):
        for view in range(3):
            cloud = sphere_cloud(radius=float(radius), seed=10 * index + view)
            codes.append(encode_cloud(cloud, encoder).bps.reshape(-1))
            ids.append(f"sphere_{index}")
    views = sb.BankViews(bps=np.stack(codes).astype(np.float32), objects=np.array(ids))
    sb.add_shape_bank(
        sb.fit_bank(views, dims=dims),
        source,
        out,
        percentiles=PERCENTILES,
        ood_threshold_percentile=95.0,
        objects=8,
        training={"note": "synthetic spheres (test)"},
    )
    return out
