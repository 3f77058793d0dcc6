"""Quality metrics for light fields ``[U, V, H, W, 3]`` with values in [0, 1].

* PSNR: global MSE over all views and RGB (the paper's and the authors' code's convention).
* PSNR with a border crop (pixels removed on every side of every view).
* per-view PSNR map ``[U, V]``.
* SSIM: mean SSIM over views (scikit-image, RGB, data range 1).
* EPI-SSIM: SSIM on luma over all horizontal EPIs (v, x for fixed u, y) and vertical EPIs
  (u, y for fixed v, x), with a 3×3 Gaussian window (σ = 0.5) small enough for 5 views;
  defined in docs/metrics.md.
"""
from __future__ import annotations

import numpy as np


def _check(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {list(a.shape)} vs {list(b.shape)}")


def psnr(recon: np.ndarray, truth: np.ndarray, crop: int = 0) -> float:
    _check(recon, truth)
    if crop:
        recon = recon[:, :, crop:-crop, crop:-crop]
        truth = truth[:, :, crop:-crop, crop:-crop]
    mse = float(np.mean((recon.astype(np.float64) - truth.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def per_view_psnr(recon: np.ndarray, truth: np.ndarray) -> np.ndarray:
    _check(recon, truth)
    mse = np.mean((recon.astype(np.float64) - truth.astype(np.float64)) ** 2, axis=(2, 3, 4))
    with np.errstate(divide="ignore"):
        return 10 * np.log10(1.0 / mse)


def ssim(recon: np.ndarray, truth: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    _check(recon, truth)
    U, V = recon.shape[:2]
    vals = [structural_similarity(recon[u, v], truth[u, v], channel_axis=-1, data_range=1.0)
            for u in range(U) for v in range(V)]
    return float(np.mean(vals))


def luma(lf: np.ndarray) -> np.ndarray:
    return lf[..., 0] * 0.299 + lf[..., 1] * 0.587 + lf[..., 2] * 0.114


def epi_ssim(recon: np.ndarray, truth: np.ndarray) -> float:
    """Mean SSIM of luma EPIs: horizontal ``[V, W]`` slices and vertical ``[U, H]`` slices."""
    from skimage.metrics import structural_similarity

    _check(recon, truth)
    a, b = luma(recon.astype(np.float64)), luma(truth.astype(np.float64))   # [U, V, H, W]
    kw = dict(data_range=1.0, gaussian_weights=True, sigma=0.5, win_size=3, use_sample_covariance=False)
    U, V, H, W = a.shape
    # stack EPIs as a batch of 2-D images; SSIM averages over all windows
    hor = [structural_similarity(a[u, :, y, :], b[u, :, y, :], **kw) for u in range(U) for y in range(H)]
    ver = [structural_similarity(a[:, v, :, x], b[:, v, :, x], **kw) for v in range(V) for x in range(W)]
    return float(np.mean(hor + ver))
