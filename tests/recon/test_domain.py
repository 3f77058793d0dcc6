"""The domain check through lfcam reconstruct: each branch of the automatic choice, forced models'
warnings, and the calibration facts it reads (ψ family, predicted noise)."""
import pytest

from lfcam.cli import main
from lfio import calibration as calib_io
from recon import domain


def _sim(root, name, *args):
    d = root / name
    assert main(["simulate", "dead-leaves:2:32x32", "--shots", "3", "--out", str(d), *args]) == 0
    return d


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    root = tmp_path_factory.mktemp("dom")
    return {"none": _sim(root, "none"), "low": _sim(root, "low", "--noise", "low"),
            "interp": _sim(root, "interp", "--ccm", "interpolated")}


def _recon(session, tmp_path, capsys, *extra, cal=None):
    cal = cal or session / "truth" / "calibration.npz"
    out = tmp_path / "r"
    assert main(["reconstruct", str(session), "--calibration", str(cal), "--out", str(out), "--overwrite",
                 "--no-progress", *extra]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("model: ")]
    assert len(lines) == 1, err
    return lines[0], err


def _without_noise_info(session, tmp_path):
    cal = calib_io.load(session / "truth" / "calibration.npz")
    cal.meta.pop("noise", None)
    path = tmp_path / "cal_no_noise.npz"
    calib_io.save(path, cal)
    return path


def test_noiseless_independent_shots_get_the_noiseless_model(sessions, tmp_path, capsys):
    line, err = _recon(sessions["none"], tmp_path, capsys)
    assert line.startswith("model: cf-hqs-n3-noiseless:") and "warning" not in err


def test_noisy_shots_get_the_robust_model(sessions, tmp_path, capsys):
    line, _ = _recon(sessions["low"], tmp_path, capsys)
    assert line.startswith("model: cf-hqs-n3 (robust)") and "predicts" in line and "noise" in line


def test_other_mask_families_get_the_noiseless_model_only_when_known_noiseless(sessions, tmp_path, capsys):
    line, _ = _recon(sessions["interp"], tmp_path, capsys)
    assert line.startswith("model: cf-hqs-n3-noiseless:") and "interpolated" in line
    line, _ = _recon(sessions["interp"], tmp_path, capsys, cal=_without_noise_info(sessions["interp"], tmp_path))
    assert line.startswith("model: cf-hqs-n3 (robust)") and "ψ is interpolated" in line


def test_without_a_noise_model_the_residual_decides(sessions, tmp_path, capsys):
    noisy = _without_noise_info(sessions["low"], tmp_path)
    line, _ = _recon(sessions["low"], tmp_path, capsys, cal=noisy)
    assert line.startswith("model: cf-hqs-n3 (robust)") and "residual" in line and "no noise model" in line
    clean = _without_noise_info(sessions["none"], tmp_path)
    line, _ = _recon(sessions["none"], tmp_path, capsys, cal=clean)
    assert line.startswith("model: cf-hqs-n3-noiseless:") and "unknown" in line


def test_a_forced_model_is_used_and_warned_about_outside_its_domain(sessions, tmp_path, capsys):
    line, err = _recon(sessions["low"], tmp_path, capsys, "--model", "cf-hqs-n3-noiseless")
    assert "--model" in line and "warning: model cf-hqs-n3-noiseless assumes noiseless shots" in err
    line, err = _recon(sessions["interp"], tmp_path, capsys, "--model", "cf-hqs-n3-noiseless",
                       cal=_without_noise_info(sessions["interp"], tmp_path))
    assert "trained on independent" in err
    line, err = _recon(sessions["low"], tmp_path, capsys, "--model", "cf-hqs-n3")
    assert "--model" in line and "warning" not in err


def test_calibration_facts():
    assert domain.psi_family({"model": {"model": "pinhole"}}) == "pinhole"                  # lfcam simulate
    assert domain.psi_family({"model": {"kind": "sim-truth", "ccm": "interpolated"}}) == "interpolated"
    assert domain.psi_family({"model": {"kind": "per-pixel", "parametric_fit": {"kind": "pinhole"}}}) == "pinhole"
    assert domain.psi_family({"model": {"kind": "per-pixel"}}) == "unknown"
    assert domain.model_domain("cf-hqs-n3-noiseless").noiseless
    assert not domain.model_domain("cf-hqs-n3").noiseless
    assert "interpolated" in domain.model_domain("cf-hqs-n3").families


def test_predicted_noise_from_a_photon_transfer_model(sessions):
    """var(I) = a·t_p² + b·t_p·I per frame, divided by the frames averaged; the Eq. 36 sensor agrees."""
    s = sessions["low"]
    from lfio.session import Session
    shots, _ = Session.open(s).shots()
    meta = calib_io.load(s / "truth" / "calibration.npz").meta
    sim, src = domain.predicted_noise(shots, meta, s)
    assert src == "the simulation's sensor" and 0.005 < sim < 0.05
    # the same sensor as a photon-transfer fit: read variance and shot slope in normalised units
    from optics.noise import PRESETS
    sn = PRESETS["low"]
    ptc = {"noise_model": {"read_var": (sn.read_noise / (sn.gain * sn.full_well)) ** 2,
                           "shot_slope": 1 / (sn.gain * sn.full_well), "exposure_s": 1.0}}
    est, src = domain.predicted_noise(shots, ptc, s)
    assert src == "the calibration's photon transfer" and abs(est / sim - 1) < 0.02
    assert domain.predicted_noise(shots, {}, s)[0] is None


