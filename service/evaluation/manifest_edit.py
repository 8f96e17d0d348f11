"""Edit one block of an exported ``manifest.json`` safely (ε, uncertainty calibration), or
derive a new version with one block changed (sampling temperatures).

``manifest.json`` is not in its own checksum list (``files`` covers the graphs and the basis),
so editing a descriptive block keeps the checksums valid. The edited manifest is validated
with :func:`~service.runtime.manifest.parse_manifest` and every listed file is re-verified
before the new file replaces the old one atomically: a failed edit leaves the model as it was.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from service.errors import InvalidInput
from service.runtime.manifest import MANIFEST_FILE, parse_manifest
from service.runtime.model_store import numeric_versions, verify_files


def model_version_dir(model_store: str | Path, model: str, version: str | None = None) -> Path:
    """``model_store/model/version`` (the highest numeric version when ``version`` is None).

    Raises:
        InvalidInput: No such model or version.
    """
    model_dir = Path(model_store) / model
    if version is None:
        versions = numeric_versions(model_dir) if model_dir.is_dir() else []
        if not versions:
            raise InvalidInput(
                f"model: no model {model!r} (no numeric version under {model_dir})", field="model"
            )
        version = versions[-1]
    directory = model_dir / version
    if not (directory / MANIFEST_FILE).is_file():
        raise InvalidInput(f"model: no {MANIFEST_FILE} in {directory}", field="model")
    return directory


def rewrite_manifest(directory: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    """Apply ``edit`` to the manifest's JSON in ``directory``, validate, verify, replace.

    Returns:
        The manifest's path.

    Raises:
        InvalidInput: The edited manifest does not validate.
        ModelLoadError: A file listed in the manifest fails its checksum.
    """
    path = directory / MANIFEST_FILE
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    edit(data)
    manifest = parse_manifest(data)
    verify_files(directory, manifest)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(temporary, path)
    return path


def derive_version(
    source: Path,
    target: Path,
    edit: Callable[[dict[str, Any]], None],
    *,
    changed: str,
    added: Mapping[str, Path] | None = None,
) -> Path:
    """A new model version ``target`` (``<store>/<name>/<version>``) that is ``source`` with
    one manifest block edited (and, with ``added``, new files: name -> path, copied in; the
    edit lists them in ``files`` and ``derived_from.added``).

    Every listed file is verified against the source manifest and copied byte for byte (git
    stores it once); the manifest gets the new version, a ``derived_from`` entry (the source
    version, its manifest's sha256, no ``replaced`` graph, ``changed``) and ``edit``, and is
    validated before anything is written. The folder appears complete or not at all.

    Raises:
        InvalidInput: ``target`` exists, names another model, or the edit does not validate.
        ModelLoadError: A source file fails its checksum.
    """
    import hashlib
    import shutil

    source, target = Path(source), Path(target)
    if target.exists():
        raise InvalidInput(f"to: {target} exists (versions are immutable)", field="to")
    if not target.name.isdigit() or target.name.startswith("0"):
        raise InvalidInput(f"to: version {target.name!r} is not a numeric version", field="to")
    raw = (source / MANIFEST_FILE).read_bytes()
    data: dict[str, Any] = json.loads(raw)
    manifest = parse_manifest(data)
    if target.parent.name != manifest.name:
        raise InvalidInput(f"to: {target} is not a version folder of {manifest.name!r}", field="to")
    verify_files(source, manifest)
    data["version"] = target.name
    data["derived_from"] = {
        "version": f"{manifest.name}/{manifest.version}",
        "manifest_sha256": hashlib.sha256(raw).hexdigest(),
        "replaced": [],  # no graph replaced (the key export --generator-from writes)
        "changed": [changed],
    }
    edit(data)
    derived = parse_manifest(data)
    staging = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    staging.mkdir(parents=True)
    try:
        for name in manifest.files:
            shutil.copyfile(source / name, staging / name)
        for name, path in (added or {}).items():
            shutil.copyfile(path, staging / name)
        (staging / MANIFEST_FILE).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        verify_files(staging, derived)
        os.replace(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target / MANIFEST_FILE
