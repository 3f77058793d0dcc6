import numpy as np
import pytest
from scipy.ndimage import gaussian_filter, shift

from calibrate.register import estimate_shift, register_mosaic


@pytest.mark.parametrize("s", [(1.37, -2.61), (0.31, 0.22), (-4.8, 3.55)])
def test_phase_correlation_recovers_subpixel_shift(s):
    rng = np.random.default_rng(0)
    ref = gaussian_filter(rng.random((96, 128)), 2.0)
    img = shift(ref, s, order=3, mode="mirror") + rng.normal(0, 1e-3, ref.shape)
    est, _ = estimate_shift(ref, img)
    assert np.abs(est - np.array(s)).max() <= 0.05


@pytest.mark.parametrize("s", [(3.0, 3.0), (1.0, 0.0), (-2.3, 5.6)])
def test_mosaic_registration_through_bayer(s):
    """A texture moving under a fixed RGGB pattern, odd shifts included."""
    from optics.cfa import bayer

    rng = np.random.default_rng(1)
    big = gaussian_filter(rng.random((160, 200)), 1.5)
    est, _ = register_mosaic(big, shift(big, s, order=3, mode="mirror"), bayer((2, 2)).numpy())
    assert np.abs(est - np.array(s)).max() <= 0.05
