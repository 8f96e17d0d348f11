"""Contract over every flow configuration: invertibility, log-dets, shapes, folding, save/load.

Cases: small hand-picked flows (even and odd dimension, both bases, no residual blocks, the
22-d and 136-d grasp spaces) plus every flow of every config in ``configs/models``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from service.training.config import CNFConfig, FlowConfig, LVMConfig, load_config  # noqa: E402
from service.training.flows import (  # noqa: E402
    ActNorm,
    AffineCoupling,
    ConditionalDiagonalGaussian,
    ConditionalGlow,
    FixedLinear,
    LULinear,
    StandardNormal,
)

pytestmark = pytest.mark.train

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "models"


def _config_cases() -> list[tuple[str, int, int, FlowConfig, str]]:
    cases = []
    for path in sorted(CONFIG_DIR.glob("*.json")):
        config = load_config(path)
        if isinstance(config, LVMConfig):
            pe = 136 if config.positional_encoding else 22
            feature = config.extractor.feature_dim
            cases.append(
                (f"{path.stem}-prior", config.latent_dim, feature, config.prior_flow, "standard")
            )
            cases.append(
                (f"{path.stem}-grasp", pe, config.latent_dim, config.grasp_flow, "conditional")
            )
        elif isinstance(config, CNFConfig):
            d = 136 if config.positional_encoding else 22
            cases.append(
                (f"{path.stem}-flow", d, config.extractor.feature_dim, config.flow, "conditional")
            )
    return cases


SMALL_CASES = [
    ("even-standard", 4, 3, FlowConfig(num_blocks=2, width=8, num_residual_blocks=1), "standard"),
    (
        "odd-conditional",
        5,
        3,
        FlowConfig(num_blocks=3, width=8, num_residual_blocks=2),
        "conditional",
    ),
    ("no-resblocks", 6, 2, FlowConfig(num_blocks=2, width=8, num_residual_blocks=0), "standard"),
    ("grasp22", 22, 8, FlowConfig(num_blocks=3, width=16, num_residual_blocks=2), "conditional"),
    ("pe136", 136, 6, FlowConfig(num_blocks=2, width=16, num_residual_blocks=1), "conditional"),
]
CONFIG_CASES = _config_cases()
ALL_CASES = SMALL_CASES + CONFIG_CASES
TINY_CASES = SMALL_CASES[:3]


def _ids(cases):
    return [case[0] for case in cases]


def make_flow(case, *, dtype=torch.float32, batch: int = 16, seed: int = 0):
    """A flow with perturbed weights (so no coupling is trivial) and initialised ActNorms."""
    _, dim, context_dim, config, base = case
    torch.manual_seed(seed)
    flow = ConditionalGlow(dim, context_dim, config, base=base).to(dtype)
    with torch.no_grad():
        for name, parameter in flow.named_parameters():
            if "lower" in name or "upper" in name:
                continue  # keep the mixing well conditioned
            fan_in = parameter.shape[1] if parameter.dim() == 2 else 16
            parameter.add_(0.3 / fan_in**0.5 * torch.randn_like(parameter))
    x, context = data(dim, context_dim, batch, dtype=dtype, seed=seed + 1)
    flow.train()
    flow(x, context)  # ActNorm data initialisation
    return flow.eval()


def data(dim, context_dim, batch, *, dtype=torch.float32, seed=1):
    generator = torch.Generator().manual_seed(seed)
    x = 0.5 + 0.3 * torch.randn(batch, dim, generator=generator)
    context = torch.randn(batch, context_dim, generator=generator)
    return x.to(dtype), context.to(dtype)


@pytest.fixture(scope="module", params=ALL_CASES, ids=_ids(ALL_CASES))
def case_and_flow(request):
    return request.param, make_flow(request.param)


def test_there_is_a_case_per_config_flow():
    # lvm_{cpu,cpu_preview,paper,compact,compact_finetune} x 2 flows + cnf_{cpu,paper,compact}
    assert len(CONFIG_CASES) == 13


def test_invertibility(case_and_flow):
    case, flow = case_and_flow
    x, context = data(case[1], case[2], 8, seed=7)
    with torch.no_grad():
        u, log_det = flow(x, context)
        x_back, log_det_inverse = flow.inverse(u, context)
    # float32 through every block and back: 1.3e-5 on one Xeon (lvm_paper's grasp flow),
    # under 1e-5 on another; an inverse that is wrong is off by orders of magnitude more
    assert torch.allclose(x_back, x, atol=5e-5), (x_back - x).abs().max()
    assert torch.allclose(log_det + log_det_inverse, torch.zeros(8), atol=1e-3)


def test_shapes_and_finite_log_probs(case_and_flow):
    case, flow = case_and_flow
    _, dim, context_dim, _, _ = case
    x, context = data(dim, context_dim, 5, seed=8)
    with torch.no_grad():
        log_prob = flow.log_prob(x, context)
        samples, sample_log_prob = flow.sample(context, generator=torch.Generator().manual_seed(0))
    assert log_prob.shape == (5,) and torch.isfinite(log_prob).all()
    assert samples.shape == (5, dim) and sample_log_prob.shape == (5,)
    assert torch.isfinite(samples).all() and torch.isfinite(sample_log_prob).all()


def test_sample_log_prob_is_the_density_of_the_sample(case_and_flow):
    case, flow = case_and_flow
    context = data(case[1], case[2], 6, seed=9)[1]
    noise = torch.randn(6, case[1], generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        samples, log_prob = flow.sample_from_noise(noise, context)
        density = flow.log_prob(samples, context)
    assert torch.allclose(density, log_prob, atol=1e-3, rtol=1e-5)


def test_folded_flow_matches(case_and_flow):
    case, flow = case_and_flow
    folded = flow.folded()
    assert not any(isinstance(m, LULinear) for m in folded.modules())
    assert any(isinstance(m, FixedLinear) for m in folded.modules())
    x, context = data(case[1], case[2], 4, seed=10)
    noise = torch.randn(4, case[1], generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        for a, b in zip(flow(x, context), folded(x, context), strict=True):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-5)
        for a, b in zip(
            flow.sample_from_noise(noise, context),
            folded.sample_from_noise(noise, context),
            strict=True,
        ):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-5)


def test_save_load(case_and_flow, tmp_path):
    case, flow = case_and_flow
    path = tmp_path / "flow.pt"
    torch.save(flow.state_dict(), path)
    _, dim, context_dim, config, base = case
    fresh = ConditionalGlow(dim, context_dim, config, base=base)
    fresh.load_state_dict(torch.load(path, weights_only=True))
    fresh.eval()
    assert all(bool(m.initialized) for m in fresh.modules() if isinstance(m, ActNorm))
    x, context = data(dim, context_dim, 3, seed=11)
    with torch.no_grad():
        assert torch.equal(fresh.log_prob(x, context), flow.log_prob(x, context))


@pytest.mark.parametrize("case", TINY_CASES, ids=_ids(TINY_CASES))
def test_log_det_matches_brute_force_jacobian(case):
    flow = make_flow(case, dtype=torch.float64)
    _, dim, context_dim, _, _ = case
    x, context = data(dim, context_dim, 4, dtype=torch.float64, seed=12)
    with torch.no_grad():
        _, log_det = flow(x, context)
        samples, log_det_inverse = flow.inverse(x, context)
    for i in range(4):
        ctx = context[i : i + 1]
        forward = torch.autograd.functional.jacobian(
            lambda v, ctx=ctx: flow(v[None], ctx)[0][0], x[i]
        )
        inverse = torch.autograd.functional.jacobian(
            lambda v, ctx=ctx: flow.inverse(v[None], ctx)[0][0], x[i]
        )
        assert torch.allclose(torch.linalg.slogdet(forward)[1], log_det[i], atol=1e-8)
        assert torch.allclose(torch.linalg.slogdet(inverse)[1], log_det_inverse[i], atol=1e-8)
    assert samples.shape == x.shape


def _layers(dim: int, context_dim: int):
    coupling = AffineCoupling(dim, context_dim, width=8, num_blocks=1, scale_offset=2.0)
    actnorm = ActNorm(dim)
    lu = LULinear(dim, seed=3)
    with torch.no_grad():
        for parameter in coupling.parameters():
            parameter.add_(0.1 * torch.randn_like(parameter))
        actnorm.log_scale.normal_(0, 0.3)
        actnorm.shift.normal_(0, 0.3)
        lu.log_abs_diag.normal_(0, 0.2)
    return {"coupling": coupling, "actnorm": actnorm, "lu": lu, "fixed": lu.folded()}


@pytest.mark.parametrize("dim", [3, 4])
@pytest.mark.parametrize("name", ["coupling", "actnorm", "lu", "fixed"])
def test_each_layer_inverts_with_exact_log_det(name, dim):
    torch.manual_seed(0)
    layer = _layers(dim, 2)[name].double().eval()
    x = torch.randn(5, dim, dtype=torch.float64)
    context = torch.randn(5, 2, dtype=torch.float64)
    with torch.no_grad():
        u, log_det = layer(x, context)
        x_back, log_det_inverse = layer.inverse(u, context)
    assert torch.allclose(x_back, x, atol=1e-6)
    assert torch.allclose(log_det, -log_det_inverse, atol=1e-8)
    jac = torch.autograd.functional.jacobian(lambda v: layer(v[None], context[:1])[0][0], x[0])
    assert torch.allclose(torch.linalg.slogdet(jac)[1], log_det[0], atol=1e-6)


def test_actnorm_initialises_from_the_first_training_batch():
    layer = ActNorm(3)
    x = torch.randn(256, 3) * torch.tensor([0.1, 2.0, 5.0]) + torch.tensor([1.0, -2.0, 0.5])
    layer.eval()
    assert torch.equal(layer(x)[0], x)  # eval mode never initialises
    layer.train()
    u, _ = layer(x)
    assert bool(layer.initialized)
    assert torch.allclose(u.mean(0), torch.zeros(3), atol=1e-5)
    assert torch.allclose(u.std(0, unbiased=False), torch.ones(3), atol=1e-4)
    before = layer.log_scale.detach().clone()
    layer(x * 3)
    assert torch.equal(layer.log_scale.detach(), before)  # only the first batch


def test_lu_mixing_starts_orthogonal_and_differs_per_block():
    flow = ConditionalGlow(
        6, 2, FlowConfig(num_blocks=3, width=4, num_residual_blocks=0), base="standard"
    )
    weights = [m.weight().detach() for m in flow.modules() if isinstance(m, LULinear)]
    for w in weights:
        assert torch.allclose(w @ w.T, torch.eye(6), atol=1e-5)
    assert not torch.allclose(weights[0], weights[1])
    again = LULinear(6, seed=0).weight().detach()
    assert torch.equal(again, weights[0])  # reproducible from the seed


def test_folding_an_untrained_flow_raises():
    flow = ConditionalGlow(
        4, 2, FlowConfig(num_blocks=1, width=4, num_residual_blocks=0), base="standard"
    )
    with pytest.raises(ValueError, match="ActNorm"):
        flow.folded()


def test_bases_match_torch_distributions():
    u = torch.randn(7, 5, dtype=torch.float64)
    context = torch.randn(7, 3, dtype=torch.float64)
    standard = StandardNormal(5)
    normal = torch.distributions.Normal(torch.zeros(5, dtype=torch.float64), 1.0)
    assert torch.allclose(standard.log_prob(u), normal.log_prob(u).sum(1))
    base = ConditionalDiagonalGaussian(5, 3).double()
    with torch.no_grad():
        base.linear.weight.normal_(0, 0.3)
        base.linear.bias.normal_(0, 0.3)
        out = base.linear(context)
        conditional = torch.distributions.Normal(out[:, :5], out[:, 5:].exp())
        assert torch.allclose(base.log_prob(u, context), conditional.log_prob(u).sum(1))
        sample, log_prob = base.from_noise(u, context)
        assert torch.allclose(sample, out[:, :5] + out[:, 5:].exp() * u)
        assert torch.allclose(log_prob, conditional.log_prob(sample).sum(1))


def test_parameter_counts_of_the_paper_flows():
    # ffhflow-method.md section 13 (L and U counted as full matrices): 20.5 M and 20.6 M.
    lvm = LVMConfig()
    prior = ConditionalGlow(128, 128, lvm.prior_flow, base="standard")
    grasp = ConditionalGlow(136, 128, lvm.grasp_flow, base="conditional")
    assert sum(p.numel() for p in prior.parameters()) == 20_504_576
    assert sum(p.numel() for p in grasp.parameters()) == 20_622_864
