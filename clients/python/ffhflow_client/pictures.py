"""Pictures of grasps and of the object's uncertainty, headless (matplotlib Agg) to PNG.

Needs the ``pictures`` extra (``pip install "ffhflow-client[pictures]"``).

- :func:`draw_grasps`: the point cloud with its top-k grasps drawn as the hand (the boxes of
  its links placed by forward kinematics at each palm pose), coloured by view certainty,
  with a colour bar; two viewpoints (like Figure 3a of the FFHFlow paper).
- :func:`draw_object_uncertainty`: where the object's Prior Flow log-likelihood falls
  against the model's calibration (in-distribution percentiles), when the model publishes
  one; otherwise what the answer carries, and a note saying the calibration is missing.

Only the object-oriented matplotlib API is used (``Figure`` + ``FigureCanvasAgg``), so no
global backend is switched and nothing opens a window.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

try:
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # type: ignore[import-untyped]
except ImportError as error:  # pragma: no cover - exercised without the extra only
    raise ImportError(
        'ffhflow_client.pictures needs the pictures extra: pip install "ffhflow-client[pictures]"'
    ) from error

from ffhflow_client.hand import BOX_FACES, box_corners
from ffhflow_client.types import (
    EvaluateResult,
    GenerateResult,
    Grasp,
    ModelInfo,
    ObjectUncertainty,
)

CERTAINTY_CMAP = "RdYlGn"
"""Red = uncertain view (the grasp approaches the unseen side), green = certain."""
DEFAULT_OOD_THRESHOLD_PERCENTILE = 5.0
MAX_CLOUD_POINTS = 6000


def _nan(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _display(points: npt.NDArray[np.float64], up: str) -> npt.NDArray[np.float64]:
    """Points in display axes (X right, Y depth, Z up)."""
    if up == "-y":  # camera optical frame: x right, y down, z forward
        return np.stack([points[..., 0], points[..., 2], -points[..., 1]], axis=-1)
    return points


def _up_axis(frame_id: str, up: str) -> str:
    if up != "auto":
        return up
    lowered = frame_id.lower()
    return "-y" if ("optical" in lowered or "camera" in lowered) else "z"


def _grasps_of(grasps: GenerateResult | Sequence[Grasp]) -> tuple[Grasp, ...]:
    return tuple(grasps.grasps if isinstance(grasps, GenerateResult) else grasps)


def _save(figure: Figure, path: str | Path, dpi: int) -> Path:
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(figure)
    figure.savefig(target, dpi=dpi, format="png")
    return target


def _limits(ax: Any, points: npt.NDArray[np.float64], margin: float = 0.01) -> None:
    """Equal-aspect cube around ``points`` (display axes)."""
    low, high = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (low + high)
    radius = 0.5 * float(np.max(high - low)) + margin
    ax.set_xlim(centre[0] - radius, centre[0] + radius)
    ax.set_ylim(centre[1] - radius, centre[1] + radius)
    ax.set_zlim(centre[2] - radius, centre[2] + radius)
    ax.set_box_aspect((1.0, 1.0, 1.0))


def _axes_labels(ax: Any, axis_up: str) -> None:
    labels = (
        ("x [m]", "z (depth) [m]", "-y (up) [m]")
        if axis_up == "-y"
        else ("x [m]", "y [m]", "z [m]")
    )
    ax.set_xlabel(labels[0], fontsize=7, labelpad=-6)
    ax.set_ylabel(labels[1], fontsize=7, labelpad=-6)
    ax.set_zlabel(labels[2], fontsize=7, labelpad=-6)
    ax.tick_params(labelsize=6, pad=-2)


def _cloud(ax: Any, shown: npt.NDArray[np.float64]) -> None:
    ax.scatter(
        shown[:, 0],
        shown[:, 1],
        shown[:, 2],
        s=2.0,
        c="#1f3b73",
        alpha=0.7,
        depthshade=False,
        zorder=5,
        linewidths=0,
    )


def _hand(ax: Any, corners: npt.NDArray[np.float64], colour: Any, alpha: float) -> None:
    faces = [corners[s][list(face)] for s in range(corners.shape[0]) for face in BOX_FACES]
    ax.add_collection3d(
        Poly3DCollection(
            faces,
            facecolors=[colour],
            edgecolors=[(0.05, 0.05, 0.05, 0.7)],
            linewidths=0.4,
            alpha=alpha,
            zorder=1,
        )
    )


def draw_grasps(
    cloud: npt.ArrayLike,
    grasps: GenerateResult | Sequence[Grasp],
    path: str | Path,
    *,
    top_k: int | None = 5,
    color_by: str = "view_certainty",
    up: str = "auto",
    title: str | None = None,
    elev: float = 20.0,
    azim: float = -65.0,
    dpi: int = 120,
) -> Path:
    """Draw the cloud and its grasps into a PNG: an overview of every grasp (palm position
    and approach direction) and one panel per best grasp with the hand drawn as its link
    boxes at the palm pose (forward kinematics), all coloured by ``color_by``.

    Arguments:
        cloud: (N, 3) points [m] in the grasps' frame.
        grasps: A :class:`GenerateResult` or grasps (rank order).
        path: Output PNG.
        top_k: How many of the best grasps get a hand panel (None = all, at most 8).
        color_by: The score that colours each grasp (``view_certainty``, ``score``,
            ``evaluator_success_prob``); the colour bar names it. Falls back to ``score``
            when the model has no such score (e.g. no likelihood).
        up: Which axis of the frame points up in the picture: ``"-y"`` (camera optical
            frames), ``"z"``, or ``"auto"`` (``-y`` when ``frame_id`` names a camera /
            optical frame).
        title: Figure title (default: model, frame and object uncertainty).
        elev, azim: Viewpoint of every panel [deg] (matplotlib's, in display axes).
        dpi: Resolution.

    Returns:
        The PNG path.
    """
    every = _grasps_of(grasps)
    chosen = every[: min(8, len(every) if top_k is None else top_k)]
    points = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    if len(points) > MAX_CLOUD_POINTS:
        points = points[np.random.default_rng(0).choice(len(points), MAX_CLOUD_POINTS, False)]
    frame_id = every[0].frame_id if every else "frame"
    axis_up = _up_axis(frame_id, up)
    shown = _display(points, axis_up)

    if every and all(getattr(g.scores, color_by) is None for g in every):
        color_by = "score"  # e.g. a cVAE model: no likelihood, so no view certainty
    values = np.array([_nan(getattr(g.scores, color_by)) for g in every], dtype=np.float64)
    finite = values[np.isfinite(values)]
    if color_by == "grasp_log_likelihood" and len(finite):
        low, high = float(finite.min()), float(max(finite.max(), finite.min() + 1e-6))
    else:
        low, high = 0.0, 1.0
    norm = Normalize(vmin=low, vmax=high)
    cmap = colormaps[CERTAINTY_CMAP]

    def colour(i: int) -> Any:
        return cmap(norm(values[i])) if np.isfinite(values[i]) else "0.6"

    corners: list[npt.NDArray[np.float64]] = []
    if chosen:
        matrices = np.stack([g.matrix for g in chosen])
        joints = np.stack([g.joint_array() for g in chosen])
        raw = box_corners(matrices, joints, chosen[0].joint_names)
        corners = [_display(c, axis_up) for c in raw]

    panels = 1 + len(chosen)
    columns = min(3, panels) if panels > 1 else 2
    rows = -(-panels // columns)
    figure = Figure(figsize=(5.0 * columns + 1.2, 4.6 * rows + 1.0))
    axes_list: list[Any] = []

    # overview: every grasp's palm position and approach direction
    ax: Any = figure.add_subplot(rows, columns, 1, projection="3d")
    ax.computed_zorder = False
    axes_list.append(ax)
    _cloud(ax, shown)
    overview = [shown]
    if every:
        from ffhflow_client.hand import load_geometry

        approach = load_geometry().approach_axis
        palms = _display(np.asarray([g.position for g in every], dtype=np.float64), axis_up)
        directions = _display(np.stack([g.palm_pose.rotation @ approach for g in every]), axis_up)
        length = 0.04
        tails = palms - length * directions
        for i in range(len(every) - 1, -1, -1):
            ax.plot(
                [tails[i, 0], palms[i, 0]],
                [tails[i, 1], palms[i, 1]],
                [tails[i, 2], palms[i, 2]],
                color=colour(i),
                lw=2.2,
                zorder=3,
            )
        ax.scatter(
            palms[:, 0],
            palms[:, 1],
            palms[:, 2],
            s=28,
            c=[colour(i) for i in range(len(every))],
            edgecolors="black",
            linewidths=0.5,
            depthshade=False,
            zorder=4,
        )
        for i, g in enumerate(every[: len(chosen)]):
            ax.text(palms[i, 0], palms[i, 1], palms[i, 2], f" {g.id}", fontsize=7, zorder=6)
        overview += [palms, tails]
    _limits(ax, np.concatenate(overview))
    ax.view_init(elev=elev, azim=azim)
    _axes_labels(ax, axis_up)
    ax.set_title(f"all {len(every)} grasps: palm (dot) and approach (line)", fontsize=9)

    for k, grasp in enumerate(chosen):
        ax = figure.add_subplot(rows, columns, k + 2, projection="3d")
        ax.computed_zorder = False
        axes_list.append(ax)
        _hand(ax, corners[k], colour(k), 0.55)
        _cloud(ax, shown)
        _limits(ax, np.concatenate([shown, corners[k].reshape(-1, 3)]))
        ax.view_init(elev=elev, azim=azim)
        _axes_labels(ax, axis_up)
        scores = grasp.scores
        ax.set_title(
            f"{grasp.id} (rank {grasp.rank}): score {scores.score:.2f}\n"
            f"view certainty {_fmt(scores.view_certainty, '.2f')}, "
            f"success {_fmt(scores.evaluator_success_prob, '.2f')}",
            fontsize=9,
        )

    mappable = ScalarMappable(norm=norm, cmap=cmap)
    bar = figure.colorbar(mappable, ax=axes_list, shrink=0.6, pad=0.02, fraction=0.025)
    pretty = color_by.replace("_", " ")
    bar.set_label(f"{pretty} (higher = more certain)", fontsize=9)
    if title is None:
        title = f"grasps in '{frame_id}', coloured by {pretty}"
        if isinstance(grasps, GenerateResult):
            obj = grasps.object
            title = (
                f"{grasps.model.name} v{grasps.model.version}: {title}; object log-likelihood "
                f"{_fmt(obj.prior_log_likelihood, '.1f')}, OOD percentile "
                f"{_fmt(obj.ood_percentile, '.0f')}{_shape_note(obj, '.0f')} "
                f"({'OUT of distribution' if obj.out_of_distribution else 'in distribution'})"
            )
    figure.suptitle(title, fontsize=11)
    figure.text(
        0.01,
        0.005,
        "blue dots: point cloud (drawn over the hands); boxes: the hand's palm and finger links "
        "at the grasp's palm_link pose and pre-shape (forward kinematics); g1 = best",
        fontsize=8,
        color="0.3",
    )
    return _save(figure, path, dpi)


def _shape_note(obj: ObjectUncertainty, spec: str) -> str:
    """``", shape percentile P"`` when the model has a shape bank (which then sets the OOD
    flag), else empty."""
    if obj.shape_percentile is None:
        return ""
    return f", shape percentile {format(obj.shape_percentile, spec)}"


def _object_of(result: GenerateResult | EvaluateResult | ObjectUncertainty) -> ObjectUncertainty:
    return result if isinstance(result, ObjectUncertainty) else result.object


def draw_object_uncertainty(
    result: GenerateResult | EvaluateResult | ObjectUncertainty,
    model_info: ModelInfo | None,
    path: str | Path,
    *,
    ood_threshold_percentile: float = DEFAULT_OOD_THRESHOLD_PERCENTILE,
    dpi: int = 130,
) -> Path:
    """Draw where the object's Prior Flow log-likelihood falls against the training data.

    With a published calibration (``model_info.calibration``, not a placeholder): the curve
    of in-distribution log-likelihood percentiles, the OOD threshold and this object. Without
    one (v1 servers publish none yet): the object's log-likelihood and the server's
    percentile if it sent one, and a note that says the calibration is missing. With a
    :class:`GenerateResult` a second panel shows the returned grasps' view certainty.

    Arguments:
        result: A generate or evaluate answer (or its ``object``).
        model_info: The model's ``/v1/models`` entry (None if unknown).
        path: Output PNG.
        ood_threshold_percentile: The percentile below which the server flags OOD (5 by
            default on the server; the model info does not publish it).
    """
    obj = _object_of(result)
    calibration = None if model_info is None else model_info.calibration
    usable = calibration is not None and not calibration.placeholder
    grasps = result.grasps if isinstance(result, GenerateResult) else ()
    figure = Figure(figsize=(11.0, 4.8) if grasps else (7.5, 4.8))
    ax: Any = figure.add_subplot(1, 2 if grasps else 1, 1)
    value = _nan(obj.prior_log_likelihood)
    if not np.isfinite(value):
        ax.text(
            0.5,
            0.5,
            "this model has no object likelihood (e.g. a cVAE):\nno object uncertainty to draw",
            transform=ax.transAxes,
            ha="center",
            fontsize=10,
            color="tab:red",
        )
        ax.set_xticks([])
        ax.set_yticks([])
        note = "no likelihood"
    elif usable and calibration is not None:
        xs = np.asarray(calibration.object_log_likelihood, dtype=np.float64)
        ps = np.asarray(calibration.percentiles, dtype=np.float64)
        ax.plot(xs, ps, "o-", color="tab:blue", label="in-distribution validation objects")
        threshold = float(np.interp(ood_threshold_percentile, ps, xs))
        left = min(float(xs.min()), value) - 1.0
        ax.axvspan(left, threshold, color="tab:red", alpha=0.12, label="out of distribution")
        ax.axvline(value, color="black", lw=2, label="this object")
        percentile = obj.ood_percentile
        if percentile is None:
            percentile = float(np.interp(value, xs, ps))
        ax.plot([value], [percentile], "D", color="black", ms=8)
        ax.set_xlim(left, max(float(xs.max()), value) + 1.0)
        ax.set_ylim(0, 100)
        ax.set_ylabel("percentile of in-distribution objects")
        ax.legend(fontsize=8, loc="lower right")
        note = f"percentile {percentile:.1f}"
    else:
        ax.axhline(0.0, color="0.6", lw=1)
        ax.plot([value], [0.0], "D", color="black", ms=10)
        ax.annotate(
            f"this object\n{value:.2f}",
            (value, 0.0),
            xytext=(0, 18),
            textcoords="offset points",
            ha="center",
            fontsize=10,
        )
        ax.set_xlim(value - 10.0, value + 10.0)
        ax.set_ylim(-1.0, 1.0)
        ax.set_yticks([])
        reason = (
            "/v1/models publishes no calibration"
            if calibration is None
            else "the model's published calibration is a placeholder"
        )
        where = "" if model_info is None else f" ({model_info.name} v{model_info.version})"
        percent = (
            "the server sent no OOD percentile"
            if obj.ood_percentile is None
            else f"server's OOD percentile: {obj.ood_percentile:.1f}"
        )
        ax.text(
            0.5,
            0.08,
            f"NO CALIBRATION: {reason}{where},\nso the training distribution cannot be drawn "
            f"(only this object's value);\n{percent}.",
            transform=ax.transAxes,
            ha="center",
            fontsize=9,
            color="tab:red",
            bbox={"facecolor": "white", "edgecolor": "tab:red", "boxstyle": "round"},
        )
        note = (
            "percentile unknown"
            if obj.ood_percentile is None
            else (f"percentile {obj.ood_percentile:.1f}")
        )
    ax.set_xlabel("Prior Flow object log-likelihood (higher = more familiar shape)")
    verdict = "OUT of distribution" if obj.out_of_distribution else "in distribution"
    if obj.ood_source == "shape_bank":
        verdict += " by the shape bank"
    ax.set_title(
        f"object uncertainty: {_fmt(obj.prior_log_likelihood, '.2f')} "
        f"({note}{_shape_note(obj, '.1f')}; server: {verdict})",
        fontsize=10,
    )

    if grasps:
        right: Any = figure.add_subplot(1, 2, 2)
        certainty = np.array([_nan(g.scores.view_certainty) for g in grasps])
        success = np.array([_nan(g.scores.evaluator_success_prob) for g in grasps])
        cmap = colormaps[CERTAINTY_CMAP]
        right.scatter(
            certainty, success, c=cmap(np.nan_to_num(certainty)), edgecolors="black", s=40
        )
        for i, g in enumerate(grasps[:5]):
            right.annotate(
                g.id,
                (certainty[i], success[i]),
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=8,
            )
        right.set_xlim(-0.05, 1.05)
        right.set_ylim(-0.05, 1.05)
        right.set_xlabel("view certainty (Grasp Flow, min-max over samples)")
        right.set_ylabel("evaluator success probability")
        right.set_title(f"the {len(grasps)} returned grasps", fontsize=10)
        right.grid(alpha=0.3)
    if model_info is not None:
        figure.suptitle(f"{model_info.name} v{model_info.version}", fontsize=11)
    figure.tight_layout()
    return _save(figure, path, dpi)
