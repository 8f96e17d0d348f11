"""Fixtures of the benchmark tests: the tiny model store and a two-object folder."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.conftest import YCB_DIR
from tests.fixtures import shared_tiny_store

SMALL_YCB = ("YcbFoamBrick", "YcbTennisBall")
"""Two YCB test objects, copied into a plain folder (the layout of ../shared/objects/ycb)."""


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's tiny lvm + cnf store (read-only)."""
    return shared_tiny_store(tmp_path_factory)


@pytest.fixture(scope="session")
def object_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder of two objects in YCB layout (sub-folders with model.urdf + OBJ)."""
    folder = tmp_path_factory.mktemp("eval_objects") / "my_objects"
    for name in SMALL_YCB:
        shutil.copytree(YCB_DIR / name, folder / name)
    return folder


CVAE_NAME = "ffhnet-cvae"


@pytest.fixture(scope="session")
def cvae_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with a tiny random FFHNet cVAE (+ tiny evaluator), exported like the others."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from service.geometry.bps import make_basis
    from service.training import config as cfg
    from service.training import export as ex
    from service.training import models as mdl
    from tests.fixtures import TINY_BPS

    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("cvae_store")
    basis = make_basis(TINY_BPS, seed=5)
    meta = {"data_id": "random-tensors", "data_commit": "none", "code_commit": "test"}
    cvae = mdl.CVAE(cfg.CVAEConfig(size="tiny", bps_size=TINY_BPS, hidden=32, inner=16)).eval()
    evaluator = mdl.Evaluator(
        cfg.EvaluatorConfig(size="tiny", bps_size=TINY_BPS, hidden=32, inner=16)
    ).eval()
    ex.export_model(
        mdl.Checkpoint(cvae, basis, 0, meta),
        root / CVAE_NAME / "1",
        evaluator_checkpoint=mdl.Checkpoint(evaluator, basis, 0, meta),
        verify=False,
    )
    return root
