import numpy as np
import pytest

from lfio.lightfield import save_npz, view_grid
from recon.data import DataConfig, PatchSampler


def _labelled_grid(tmp_path, R, C):
    """A light field whose view (r, c) has the constant value (10·r + c) / 100 in every colour."""
    lf = np.zeros((R, C, 20, 24, 3), np.float32)
    for r in range(R):
        for c in range(C):
            lf[r, c] = (10 * r + c) / 100
    path = tmp_path / f"grid{R}x{C}.npz"
    save_npz(path, lf)
    return path


def _corner_labels(cfg, n=60):
    sampler = PatchSampler(cfg, seed=1)
    labels = set()
    for _ in range(n):
        p = sampler.patch()
        labels.update(np.round(p[[0, 0, -1, -1], [0, -1, 0, -1], 0, 0, 0] * 100).astype(int).tolist())
    return labels


def test_angular_windows_cover_the_inner_grid_without_the_outer_ring(tmp_path):
    path = _labelled_grid(tmp_path, 9, 9)
    assert view_grid(path) == (9, 9)
    base = dict(train=[str(path)], synthetic_share=0.0, patch=8, gamma_range=(1.0, 1.0))
    central = _corner_labels(DataConfig(**base))
    windows = _corner_labels(DataConfig(**base, angular_windows=True))
    assert central == {22, 26, 62, 66}             # the central 5×5 (rows/cols 2..6) only
    rows, cols = {v // 10 for v in windows}, {v % 10 for v in windows}
    assert rows == {1, 2, 3, 5, 6, 7} and cols == {1, 2, 3, 5, 6, 7}   # every offset of the 7×7 inner grid
    assert not rows & {0, 8} and not cols & {0, 8}                       # never the outer ring


def test_angular_windows_fall_back_to_the_central_views_of_small_grids(tmp_path):
    path = _labelled_grid(tmp_path, 6, 6)   # inner 4×4 is smaller than 5×5
    base = dict(train=[str(path)], synthetic_share=0.0, patch=8, gamma_range=(1.0, 1.0))
    assert _corner_labels(DataConfig(**base, angular_windows=True)) == {0, 4, 40, 44}


def test_natural_synthetic_patches_use_the_texture_bank(tmp_path):
    path = _labelled_grid(tmp_path, 5, 5)
    cfg = DataConfig(train=[str(path)], synthetic_share=1.0, synthetic_textures="natural", patch=16)
    sampler = PatchSampler(cfg, seed=0)
    assert len(sampler.textures) == 1 + 6           # the central view + the bundled photographs
    p = sampler.patch()
    assert p.shape == (5, 5, 16, 16, 3) and 0 <= p.min() and p.max() <= 1


def test_simulate_batch_draws_ccm_and_noise_per_sample():
    import torch

    from optics.sensing import SensingOperator
    from recon.data import simulate_batch

    g = torch.Generator().manual_seed(0)
    lf = torch.rand(16, 5, 5, 16, 16, 3, generator=g) * 0.5 + 0.25
    b = simulate_batch(lf, 2, ["independent", "pinhole"], "RGGB", ["none", "high"], g)
    # independent ψ draws every value afresh; a pinhole mask repeats each mask pixel's value
    distinct = torch.tensor([torch.unique(p).numel() / p.numel() for p in b["psi"]])
    kinds = distinct < 0.1
    assert 0 < int(kinds.sum()) < 16
    clean = SensingOperator(b["psi"]).A(b["lf"])
    noisy = (b["shots"] - clean).abs().amax(dim=(1, 2, 3)) > 1e-4
    assert 0 < int(noisy.sum()) < 16
    with pytest.raises(ValueError):
        simulate_batch(lf[:2], 1, ["independent", "nope"], "RGGB", "none", torch.Generator().manual_seed(1))
