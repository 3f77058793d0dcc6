"""Calibrate on small simulated benches: accuracy, model selection, the CLI and --check."""
import numpy as np

from tests.calibrate.conftest import make_sessions, rel_err


def test_auto_picks_parametric_for_eq6_optics_and_is_accurate(pinhole_bench):
    from calibrate.pipeline import calibrate

    cal, summ = calibrate(pinhole_bench["cal"], model="auto", log=lambda *a: None)
    truth = pinhole_bench["truth"]
    assert summ.model == "parametric" and summ.par.kind == "pinhole"
    sel = summ.selection
    assert sel["parametric"] < sel["per_pixel"]
    err_par = rel_err(cal.psi, truth, cal.bad_pixels | truth.bad_pixels)
    err_pp = rel_err(summ.psi_pp, truth, cal.bad_pixels | truth.bad_pixels)
    assert err_par < err_pp and err_par < 0.02
    # the bench's hot and dead pixels are found, and ψ is absolute (gains within their spread)
    assert (cal.bad_pixels & truth.bad_pixels).sum() >= 0.8 * truth.bad_pixels.sum()
    assert abs(cal.psi.sum() / truth.psi.sum() - 1) < 0.01
    assert cal.psi_std is not None and cal.psi_std.shape == cal.psi.shape


def test_auto_picks_per_pixel_for_per_pixel_defects(tmp_path):
    from calibrate.pipeline import calibrate

    def defects(bench):
        rng = np.random.default_rng(5)
        U, V = bench.views
        H, W = bench.shape
        d = 1.0 + 0.25 * rng.standard_normal((U, V, H, W, 1)).astype(np.float32)   # per-pixel, per-view
        orig = bench.psi_mask
        import torch
        bench.psi_mask = lambda off: orig(off) * torch.from_numpy(np.clip(d, 0.2, None))

    s = make_sessions(tmp_path, model="pinhole", bench_patch=defects, shots=False, led_radiance=3.0,
                       exposure=0.2)     # 3× brighter LEDs: the default 0.5 s would saturate
    cal, summ = calibrate(s["cal"], model="auto", log=lambda *a: None)
    assert summ.model == "per-pixel"
    assert summ.selection["per_pixel"] < summ.selection["parametric"]


def test_cli_calibrate_and_check(pinhole_bench, tmp_path, capsys, monkeypatch):
    import torch

    import calibrate.pipeline
    from lfcam.cli import main
    from lfio.calibration import load

    out = tmp_path / "cal.npz"
    seen = []
    fit = calibrate.pipeline.calibrate
    monkeypatch.setattr(calibrate.pipeline, "calibrate", lambda *a, **k: (seen.append(torch.get_num_threads()),
                                                                          fit(*a, **k))[1])
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert main(["calibrate", str(pinhole_bench["cal"]), "--model", "per-pixel", "--out", str(out), "--quiet",
                     "--threads", "1"]) == 0
        assert seen == [1] and torch.get_num_threads() == 2      # --threads for the fit, the caller's count after
    finally:
        torch.set_num_threads(threads)
    cal = load(out)
    assert cal.meta["model"]["kind"] == "per-pixel" and cal.meta["exposure"] == 1.0
    assert (tmp_path / "cal_report.png").stat().st_size > 10_000           # beside --out, under its stem
    assert not (tmp_path / "calibration_report.png").exists()
    printed = capsys.readouterr().out
    assert "time per stage:" in printed and "calibrate: points" in printed and "write report" in printed
    table = printed.split("time per stage:")[1].strip().splitlines()
    assert [line.split()[0] for line in table][::len(table) - 1] == ["start-up", "total"]
    assert all(line.endswith(" s CPU") for line in table)                   # wall and CPU seconds per stage
    assert "calibrate: crop fit" in printed and set(cal.meta["timings_cpu"]) == set(cal.meta["timings"])
    truth = pinhole_bench["truth"]
    assert rel_err(cal.psi, truth, cal.bad_pixels | truth.bad_pixels) < 0.04
    assert main(["calibrate", "--check", str(out), str(pinhole_bench["shots"])]) == 0


def test_check_flags_a_moved_mask(pinhole_bench, tmp_path):
    from lfcam.cli import main

    out = tmp_path / "cal.npz"
    assert main(["calibrate", str(pinhole_bench["cal"]), "--model", "parametric", "--ccm", "pinhole",
                 "--out", str(out), "--quiet"]) == 0
    moved = make_sessions(tmp_path / "moved", model="pinhole", moved_um=10.0, repeats=1)   # 1 mask pixel
    assert main(["calibrate", "--check", str(out), str(moved["shots"])]) == 1


def test_check_on_scene_shots_with_interpolated_optics(tmp_path):
    """--check on scene shots: the N shots must agree with each other through the predicted flats; a mask
    moved by 1 mask px is found with the smooth textures of interpolated optics too."""
    from calibrate.checks import check_session, texture_offset
    from calibrate.pipeline import calibrate
    from lfio.session import Session

    s = make_sessions(tmp_path / "ok", model="interpolated", seed=4, repeats=2, shots_exposure=0.2)
    cal, _ = calibrate(s["cal"], model="per-pixel", log=lambda *a: None)
    rep = check_session(cal, Session.open(s["shots"]))
    assert not rep["mask_moved"], rep["texture"]
    assert rep["texture"][0]["chi2_dof"] < 3
    moved = make_sessions(tmp_path / "moved", model="interpolated", seed=4, repeats=1, moved_um=10.0,
                          shots_exposure=0.2)
    rep = check_session(cal, Session.open(moved["shots"]))
    assert rep["mask_moved"], rep["texture"]
    assert rep["texture"][0]["shift_px"] == [1.0, 0.0]         # the mask slipped by 1 mask px = 1 px along rows
    # the single-shot roughness test it replaces sees nothing here (its best shift is spurious, < 1 % gain)
    shots, recs = Session.open(moved["shots"]).shots()
    F = cal.psi.sum(axis=(1, 2, 5)) * float(recs[0].exposure)
    _, r0, r1 = texture_offset(shots[0], F[0], ~cal.bad_pixels, 2)
    assert r1 > 0.97 * r0
