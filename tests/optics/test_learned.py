import math

import pytest
import torch

from optics import cfa as cfa_mod, modulation
from optics.layout import lf_to_channels, psi_to_channels
from optics.learned import LearnedCFA, LearnedOptics, MaskDistribution, kozachenko_leonenko_entropy
from optics.sensing import SensingOperator

VIEWS = (3, 3)


def test_cfa_has_48_parameters_uniform_init_and_bayer_layout():
    c = LearnedCFA(seed=3)
    assert sum(p.numel() for p in c.parameters()) == 48
    assert 0 <= float(c.tile.detach().min()) and float(c.tile.detach().max()) <= 1
    assert not torch.equal(c.tile, LearnedCFA(seed=4).tile)
    assert torch.equal(c.tile, LearnedCFA(seed=3).tile)
    arr = c((10, 7))
    assert arr.shape == cfa_mod.bayer((10, 7)).shape
    assert torch.equal(arr[4:8, 4:7], c.tile[:, :3])   # periodic with period 4


def test_cfa_projection_keeps_transmittances_in_unit_interval():
    c = LearnedCFA(seed=0)
    with torch.no_grad():
        c.tile.add_(torch.linspace(-2, 2, 48).reshape(4, 4, 3))
    c.project_()
    assert float(c.tile.detach().min()) == 0.0 and float(c.tile.detach().max()) == 1.0


def test_mask_distribution_has_the_papers_1443_parameters_and_samples_in_0_1():
    m = MaskDistribution()
    assert sum(p.numel() for p in m.parameters()) == 1443
    s = m((50, 4), torch.Generator().manual_seed(0)).detach()
    assert s.shape == (50, 4, 3) and float(s.min()) > 0 and float(s.max()) < 1
    # each draw is a fresh sample of the distribution
    assert not torch.equal(s, m((50, 4), torch.Generator().manual_seed(1)))


def test_fit_uniform_turns_the_mlp_into_a_uniform_law():
    m = MaskDistribution(seed=0)
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        assert float(m((500,), g).std()) < 0.05          # random init: no contrast
    m.fit_uniform_(steps=150, n=256)
    with torch.no_grad():
        x = m((2000,), g)
    assert abs(float(x.mean()) - 0.5) < 0.06 and bool((x.std(0) > 0.22).all())
    assert abs(float(kozachenko_leonenko_entropy(x))) < 0.5


def test_kl_entropy_of_uniform_and_gaussian_matches_closed_form():
    g = torch.Generator().manual_seed(0)
    u = torch.rand(2000, 3, generator=g, dtype=torch.float64)
    assert abs(float(kozachenko_leonenko_entropy(u)) - 0.0) < 0.25        # log(volume of [0, 1]^3)
    sigma = 0.5
    x = sigma * torch.randn(2000, 3, generator=g, dtype=torch.float64)
    h = 1.5 * math.log(2 * math.pi * math.e * sigma ** 2)
    assert abs(float(kozachenko_leonenko_entropy(x)) - h) < 0.15
    # on a random subsample, and it tells a narrow distribution from a wide one
    narrow = kozachenko_leonenko_entropy(0.1 * u, subsample=500, generator=g)
    assert abs(float(narrow) - 3 * math.log(0.1)) < 0.3


@pytest.mark.parametrize("ccm", ["independent", "pinhole", "interpolated"])
def test_learned_psi_works_with_every_builder(ccm):
    opt = LearnedOptics(ccm, seed=2)
    g = torch.Generator().manual_seed(0)
    psi = opt.psi(2, VIEWS, (8, 8), g)
    assert psi.shape == (2, 3, 3, 8, 8, 3)
    assert float(psi.detach().min()) >= 0 and float(psi.detach().max()) <= 1 + 1e-5
    if ccm != "independent":
        # the same as the existing builder given that mask and CFA
        mask = opt.draw_mask(opt.mask_shape(2, VIEWS, (8, 8)), torch.Generator().manual_seed(5))
        ref = modulation.separable(mask, VIEWS, opt.cfa((8, 8)), opt.geometry(2), ccm == "interpolated")
        assert torch.allclose(opt.psi(2, VIEWS, (8, 8), mask=mask), ref)


def _loss(opt: LearnedOptics, lf: torch.Tensor) -> torch.Tensor:
    psi = opt.psi(1, VIEWS, (4, 4), torch.Generator().manual_seed(7))
    shots = SensingOperator(psi_to_channels(psi)[None]).A(lf)
    return (shots ** 2).sum() - 0.1 * opt.entropy(64, torch.Generator().manual_seed(8))


