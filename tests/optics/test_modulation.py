import numpy as np
import pytest
import torch

from optics import cfa, modulation
from optics.modulation import MaskGeometry, throughput_1d

VIEWS = (5, 5)


def test_independent_is_uniform_times_cfa():
    g = torch.Generator().manual_seed(1)
    c = cfa.bayer((16, 16))
    psi = modulation.independent(2, VIEWS, c, g)
    assert psi.shape == (2, 5, 5, 16, 16, 3)
    # zero where the CFA blocks, U(0,1) where it passes
    assert torch.all((psi * (1 - c)) == 0)
    vals = psi[(c > 0).expand_as(psi)]
    assert 0.45 < vals.mean() < 0.55 and vals.min() >= 0 and vals.max() <= 1


def test_coded_aperture_is_one_value_per_view_and_shot():
    psi = modulation.coded_aperture(3, VIEWS, cfa.mono((4, 6)), torch.Generator().manual_seed(0))
    flat = psi.reshape(3, 5, 5, -1)
    assert torch.all(flat == flat[..., :1])


@pytest.mark.parametrize("shift", [(1.0, 2.0), (3.0, -2.0)])
def test_pinhole_slices_are_exact_translations_of_the_mask(shift):
    H, W = 10, 12
    geom = MaskGeometry(view_shift=shift, offsets=[(0.0, 0.0), (2.0, 1.0)])
    mask = modulation.random_mask(geom.mask_shape(VIEWS, (H, W)), torch.Generator().manual_seed(3))
    psi = modulation.pinhole(mask, VIEWS, cfa.mono((H, W)), geom)
    oy, ox = geom.resolved_origin(VIEWS)
    for n, (dy, dx) in enumerate(geom.offsets):
        for u in range(5):
            for v in range(5):
                y0 = int(oy + shift[0] * (u - 2) + dy)
                x0 = int(ox + shift[1] * (v - 2) + dx)
                assert torch.equal(psi[n, u, v], mask[y0:y0 + H, x0:x0 + W])


def test_pinhole_fractional_shift_interpolates_linearly():
    geom = MaskGeometry(view_shift=(0.0, 0.0), offsets=[(0.0, 0.25)], origin=(0.0, 0.0))
    mask = modulation.random_mask((6, 8), torch.Generator().manual_seed(0))
    psi = modulation.pinhole(mask, (1, 1), cfa.mono((5, 6)), geom)
    expected = 0.75 * mask[:5, :6] + 0.25 * mask[:5, 1:7]
    assert torch.allclose(psi[0, 0, 0], expected, atol=1e-6)


@pytest.mark.parametrize("shift,pitch,offset", [(8.0, 1.0, 0.0), (2.5, 1.0, 0.3), (1.7, 0.8, 0.6)])
def test_interpolated_throughput_sums_to_pixel_area_times_views(shift, pitch, offset):
    J, n = 5, 9
    origin = abs(shift) * J / 2 + 2
    beta = throughput_1d(J, n, int(origin * 2 + pitch * n + 4), shift, pitch, origin, offset)
    # Σ over views and mask pixels = pixel length (1) × aperture length in view cells (J)
    assert np.allclose(beta.sum((0, 2)), J, atol=1e-12)
    # each view's interpolation weight integrates to one cell
    assert np.allclose(beta.sum(2), 1.0, atol=1e-12)
    assert (beta >= -1e-15).all()


def test_interpolated_2d_uniform_mask_and_sparsity():
    H, W = 8, 9
    geom = MaskGeometry(view_shift=(2.0, 3.0), offsets=[(0.0, 0.0), (1.5, 0.5)])
    shape = geom.mask_shape(VIEWS, (H, W))
    ones = torch.ones(*shape, 3)
    psi = modulation.interpolated(ones, VIEWS, cfa.mono((H, W)), geom)
    # a uniform mask of transmittance 1: each view passes one cell, Σ over views = U·V
    assert torch.allclose(psi, torch.ones_like(psi), atol=1e-5)
    mats = modulation.throughput_matrices(VIEWS, (H, W), shape, geom, interpolated=True)
    By = mats[0][0][0]
    assert By.is_sparse and By._nnz() < 0.5 * H * shape[0]


def test_interpolated_at_gamma_zero_every_view_sees_the_same_mask():
    H, W = 7, 8
    geom = MaskGeometry(view_shift=(0.0, 0.0), offsets=[(0.3, 0.6)])
    mask = modulation.random_mask(geom.mask_shape(VIEWS, (H, W)), torch.Generator().manual_seed(5))
    psi = modulation.interpolated(mask, VIEWS, cfa.bayer((H, W)), geom)
    assert torch.allclose(psi, psi[:, 2:3, 2:3].expand_as(psi), atol=1e-6)
    # and it is the mask box-filtered at the offset (linear interpolation between mask pixels)
    oy, ox = geom.resolved_origin(VIEWS)
    y0, x0 = int(oy), int(ox)
    m = mask[y0:y0 + H + 1, x0:x0 + W + 1]
    ref = (0.7 * 0.4 * m[:H, :W] + 0.3 * 0.4 * m[1:, :W] + 0.7 * 0.6 * m[:H, 1:] + 0.3 * 0.6 * m[1:, 1:])
    assert torch.allclose(psi[0, 0, 0], ref * cfa.bayer((H, W)), atol=1e-5)


def test_interpolated_is_smoother_than_pinhole_but_close():
    """Without pinholes each view integrates over its cell: ψ̃ is a blurred ψ_pinhole."""
    H, W = 12, 12
    geom = MaskGeometry(view_shift=(4.0, 4.0))
    mask = modulation.random_mask(geom.mask_shape(VIEWS, (H, W)), torch.Generator().manual_seed(2))
    p = modulation.pinhole(mask, VIEWS, cfa.mono((H, W)), geom)
    q = modulation.interpolated(mask, VIEWS, cfa.mono((H, W)), geom)
    assert q.std() < p.std()
    assert torch.allclose(q.mean(), p.mean(), atol=0.02)


def test_mask_too_small_is_refused():
    geom = MaskGeometry(view_shift=(8.0, 8.0))
    with pytest.raises(ValueError, match="too small"):
        modulation.pinhole(torch.rand(10, 10, 3), VIEWS, cfa.mono((8, 8)), geom)


def test_sample_all_models_and_unknown_model():
    c = cfa.bayer((8, 8))
    g = torch.Generator().manual_seed(0)
    for m in modulation.CCM_MODELS:
        psi, params = modulation.sample(m, 2, VIEWS, c, g)
        assert psi.shape == (2, 5, 5, 8, 8, 3) and params["model"] == m
        assert torch.all(psi >= 0) and torch.all(psi * (1 - c) == 0)
    with pytest.raises(ValueError, match="unknown CCM model"):
        modulation.sample("holographic", 1, VIEWS, c, g)


def test_geometry_json_round_trip():
    g = MaskGeometry(view_shift=(8.0, 7.5), pitch=(1.0, 0.9), offsets=[(0, 0), (3, 3)], origin=(40.0, 41.0))
    assert MaskGeometry.from_json(g.to_json()) == MaskGeometry(
        view_shift=(8.0, 7.5), pitch=(1.0, 0.9), offsets=[(0, 0), (3, 3)], origin=(40.0, 41.0))
