import pytest
import torch

from optics import cfa, modulation
from optics.layout import channels_to_lf, lf_to_channels, psi_to_channels
from optics.sensing import SensingOperator, is_pixel_major, solve_small


def _op(N, shape=(6, 7), dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    psi = modulation.independent(N, (5, 5), cfa.bayer(shape), g).to(dtype)
    return SensingOperator(psi_to_channels(psi)[None]), g


def _dense_solve(op, V, I, mu):
    """Reference: per pixel, solve the 75x75 system (ΨᵀΨ + μI) L = ΨᵀI + μV."""
    P = op.psi[0]
    N, C, H, W = P.shape
    out = torch.empty_like(V)
    for y in range(H):
        for x in range(W):
            A = P[:, :, y, x]
            M = A.T @ A + mu * torch.eye(C, dtype=A.dtype)
            out[0, :, y, x] = torch.linalg.solve(M, A.T @ I[0, :, y, x] + mu * V[0, :, y, x])
    return out


@pytest.mark.parametrize("N", [1, 2, 3])
def test_adjointness(N):
    op, g = _op(N)
    L = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    I = torch.rand(1, N, 6, 7, generator=g, dtype=torch.float64)
    lhs = (op.A(L) * I).sum()
    rhs = (L * op.A_adjoint(I)).sum()
    assert abs(lhs - rhs) <= 1e-12 * abs(lhs)


@pytest.mark.parametrize("N", [1, 2, 3, 4])
def test_closed_form_matches_dense_solve_float64(N):
    op, g = _op(N)
    V = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    I = torch.rand(1, N, 6, 7, generator=g, dtype=torch.float64)
    ref = _dense_solve(op, V, I, 1e-2)
    L = op.data_step(V, I, 1e-2)
    assert ((L - ref).norm() / ref.norm()) < 1e-10


@pytest.mark.parametrize("N", [1, 2, 3])
def test_closed_form_float32_within_1e_4(N):
    op64, g = _op(N)
    V = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    I = torch.rand(1, N, 6, 7, generator=g, dtype=torch.float64)
    ref = _dense_solve(op64, V, I, 1e-2)
    op32 = SensingOperator(op64.psi.float())
    L = op32.data_step(V.float(), I.float(), 1e-2).double()
    assert ((L - ref).norm() / ref.norm()) < 1e-4
    # Eq. 34 as written is the less accurate form in float32 (kept for comparison)
    L34 = op32.data_step_eq34(V.float(), I.float(), 1e-2).double()
    assert ((L34 - ref).norm() / ref.norm()) > ((L - ref).norm() / ref.norm())


@pytest.mark.parametrize("N", [1, 3])
def test_gradient_of_quadratic_vanishes_at_closed_form(N):
    op, g = _op(N)
    V = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    I = torch.rand(1, N, 6, 7, generator=g, dtype=torch.float64)
    L = op.data_step(V, I, 0.3).requires_grad_(True)
    q = op.quadratic(L, V, I, 0.3).sum()
    (grad,) = torch.autograd.grad(q, L)
    assert grad.abs().max() < 1e-10
    # and a perturbation increases Q
    with torch.no_grad():
        assert op.quadratic(L + 1e-3 * torch.randn_like(L), V, I, 0.3) > op.quadratic(L, V, I, 0.3)


def test_blocked_data_step_equals_single_block_and_keeps_gradients():
    op, g = _op(2, shape=(9, 11), dtype=torch.float32)
    V = torch.rand(1, 75, 9, 11, generator=g)
    I = torch.rand(1, 2, 9, 11, generator=g)
    full = op.data_step(V, I, 0.5)
    op.block = 7   # forces many blocks, including a ragged last one
    with torch.no_grad():
        blocked = op.data_step(V, I, 0.5)
    assert torch.allclose(full, blocked, atol=1e-6)
    Vg = V.clone().requires_grad_(True)
    op.data_step(Vg, I, 0.5).sum().backward()
    assert Vg.grad is not None and torch.isfinite(Vg.grad).all()


def test_gradient_step_is_eq30():
    op, g = _op(1)
    L = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    V = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    I = torch.rand(1, 1, 6, 7, generator=g, dtype=torch.float64)
    mu, delta = 0.7, 0.05
    expected = (1 - delta * mu) * L - delta * op.A_adjoint(op.A(L)) + delta * op.A_adjoint(I) + delta * mu * V
    assert torch.allclose(op.gradient_step(L, V, I, mu, delta), expected, atol=1e-12)


def test_solve_small_per_batch_mu():
    G = torch.rand(2, 3, 3, 4, 4, dtype=torch.float64)
    G = G + G.transpose(1, 2)
    r = torch.rand(2, 3, 4, 4, dtype=torch.float64)
    mu = torch.tensor([0.5, 2.0], dtype=torch.float64)
    y = solve_small(G, mu, r)
    for b in range(2):
        M = G[b].permute(2, 3, 0, 1) + mu[b] * torch.eye(3, dtype=torch.float64)
        assert torch.allclose((M @ y[b].permute(1, 2, 0)[..., None])[..., 0], r[b].permute(1, 2, 0))


def test_layout_round_trip():
    lf = torch.rand(2, 5, 5, 4, 6, 3)
    ch = lf_to_channels(lf)
    assert ch.shape == (2, 75, 4, 6)
    # channel index = (u·V + v)·3 + colour
    assert torch.equal(ch[1, (2 * 5 + 3) * 3 + 1], lf[1, 2, 3, :, :, 1])
    assert torch.equal(channels_to_lf(ch, (5, 5)), lf)


def test_operator_rejects_wrong_rank():
    with pytest.raises(ValueError, match="psi must be"):
        SensingOperator(torch.rand(1, 75, 4, 4))


@pytest.mark.parametrize("N", [1, 2, 3, 4])
@pytest.mark.parametrize("pattern", ["RGGB", "periodic"])
def test_colour_compact_inference_equals_the_dense_path(N, pattern):
    g = torch.Generator().manual_seed(N)
    shape = (9, 11)
    if pattern == "RGGB":
        c = cfa.bayer(shape, "GBRG")
    else:   # a 3×3 one-colour-per-pixel tile with unequal transmittances
        tile = 0.8 * torch.nn.functional.one_hot(torch.tensor([[0, 1, 2], [2, 0, 1], [1, 1, 0]]), 3).float()
        c = cfa.periodic(tile, shape)
    psi = psi_to_channels(modulation.independent(N, (5, 5), c, g).double())[None]
    V = torch.rand(1, 75, *shape, generator=g, dtype=torch.float64)
    I = torch.rand(1, N, *shape, generator=g, dtype=torch.float64)
    fast, dense = SensingOperator(psi), SensingOperator(psi, compact=False)
    fast.block = 17                                          # several pixel blocks, a ragged last one
    assert fast.colour_compact() is not None and dense.colour_compact() is None
    with torch.no_grad():
        ref = dense.data_step(V, I, 0.3)
        assert torch.allclose(fast.gram(), dense.gram(), rtol=1e-13, atol=0)
        assert torch.allclose(fast.data_step(V, I, 0.3), ref, rtol=1e-12, atol=1e-13)


def test_mono_sensor_has_no_compact_form_and_still_solves():
    g = torch.Generator().manual_seed(0)
    psi = psi_to_channels(modulation.independent(2, (5, 5), cfa.mono((6, 7)), g).double())[None]
    op = SensingOperator(psi)
    assert op.colour_compact() is None
    V = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    I = torch.rand(1, 2, 6, 7, generator=g, dtype=torch.float64)
    ref = _dense_solve(op, V, I, 1e-2)
    assert ((op.data_step(V, I, 1e-2) - ref).norm() / ref.norm()) < 1e-10


def test_overwrite_reuses_V_only_at_inference():
    op, g = _op(2)
    V = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)
    I = torch.rand(1, 2, 6, 7, generator=g, dtype=torch.float64)
    V0 = V.clone()
    with torch.no_grad():
        L = op.data_step(V, I, 0.5)
        assert torch.equal(V, V0) and L.data_ptr() != V.data_ptr()   # default: V untouched
        L2 = op.data_step(V, I, 0.5, overwrite=True)
        assert L2.data_ptr() == V.data_ptr() and torch.allclose(L2, L, rtol=1e-13, atol=0)
    Vg = V0.clone().requires_grad_(True)
    L3 = op.data_step(Vg, I, 0.5, overwrite=True)                 # autograd: overwrite is ignored
    assert torch.equal(Vg.detach(), V0) and torch.allclose(L3.detach(), L, rtol=1e-12, atol=1e-13)
    L3.sum().backward()
    assert Vg.grad is not None and torch.isfinite(Vg.grad).all()