@pytest.mark.parametrize("ccm", ["interpolated", "pinhole"])
def test_gradients_reach_cfa_and_mlp_and_match_finite_differences(ccm):
    opt = LearnedOptics(ccm, seed=1, noise_dim=2, hidden=4).double()
    lf = lf_to_channels(torch.rand(3, 3, 4, 4, 3, generator=torch.Generator().manual_seed(9),
                                   dtype=torch.float64))[None]
    loss = _loss(opt, lf)
    loss.backward()
    params = [("cfa", opt.cfa.tile, (1, 2, 0)), ("mlp", opt.mask.net[0].weight, (1, 0)),
              ("mlp-out", opt.mask.net[4].bias, (2,))]
    for name, p, idx in params:
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, name
        h = 1e-6
        with torch.no_grad():
            p[idx] += h
            up = float(_loss(opt, lf))
            p[idx] -= 2 * h
            down = float(_loss(opt, lf))
            p[idx] += h
        fd = (up - down) / (2 * h)
        assert abs(fd - float(p.grad[idx])) < 1e-5 * max(1.0, abs(fd)), (name, fd, float(p.grad[idx]))


def test_json_round_trip_rebuilds_the_same_shapes():
    opt = LearnedOptics("pinhole", period=4, seed=5, view_shift=(6.0, 6.0))
    back = LearnedOptics.from_json(opt.to_json())
    back.load_state_dict(opt.state_dict())
    mask = opt.draw_mask((20, 20), torch.Generator().manual_seed(0))
    assert torch.equal(back.draw_mask((20, 20), torch.Generator().manual_seed(0)), mask)
    assert back.to_json() == opt.to_json()


def test_optics_seen_through_another_ccm_keep_their_cfa_and_distribution():
    opt = LearnedOptics("interpolated", seed=5, view_shift=(6.0, 6.0))
    assert opt.seen_through("interpolated") is opt
    pin = opt.seen_through("pinhole")
    assert pin.ccm == "pinhole" and pin.view_shift == opt.view_shift and opt.ccm == "interpolated"
    assert torch.equal(pin.cfa.tile, opt.cfa.tile) and pin.cfa.tile is not opt.cfa.tile
    shape = opt.mask_shape(2, VIEWS, (8, 8))
    mask = opt.draw_mask(shape, torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert torch.equal(pin.draw_mask(shape, torch.Generator().manual_seed(0)), mask)
        # the same mask through the other model: pinhole ψ, not the interpolated one
        want = modulation.separable(mask, VIEWS, opt.cfa((8, 8)), opt.geometry(2), interpolated=False)
        assert torch.equal(pin.psi(2, VIEWS, (8, 8), mask=mask), want)
        assert not torch.equal(opt.psi(2, VIEWS, (8, 8), mask=mask), want)


def test_transmittance_of_bayer_like_tile_and_uniform_mask():
    opt = LearnedOptics("independent")
    with torch.no_grad():
        opt.cfa.tile.copy_(cfa_mod.bayer((4, 4)))
    t = opt.transmittance()
    assert abs(t["cfa"] - 1 / 3) < 1e-6 and 0 < t["mask"] < 1
    assert abs(t["device"] - t["mask"] / 3) < 0.05


@pytest.mark.parametrize("ccm", ["independent", "interpolated"])
def test_psi_sum_is_the_mean_throughput_of_a_draw(ccm):
    """psi_sum: the expected Σ_{u,v,c} ψ per pixel and shot (the scale training sees ψ at)."""
    opt = LearnedOptics(ccm, seed=3)
    opt.mask.fit_uniform_(30, seed=3)
    psi = opt.psi(2, (3, 3), (32, 32), torch.Generator().manual_seed(1)).detach()
    drawn = float(psi.sum(dim=(1, 2, 5)).mean())
    assert abs(opt.psi_sum((3, 3)) / drawn - 1) < 0.03, (opt.psi_sum((3, 3)), drawn)
    with torch.no_grad():
        opt.cfa.tile.copy_(cfa_mod.bayer((4, 4)))
    # Bayer: one colour per pixel, so U·V·E[m] averaged over the colours' shares (1/4, 1/2, 1/4)
    m = opt.mask((1 << 16,), torch.Generator().manual_seed(0)).detach().mean(0)
    assert opt.psi_sum((3, 3)) == pytest.approx(9 * float(m[0] / 4 + m[1] / 2 + m[2] / 4), rel=1e-5)
