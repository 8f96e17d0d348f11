"""``ffhflow objects``: generate, list and picture the procedural object sets.

    ffhflow objects generate --out DIR [--seed S] [--train N --similar N --novel N]
                             [--ycb DIR | --no-ycb]
    ffhflow objects list DIR
    ffhflow objects picture --out docs/images/object_families.png [--seed S]

Heavy imports (trimesh, matplotlib) happen inside the commands, so that ``ffhflow --help``
stays fast.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

# the vendored YCB test objects, when running from a checkout (absent from an installed wheel)
_CHECKOUT_YCB = Path(__file__).resolve().parents[2] / "tests" / "testdata" / "ycb"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``generate``, ``list`` and ``picture`` actions on ``parser``."""
    from service.data.objects import DEFAULT_COUNTS

    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    generate = actions.add_parser("generate", help="write an object set and its manifest.json")
    generate.add_argument("--out", required=True, type=Path, help="output folder")
    generate.add_argument("--seed", type=int, default=0, help="set seed (default 0)")
    for split, count in DEFAULT_COUNTS.items():
        generate.add_argument(
            f"--{split}", type=int, default=count, help=f"{split} objects (default {count})"
        )
    ycb = generate.add_mutually_exclusive_group()
    ycb.add_argument(
        "--ycb",
        type=Path,
        default=_CHECKOUT_YCB if _CHECKOUT_YCB.is_dir() else None,
        help="folder of YCB objects added to the novel split (default: the test objects)",
    )
    ycb.add_argument("--no-ycb", action="store_true", help="leave the YCB objects out")

    listing = actions.add_parser("list", help="count a set's objects per split and family")
    listing.add_argument("dir", type=Path, help="folder holding manifest.json")

    picture = actions.add_parser("picture", help="render one instance of every family to a PNG")
    picture.add_argument("--out", required=True, type=Path, help="PNG file to write")
    picture.add_argument("--seed", type=int, default=0, help="seed of the instances (default 0)")


def run(args: argparse.Namespace) -> int:
    """Run the chosen action; returns the exit code."""
    if args.action == "generate":
        return _generate(args)
    if args.action == "list":
        return _list(args.dir)
    return _picture(args.out, seed=args.seed)


def _generate(args: argparse.Namespace) -> int:
    """Write the set, then one summary line."""
    from service.data.objects import generate_object_set

    start = time.perf_counter()
    manifest = generate_object_set(
        args.out,
        counts={"train": args.train, "similar": args.similar, "novel": args.novel},
        seed=args.seed,
        ycb_dir=None if args.no_ycb else args.ycb,
    )
    per_split = Counter(spec.split for spec in manifest.objects)
    summary = ", ".join(f"{split} {count}" for split, count in per_split.items())
    seconds = time.perf_counter() - start
    sys.stdout.write(
        f"{len(manifest.objects)} objects ({summary}) in {args.out / 'manifest.json'}"
        f" ({seconds:.1f} s)\n"
    )
    return 0


def _list(folder: Path) -> int:
    """One line per split and family with its object count."""
    from service.data.objects import load_manifest

    manifest = load_manifest(folder / "manifest.json")
    counts = Counter((spec.split, spec.family) for spec in manifest.objects)
    lines = [f"schema_version {manifest.schema_version}, seed {manifest.seed}"]
    for split in dict.fromkeys(spec.split for spec in manifest.objects):
        families = {family: n for (s, family), n in counts.items() if s == split}
        total = sum(families.values())
        lines.append(f"{split}: {total}")
        lines += [f"  {family}: {n}" for family, n in families.items()]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def render_family_picture(path: str | Path, *, seed: int = 0) -> Path:
    """Render one instance of every family, one tile each, to a PNG (headless).

    Arguments:
        path: PNG file to write; its folder is created.
        seed: Seed of the instances (``sample_params(family, default_rng(seed))``).

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use("Agg")  # headless: no display on the build machines
    import matplotlib.pyplot as plt
    import numpy as np
    import trimesh
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # type: ignore[import-untyped]

    from service.data.objects import FAMILIES, build_shape, sample_params

    columns = 5
    rows = -(-len(FAMILIES) // columns)
    figure = plt.figure(figsize=(3.0 * columns, 3.2 * rows), dpi=100)
    light = np.array([0.4, -0.5, 0.77])
    for k, (name, family) in enumerate(FAMILIES.items()):
        mesh = build_shape(name, sample_params(name, np.random.default_rng(seed))).visual
        # small triangles let matplotlib's per-face depth sort draw flat faces correctly
        vertices, faces = trimesh.remesh.subdivide_to_size(  # type: ignore[no-untyped-call]
            mesh.vertices, mesh.faces, 0.008
        )
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        axes = figure.add_subplot(rows, columns, k + 1, projection="3d")
        # Lambert shading from one light so shapes read without a renderer
        shade = 0.35 + 0.65 * np.clip(mesh.face_normals @ light, 0.0, 1.0)
        base = np.array([0.30, 0.55, 0.85]) if family.role == "train" else np.array([0.9, 0.5, 0.2])
        colours = np.clip(shade[:, None] * base[None, :], 0.0, 1.0)
        axes.add_collection3d(Poly3DCollection(mesh.triangles, facecolors=colours, linewidths=0))
        low, high = mesh.bounds
        half = 0.5 * float((high - low).max())
        centre = 0.5 * (low + high)
        axes.set_xlim(centre[0] - half, centre[0] + half)
        axes.set_ylim(centre[1] - half, centre[1] + half)
        axes.set_zlim(centre[2] - half, centre[2] + half)
        axes.set_box_aspect((1.0, 1.0, 1.0))
        axes.view_init(elev=25, azim=-60)
        axes.set_axis_off()
        size = " x ".join(f"{100 * e:.0f}" for e in mesh.extents)
        axes.set_title(f"{name} ({family.role})\n{size} cm", fontsize=11)
    figure.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    plt.close(figure)
    return out


def _picture(path: Path, *, seed: int) -> int:
    """Write the family picture and name it."""
    out = render_family_picture(path, seed=seed)
    sys.stdout.write(f"wrote {out}\n")
    return 0
