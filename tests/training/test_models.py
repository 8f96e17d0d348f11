"""Models: configs and sizes, losses (finite, differentiable), sample(), checkpoints."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from service.geometry.bps import make_basis  # noqa: E402
from service.training import config as cfg  # noqa: E402
from service.training import models as mdl  # noqa: E402
from service.training import representation as rep  # noqa: E402

pytestmark = pytest.mark.train

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "models"
M = 48  # basis points of the tiny models

# Parameter counts of ffhflow-method.md sections 6, 7 and 13 (L, U as full matrices).
EXPECTED_PARAMETERS = {
    "lvm_paper": 51_104_572,
    "lvm_cpu": 17_185_596,
    "lvm_cpu_preview": 17_185_596,  # lvm_cpu with 5k steps: the bundled preview model
    "cnf_paper": 28_365_356,
    "cnf_cpu": 11_743_788,
    "cvae": 13_987_928,
    "evaluator": 10_661_657,
    # The compact CPU sizes of the bundled models (docs/models.md "Sizes"): 128-wide
    # extractor blocks, 4-block flows; each model directory stays well under 50 MB.
    "lvm_compact": 6_260_668,
    "lvm_compact_finetune": 6_260_668,  # lvm_compact's second stage (warm start): same model
    "cnf_compact": 3_935_980,
    "cvae_compact": 3_263_576,
    "evaluator_compact": 2_450_393,
    "evaluator_compact_joints": 2_459_063,  # the same reading the 15 joints too
}

TINY_FLOW = cfg.FlowConfig(num_blocks=2, width=16, num_residual_blocks=1)
TINY_EXTRACTOR = cfg.ExtractorConfig(bps_size=M, hidden=32, inner=16, feature_dim=8)


def tiny_lvm(**overrides) -> mdl.FFHFlowLVM:
    torch.manual_seed(0)
    config = cfg.LVMConfig(
        size="tiny",
        extractor=TINY_EXTRACTOR,
        latent_dim=6,
        prior_flow=TINY_FLOW,
        grasp_flow=TINY_FLOW,
        posterior=cfg.PosteriorConfig(hidden=32, inner=16, out=8),
        **overrides,
    )
    return mdl.FFHFlowLVM(config)


def tiny_cnf() -> mdl.FFHFlowCNF:
    torch.manual_seed(0)
    return mdl.FFHFlowCNF(cfg.CNFConfig(size="tiny", extractor=TINY_EXTRACTOR, flow=TINY_FLOW))


def tiny_cvae() -> mdl.CVAE:
    torch.manual_seed(0)
    return mdl.CVAE(cfg.CVAEConfig(size="tiny", bps_size=M, hidden=32, inner=16))


def tiny_evaluator() -> mdl.Evaluator:
    torch.manual_seed(0)
    return mdl.Evaluator(cfg.EvaluatorConfig(size="tiny", bps_size=M, hidden=32, inner=16))


def batch(n: int = 16, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    bps = 0.05 + 0.15 * torch.rand(n, M, generator=g)
    euler = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([6.0, 3.0, 6.0])
    translations = (torch.rand(n, 3, generator=g) - 0.5) * 0.3
    joints = torch.rand(n, 15, generator=g) * 0.8
    return bps, euler, translations, joints


def vectors(euler, translations, joints, param):
    return rep.vector_from_pose(euler, translations, joints, param)


@pytest.mark.parametrize("name", sorted(EXPECTED_PARAMETERS))
def test_config_files_load_and_have_the_documented_sizes(name):
    config = cfg.load_config(CONFIG_DIR / f"{name}.json")
    assert config.size in ("paper", "cpu", "cpu-preview", "cpu-compact")
    assert mdl.count_parameters(mdl.build_model(config)) == EXPECTED_PARAMETERS[name]


def test_every_config_file_is_covered():
    assert {p.stem for p in CONFIG_DIR.glob("*.json")} == set(EXPECTED_PARAMETERS)


def test_config_rejects_unknown_keys_and_reads_toml(tmp_path):
    with pytest.raises(ValueError):
        cfg.parse_config({"kind": "lvm", "latent_dimension": 3})
    path = tmp_path / "m.toml"
    path.write_text('kind = "cnf"\nsize = "cpu"\n[flow]\nwidth = 64\n')
    loaded = cfg.load_config(path)
    assert isinstance(loaded, cfg.CNFConfig) and loaded.flow.width == 64
    assert cfg.parse_config(cfg.config_to_dict(loaded)) == loaded


def test_kl_weight_schedule():
    schedule = cfg.KLScheduleConfig()
    assert mdl.kl_weight(0, schedule) == pytest.approx(1e-7)
    assert mdl.kl_weight(200_000, schedule) == pytest.approx(0.1)
    assert mdl.kl_weight(10**7, schedule) == pytest.approx(0.1)
    assert mdl.kl_weight(50_000, schedule) == pytest.approx(1e-7 + 0.25 * (0.1 - 1e-7))


def _train(model, loss_fn, steps: int = 4):
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    history = []
    for step in range(steps):
        losses = loss_fn(step)
        assert all(torch.isfinite(v).all() for v in losses.values()), losses
        optimizer.zero_grad()
        losses["loss"].backward()
        optimizer.step()
        history.append(float(losses["loss"].detach()))
    return history


def test_lvm_loss_is_the_flow_elbo_and_trains():
    model = tiny_lvm()
    bps, euler, t, joints = batch()
    vector = vectors(euler, t, joints, model.param)
    losses = model.losses(bps, vector, step=100_000, generator=torch.Generator().manual_seed(0))
    beta = mdl.kl_weight(100_000, model.config.kl_schedule)
    expected = beta * (losses["kl_nll"] - losses["kl_ent"]) + losses["grasp_nll"]
    assert torch.allclose(losses["loss"], expected)
    assert float(losses["beta"]) == pytest.approx(beta)
    history = _train(model, lambda s: model.losses(bps, vector, step=s))
    assert history[-1] < history[0]


def test_lvm_entropy_term_is_the_gaussian_entropy():
    model = tiny_lvm()
    bps, euler, t, joints = batch(8)
    vector = vectors(euler, t, joints, model.param)
    model.eval()  # deterministic: no dropout, BN running statistics
    losses = model.losses(bps, vector, step=0)
    with torch.no_grad():
        _, log_var = model.posterior(model.extractor(bps), vector)
    d = model.config.latent_dim
    entropy = torch.distributions.Normal(torch.zeros(8, d), (0.5 * log_var).exp()).entropy()
    assert float(losses["kl_ent"]) == pytest.approx(float(entropy.sum(1).mean()), rel=1e-5)


def test_lvm_sample_shapes_and_reproducibility():
    model = tiny_lvm()
    bps, euler, t, joints = batch()
    _train(model, lambda s: model.losses(bps, vectors(euler, t, joints, model.param), step=s))
    samples = model.sample(bps[:3], 5, generator=torch.Generator().manual_seed(1))
    assert samples.vector.shape == (3, 5, 22) and samples.flow.shape == (3, 5, 136)
    assert samples.latent.shape == (3, 5, 6)
    assert samples.log_prob_grasp.shape == samples.log_prob_latent.shape == (3, 5)
    for tensor in (samples.vector, samples.log_prob_grasp, samples.log_prob_latent):
        assert torch.isfinite(tensor).all()
    again = model.sample(bps[:3], 5, generator=torch.Generator().manual_seed(1))
    assert torch.equal(again.flow, samples.flow)
    assert model.training  # sample() restores the mode
    euler_s, t_s, joints_s = samples.poses(model.param)
    assert euler_s.shape == (3, 5, 3) and t_s.shape == (3, 5, 3) and joints_s.shape == (3, 5, 15)
    # log p(g | z) of the samples under their latents is what sampling reported.
    model.eval()
    with torch.no_grad():
        density = model.grasp_flow.log_prob(
            samples.flow.reshape(15, -1), samples.latent.reshape(15, -1)
        )
    assert torch.allclose(density, samples.log_prob_grasp.reshape(15), atol=1e-3, rtol=1e-5)


def test_lvm_without_positional_encoding():
    model = tiny_lvm(positional_encoding=False)
    bps, euler, t, joints = batch(8)
    _train(model, lambda s: model.losses(bps, vectors(euler, t, joints, model.param), step=s), 2)
    assert model.sample(bps[:1], 4).flow.shape == (1, 4, 22)


def test_cnf_loss_and_sample():
    model = tiny_cnf()
    bps, euler, t, joints = batch()
    vector = vectors(euler, t, joints, model.param)
    history = _train(model, lambda s: model.losses(bps, vector))
    assert history[-1] < history[0]
    samples = model.sample(bps[:2], 7, generator=torch.Generator().manual_seed(0))
    assert samples.vector.shape == samples.flow.shape == (2, 7, 22)
    assert samples.latent is None and samples.log_prob_grasp.shape == (2, 7)


def test_cvae_loss_and_sample():
    model = tiny_cvae()
    bps, euler, t, joints = batch()
    rotations = rep.euler_sxyz_to_matrix(euler)
    history = _train(model, lambda s: model.losses(bps, rotations, t, joints), steps=6)
    assert history[-1] < history[0]
    samples = model.sample(bps[:2], 4, generator=torch.Generator().manual_seed(0))
    assert samples.rotations.shape == (2, 4, 3, 3) and samples.joints.shape == (2, 4, 15)
    r = samples.rotations.reshape(-1, 3, 3)
    assert torch.allclose(r @ r.transpose(1, 2), torch.eye(3).expand(8, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(r), torch.ones(8), atol=1e-5)


def test_evaluator_loss_predict_and_split_parity():
    model = tiny_evaluator()
    bps, euler, t, _ = batch(32)
    pose = mdl.grasp_features(rep.euler_sxyz_to_matrix(euler), t)
    labels = (torch.arange(32) % 2).float()
    history = _train(model, lambda s: model.losses(bps, pose, labels), steps=6)
    assert history[-1] < history[0]
    probability = model.predict(bps[:1], pose)
    assert probability.shape == (32,) and ((probability > 0) & (probability < 1)).all()
    split = model.split()
    with torch.no_grad():
        model.eval()
        full = model.net(bps[:1].expand(32, -1), pose)
        # one cloud broadcast over the grasps, and one cloud row per grasp
        assert torch.allclose(split(bps[:1], pose), full, atol=1e-5)
        assert torch.allclose(split(bps, pose), model.net(bps, pose), atol=1e-5)


def test_hard_negatives_move_by_exactly_the_offsets():
    config = cfg.HardNegativeConfig()
    euler = torch.zeros(64, 3)
    t = torch.zeros(64, 3)
    moved_euler, moved_t = mdl.hard_negatives(
        euler, t, config, generator=torch.Generator().manual_seed(0)
    )
    assert torch.allclose(moved_euler.abs(), torch.full((64, 3), 0.6))
    assert torch.allclose(moved_t.abs(), torch.full((64, 3), 0.03))
    assert (moved_t > 0).any() and (moved_t < 0).any()


@pytest.mark.parametrize("factory", [tiny_lvm, tiny_cnf, tiny_cvae, tiny_evaluator])
def test_checkpoint_round_trip(factory, tmp_path):
    model = factory()
    bps = batch(8)[0]
    model.train()
    with torch.no_grad():  # one train-mode pass: BN statistics and ActNorm initialisation
        if isinstance(model, mdl.Evaluator):
            model.net(bps, torch.randn(8, 12))
        elif isinstance(model, mdl.CVAE):
            model.decoder(torch.randn(8, 5), bps)
        else:
            model.losses(bps, torch.rand(8, 22), step=0)
    basis = make_basis(M, seed=3)
    path = mdl.save_checkpoint(
        tmp_path / "m.pt", model, basis=basis, step=7, metadata={"data_id": "x"}
    )
    loaded = mdl.load_checkpoint(path)
    assert type(loaded.model) is type(model) and loaded.model.config == model.config
    assert loaded.step == 7 and loaded.metadata == {"data_id": "x"}
    np.testing.assert_array_equal(loaded.basis, basis)
    model.eval()
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.model.state_dict()[key], value), key


def test_checkpoint_rejects_a_wrong_basis_and_foreign_files(tmp_path):
    with pytest.raises(ValueError, match="basis"):
        mdl.save_checkpoint(tmp_path / "m.pt", tiny_cnf(), basis=make_basis(M + 1))
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="checkpoint"):
        mdl.load_checkpoint(tmp_path / "other.pt")


def test_log_2pi_constant():
    assert mdl.LOG_2PI == pytest.approx(math.log(2 * math.pi))
