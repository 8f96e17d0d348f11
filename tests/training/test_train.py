"""The training loop on the committed sample dataset, with tiny models.

Every kind trains, logs and checkpoints; each overfits a fixed batch; a run resumed from
``last.pt`` ends with exactly the weights of an uninterrupted one; the time budget stops
cleanly; the CLI parses and refuses bad input; a trained lvm + evaluator exports and serves.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from service.geometry.bps import make_basis  # noqa: E402
from service.training import config as cfg  # noqa: E402
from service.training import train as tr  # noqa: E402
from service.training import train_cli  # noqa: E402
from service.training.data import build_bps_cache, dataset_digest  # noqa: E402
from service.training.models import build_model, load_checkpoint  # noqa: E402

pytestmark = pytest.mark.train

SAMPLE = Path(__file__).parents[1] / "testdata" / "sample_dataset"
CONFIGS = Path(__file__).parents[2] / "configs" / "models"
KINDS = ("lvm", "cnf", "cvae", "evaluator")
M = 64
FLOW = cfg.FlowConfig(num_blocks=2, width=16, num_residual_blocks=1)
EXTRACTOR = cfg.ExtractorConfig(bps_size=M, hidden=32, inner=16, feature_dim=8)


def tiny_config(kind: str, *, lr: float = 1e-3, batch_size: int = 16):
    """The shipped config of ``kind`` with every width shrunk (same structure and losses)."""
    name = {"lvm": "lvm_cpu", "cnf": "cnf_cpu", "cvae": "cvae", "evaluator": "evaluator"}[kind]
    base = cfg.load_config(CONFIGS / f"{name}.json")
    optimizer = base.optimizer.model_copy(update={"lr": lr, "batch_size": batch_size})
    update: dict = {"size": "tiny", "optimizer": optimizer}
    if kind == "lvm":
        posterior = cfg.PosteriorConfig(hidden=32, inner=16, out=8)
        update |= dict(extractor=EXTRACTOR, latent_dim=6, prior_flow=FLOW, grasp_flow=FLOW)
        update |= dict(posterior=posterior)
    elif kind == "cnf":
        update |= dict(extractor=EXTRACTOR, flow=FLOW)
    else:
        update |= dict(bps_size=M, hidden=32, inner=16)
    return base.model_copy(update=update)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tiny models run fastest on one thread (and the CI machine is shared)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("bps_cache")


def options(out: Path, cache_dir: Path, **kwargs) -> tr.TrainOptions:
    defaults = dict(
        data=SAMPLE,
        out=out,
        steps=6,
        val_every=3,
        ckpt_every=3,
        log_every=2,
        cache_dir=cache_dir,
        progress=False,
    )
    return tr.TrainOptions(**(defaults | kwargs))


def read_log(out: Path) -> list[dict[str, str]]:
    with (out / tr.LOG_FILE).open(newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_trains_logs_and_checkpoints(kind, tmp_path, cache_dir):
    result = tr.train(tiny_config(kind), options(tmp_path, cache_dir))
    assert (result.status, result.step, result.steps) == ("done", 6, 6)
    rows = read_log(tmp_path)
    assert [(r["step"], r["split"]) for r in rows if r["split"] == "train"] == [
        ("2", "train"),
        ("4", "train"),
        ("6", "train"),
    ]
    assert [r["step"] for r in rows if r["split"] == "similar"] == ["3", "6"]
    for row in rows:
        for column in ("loss", "select", "lr", "wall_s", "examples"):
            assert math.isfinite(float(row[column])), (column, row)
    assert result.validation and math.isfinite(result.validation["select"])
    assert (tmp_path / "step_0000003.pt").is_file() and (tmp_path / "step_0000006.pt").is_file()
    for name in (tr.LAST, tr.BEST):
        ckpt = load_checkpoint(tmp_path / name)
        assert ckpt.model.config.kind == kind
        np.testing.assert_array_equal(ckpt.basis, make_basis(M, seed=ckpt.metadata["bps_seed"]))
        assert ckpt.metadata["dataset_digest"] == dataset_digest(SAMPLE)
    assert load_checkpoint(tmp_path / tr.LAST).step == 6
    assert not list(tmp_path.glob(".*tmp")), "temporary files left behind"


@pytest.mark.parametrize("kind", KINDS)
def test_loss_decreases_on_a_fixed_batch(kind, cache_dir):
    torch.manual_seed(0)
    config = tiny_config(kind, lr=3e-3)
    model = build_model(config)
    basis = make_basis(M)
    cache = build_bps_cache(SAMPLE, basis, cache_dir=cache_dir)
    train_set, _ = tr.make_datasets(model, cache, SAMPLE, seed=0)
    index = train_set.step_index(0, 24)
    optimizer = tr.make_optimizer(model, config.optimizer)
    model.train()
    losses = []
    for step in range(40):
        optimizer.zero_grad()
        loss = tr.model_losses(model, train_set, index, step=step)["loss"]
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert all(math.isfinite(v) for v in losses)
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5]) or kind == "evaluator"
    assert np.mean(losses[-5:]) < np.mean(losses[:5])


@pytest.mark.parametrize("kind", KINDS)
def test_resume_continues_exactly(kind, tmp_path, cache_dir):
    config = tiny_config(kind)
    common = dict(val_every=4, ckpt_every=5, log_every=5)
    straight = tr.train(config, options(tmp_path / "straight", cache_dir, steps=20, **common))
    first = tr.train(config, options(tmp_path / "split", cache_dir, steps=10, **common))
    second = tr.train(config, options(tmp_path / "split", cache_dir, steps=20, **common))
    assert (first.step, second.resumed_from, second.step, straight.step) == (10, 10, 20, 20)
    want = load_checkpoint(tmp_path / "straight" / tr.LAST).model.state_dict()
    have = load_checkpoint(tmp_path / "split" / tr.LAST).model.state_dict()
    assert want.keys() == have.keys()
    for name in want:
        assert torch.equal(want[name], have[name]), name
    # The split run also validated where its first part ended (step 10).
    assert second.best_select is not None and straight.best_select is not None
    assert second.best_select <= straight.best_select
    split_rows = [
        r for r in read_log(tmp_path / "split") if (r["step"], r["split"]) != ("10", "similar")
    ]
    straight_rows = read_log(tmp_path / "straight")
    keys = ("step", "split", "loss", "select", "examples")
    assert [[r[k] for k in keys] for r in split_rows] == [
        [r[k] for k in keys] for r in straight_rows
    ]


def test_resume_after_a_crash_drops_the_lost_log_rows(tmp_path, cache_dir, monkeypatch):
    config = tiny_config("cnf")
    common = dict(steps=9, val_every=0, ckpt_every=3, log_every=1)
    straight = tr.train(config, options(tmp_path / "straight", cache_dir, **common))
    real_step = tr._Run.train_step

    def crash_at_5(self, step):
        if step == 5:
            raise RuntimeError("killed")
        return real_step(self, step)

    monkeypatch.setattr(tr._Run, "train_step", crash_at_5)
    with pytest.raises(RuntimeError, match="killed"):
        tr.train(config, options(tmp_path / "crash", cache_dir, **common))
    assert load_checkpoint(tmp_path / "crash" / tr.LAST).step == 3  # the last checkpoint
    assert read_log(tmp_path / "crash")[-1]["step"] == "5"
    monkeypatch.setattr(tr._Run, "train_step", real_step)
    resumed = tr.train(config, options(tmp_path / "crash", cache_dir, **common))
    assert (resumed.resumed_from, resumed.step) == (3, straight.step)
    rows = [(r["step"], r["loss"]) for r in read_log(tmp_path / "crash")]
    assert rows == [(r["step"], r["loss"]) for r in read_log(tmp_path / "straight")]


def test_a_signal_stops_cleanly_after_the_step(tmp_path, cache_dir, monkeypatch):
    real_step = tr._Run.train_step

    def interrupt_at_4(self, step):
        if step == 4:
            os.kill(os.getpid(), signal.SIGINT)
        return real_step(self, step)

    monkeypatch.setattr(tr._Run, "train_step", interrupt_at_4)
    result = tr.train(tiny_config("cvae"), options(tmp_path, cache_dir, steps=1000))
    assert (result.status, result.step) == ("interrupted", 5)
    assert torch.load(tmp_path / tr.LAST, weights_only=True)["step"] == 5


def test_resume_refuses_another_config(tmp_path, cache_dir):
    tr.train(tiny_config("cnf"), options(tmp_path, cache_dir, steps=2))
    with pytest.raises(ValueError, match="config differs"):
        tr.train(tiny_config("cnf", lr=1e-2), options(tmp_path, cache_dir, steps=4))
    # --no-resume starts over
    fresh = tr.train(tiny_config("cnf", lr=1e-2), options(tmp_path, cache_dir, resume=False))
    assert fresh.resumed_from is None and fresh.step == 6


def test_warm_start_takes_the_weights_not_the_optimiser_and_checks_the_model(tmp_path, cache_dir):
    first = tr.train(tiny_config("cnf"), options(tmp_path / "first", cache_dir, steps=4))
    source = tmp_path / "first" / tr.LAST
    # a lower learning rate is a new run: no resume, a fresh schedule from step 0
    warm = tr.train(
        tiny_config("cnf", lr=1e-4),
        options(tmp_path / "warm", cache_dir, steps=1, init_from=source),
    )
    assert warm.resumed_from is None and warm.step == 1
    assert read_log(tmp_path / "warm")[0]["step"] == "1"
    saved = json.loads(torch.load(tmp_path / "warm" / tr.LAST, weights_only=True)["metadata"])
    assert saved["init_from"]["path"] == str(source) and saved["init_from"]["step"] == first.step

    # one step at lr 1e-4 moves the parameters only a little (buffers such as BatchNorm's
    # running statistics move more, so they are left out): the warm run stays far closer to
    # its source than a cold run of the same length
    def distance(path: Path) -> float:
        a = dict(load_checkpoint(source).model.named_parameters())
        b = dict(load_checkpoint(path).model.named_parameters())
        return sum(float((a[k] - b[k]).detach().abs().sum()) for k in a)

    cold = tr.train(tiny_config("cnf", lr=1e-4), options(tmp_path / "cold", cache_dir, steps=1))
    assert cold.step == 1
    assert distance(tmp_path / "warm" / tr.LAST) < 0.2 * distance(tmp_path / "cold" / tr.LAST)
    with pytest.raises(ValueError, match="model config differs"):
        tr.train(tiny_config("lvm"), options(tmp_path / "other", cache_dir, init_from=source))


def test_extra_grasps_add_examples_and_join_the_resume_check(tmp_path, cache_dir):
    import shutil

    extra = tmp_path / "extra"
    shutil.copytree(SAMPLE, extra)  # the same object set, so every grasp appears twice
    plain = tr.train(tiny_config("evaluator"), options(tmp_path / "plain", cache_dir, steps=1))
    merged = tr.train(
        tiny_config("evaluator"),
        options(tmp_path / "merged", cache_dir, steps=2, extra_grasps=(extra,)),
    )
    assert plain.step == 1 and merged.step == 2
    meta = {
        name: json.loads(torch.load(tmp_path / name / tr.LAST, weights_only=True)["metadata"])
        for name in ("plain", "merged")
    }
    # twice the positives and failures per object: twice the examples, up to rounding
    # (each view draws round(4P/3) hard negatives)
    ratio = meta["merged"]["train_examples"] / meta["plain"]["train_examples"]
    assert 1.9 < ratio < 2.1
    assert meta["merged"]["extra_grasps"] == [f"extra@{dataset_digest(extra)[:12]}"]
    assert "extra_grasps" not in meta["plain"]
    with pytest.raises(ValueError, match="extra_grasps_digests differs"):
        tr.train(tiny_config("evaluator"), options(tmp_path / "merged", cache_dir, steps=3))
    with pytest.raises(ValueError, match="extra_grasps_digests differs"):
        tr.train(
            tiny_config("evaluator"),
            options(tmp_path / "plain", cache_dir, steps=3, extra_grasps=(extra,)),
        )


def test_time_budget_checkpoints_and_stops(tmp_path, cache_dir):
    config = tiny_config("cvae")
    stopped = tr.train(config, options(tmp_path, cache_dir, steps=10_000, max_minutes=1e-9))
    assert stopped.status == "time_budget" and 1 <= stopped.step < 10_000
    ckpt = torch.load(tmp_path / tr.LAST, weights_only=True)
    assert ckpt["step"] == stopped.step and ckpt["training"]["format"] == tr.STATE_FORMAT
    done = tr.train(config, options(tmp_path, cache_dir, steps=stopped.step + 3))
    assert (done.status, done.resumed_from, done.step) == ("done", stopped.step, stopped.step + 3)


def test_validation_does_not_depend_on_the_global_rng(cache_dir):
    torch.manual_seed(0)
    model = build_model(tiny_config("lvm"))
    cache = build_bps_cache(SAMPLE, make_basis(M), cache_dir=cache_dir)
    _, val_set = tr.make_datasets(model, cache, SAMPLE, seed=0)
    first = tr.validate(model, val_set, batch_size=3, max_examples=100, seed=1, step=0)
    state = torch.get_rng_state()
    second = tr.validate(model, val_set, batch_size=3, max_examples=100, seed=1, step=0)
    assert first == second and torch.equal(state, torch.get_rng_state())
    assert set(first) == {"loss", "grasp_nll", "kl_nll", "kl_ent", "beta", "select"}


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    train_cli.add_arguments(parser)
    return train_cli.run(parser.parse_args(argv))


def test_cli_trains_and_refuses_bad_input(tmp_path, cache_dir, capsys):
    config_file = tmp_path / "tiny_evaluator.json"
    config_file.write_text(json.dumps(cfg.config_to_dict(tiny_config("evaluator"))))
    common = ["--data", str(SAMPLE), "--config", str(config_file), "--cache-dir", str(cache_dir)]
    out = tmp_path / "run"
    argv = ["evaluator", *common, "--out", str(out), "--steps", "4", "--threads", "1"]
    assert run_cli([*argv, "--val-every", "2", "--log-every", "1", "--seed", "3"]) == 0
    err = capsys.readouterr().err
    assert "step 4/4" in err and "it/s" in err and "ETA" in err and "validation step 2" in err
    assert load_checkpoint(out / tr.LAST).metadata["seed"] == 3
    assert run_cli(["lvm", *common, "--out", str(tmp_path / "x")]) == 1  # kind mismatch
    joints_out = tmp_path / "joints"
    joints_argv = ["evaluator", *common, "--out", str(joints_out), "--steps", "2"]
    assert run_cli([*joints_argv, "--evaluator-joints"]) == 0
    assert load_checkpoint(joints_out / tr.LAST).model.config.joints is True
    lvm_argv = ["lvm", *common, "--out", str(tmp_path / "y"), "--evaluator-joints"]
    assert run_cli(lvm_argv) == 1  # an lvm config: kind mismatch before anything else
    capsys.readouterr()
    with pytest.raises(SystemExit):
        run_cli([*argv, "--steps", "0"])


def test_trained_checkpoint_exports_and_serves(tmp_path, cache_dir):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    from service.runtime.model_store import ModelStore
    from service.training.export import export_model
    from service.types import GenerateRequest
    from tests.fixtures import sphere_cloud

    lvm = tr.train(tiny_config("lvm"), options(tmp_path / "lvm", cache_dir, steps=8))
    evaluator = tr.train(tiny_config("evaluator"), options(tmp_path / "ev", cache_dir, steps=4))
    store = tmp_path / "store"
    manifest = export_model(
        lvm.best, store / "ffhflow-lvm" / "1", evaluator_checkpoint=evaluator.last, verify=True
    )
    assert manifest["training"]["data_id"].startswith("sample_dataset@")
    assert manifest["bps"]["seed"] is not None
    registry = ModelStore(store, max_samples=50)
    registry.load()
    assert registry.ready, registry.models()
    _, pipeline = registry.get(None, None)
    result = pipeline.generate(
        GenerateRequest(points=sphere_cloud(), frame_id="camera", num_samples=20, top_k=3)
    )
    assert 1 <= len(result.grasps) <= 3


def test_learning_rate_schedule_warms_up_then_decays_to_the_floor():
    config = cfg.OptimizerConfig(lr=1e-3, schedule="cosine", warmup_steps=10, min_lr_ratio=0.1)
    rates = [tr.learning_rate_at(step, config, 110) for step in range(111)]
    assert rates[0] == pytest.approx(1e-4) and rates[9] == pytest.approx(1e-3)
    assert all(a <= b for a, b in zip(rates[:10], rates[1:10], strict=False))
    assert all(a >= b for a, b in zip(rates[10:], rates[11:], strict=False))
    assert rates[60] == pytest.approx(0.55e-3) and rates[110] == pytest.approx(1e-4)
    constant = cfg.OptimizerConfig(lr=2e-4)
    assert {tr.learning_rate_at(step, constant, 50) for step in range(50)} == {2e-4}


def test_scheduled_run_logs_the_schedule_and_resumes_on_it(tmp_path, cache_dir):
    base = tiny_config("cnf")
    optimizer = base.optimizer.model_copy(
        update={"schedule": "cosine", "warmup_steps": 4, "grad_clip_norm": 1.0}
    )
    config = base.model_copy(update={"optimizer": optimizer})
    common = dict(val_every=0, ckpt_every=100, log_every=1)
    straight = tr.train(config, options(tmp_path / "a", cache_dir, steps=12, **common))
    tr.train(config, options(tmp_path / "b", cache_dir, steps=5, **common))
    tr.train(config, options(tmp_path / "b", cache_dir, steps=12, **common))
    assert straight.step == 12
    logged = [float(r["lr"]) for r in read_log(tmp_path / "a") if r["split"] == "train"]
    # The lr column is read after the step: step k's row shows the rate used at step k - 1.
    expected = [tr.learning_rate_at(s, optimizer, 12) for s in range(12)]
    assert logged == pytest.approx(expected, rel=1e-5)  # the CSV keeps 6 digits
    want = load_checkpoint(tmp_path / "a" / tr.LAST).model.state_dict()
    have = load_checkpoint(tmp_path / "b" / tr.LAST).model.state_dict()
    assert all(torch.equal(want[name], have[name]) for name in want)


def test_a_non_finite_loss_skips_the_update(tmp_path, cache_dir, monkeypatch):
    config = tiny_config("cnf")
    real = tr.model_losses

    def poisoned(model, dataset, index, *, step, **kwargs):
        losses = real(model, dataset, index, step=step, **kwargs)
        if step == 2:
            losses["loss"] = losses["loss"] * float("nan")
        return losses

    monkeypatch.setattr(tr, "model_losses", poisoned)
    run = tr._Run(config, options(tmp_path, cache_dir, steps=4, val_every=0))
    for step in range(2):
        run.train_step(step)
    # Parameters only: the forward pass still updates batch-norm statistics (buffers).
    before = {k: v.detach().clone() for k, v in run.model.named_parameters()}
    run.train_step(2)
    after = dict(run.model.named_parameters())
    assert run.progress.skipped_steps == 1
    assert all(torch.equal(before[k], after[k]) for k in before)
    run.train_step(3)
    assert run.progress.skipped_steps == 1
    assert all(torch.isfinite(v).all() for v in run.model.state_dict().values())
