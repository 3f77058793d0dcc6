"""The sensor's own per-pixel response r(x): PRNU × vignetting, multiplying either model of ψ.

ψ in the calibration file includes r (a noiseless normalised frame is Σ ψ·L, whatever part of the
attenuation happens in the mask or in the pixel); ``flat`` in the file is r itself (mean 1 over good
pixels, 0 at dead pixels), for users and for diagnostics.

* The parametric model separates r from the mask by fitting (the mask moves with the view and
  the stage, r stays on the sensor): :mod:`calibrate.parametric` returns r.
* For the per-pixel model alone, r is estimated from the flat fields: the flat is r(x) times the
  aperture-integrated mask transmittance, whose fine texture averages out over stage positions and
  whose mean is uniform; vignetting is the smooth part (Gaussian low-pass of each colour's
  sub-lattice), PRNU cannot be told from mask texture and is left in ψ.
"""
from __future__ import annotations

import numpy as np


def from_flat(flat: np.ndarray, good: np.ndarray, cfa: np.ndarray, sigma: float = 8.0) -> np.ndarray:
    """Smooth response (vignetting) ``[H, W]`` from flat fields ``[N, H, W]``, mean 1 over good pixels."""
    from scipy.ndimage import gaussian_filter

    f = flat.mean(0)
    out = np.zeros_like(f)
    period = 1 if (cfa > 0).all() else 2
    for py in range(period):
        for px in range(period):
            sub = f[py::period, px::period]
            w = good[py::period, px::period].astype(float)
            num = gaussian_filter(sub * w, sigma / period, mode="nearest")
            den = gaussian_filter(w, sigma / period, mode="nearest")
            sm = num / np.maximum(den, 1e-12)
            out[py::period, px::period] = sm / sm[w > 0].mean()
    return normalise(out, good)


def normalise(r: np.ndarray, good: np.ndarray) -> np.ndarray:
    r = np.where(good, r, r)
    mean = r[good].mean() if good.any() else 1.0
    return (r / mean).astype(np.float32)
