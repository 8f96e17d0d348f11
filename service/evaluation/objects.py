"""Which objects a benchmark runs on: a named split, the YCB set, or any object folder.

``--objects`` takes:

- ``similar``, ``novel`` or ``train``: that split of the object set whose ``manifest.json``
  is in ``--objects-root`` (``docs/data.md``), in manifest order (families take turns);
- ``ycb``: the eight YCB test objects of ``tests/testdata/ycb`` (the layout of
  ``../shared/objects/ycb``), split ``novel`` as in the object set's manifest;
- a folder: every sub-folder holding a ``model.urdf`` (URDF + OBJ, the YCB layout), sorted
  by name, or, when the folder holds a ``manifest.json``, every object of that manifest. New
  objects are benchmarked by pointing at their folder; no code changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from service.data.objects import SPLITS, load_manifest, object_path
from service.errors import InvalidInput

YCB_SET = "ycb"
YCB_DIR = Path(__file__).resolve().parents[2] / "tests" / "testdata" / "ycb"
"""The YCB test objects of the repository (CC BY 4.0; never used for training)."""


@dataclass(frozen=True)
class EvalObject:
    """One object to benchmark.

    Attributes:
        id: Object id (the manifest id, or the folder name).
        set: The ``--objects`` value it came from (``similar``, ``ycb``, a folder's name).
        split: ``similar`` / ``novel`` / ``train`` for manifest objects, ``novel`` for YCB,
            else the set name.
            ``choose-epsilon`` reads only ``similar``.
        family: Shape family (``ycb`` for YCB objects, ``folder`` for a plain folder).
        urdf: Absolute path of its ``model.urdf``.
    """

    id: str
    set: str
    split: str
    family: str
    urdf: Path


def _from_manifest(root: Path, split: str | None, label: str) -> list[EvalObject]:
    manifest = load_manifest(root / "manifest.json")
    specs = manifest.objects if split is None else manifest.in_split(split)
    return [
        EvalObject(
            id=spec.id,
            set=label,
            split=spec.split,
            family=spec.family,
            urdf=object_path(root, spec, "urdf").resolve(),
        )
        for spec in specs
    ]


def _from_folder(folder: Path, label: str, family: str, split: str) -> list[EvalObject]:
    children = sorted(p for p in folder.iterdir() if (p / "model.urdf").is_file())
    return [
        EvalObject(id=child.name, set=label, split=split, family=family, urdf=child / "model.urdf")
        for child in (c.resolve() for c in children)
    ]


def resolve_objects(
    spec: str, *, objects_root: str | Path = "data/objects", limit: int | None = None
) -> list[EvalObject]:
    """The objects named by ``spec`` (see the module docstring), at most ``limit`` of them.

    Raises:
        InvalidInput: An unknown name, a folder without objects, a split with none, or a bad
            ``limit`` (``field="objects"`` / ``"limit"``).
    """
    if limit is not None and (isinstance(limit, bool) or limit < 1):
        raise InvalidInput(f"limit: must be a positive integer, got {limit!r}", field="limit")
    root = Path(objects_root)
    if spec in SPLITS:
        if not (root / "manifest.json").is_file():
            raise InvalidInput(
                f"objects: split {spec!r} needs an object set, but {root} has no manifest.json "
                "(ffhflow objects generate, or --objects-root)",
                field="objects",
            )
        objects = _from_manifest(root, spec, spec)
    elif spec == YCB_SET:
        if not YCB_DIR.is_dir():
            raise InvalidInput(f"objects: the YCB folder {YCB_DIR} is missing", field="objects")
        objects = _from_folder(YCB_DIR, YCB_SET, "ycb", "novel")
    else:
        folder = Path(spec)
        if not folder.is_dir():
            raise InvalidInput(
                f"objects: {spec!r} is neither a split ({', '.join(SPLITS)}), 'ycb' nor a folder",
                field="objects",
            )
        label = folder.resolve().name
        if (folder / "manifest.json").is_file():
            objects = _from_manifest(folder, None, label)
        else:
            objects = _from_folder(folder, label, "folder", label)
    if not objects:
        raise InvalidInput(f"objects: {spec!r} holds no object", field="objects")
    missing = [o.id for o in objects if not o.urdf.is_file()]
    if missing:
        raise InvalidInput(
            f"objects: model.urdf missing for {', '.join(missing[:5])}", field="objects"
        )
    return objects[:limit] if limit is not None else objects
