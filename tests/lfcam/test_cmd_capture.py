"""lfcam capture --out: a folder left by a capture killed before its first session.json (an empty
frames/, temporaries of the atomic writer) is started in afresh; anything else is still refused."""
import hashlib

import pytest

from lfcam.cli import main

CAPTURE = ["capture", "--camera", "sim", "--stage", "sim", "--light", "sim", "--plan", "shots", "--shots", "1",
           "--size", "32x32", "--darks", "0", "--no-progress"]


def snapshot(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


@pytest.mark.parametrize("temps", [False, True], ids=["empty-frames", "writer-temporaries"])
def test_capture_starts_afresh_in_a_folder_killed_before_its_first_manifest(tmp_path, capsys, temps):
    out = tmp_path / "S"
    (out / "frames").mkdir(parents=True)
    if temps:
        (out / "frames" / ".shot_n0_r0.tif.1234abcd.tmp.tif").write_bytes(b"half a frame")
        (out / ".session.json.0badcafe.tmp").write_bytes(b'{"format_ver')
    capsys.readouterr()
    assert main([*CAPTURE, "--out", str(out)]) == 0
    cap = capsys.readouterr()
    notes = [line for line in cap.err.splitlines() if "starting a new session" in line]
    assert len(notes) == 1 and str(out) in notes[0], cap.err
    assert "verified OK" in cap.out
    assert (out / "session.json").is_file() and (out / "frames" / "shot_n0_r0.tif").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["S"]      # captured in place, not beside it
    assert main(["verify", str(out)]) == 0


@pytest.mark.parametrize("stray", ["frames/notes.txt", "frames/shot_n0_r0.tif", "notes.txt",
                                   ".other.json.1234abcd.tmp", "frames/sub/.x.1234abcd.tmp"])
def test_capture_still_refuses_a_folder_with_anything_else(tmp_path, capsys, stray):
    out = tmp_path / "S"
    (out / "frames").mkdir(parents=True)
    (out / "frames" / ".shot_n0_r0.tif.1234abcd.tmp.tif").write_bytes(b"half a frame")
    (out / stray).parent.mkdir(parents=True, exist_ok=True)
    (out / stray).write_bytes(b"something of the user's")
    before = snapshot(out)
    capsys.readouterr()
    assert main([*CAPTURE, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--out exists and is not empty" in err and "starting a new session" not in err, err
    assert snapshot(out) == before


@pytest.fixture
def learned_model(tmp_path):
    """A tiny model with learned optics (initial values, fixed seed), saved as training saves one."""
    from optics.learned import LearnedOptics
    from recon.models import save_model
    from recon.unrolled import ModelConfig, UnrolledHQS

    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    model.optics = LearnedOptics("interpolated", seed=3)
    save_model(tmp_path / "learned", model, {"optics": model.optics.to_json(), "n_shots": [1, 2]})
    return tmp_path / "learned.safetensors", model.optics


def test_capture_on_learned_optics_records_them_and_renders_the_exported_mask(tmp_path, capsys, learned_model):
    import json

    import cv2
    import numpy as np

    from lfio.session import Session
    from optics.cfa import periodic_spec, spec_from_csv

    path, optics = learned_model
    out = tmp_path / "S"
    assert main([*CAPTURE, "--optics", str(path), "--optics-seed", "2", "--out", str(out),
                 "--truth", str(out / "truth")]) == 0
    s = Session.open(out)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert s.sensor.cfa == periodic_spec(optics.cfa.tile)
    assert s.manifest["mask_id"] == f"learned-{digest[:12]}-mask-2"
    assert s.manifest["devices"]["sim"]["optics"] == {"model": str(path), "file": path.name, "sha256": digest,
                                                      "mask_seed": 2}
    # a lab knows the same CFA from export-optics' table, and orders the same mask
    fab = tmp_path / "fab"
    assert main(["export-optics", str(path), "--out", str(fab), "--sensor", "32x32", "--views", "5",
                 "--travel-px", "16", "--seed", "2"]) == 0
    assert spec_from_csv((fab / "cfa.csv").read_text()) == s.sensor.cfa
    png = cv2.imread(str(fab / "mask.png"), cv2.IMREAD_UNCHANGED)[..., ::-1] / 65535
    with np.load(out / "truth" / "mask.npz", allow_pickle=False) as z:
        assert z["mask"].shape == png.shape and np.abs(z["mask"] - png).max() < 1e-6
    assert json.loads((fab / "mask.json").read_text())["sized_for"]["stage_travel_px"] == 16

    # a calibration of another CFA is refused by reconstruct, in one line
    assert main(["simulate", "dead-leaves:1:32x32", "--shots", "1", "--out", str(tmp_path / "bayer")]) == 0
    capsys.readouterr()
    assert main(["reconstruct", str(out), "--calibration", str(tmp_path / "bayer" / "truth" / "calibration.npz"),
                 "--method", "min-norm", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert "calibrated with CFA RGGB" in err and "periodic:4x4" in err and len(err.splitlines()) == 1


def test_learned_optics_need_the_direct_sim_camera_and_the_same_model_on_resume(tmp_path, capsys, learned_model):
    path, _ = learned_model
    assert main([*CAPTURE, "--camera", "sim:opencv", "--optics", str(path), "--out", str(tmp_path / "A")]) == 2
    assert "--camera sim" in capsys.readouterr().err
    assert not (tmp_path / "A").exists()
    out = tmp_path / "B"
    assert main([*CAPTURE, "--optics", str(path), "--out", str(out)]) == 0
    path.write_bytes(path.read_bytes()[:-4] + b"\0\0\0\0")               # the model file changed since
    capsys.readouterr()
    assert main([*CAPTURE, "--optics", str(path), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "not the one the session was captured with" in err and len(err.splitlines()) == 1


def test_learned_optics_bench_captures_calibrates_and_reconstructs_through_the_cli(tmp_path, capsys, learned_model):
    import numpy as np

    from lfio import calibration as calib_io
    from lfio.lightfield import load_npz
    from recon.metrics import psnr

    path, optics = learned_model
    optics.mask.fit_uniform_(30, n=128, seed=0)           # a mask with contrast, as training starts it
    from recon.models import load_model, save_model
    model = load_model(path)
    model.optics = optics
    save_model(path.with_suffix(""), model, {"optics": optics.to_json(), "n_shots": [1, 2]})
    bench = ["--camera", "sim", "--stage", "sim", "--light", "sim", "--shots", "2", "--size", "48x64",
             "--views", "3x3", "--seed", "3", "--optics", str(path), "--no-progress"]
    cal, shots = tmp_path / "cal", tmp_path / "shots"
    assert main(["capture", *bench, "--plan", "calibration", "--out", str(cal), "--truth", str(cal / "truth")]) == 0
    assert main(["calibrate", str(cal), "--out", str(tmp_path / "cal.npz"), "--quiet", "--no-progress"]) == 0
    c, truth = calib_io.load(tmp_path / "cal.npz"), calib_io.load(cal / "truth" / "calibration.npz")
    good = ~(c.bad_pixels | truth.bad_pixels)
    err = np.sqrt(((c.psi - truth.psi)[..., good, :] ** 2).mean() / (truth.psi[..., good, :] ** 2).mean())
    # measured 0.90 % (Bayer, same commands: 0.68 %); through this tile the registration's shot offsets come out
    # ~0.9 px long on interpolated optics before the fit corrects them (docs/learned-optics.md)
    assert c.cfa == truth.cfa and c.meta["mask_id"] == truth.meta["mask_id"] and err < 0.02
    assert main(["capture", *bench, "--plan", "shots", "--out", str(shots), "--truth", str(shots / "truth")]) == 0
    out = {}
    for name, cp in (("calibrated", tmp_path / "cal.npz"), ("true", shots / "truth" / "calibration.npz")):
        assert main(["reconstruct", str(shots), "--calibration", str(cp), "--method", "min-norm",
                     "--out", str(tmp_path / name), "--no-progress"]) == 0
        out[name] = psnr(load_npz(tmp_path / name / "lightfield.npz")[0], load_npz(shots / "truth" / "lightfield.npz")[0])
    assert abs(out["calibrated"] - out["true"]) < 0.3, out
