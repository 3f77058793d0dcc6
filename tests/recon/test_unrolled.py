import pytest
import torch

from optics import cfa, modulation
from optics.layout import psi_to_channels
from recon.baselines import HQSTV, HQSTVParams, MinNorm
from recon.unrolled import ModelConfig, UnrolledHQS


def _batch(N=1, B=2, size=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    psi = torch.stack([modulation.independent(N, (5, 5), cfa.bayer((size, size)), g) for _ in range(B)])
    psi = psi_to_channels(psi)
    lf = torch.rand(B, 75, size, size, generator=g)
    shots = torch.einsum("bnchw,bchw->bnhw", psi, lf)
    return shots, psi, lf


@pytest.mark.parametrize("prior", ["conv2d", "separable4d", "multiscale"])
@pytest.mark.parametrize("step", ["closed-form", "gradient"])
def test_shapes_dtypes_and_range(prior, step):
    shots, psi, _ = _batch(N=2, size=11)
    m = UnrolledHQS(ModelConfig(iterations=2, features=8, prior=prior, data_step=step))
    out = m(shots, psi)
    assert out.shape == (2, 75, 11, 11) and out.dtype == torch.float32
    assert out.min() >= 0 and out.max() <= 1


def test_differentiable_end_to_end_including_psi():
    shots, psi, lf = _batch(N=1)
    psi = psi.clone().requires_grad_(True)
    m = UnrolledHQS(ModelConfig(iterations=2, features=8))
    shots = torch.einsum("bnchw,bchw->bnhw", psi, lf)
    loss = (m(shots, psi, clip=False) - lf).abs().mean()
    loss.backward()
    assert psi.grad is not None and psi.grad.abs().sum() > 0
    assert all(p.grad is not None for p in m.parameters())
    assert m.mu.grad.abs().sum() > 0


def test_one_cf_iteration_with_identity_prior_equals_min_norm():
    shots, psi, _ = _batch(N=2)
    m = UnrolledHQS(ModelConfig(iterations=1, features=8, mu_init=1e-2))
    with torch.no_grad():
        m.prox[0].delta.zero_()   # Prox = identity
    assert torch.allclose(m(shots, psi), MinNorm()(shots, psi), atol=1e-6)


def test_mu_is_clamped_to_the_documented_range():
    m = UnrolledHQS(ModelConfig(iterations=3, features=4))
    with torch.no_grad():
        m.mu.copy_(torch.tensor([-5.0, 0.5, 1e4]))
    assert torch.allclose(m.mus(), torch.tensor([1e-2, 0.5, 1e2]))


def test_a_projected_mu_at_the_clamp_still_learns():
    # below the clamp a μ gets no gradient at all; projected onto it, it gets one again
    m = UnrolledHQS(ModelConfig(iterations=3, features=4))
    g = torch.Generator().manual_seed(0)
    psi = psi_to_channels(modulation.independent(1, (5, 5), cfa.bayer((8, 8)), g))[None]
    shots = torch.rand(1, 1, 8, 8, generator=g)
    with torch.no_grad():
        m.mu.copy_(torch.tensor([1e-3, 0.5, 1e3]))
    m(shots, psi).square().sum().backward()
    assert m.mu.grad[0] == 0 and m.mu.grad[2] == 0
    before = m(shots, psi).detach()
    m.project_()
    assert torch.equal(m.mu.detach(), torch.tensor([1e-2, 0.5, 1e2]))
    assert torch.equal(m(shots, psi).detach(), before)            # the function is unchanged
    m.mu.grad = None
    m(shots, psi).square().sum().backward()
    assert m.mu.grad[0] != 0 and m.mu.grad[2] != 0


def test_paper_size_and_flops():
    m = UnrolledHQS(ModelConfig())     # K = 12, F = 128: the paper's 5.6·10⁶ parameters
    assert abs(sum(p.numel() for p in m.parameters()) - 5.6e6) < 0.05e6
    gflop = m.gflop_per_lightfield()
    assert 2200 < gflop < 2400           # ≈ 2.3 TFLOP per 376×541 light field


def test_config_round_trip_and_bad_config():
    c = ModelConfig(iterations=3, features=16, prior="multiscale", data_step="gradient")
    assert ModelConfig.from_json(c.to_json()) == c
    with pytest.raises(ValueError, match="unknown data step"):
        UnrolledHQS(ModelConfig(data_step="newton"))
    with pytest.raises(ValueError, match="unknown prior"):
        UnrolledHQS(ModelConfig(prior="transformer"))


def test_hqs_tv_improves_on_min_norm_for_a_smooth_scene():
    from optics.layout import lf_to_channels
    from scenes import dead_leaves

    lf = lf_to_channels(torch.from_numpy(dead_leaves((24, 24), (5, 5), seed=2)))[None]
    g = torch.Generator().manual_seed(0)
    psi = psi_to_channels(modulation.independent(1, (5, 5), cfa.bayer((24, 24)), g))[None]
    shots = torch.einsum("bnchw,bchw->bnhw", psi, lf)
    err_mn = (MinNorm()(shots, psi) - lf).pow(2).mean()
    err_tv = (HQSTV(HQSTVParams(iterations=10))(shots, psi) - lf).pow(2).mean()
    assert err_tv < 0.5 * err_mn


@pytest.mark.parametrize("N", [1, 3])
@pytest.mark.parametrize("prior", ["conv2d", "multiscale"])
def test_inference_fast_path_equals_the_autograd_path(N, prior):
    """No-grad inference (colour-compact data step in place, in-place prox) = the training graph."""
    I, psi, _ = _batch(N=N, size=16)
    torch.manual_seed(0)
    model = UnrolledHQS(ModelConfig(iterations=3, features=8, prior=prior))
    with torch.no_grad():
        fast = model(I, psi)
    slow = model(I, psi)   # autograd records: dense data step, out-of-place prox
    assert slow.requires_grad
    assert torch.allclose(fast, slow.detach(), atol=1e-5, rtol=0)


@pytest.mark.parametrize("prior", ["conv2d", "multiscale"])
def test_a_widened_model_computes_what_the_narrow_one_did_and_can_learn_the_width(prior):
    from recon.unrolled import copy_grown
    shots, psi, _ = _batch(N=2, size=16)
    torch.manual_seed(0)
    narrow = UnrolledHQS(ModelConfig(iterations=2, prior=prior, features=6, layers=4))
    with torch.no_grad():   # a "trained" model: μ and δ away from their initial values
        narrow.mu.uniform_(0.1, 3)
        for p in narrow.prox:
            p.delta.fill_(0.7)
    wide = UnrolledHQS(ModelConfig(iterations=2, prior=prior, features=10, layers=4))
    before = wide(shots, psi, clip=False)
    copy_grown(narrow, wide)
    out = wide(shots, psi, clip=False)
    assert torch.allclose(out, narrow(shots, psi, clip=False), atol=1e-5)
    assert not torch.allclose(out, before, atol=1e-3)
    # the new channels are computed (random incoming weights) but read by nothing yet: their
    # outgoing weights are zero, and get a gradient from the first step on
    conv = wide.prox[0].residual.convs[1] if prior == "conv2d" else wide.prox[0].residual.mid[0]
    assert conv.weight[6:].abs().sum() > 0 and conv.weight[:6, 6:].abs().sum() == 0
    out.abs().mean().backward()
    assert conv.weight.grad[:6, 6:].abs().sum() > 0


def test_growing_refuses_models_that_differ_in_more_than_width_and_depth():
    from recon.unrolled import copy_grown
    small = UnrolledHQS(ModelConfig(iterations=2, features=6, layers=3))
    with pytest.raises(ValueError, match="layers"):
        copy_grown(small, UnrolledHQS(ModelConfig(iterations=2, features=6, layers=4)))
    with pytest.raises(ValueError, match="fewer iterations"):
        copy_grown(UnrolledHQS(ModelConfig(iterations=3, features=6, layers=3)), small)
    with pytest.raises(ValueError, match="closed-form"):
        copy_grown(UnrolledHQS(ModelConfig(iterations=1, data_step="gradient", features=6, layers=3)),
                   UnrolledHQS(ModelConfig(iterations=2, data_step="gradient", features=6, layers=3)))
    with pytest.raises(ValueError, match="fewer features"):
        copy_grown(UnrolledHQS(ModelConfig(iterations=2, features=8, layers=3)), small)
    with pytest.raises(ValueError, match="separable4d"):
        copy_grown(UnrolledHQS(ModelConfig(iterations=1, prior="separable4d", features=2, layers=2)),
                     UnrolledHQS(ModelConfig(iterations=1, prior="separable4d", features=3, layers=2)))


def test_a_deepened_model_adds_data_steps_at_mu_max_and_can_learn_its_new_priors():
    from optics.sensing import SensingOperator
    from recon.unrolled import MU_MAX, copy_grown
    shots, psi, _ = _batch(N=1, size=16)
    torch.manual_seed(0)
    shallow = UnrolledHQS(ModelConfig(iterations=2, features=6, layers=3))
    with torch.no_grad():
        shallow.mu.uniform_(0.1, 3)
        for p in shallow.prox:
            p.delta.fill_(0.7)
    deep = UnrolledHQS(ModelConfig(iterations=4, features=8, layers=3))   # deeper and wider at once
    copy_grown(shallow, deep)
    with torch.no_grad():
        op = SensingOperator(psi)
        expected = shallow.iterate(op, shots)
        for _ in range(2):          # the extra iterations: a data step at μ = MU_MAX, an identity prox
            expected = op.data_step(expected, shots, MU_MAX)
        out = deep.iterate(op, shots)
    assert torch.allclose(out, expected, atol=1e-5)
    for k in (2, 3):                # the new priors are copies of the last trained one
        assert torch.equal(deep.prox[k].residual.convs[0].weight[:6], shallow.prox[1].residual.convs[0].weight)
    assert float(deep.prox[3].delta.detach()) == 0 and float(deep.mu[3].detach()) == MU_MAX
    # δ of the new iterations gets a gradient at once: their priors can be turned on
    deep(shots, psi, clip=False).abs().mean().backward()
    assert deep.prox[3].delta.grad.abs() > 0


def test_consistency_steps_make_the_output_explain_the_shots():
    shots, psi, _ = _batch(N=3)
    torch.manual_seed(0)
    m = UnrolledHQS(ModelConfig(iterations=2, features=8))
    projected = UnrolledHQS(ModelConfig(iterations=2, features=8, consistency_steps=3))
    projected.load_state_dict(m.state_dict())        # parameter-free: the same weights fit
    with torch.no_grad():
        plain, out = m(shots, psi), projected(shots, psi)
    residual = lambda x: (torch.einsum("bnchw,bchw->bnhw", psi, x) - shots).norm()
    assert out.min() >= 0 and out.max() <= 1
    assert residual(out) < 0.05 * residual(plain)
    # recorded in the model's config; configs from before the setting load without it
    cfg = ModelConfig.from_json(projected.config.to_json())
    assert cfg.consistency_steps == 3
    old = m.config.to_json()
    del old["consistency_steps"]
    assert ModelConfig.from_json(old).consistency_steps == 0


def test_stop_after_gives_the_intermediate_iterate():
    shots, psi, _ = _batch(N=2, size=10)
    torch.manual_seed(0)
    m = UnrolledHQS(ModelConfig(iterations=3, features=8)).eval()
    with torch.no_grad():
        full = m(shots, psi)
        m.stop_after = 2
        two = m(shots, psi)
        # V_2 by hand: a model made of the first two iterations
        m2 = UnrolledHQS(ModelConfig(iterations=2, features=8)).eval()
        m2.prox = torch.nn.ModuleList(list(m.prox)[:2])
        m2.mu = torch.nn.Parameter(m.mu[:2].clone())
        torch.testing.assert_close(two, m2(shots, psi))
    assert not torch.allclose(two, full)
    assert m.receptive_radius < UnrolledHQS(ModelConfig(iterations=3, features=8)).receptive_radius
    assert "stop_after" not in m.state_dict()
    m.stop_after = 4
    with pytest.raises(ValueError, match="stop_after"):
        m(shots, psi)


@pytest.mark.parametrize("name", ["cf-hqs-n1", "cf-hqs-n3-noiseless"])
def test_cpu_inference_runs_the_iterations_in_channels_last_and_matches_nchw(name):
    """A shipped model on the shipped Begonia crop: every prior reads a channels-last light field,
    and the reconstruction equals the NCHW one to 1e-4 (the noiseless model: self-ensemble and
    consistency steps too)."""
    from recon import bench
    from recon.methods import LearnedMethod
    from recon.models import load_model, model_card
    from recon.pipeline import Inputs, run

    _, lf = bench.load_scene("sample", (40, 48))
    shots, psi = bench.simulate_shots(lf, max(model_card(name)["n_shots"]))
    net = load_model(name)
    layouts: list[str] = []

    def record(module, args):
        x = args[0]
        layouts.append("channels-last" if x.is_contiguous(memory_format=torch.channels_last)
                       else "nchw" if x.is_contiguous() else "other")

    hooks = [p.residual.register_forward_pre_hook(record) for p in net.prox]
    out = {}
    try:
        for on in (False, True):
            net.channels_last = on
            layouts.clear()
            out[on] = run(LearnedMethod(net, name), Inputs(shots=shots, psi=psi))
            calls = net.config.iterations * net.config.self_ensemble
            assert layouts == [("channels-last" if on else "nchw")] * calls
    finally:
        for h in hooks:
            h.remove()
    assert net.channels_last and "channels_last" not in net.state_dict()
    assert abs(out[True] - out[False]).max() <= 1e-4
    with torch.no_grad():
        V = net(torch.from_numpy(shots)[None, :, :8, :8],
                psi_to_channels(torch.from_numpy(psi)[..., :8, :8, :])[None])
    assert V.is_contiguous()                                  # handed back in NCHW


def test_training_autograd_and_other_devices_iterate_in_nchw():
    from optics.sensing import SensingOperator
    from recon.adaptive import iterates

    I, psi, _ = _batch(N=2, B=1, size=10)
    torch.manual_seed(0)
    m = UnrolledHQS(ModelConfig(iterations=3, features=8))
    op = SensingOperator(psi)
    train = list(iterates(m, op, I))                          # autograd: the anytime loss's iterates
    assert all(V.requires_grad and V.is_contiguous() for V in train)
    with torch.no_grad():
        fast = list(iterates(m, op, I))
        assert all(V.is_contiguous(memory_format=torch.channels_last) and not V.is_contiguous() for V in fast)
        for a, b in zip(fast, train):
            assert torch.allclose(a, b.detach(), atol=1e-5, rtol=0)
        assert m.memory_format(I.to("meta")) == torch.contiguous_format          # CUDA and others: as before
        m.channels_last = False
        assert m.initial(op, I).is_contiguous()
        for cfg in (ModelConfig(iterations=2, features=8, data_step="gradient"),
                    ModelConfig(iterations=2, features=8, prior="separable4d")):
            assert UnrolledHQS(cfg).memory_format(I) == torch.contiguous_format
