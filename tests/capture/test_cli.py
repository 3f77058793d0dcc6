"""`lfcam capture` and `lfcam verify` end to end on the simulated bench."""
import json

import numpy as np
import pytest

from lfcam.cli import main
from lfio import calibration as calib_io
from lfio.session import Session


def test_capture_shots_with_truth_and_verify(tmp_path, capsys):
    out, truth = tmp_path / "s1", tmp_path / "truth"
    rc = main(["capture", "--camera", "sim", "--stage", "sim", "--light", "sim", "--plan", "shots", "--shots", "3",
               "--size", "24x32", "--out", str(out), "--truth", str(truth), "--no-progress"])
    assert rc == 0 and "verified OK" in capsys.readouterr().out
    assert main(["verify", str(out)]) == 0
    s = Session.open(out)
    assert s.n_shots == 3 and s.complete and s.manifest["devices"]["sim"]["shape"] == [24, 32]
    cal = calib_io.load(truth / "calibration.npz")
    assert cal.psi.shape == (3, 5, 5, 24, 32, 3) and cal.exposure == 1.0
    calib_io.check_matches(cal, s.n_shots, tuple(s.sensor.shape), s.sensor.cfa)
    for name in ("lightfield.npz", "sensor_defects.npz", "mask.npz", "light.json"):
        assert (truth / name).is_file()
    gains = np.array(json.loads((truth / "light.json").read_text())["led_gains"])
    assert gains.shape == (5, 5, 3) and 0.8 <= gains.min() < gains.max() <= 1.2
    # lfcam reconstruct accepts the captured session (exposure 50 ms against ψ per 1 s)
    rc = main(["reconstruct", str(out), "--calibration", str(truth / "calibration.npz"), "--method", "min-norm",
               "--out", str(tmp_path / "rec")])
    assert rc == 0
    from lfio.lightfield import load
    lf, _ = load(str(tmp_path / "rec" / "lightfield.npz"))
    ref, _ = load(str(truth / "lightfield.npz"))
    assert lf.shape == ref.shape == (5, 5, 24, 32, 3)
    # the reconstruction explains the shots through ψ scaled to the shots' exposure (min-norm fits them)
    shots, recs = s.shots()
    pred = np.einsum("nuvhwc,uvhwc->nhw", cal.psi * recs[0].exposure / cal.exposure, lf)
    good = ~cal.bad_pixels & (shots > 0.05).all(0)
    assert np.median(pred[:, good] / shots[:, good]) == pytest.approx(1.0, abs=0.1)


def test_capture_through_the_tethered_driver_and_resume(tmp_path, capsys):
    out = tmp_path / "s2"
    args = ["capture", "--camera", "sim:tethered", "--plan", "shots", "--shots", "2", "--size", "24x32",
            "--out", str(out), "--no-progress"]
    assert main(args) == 0
    assert Session.open(out).manifest["devices"]["camera"]["kind"] == "tethered-raw"
    (out / "frames" / "shot_n0_r0.tif").unlink()
    assert main(["verify", str(out)]) == 1
    assert main(args + ["--resume"]) == 0 and main(["verify", str(out)]) == 0
    assert main(args) == 2                                          # exists: refuses to overwrite
    assert "already exists" in capsys.readouterr().err


@pytest.mark.parametrize("argv, msg", [
    (["--camera", "sim", "--stage", "serial:/dev/null"], "simulated bench needs"),
    (["--camera", "tethered:/nonexistent", "--stage", "serial:/dev/null", "--light", "none", "--truth", "t"],
     "only available on the simulated bench"),
    (["--shots", "2", "--positions", "500,500"], "--shots 2 but 1 --positions"),
    (["--plan", "calibration", "--frames-per-shot", "3"], "--frames-per-shot is for the shots plan"),
    (["--plan", "shots", "--repeats", "3"], "--repeats is for the calibration plan"),
])
def test_capture_user_errors(tmp_path, capsys, argv, msg):
    assert main(["capture", "--out", str(tmp_path / "x"), "--no-progress"] + argv) == 2
    assert msg in capsys.readouterr().err


@pytest.mark.parametrize("spec,msg", [("bogus=0.1", "unknown fault kind"), ("stall=2", "0..1"), ("stall", "KIND=RATE")])
def test_fault_rate_is_checked_before_anything_is_written(spec, msg, tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["capture", "--size", "24x32", "--out", str(out), "--no-progress", "--fault-rate", spec]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and not out.exists()


def test_faulted_capture_retries_and_says_so(tmp_path, capsys):
    out = tmp_path / "s"
    rc = main(["capture", "--size", "24x32", "--views", "3x3", "--shots", "2", "--out", str(out), "--no-progress",
               "--fault-rate", "camera-drop=0.4,garbled=0.1", "--fault-seed", "3"])
    cap = capsys.readouterr()
    assert rc == 0 and "verified OK" in cap.out
    assert "retrying" in cap.err                                      # each retry is reported in one line
    assert main(["verify", str(out)]) == 0


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")     # the dropped exception itself
def test_a_sigterm_whose_exception_python_drops_still_ends_the_capture_as_terminated(tmp_path, capsys, monkeypatch):
    """Found by the soak: SIGTERM arriving inside a weakref callback had its exception dropped ("Exception
    ignored in ...") and the capture ran to its end with exit 0. Now it stops after the frame it is taking,
    says so in one line and exits 143; the session resumes."""
    import os
    import signal
    import weakref

    from sim_device.camera import SimCamera

    class Obj:
        pass

    orig, n, keep = SimCamera.capture, [0], []

    def capture(self):
        n[0] += 1
        if n[0] == 2:              # the signal lands while Python runs a weakref callback
            o = Obj()
            keep.append(weakref.ref(o, lambda r: os.kill(os.getpid(), signal.SIGTERM)))
            del o
        return orig(self)

    monkeypatch.setattr(SimCamera, "capture", capture)
    out = tmp_path / "s"
    args = ["capture", "--size", "24x32", "--views", "3x3", "--shots", "3", "--out", str(out), "--no-progress"]
    assert main(args) == 143
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].startswith("lfcam capture: terminated")
    assert 1 <= len(Session.open(out).frames) < 5
    monkeypatch.setattr(SimCamera, "capture", orig)
    assert main(args + ["--resume"]) == 0 and main(["verify", str(out)]) == 0
