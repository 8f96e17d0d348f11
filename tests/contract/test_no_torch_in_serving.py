"""The serving path never imports torch (engineering guide, guideline 8).

A fresh interpreter imports every module of the serving packages with a meta-path hook that
records any attempt to import torch. The hook makes the check meaningful whether or not torch
is installed on this machine.
"""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import service

SERVING_PACKAGES = (
    "service.hand",
    "service.geometry",
    "service.pipeline",
    "service.runtime",
    "service.sim",
)
SERVING_MODULES_OUTSIDE_PACKAGES = ("service.errors", "service.typed", "service.validation")

PROBE = """
import importlib, json, sys

attempts = []

class TorchTripwire:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            attempts.append(name)
        return None

sys.meta_path.insert(0, TorchTripwire())
for module in json.loads(sys.argv[1]):
    importlib.import_module(module)
print(json.dumps({"attempts": attempts, "loaded": "torch" in sys.modules}))
"""


def serving_modules() -> list[str]:
    root = Path(service.__file__).parent
    modules = list(SERVING_MODULES_OUTSIDE_PACKAGES)
    for package in SERVING_PACKAGES:
        modules.append(package)
        package_path = root / package.split(".", 1)[1]
        modules += [f"{package}.{info.name}" for info in pkgutil.iter_modules([str(package_path)])]
    return modules


def run_probe(modules: list[str]) -> dict[str, object]:
    completed = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(modules)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(completed.stdout.strip().splitlines()[-1])


def test_serving_modules_never_import_torch():
    modules = serving_modules()
    assert len(modules) > 10, modules  # the probe really covers the serving packages
    result = run_probe(modules)
    assert result == {"attempts": [], "loaded": False}


def test_probe_catches_a_torch_import():
    # Guard against a probe that cannot fail: a module that imports torch must be caught.
    completed = subprocess.run(
        [
            sys.executable,
            "-c",
            PROBE.replace(
                "for module in",
                "try:\n    import torch\nexcept ImportError:\n    pass\nfor module in",
            ),
            "[]",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(completed.stdout.strip().splitlines()[-1])["attempts"][0] == "torch"