# --- the misfit and noise-range rules, on in-memory cases built as the stability sweeps build them ---

@pytest.fixture(scope="module")
def begonia():
    from recon import bench, perturb

    _, lf = bench.load_scene("sample")
    return perturb.make_scene(lf, (32, 48), "Begonia sample", margin=0)


def _choose(scene, sweep, level, n_shots=3, ccm="independent", forced=None, safe=True):
    """domain.choose on a recon.perturb case; the calibration meta says the sensor noise and family."""
    from optics import noise
    from recon import perturb

    t = perturb.perturb(sweep, scene, level, perturb.ShotsConfig(n_shots=n_shots, ccm=ccm))
    sn = noise.parse(level) if sweep == "noise" else None
    meta = {"noise": sn.to_json() if sn else None, "model": {"ccm": t.info.get("psi_model", ccm)}}
    return domain.choose("cf-hqs", n_shots, t.shots.numpy(), t.psi.numpy(), meta, "/nonexistent/cal.npz", None,
                         float(t.info["training_scale"]), forced, safe=safe)


def test_ordinary_shots_keep_the_learned_model(begonia):
    for level, model in (("low", "cf-hqs-n3"), ("none", "cf-hqs-n3-noiseless")):
        c = _choose(begonia, "noise", level)
        assert c.method is None and c.model == model and not c.warnings, c.reason
        assert c.model == _choose(begonia, "noise", level, safe=False).model
        assert c.facts["misfit_ratio"] < domain.MISFIT_RATIO / 2
    assert abs(_choose(begonia, "noise", "low").facts["equivalent_gain"] - 1.0) < 0.05   # the Eq. 36 gain back


def test_noise_beyond_the_models_range_goes_to_hqs_tv(begonia):
    c = _choose(begonia, "noise", "g=0.05")
    assert c.method == domain.HQS_TV and c.model is None, c.reason
    assert c.reason.startswith("hqs-tv: not cf-hqs-n3 because") and "limit g = 0.17" in c.reason
    assert abs(c.facts["equivalent_gain"] / 0.05 - 1) < 0.1 and not c.warnings
    assert _choose(begonia, "noise", "g=0.05", safe=False).model == "cf-hqs-n3"      # before the rule
    assert _choose(begonia, "noise", "g=0.33").model == "cf-hqs-n3"                   # inside the range
    forced = _choose(begonia, "noise", "g=0.05", forced="cf-hqs-n3")                  # --model: used, warned
    assert forced.model == "cf-hqs-n3" and forced.method is None
    assert any("outside its noise range" in w for w in forced.warnings)


def test_shots_that_do_not_fit_the_calibration_go_to_hqs_tv_with_a_warning(begonia):
    c = _choose(begonia, "misregistration", 1.0)
    r = c.facts["misfit_ratio"]
    assert c.method == domain.HQS_TV and r >= domain.MISFIT_RATIO, c.reason
    assert len(c.warnings) == 1 and "do not fit the calibration" in c.warnings[0]
    assert f"{r:.1f}x" in c.warnings[0] and "mask registration" in c.warnings[0]
    assert _choose(begonia, "misregistration", 0.0).model == "cf-hqs-n3-noiseless"    # the same mask, registered
    forced = _choose(begonia, "misregistration", 1.0, forced="cf-hqs-n3")
    assert forced.model == "cf-hqs-n3" and any("do not fit" in w for w in forced.warnings)


def test_the_n1_noiseless_model_is_not_chosen_for_interpolated_masks(begonia):
    c = _choose(begonia, "noise", "none", n_shots=1, ccm="interpolated")
    assert c.model == "cf-hqs-n1" and "ψ is interpolated" in c.reason, c.reason
    assert _choose(begonia, "noise", "none", n_shots=1, ccm="pinhole").model == "cf-hqs-n1-noiseless"


def test_noise_limits_from_measurements_and_cards(monkeypatch):
    assert domain.noise_limit("cf-hqs-n3") == (domain.NOISE_LIMIT_GAIN["cf-hqs-n3"], "measured")
    monkeypatch.delitem(domain.NOISE_LIMIT_GAIN, "cf-hqs-n2")     # not measured: from its card
    lim, why = domain.noise_limit("cf-hqs-n2")                    # trained with none and low (g = 1)
    assert lim == pytest.approx(domain.NOISE_RANGE) and "g = 1" in why
    assert domain.trained_gain({"noise": ["none", "low"]}) == 1.0
    assert domain.trained_gain({"noise": "high"}) == pytest.approx(0.33)
    assert domain.trained_gain({"psi": "camera", "camera": {"gain": [0.25, 4.0]}, "noise": "none"}) == 0.25
    assert domain.trained_gain({"noise": "none"}) is None
    assert domain.equivalent_gain(0.0, None, (5, 5)) == float("inf")


def test_reconstruct_takes_hqs_tv_for_shots_beyond_the_noise_range(tmp_path, capsys):
    s = _sim(tmp_path, "g005", "--noise", "g=0.05")
    line, err = _recon(s, tmp_path, capsys)
    assert line.startswith("model: hqs-tv: not cf-hqs-n3 because") and "warning" not in err
    assert (tmp_path / "r" / "lightfield.npz").is_file()
