"""simulate → reconstruct → evaluate through the command line, on a small dead-leaves scene."""
import json

import numpy as np
import pytest
import torch

from lfcam.cli import main
from lfio import calibration as calib_io
from lfio.lightfield import load_npz
from recon.models import save_model
from recon.unrolled import ModelConfig, UnrolledHQS


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim") / "s"
    assert main(["simulate", "dead-leaves:3:24x28", "--shots", "2", "--out", str(d)]) == 0
    return d


def test_simulate_writes_a_verifiable_session_and_truth(session):
    from lfio.session import Session

    s = Session.open(session)
    assert s.complete and s.n_shots == 2 and s.verify() == []
    cal = calib_io.load(session / "truth" / "calibration.npz")
    lf, _ = load_npz(session / "truth" / "lightfield.npz")
    shots, _ = s.shots()
    # the frames are Eq. 5 applied to the truth with the exported ψ
    pred = np.einsum("nuvhwc,uvhwc->nhw", cal.psi, lf)
    assert np.allclose(shots, pred, atol=1e-5)


def test_reconstruct_then_evaluate_psnr_matches_numpy(session, tmp_path, capsys):
    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    save_model(tmp_path / "tiny", model, {"n_shots": [1]})
    out = tmp_path / "r"
    assert main(["reconstruct", str(session), "--calibration", str(session / "truth" / "calibration.npz"),
                 "--model", str(tmp_path / "tiny.safetensors"), "--tile", "16", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "trained for N in [1], the session has N = 2" in captured.err
    printed = captured.out
    assert "reconstruct" in printed and " s" in printed           # per-stage times
    for f in ("lightfield.npz", "preview.png", "views/lf_5_5.png"):
        assert (out / f).is_file()
    assert main(["evaluate", str(out), str(session / "truth" / "lightfield.npz"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    rec, _ = load_npz(out / "lightfield.npz")
    truth, _ = load_npz(session / "truth" / "lightfield.npz")
    mse = np.mean((rec.astype(np.float64) - truth) ** 2)
    assert res["psnr"] == pytest.approx(10 * np.log10(1 / mse), abs=1e-9)
    assert set(res) == {"psnr", "psnr_crop15", "ssim", "epi_ssim", "per_view_psnr"}
    assert np.array(res["per_view_psnr"]).shape == (5, 5)


def test_self_ensemble_is_chosen_on_the_command_line_and_recorded(session, tmp_path, capsys):
    torch.manual_seed(0)
    save_model(tmp_path / "tiny", UnrolledHQS(ModelConfig(iterations=2, features=8)), {"n_shots": [2]})
    cal = str(session / "truth" / "calibration.npz")
    args = ["reconstruct", str(session), "--calibration", cal, "--model", str(tmp_path / "tiny.safetensors")]
    out = {}
    for k in ("1", "8"):
        assert main(args + ["--self-ensemble", k, "--out", str(tmp_path / k)]) == 0
        out[k], meta = load_npz(tmp_path / k / "lightfield.npz")
        assert meta["self_ensemble"] == int(k)
    assert np.abs(out["8"] - out["1"]).max() > 1e-3       # an untrained network is not symmetric
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(args + ["--self-ensemble", "3", "--out", str(tmp_path / "x")])
    assert "invalid choice" in capsys.readouterr().err
    assert main(["reconstruct", str(session), "--calibration", cal, "--method", "min-norm", "--self-ensemble", "2",
                 "--out", str(tmp_path / "mn")]) == 2
    assert "applies to the learned methods" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "mn").exists()


def test_min_norm_needs_no_weights_and_default_explains_missing_model(session, tmp_path, capsys, monkeypatch):
    import recon.methods as methods

    monkeypatch.setattr(methods, "shipped_models", lambda: [])
    cal = str(session / "truth" / "calibration.npz")
    assert main(["reconstruct", str(session), "--calibration", cal, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no shipped cf-hqs model for N = 2" in err and "min-norm" in err
    assert not (tmp_path / "x").exists()
    assert main(["reconstruct", str(session), "--calibration", cal, "--method", "min-norm",
                 "--out", str(tmp_path / "mn")]) == 0


def test_mismatched_calibration_is_refused(session, tmp_path, capsys):
    other = tmp_path / "o"
    assert main(["simulate", "dead-leaves:3:24x28", "--shots", "1", "--out", str(other)]) == 0
    assert main(["reconstruct", str(session), "--calibration", str(other / "truth" / "calibration.npz"),
                 "--method", "min-norm", "--out", str(tmp_path / "r")]) == 2
    assert "calibrated for N = 1 shots but the session has 2" in capsys.readouterr().err
    cal = calib_io.load(session / "truth" / "calibration.npz")
    cal.meta["cfa"] = "GBRG"
    calib_io.save(tmp_path / "gbrg.npz", cal)
    assert main(["reconstruct", str(session), "--calibration", str(tmp_path / "gbrg.npz"),
                 "--method", "min-norm", "--out", str(tmp_path / "r")]) == 2
    assert "CFA GBRG" in capsys.readouterr().err


def test_bad_inputs_give_one_line_errors(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "nope"), "--shots", "1", "--out", str(tmp_path / "s")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["reconstruct", str(tmp_path), "--calibration", "x.npz", "--out", str(tmp_path / "r")]) == 2
    assert "not a session" in capsys.readouterr().err
    (tmp_path / "c.npz").write_bytes(b"junk")
    assert main(["simulate", "dead-leaves", "--shots", "1", "--noise", "loud", "--out", str(tmp_path / "t")]) == 2
    assert "unknown noise spec" in capsys.readouterr().err


def test_calibration_of_another_mask_or_stage_position_is_refused(session, tmp_path, capsys):
    import shutil

    from lfio.session import Session

    session = shutil.copytree(session, tmp_path / "copy")   # this test edits the manifest

    cal = calib_io.load(session / "truth" / "calibration.npz")
    cal.meta["mask_id"] = "another-mask"
    calib_io.save(tmp_path / "mask.npz", cal)
    assert main(["reconstruct", str(session), "--calibration", str(tmp_path / "mask.npz"),
                 "--method", "min-norm", "--out", str(tmp_path / "r")]) == 2
    assert "made with mask 'another-mask'" in capsys.readouterr().err
    # a session whose shot 1 was taken 2 mask pixels away from the calibrated position
    cal = calib_io.load(session / "truth" / "calibration.npz")
    cal.meta["stage_positions"] = [{"shot": 0, "mask_px": [0.0, 0.0]}, {"shot": 1, "mask_px": [3.0, 3.0]}]
    calib_io.save(tmp_path / "pos.npz", cal)
    s = Session.open(session)
    for f in s.manifest["frames"]:
        f["stage"] = {"mask_px": [0.1, 0.0] if f["shot"] == 0 else [5.0, 3.0]}
    s.write_manifest()
    assert main(["reconstruct", str(session), "--calibration", str(tmp_path / "pos.npz"),
                 "--method", "min-norm", "--out", str(tmp_path / "r")]) == 2
    assert "shot 1 was taken at mask offset (5.00, 3.00) px" in capsys.readouterr().err
    cal.meta["stage_positions"][1]["mask_px"] = [5.2, 3.1]
    calib_io.save(tmp_path / "pos.npz", cal)
    assert main(["reconstruct", str(session), "--calibration", str(tmp_path / "pos.npz"),
                 "--method", "min-norm", "--out", str(tmp_path / "r")]) == 0


def test_noisy_simulation_is_raw_dn_with_eq36_statistics(tmp_path):
    from lfio.session import Session
    from optics import noise

    clean, noisy = tmp_path / "c", tmp_path / "n"
    assert main(["simulate", "dead-leaves:2:40x40", "--shots", "1", "--out", str(clean)]) == 0
    assert main(["simulate", "dead-leaves:2:40x40", "--shots", "1", "--noise", "high", "--out", str(noisy)]) == 0
    s = Session.open(noisy)
    assert s.read_frame(s.by_role("shot")[0]).max() <= 2 ** 14 - 1     # 14-bit DN in a uint16 TIFF
    a, _ = Session.open(clean).shots()
    b, _ = s.shots()
    resid = (b - a) / np.sqrt(noise.variance(__import__("torch").from_numpy(a), noise.parse("high")).numpy())
    assert abs(resid.mean()) < 0.1 and 0.85 < resid.std() < 1.15


def test_interchange_formats_hold_the_same_linear_light_field(session, tmp_path, capsys):
    import tifffile

    from lfio.interchange import read_h5

    out = tmp_path / "r"
    assert main(["reconstruct", str(session), "--calibration", str(session / "truth" / "calibration.npz"),
                 "--method", "min-norm", "--format", "h5,tiff,npz", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "lightfield.h5" in printed and "lightfield.tif" in printed
    assert not (out / "views").exists()                      # png16 was not asked for
    lf, meta = load_npz(out / "lightfield.npz")
    assert meta["encoding"] == "linear"
    h5, h5meta = read_h5(out / "lightfield.h5")
    assert np.array_equal(h5, lf) and h5meta["method"] == "min-norm"
    assert np.array_equal(tifffile.imread(out / "lightfield.tif"), lf)
    with pytest.raises(SystemExit) as e:     # argparse's usage error
        main(["reconstruct", str(session), "--calibration", str(session / "truth" / "calibration.npz"),
              "--method", "min-norm", "--format", "jpeg", "--out", str(tmp_path / "r2")])
    assert e.value.code == 2
    assert "expected a comma-separated list of npz, png16, tiff, h5" in capsys.readouterr().err


def test_preview_is_readable_and_carries_the_psnr_against_a_known_truth(session, tmp_path, capsys):
    import cv2

    from recon.metrics import psnr

    out = tmp_path / "r"
    assert main(["reconstruct", str(session), "--calibration", str(session / "truth" / "calibration.npz"),
                 "--method", "min-norm", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    lf, _ = load_npz(out / "lightfield.npz")
    truth, _ = load_npz(session / "truth" / "lightfield.npz")
    assert f"PSNR {psnr(lf, truth):.4g} dB" in printed        # truth found beside the simulated session
    img = cv2.imread(str(out / "preview.png"))
    assert img.shape[1] >= 480 and img.shape[0] >= 360          # a 28-px-wide light field, enlarged
    # the labels and scale bar are drawn in black on the white margins
    assert (img[-30:] < 60).all(axis=2).sum() > 50


def test_evaluate_reads_the_h5_interchange_file(session, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["reconstruct", str(session), "--calibration", str(session / "truth" / "calibration.npz"),
                 "--method", "min-norm", "--format", "h5", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(out), str(session / "truth" / "lightfield.npz"), "--json", "--no-progress"]) == 0
    res = json.loads(capsys.readouterr().out)
    from lfio.interchange import read_h5
    from recon.metrics import psnr

    truth, _ = load_npz(session / "truth" / "lightfield.npz")
    assert res["psnr"] == pytest.approx(psnr(read_h5(out / "lightfield.h5")[0], truth), abs=1e-9)


def test_simulate_reports_each_step_to_its_progress_bar(tmp_path):
    from recon.simulate import SIMULATE_STEPS, simulate
    from scenes.source import load

    lf, _ = load("dead-leaves:1:12x14", (3, 3))
    seen = []
    simulate(lf, tmp_path / "s", 1, progress=seen.append)
    assert tuple(seen) == SIMULATE_STEPS
    assert (tmp_path / "s" / "truth" / "lightfield.npz").is_file()
