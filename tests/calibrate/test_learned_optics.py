"""Calibrate on a bench with learned optics (a periodic 4×4 CFA of transmittances and a mask drawn
from the learned distribution): ψ is recovered about as well as behind a Bayer CFA."""
import numpy as np
import pytest
import torch

from tests.calibrate.conftest import VIEWS, make_sessions, rel_err


@pytest.fixture(scope="module")
def optics():
    """Learned optics as training starts them: a U(0, 1) CFA tile, 𝒟 fitted towards U(0, 1)³."""
    from optics.learned import LearnedOptics

    torch.manual_seed(0)
    o = LearnedOptics("interpolated", seed=0)
    o.mask.fit_uniform_(30, n=128, seed=0)
    return o.eval()


def _flat_exposure(optics) -> float:
    # the panel lights every colour at once: this CFA passes up to Σ_λ t_λ of it (Bayer: 1), as lfcam capture sets
    return 0.5 * 2 / (VIEWS[0] * VIEWS[1]) / float(optics.cfa.tile.detach().sum(-1).max())


def _calibrate(s):
    from calibrate.pipeline import calibrate

    cal, summ = calibrate(s["cal"], model="auto", log=lambda *a: None)
    truth = s["truth"]
    bad = cal.bad_pixels | truth.bad_pixels
    return cal, summ, rel_err(cal.psi, truth, bad), rel_err(summ.psi_pp, truth, bad)


def test_pinhole_bench_with_learned_optics_calibrates_like_bayer(optics, pinhole_bench, tmp_path):
    from lfio.session import Session
    from optics.cfa import periodic_spec

    s = make_sessions(tmp_path, model="pinhole", shots=False, optics=optics, flat_exposure=_flat_exposure(optics))
    sensor = Session.open(s["cal"]).sensor
    assert sensor.cfa == periodic_spec(optics.cfa.tile)                 # the session knows its CFA
    cal, summ, err, err_pp = _calibrate(s)
    assert summ.model == "parametric" and summ.par.kind == "pinhole"
    assert cal.cfa == sensor.cfa
    # Bayer, same bench otherwise (tests/calibrate/conftest.py)
    bayer, bsumm, berr, berr_pp = _calibrate(pinhole_bench)
    assert err < 0.012 and err < 1.5 * berr                              # measured 0.74 % against 0.86 %
    assert err_pp < 0.025 and err_pp < 1.5 * berr_pp                     # per pixel 1.41 % against 1.10 %
    assert abs(cal.psi.sum() / s["truth"].psi.sum() - 1) < 0.01
    # every colour is recorded at every pixel, none zeroed as behind a one-hot CFA
    assert (cal.psi[..., ~cal.bad_pixels, :] > 0).mean() > 0.99
    assert (cal.bad_pixels & s["truth"].bad_pixels).sum() >= 0.8 * s["truth"].bad_pixels.sum()
    print(f"learned-optics pinhole bench: parametric {err:.2%} (Bayer {berr:.2%}), per pixel {err_pp:.2%} (Bayer {berr_pp:.2%})")


def test_interpolated_bench_with_learned_optics_is_registered_and_fitted(optics, tmp_path):
    s = make_sessions(tmp_path, model="interpolated", shots=False, optics=optics, flat_exposure=_flat_exposure(optics))
    cal, summ, err, err_pp = _calibrate(s)
    reg = summ.par.registration
    # the CFA and the sensor's PRNU stay put while the mask moves: registration must not lock onto them
    assert summ.model == "parametric" and summ.par.kind == "interpolated"
    assert np.allclose(np.abs(summ.par.geometry.view_shift), 8.0, atol=0.05), reg
    # the flat mixes every colour at each pixel: no per-colour view ramp from it (0.92 % with one)
    assert all(r == [] for r in cal.meta["led_gains"]["view_ramps"].values())
    assert err < 0.0085 and err < err_pp                                 # measured 0.73 % (Bayer 0.62 %)
    print(f"learned-optics interpolated bench: parametric {err:.2%}, per pixel {err_pp:.2%}")
