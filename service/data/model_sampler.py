"""Grasps for datagen sampled by a served model instead of the heuristic ("on-policy" data).

The evaluator ranks the *model's* samples at serving time, but the heuristic dataset only
shows it heuristic grasps and perturbed positives. Measured on the lvm/3 benchmark run
(``results/eval_v3_t20``): the evaluator that scores 0.80 AUROC on the dataset's validation
split tells the lvm's own simulated samples apart at only 0.56 on "similar" objects. A
dataset whose grasps come from the model, simulated and labelled like any other, shows the
evaluator exactly the distribution it must rank (docs/data.md, "On-policy data").

Per object, for every stored view: the view's cloud in its camera optical frame goes
through :meth:`GraspPipeline.generate <service.pipeline.pipeline.GraspPipeline.generate>`
(the serving code: encoder, flows, evaluator, collision check against the cloud and the
table) with ``num_samples = top_k = samples_per_view``; the collision-free samples are kept,
mapped to the object frame, and simulated by datagen like heuristic grasps. The sampling
seed of view ``k`` is drawn from the object's grasp seed, so the data stays deterministic.

onnxruntime and the model are loaded once per process (datagen's worker processes each load
their own copy, single-threaded).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import invert_transform
from service.hand.joints import JOINT_NAMES_15
from service.types import GenerateRequest

if TYPE_CHECKING:
    from service.data.datagen import ViewData
    from service.pipeline.pipeline import GraspPipeline

MAX_SAMPLES_PER_VIEW = 1000
"""The server's own ``num_samples`` ceiling is the same order; more is rarely useful here."""
_PIPELINES: dict[str, GraspPipeline] = {}
"""Loaded pipelines of this process, by model version folder."""


class ModelSamplerSettings(BaseModel):
    """Which model samples the grasps, pinned by its manifest's sha256.

    ``model_dir`` says where to load it on this machine and is left out of the dataset
    digest (:meth:`~service.data.datagen.DatagenSettings.digest`): the same model anywhere
    makes the same data.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    model: str = Field(min_length=1)
    """The model's name in the store, e.g. ``ffhflow-lvm``."""
    version: str = Field(min_length=1)
    """Its version folder name, e.g. ``3``."""
    manifest_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    """sha256 of its ``manifest.json`` (which holds every file's sha256)."""
    samples_per_view: int = Field(default=100, ge=1, le=MAX_SAMPLES_PER_VIEW)
    """Samples drawn per stored view; only the collision-free ones are simulated."""
    model_dir: str = ""
    """Absolute path of the version folder (not hashed)."""


def manifest_sha256(directory: Path) -> str:
    """sha256 of ``directory/manifest.json``."""
    return hashlib.sha256((directory / "manifest.json").read_bytes()).hexdigest()


def model_sampler_settings(
    model_store: str | Path, model: str, *, samples_per_view: int = 100
) -> ModelSamplerSettings:
    """Settings that pin ``model`` of ``model_store``: ``NAME`` (its latest version) or
    ``NAME@VERSION``.

    Raises:
        InvalidInput: No such model or version (``field="sampler_model"``) or a bad
            ``samples_per_view`` (``field="samples_per_view"``).
    """
    from service.evaluation.methods import method_directory, split_method

    try:
        name, _ = split_method(model)
        found = method_directory(model, model_store)
    except InvalidInput as error:
        raise InvalidInput(
            f"sampler_model: {error.message.removeprefix('method: ')}", field="sampler_model"
        ) from error
    if not 1 <= samples_per_view <= MAX_SAMPLES_PER_VIEW:
        raise InvalidInput(
            f"samples_per_view: must be in [1, {MAX_SAMPLES_PER_VIEW}], got {samples_per_view}",
            field="samples_per_view",
        )
    directory = found.resolve()
    return ModelSamplerSettings(
        model=name,
        version=directory.name,
        manifest_sha256=manifest_sha256(directory),
        samples_per_view=samples_per_view,
        model_dir=str(directory),
    )


def _pipeline(settings: ModelSamplerSettings) -> GraspPipeline:
    """The settings' model, loaded once per process; its manifest must match the pin
    (checked on every call: the file is small, and a model replaced mid-run must not mix
    into the data)."""
    from service.evaluation.methods import load_pipeline

    directory = Path(settings.model_dir)
    if not (directory / "manifest.json").is_file():
        raise InvalidInput(f"sampler_model: no manifest.json in {directory}", field="sampler_model")
    found = manifest_sha256(directory)
    if found != settings.manifest_sha256:
        raise InvalidInput(
            f"sampler_model: {directory}/manifest.json has sha256 {found[:12]}, the dataset was "
            f"made with {settings.manifest_sha256[:12]} (another model version)",
            field="sampler_model",
        )
    key = f"{directory}@{found}"
    if key not in _PIPELINES:
        _PIPELINES[key] = load_pipeline(directory)
    return _PIPELINES[key]


def view_seeds(seed: int, views: int) -> list[int]:
    """(K,) sampling seeds of the views, drawn from the object's grasp seed."""
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(views, np.uint32)]


def sample_model_grasps(
    views: Sequence[ViewData], settings: ModelSamplerSettings, seed: int
) -> GraspBatch:
    """The model's collision-free samples on every view, in the object frame.

    Arguments:
        views: The object's stored views (their clouds are the model's input).
        settings: The model and the samples per view.
        seed: The object's grasp seed.

    Returns:
        Between 0 and ``len(views) * samples_per_view`` grasps, ``frame_id="object"``,
        view by view in each view's ranked order.
    """
    pipeline = _pipeline(settings)
    rotations, translations, joints = [], [], []
    for view, view_seed in zip(views, view_seeds(seed, len(views)), strict=True):
        result = pipeline.generate(
            GenerateRequest(
                points=view.points_camera,
                frame_id="camera",
                num_samples=settings.samples_per_view,
                top_k=settings.samples_per_view,
                seed=view_seed,
                scene=view.camera_scene(),
            )
        )
        assert result.collision is not None  # a scene was given
        free = np.flatnonzero(~np.asarray(result.collision.in_collision, dtype=bool))
        T_object_camera = invert_transform(view.T_camera_object)
        kept = result.grasps[free].transformed(T_object_camera, frame_id="object")
        rotations.append(kept.rotations)
        translations.append(kept.translations)
        joints.append(kept.joints_in_order(JOINT_NAMES_15))
    if not rotations:
        rotations, translations, joints = (
            [np.zeros((0, 3, 3))],
            [np.zeros((0, 3))],
            [np.zeros((0, len(JOINT_NAMES_15)))],
        )
    return GraspBatch(
        np.concatenate(rotations), np.concatenate(translations), np.concatenate(joints), "object"
    )
