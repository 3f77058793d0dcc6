import numpy as np
import pytest

from recon.metrics import per_view_psnr, psnr


def _pair(seed=0, shape=(2, 3, 10, 12, 3)):
    rng = np.random.default_rng(seed)
    truth = rng.random(shape, dtype=np.float32)
    return truth, truth.copy()


def test_psnr_of_a_known_error():
    truth, rec = _pair()
    rec += 0.1                                      # MSE 0.01 everywhere
    assert psnr(rec, truth) == pytest.approx(20.0, abs=1e-4)
    assert psnr(truth, truth) == float("inf")


def test_crop_leaves_the_frame_out_of_every_view():
    truth, rec = _pair()
    rec[:, :, 0] = rec[:, :, -1] = 1 - truth[:, :, 0]     # wrong only on the outer rows ...
    rec[:, :, :, 0] = 0.0                                 # ... and the first column
    assert psnr(rec, truth) < 20
    assert psnr(rec, truth, crop=1) == float("inf")
    rec[:, :, 5, 5] += 0.5                                # an interior error is still counted
    mse = 0.25 / (8 * 10)                                 # in every view and colour, of 8×10 pixels
    assert psnr(rec, truth, crop=1) == pytest.approx(10 * np.log10(1 / mse), abs=1e-3)


def test_per_view_psnr_names_the_bad_view():
    truth, rec = _pair()
    rec[1, 2] += 0.1
    pv = per_view_psnr(rec, truth)
    assert pv.shape == (2, 3) and pv[1, 2] == pytest.approx(20.0, abs=1e-4)
    assert np.isinf(np.delete(pv.ravel(), 5)).all()


def test_shapes_must_match():
    truth, rec = _pair()
    with pytest.raises(ValueError, match="shapes differ"):
        psnr(rec[:, :, 1:], truth)