@pytest.mark.parametrize("N", [1, 3])
def test_projection_onto_the_shots_approaches_every_consistent_light_field(N):
    op, g = _op(N)
    truth = torch.rand(1, 75, 6, 7, generator=g, dtype=torch.float64)      # inside [0, 1]
    I = op.A(truth)
    L = (truth + 0.3 * torch.randn(truth.shape, generator=g, dtype=torch.float64)).clamp(0, 1)
    dist, res = [(L - truth).norm()], [(op.A(L) - I).norm()]
    for _ in range(5):
        L = op.project_onto_shots(L, I, 1, mu=1e-9)
        dist.append((L - truth).norm())
        res.append((op.A(L) - I).norm())
    assert L.min() >= 0 and L.max() <= 1
    # POCS: never farther from a light field in both sets, and the shots explained far better
    assert all(b <= a * (1 + 1e-9) for a, b in zip(dist, dist[1:])), dist
    assert dist[-1] < dist[0] and res[-1] < 0.1 * res[0], res


@pytest.mark.parametrize("N", [1, 2, 3])
@pytest.mark.parametrize("sensor", ["bayer", "mono"])
def test_channels_last_data_step_equals_the_nchw_one_in_place(N, sensor):
    """A light field in channels-last layout is solved on its own memory (pixel-major ψ)."""
    g = torch.Generator().manual_seed(N)
    shape = (9, 11)
    c = cfa.bayer(shape) if sensor == "bayer" else cfa.mono(shape)
    psi = psi_to_channels(modulation.independent(N, (5, 5), c, g).double())[None]
    V = torch.rand(1, 75, *shape, generator=g, dtype=torch.float64)
    I = torch.rand(1, N, *shape, generator=g, dtype=torch.float64)
    op = SensingOperator(psi)
    op.block = 17                                             # several pixel blocks, a ragged last one
    assert (op.colour_compact() is None) == (sensor == "mono")
    Vc = V.contiguous(memory_format=torch.channels_last)
    assert is_pixel_major(Vc) and not is_pixel_major(V)
    with torch.no_grad():
        ref = op.data_step(V, I, 0.3)
        out = op.data_step(Vc, I, 0.3)
        assert torch.equal(Vc, V)                             # V untouched without overwrite
        assert is_pixel_major(out) and torch.allclose(out, ref, rtol=1e-12, atol=1e-13)
        inplace = op.data_step(Vc, I, 0.3, overwrite=True)
        assert inplace.data_ptr() == Vc.data_ptr() and torch.allclose(Vc, ref, rtol=1e-12, atol=1e-13)


def test_a_strided_light_field_is_solved_not_left_unchanged():
    """The NCHW blocks are views of V: a V in another layout is laid out first, not lost."""
    op, g = _op(2)
    V = torch.rand(1, 7, 6, 75, generator=g, dtype=torch.float64).permute(0, 3, 2, 1)   # [1, 75, 6, 7]
    I = torch.rand(1, 2, 6, 7, generator=g, dtype=torch.float64)
    assert not V.is_contiguous() and not is_pixel_major(V)
    with torch.no_grad():
        ref = op.data_step(V.contiguous(), I, 0.5)
        assert torch.allclose(op.data_step(V, I, 0.5, overwrite=True), ref, rtol=1e-13, atol=0)
