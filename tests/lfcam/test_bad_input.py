"""Bad input through the command line (in-process): every case is refused with exit code 2 and one
line on stderr naming what is wrong, and nothing already on disk is changed.

One test per group of the failures found by trying the CLI as a new user: frames named outside the
session, frames whose sha256 no longer matches, manifests and calibration meta of the wrong type,
options out of range, absurd sizes, and outputs that would be clobbered. (--resume safety, a full
disk and SIGTERM during capture: tests/capture/test_resume_safety.py.)
"""
import hashlib
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from lfcam.cli import main


def run(capsys, *argv):
    """(exit code, the stderr lines that are errors or warnings) of ``lfcam ARGV``."""
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:           # argparse refusals
        rc = e.code
    err = capsys.readouterr().err
    return rc, [line for line in err.splitlines() if "error:" in line or "warning:" in line]


def refused(capsys, *argv, match: str) -> str:
    rc, lines = run(capsys, *argv)
    assert rc == 2, (rc, lines)
    errors = [line for line in lines if "error:" in line]
    assert len(errors) == 1 and match in errors[0], errors
    return errors[0]


def snapshot(root: Path) -> dict:
    """Every file under ``root`` with its sha256 (links as their target), to prove nothing changed."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_symlink():
            out[str(p)] = "->" + os.readlink(p)
        elif p.is_file():
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[str(p)] = "dir"
    return out


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """A simulated 2-shot session (noisy, uint16 frames) with its true calibration."""
    d = tmp_path_factory.mktemp("bad") / "s"
    assert main(["simulate", "dead-leaves:3:16x20", "--shots", "2", "--noise", "low", "--out", str(d)]) == 0
    return d


@pytest.fixture
def session(sim, tmp_path):
    """A private copy of the simulated session, free to damage."""
    s = tmp_path / "s"
    shutil.copytree(sim, s)
    return s


def edit_manifest(session: Path, change) -> None:
    m = json.loads((session / "session.json").read_text())
    change(m)
    (session / "session.json").write_text(json.dumps(m))


def recon(session: Path, out: Path, *extra):
    return ("reconstruct", session, "--calibration", session / "truth" / "calibration.npz", "--method", "min-norm",
            "--no-progress", "--out", out, *extra)


# -- frames named outside the session ----------------------------------------------------------------
@pytest.mark.parametrize("name", ["../outside.tif", "/tmp/outside.tif", "frames/../../outside.tif"])
def test_readers_refuse_frames_named_outside_the_session(session, tmp_path, capsys, name):
    outside = tmp_path / "outside.tif"
    shutil.copy(session / "frames" / "shot_0.tif", outside)
    edit_manifest(session, lambda m: m["frames"][0].update(file=name))
    before = snapshot(tmp_path)
    for argv in (recon(session, tmp_path / "r"), ("verify", session),
                 ("calibrate", "--check", session / "truth" / "calibration.npz", session)):
        refused(capsys, *argv, match="frames[0].file: expected a plain file name inside frames/")
    assert snapshot(tmp_path) == before and not (tmp_path / "r").exists()


def test_readers_refuse_a_symlink_out_of_frames_and_a_folder(session, tmp_path, capsys):
    outside = tmp_path / "outside.tif"
    shot = session / "frames" / "shot_0.tif"
    shutil.move(shot, outside)
    os.symlink(outside, shot)
    refused(capsys, *recon(session, tmp_path / "r"), match="symbolic link that leads out of frames/")
    rc, lines = run(capsys, "verify", session)
    assert rc == 1
    shot.unlink()
    shot.mkdir()
    refused(capsys, *recon(session, tmp_path / "r"), match="a folder where a frame file should be")
    assert outside.is_file() and not (tmp_path / "r").exists()


# -- frames whose sha256 no longer matches -----------------------------------------------------------
def flip_a_pixel(session: Path) -> Path:
    import tifffile

    p = session / "frames" / "shot_1.tif"
    data = tifffile.imread(p)
    data[3, 4] ^= 1
    desc = tifffile.TiffFile(p).pages[0].description
    tifffile.imwrite(p, data, description=desc, metadata=None)
    return p


def test_a_modified_frame_is_refused_by_every_reader_unless_no_verify(session, tmp_path, capsys):
    flip_a_pixel(session)
    cal = session / "truth" / "calibration.npz"
    line = refused(capsys, *recon(session, tmp_path / "r"), match="frames/shot_1.tif: checksum mismatch")
    assert "--no-verify" in line
    refused(capsys, "calibrate", "--check", cal, session, match="frames/shot_1.tif: checksum mismatch")
    rc, lines = run(capsys, "verify", session)
    assert rc == 1
    assert not (tmp_path / "r").exists()
    rc, lines = run(capsys, *recon(session, tmp_path / "r", "--no-verify"))
    assert rc == 0 and (tmp_path / "r" / "lightfield.npz").is_file()
    warnings = [line for line in lines if "warning:" in line]
    assert len(warnings) == 1 and "shot_1.tif: checksum mismatch" in warnings[0] and "--no-verify" in warnings[0]


def test_calibrate_refuses_a_modified_calibration_frame(tmp_path, capsys):
    cal = tmp_path / "c"
    assert main(["capture", "--camera", "sim", "--stage", "sim", "--light", "sim", "--plan", "calibration",
                 "--shots", "1", "--views", "2x2", "--repeats", "1", "--darks", "1", "--size", "16x16",
                 "--no-progress", "--out", str(cal)]) == 0
    dark = sorted((cal / "frames").glob("dark_*"))[0]
    dark.write_bytes(dark.read_bytes()[:-2] + b"\x00\x01")
    refused(capsys, "calibrate", cal, "--out", tmp_path / "cal.npz", "--quiet", match=f"{dark.name}: checksum mismatch")
    assert not (tmp_path / "cal.npz").exists()


# -- manifests and calibration meta of the wrong type -------------------------------------------------
@pytest.mark.parametrize("change, match", [
    (lambda m: m.update(frames=None), "session.json: frames: expected a list"),
    (lambda m: m.pop("plan"), "session.json: plan: missing (required)"),
    (lambda m: m["frames"][0].update(exposure=0), "session.json: frames[0].exposure: expected a finite number > 0"),
    (lambda m: m["frames"][1].update(shot="1"), "session.json: frames[1].shot: expected an integer"),
    (lambda m: m["sensor"].update(shape=[16]), "session.json: sensor.shape: expected a list of 2 items"),
    (lambda m: m["sensor"].update(white_level=0), "session.json: sensor.white_level"),
    (lambda m: m.clear(), "session.json: format_version: missing (required)"),
])
def test_bad_manifests_are_one_line_errors(session, tmp_path, capsys, change, match):
    edit_manifest(session, change)
    before = snapshot(session)
    refused(capsys, *recon(session, tmp_path / "r"), match=match)
    refused(capsys, "verify", session, match=match)
    assert snapshot(session) == before


def test_a_manifest_that_is_not_json_or_not_an_object(session, tmp_path, capsys):
    (session / "session.json").write_text("[1, 2")
    refused(capsys, "verify", session, match="corrupt manifest")
    (session / "session.json").write_text("[1, 2]")
    refused(capsys, "verify", session, match="session.json: expected an object")


@pytest.mark.parametrize("change, match", [
    ({"exposure": 0}, "meta.exposure: expected a finite number > 0"),
    ({"exposure": "1"}, "meta.exposure: expected a finite number"),
    ({"cfa": 3}, "meta.cfa: expected a string"),
    ({"stage_positions": {"a": 1}}, "meta.stage_positions: expected a list"),
])
def test_bad_calibration_meta_is_refused(session, tmp_path, capsys, change, match):
    from lfio import calibration as calib_io

    path = session / "truth" / "calibration.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    meta.update(change)
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)
    with pytest.raises(calib_io.CalibrationError):
        calib_io.load(path)
    refused(capsys, *recon(session, tmp_path / "r"), match=match)


def test_a_calibration_whose_header_claims_a_huge_psi_is_refused_before_loading(session, tmp_path, capsys):
    import zipfile

    path = session / "truth" / "calibration.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(path, **arrays)
    # rewrite psi.npy's header to claim [3, 5, 5, 100000, 100000, 3] (10^11 values)
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    psi = members["psi.npy"]
    header_len = int.from_bytes(psi[8:10], "little")
    header = psi[10:10 + header_len].decode("latin1")
    old = str(tuple(arrays["psi"].shape))
    new = header.replace(old, "(3, 5, 5, 100000, 100000, 3)")
    new = new.rstrip("\n").ljust(header_len - 1) + "\n"
    members["psi.npy"] = psi[:10] + new.encode("latin1") + psi[10 + header_len:]
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    t = time.perf_counter()
    refused(capsys, *recon(session, tmp_path / "r"), match="height 100000 px: expected 1 to 16384")
    assert time.perf_counter() - t < 5


# -- options out of range ------------------------------------------------------------------------------
CAPTURE = ["capture", "--camera", "sim", "--stage", "sim", "--light", "sim", "--no-progress"]


@pytest.mark.parametrize("argv, option", [
    (CAPTURE + ["--exposure", "0"], "--exposure"),
    (CAPTURE + ["--exposure", "-0.1"], "--exposure"),
    (CAPTURE + ["--positions", "nan,nan"], "--positions"),
    (CAPTURE + ["--positions", "500,500", "1,inf"], "--positions"),
    (CAPTURE + ["--mask-pitch-um", "0"], "--mask-pitch-um"),
    (CAPTURE + ["--mask-zero-um", "nan,0"], "--mask-zero-um"),
    (CAPTURE + ["--views", "0x0"], "--views"),
    (CAPTURE + ["--views", "5"], "--views"),
    (CAPTURE + ["--shots", "0"], "--shots"),
    (CAPTURE + ["--darks", "-1"], "--darks"),
    (CAPTURE + ["--darks", "1000000000"], "--darks"),
    (CAPTURE + ["--gain", "nan"], "--gain"),
    (CAPTURE + ["--settle", "-1"], "--settle"),
    (CAPTURE + ["--size", "0x10"], "--size"),
    (CAPTURE + ["--seed", "-3"], "--seed"),
    (["simulate", "dead-leaves", "--shots", "0"], "--shots"),
    (["simulate", "dead-leaves", "--shots", "1", "--views", "0"], "--views"),
    (["reconstruct", "s", "--calibration", "c.npz", "--device", "tpu9"], "--device"),
    (["reconstruct", "s", "--calibration", "c.npz", "--tile", "-2"], "--tile"),
    (["demo", "--shots", "0"], "--shots"),
    (["demo", "--size", "8x1000000000"], "--size"),
])
def test_options_out_of_range_are_refused_when_parsed(tmp_path, capsys, argv, option):
    out = tmp_path / "out"
    refused(capsys, *argv, "--out", out, match=f"argument {option}: expected")
    assert not out.exists()


def test_exposure_zero_is_not_replaced_by_the_default(tmp_path, capsys):
    # refused, not silently replaced by 0.05 s (as "a.exposure or 0.05" would)
    refused(capsys, *CAPTURE, "--exposure", "0", "--out", tmp_path / "s", match="--exposure: expected seconds > 0")
    assert main([*CAPTURE, "--exposure", "0.02", "--darks", "0", "--size", "8x8", "--out", str(tmp_path / "s")]) == 0
    m = json.loads((tmp_path / "s" / "session.json").read_text())
    assert m["plan"]["exposure"] == 0.02 and {f["exposure"] for f in m["frames"]} == {0.02}


# -- absurd sizes are refused before anything is allocated or looped over ---------------------------
@pytest.mark.parametrize("argv, match", [
    (["simulate", "dead-leaves:1:8x1000000000", "--shots", "1"], "width 1000000000 px: expected 1 to 16384"),
    (["simulate", "dead-leaves:1:16384x16384", "--shots", "1", "--views", "32"], "pixels, more than"),
    (["simulate", "dead-leaves:-1:8x8", "--shots", "1"], "0 <= SEED"),
    (CAPTURE + ["--plan", "calibration", "--shots", "64", "--views", "32x32", "--repeats", "1000"],
     "frames, more than the 100000"),
    (CAPTURE + ["--plan", "calibration", "--shots", "10", "--repeats", "200"], "152008 frames, more than the 100000"),
])
def test_absurd_sizes_are_refused_at_once(tmp_path, capsys, argv, match):
    t = time.perf_counter()
    refused(capsys, *argv, "--out", tmp_path / "out", match=match)
    assert time.perf_counter() - t < 5 and not (tmp_path / "out").exists()


def test_a_manifest_plan_of_a_billion_darks_is_refused_on_resume(tmp_path, capsys):
    s = tmp_path / "s"
    assert main([*CAPTURE, "--darks", "1", "--size", "8x8", "--out", str(s)]) == 0
    edit_manifest(s, lambda m: m["plan"].update(darks=10 ** 9))
    before = snapshot(s)
    t = time.perf_counter()
    refused(capsys, *CAPTURE, "--size", "8x8", "--resume", "--out", s, match="plan.darks: expected an integer")
    assert time.perf_counter() - t < 5 and snapshot(s) == before


# -- outputs are never clobbered ------------------------------------------------------------------------
def test_reconstruct_refuses_an_existing_out_and_overwrite_swaps_it_whole(session, tmp_path, capsys):
    out = tmp_path / "r"
    (out / "views").mkdir(parents=True)
    (out / "views" / "mine.png").write_bytes(b"precious")
    before = snapshot(out)
    refused(capsys, *recon(session, out), match="--out exists and is not empty")
    assert snapshot(out) == before
    rc, _ = run(capsys, *recon(session, out, "--overwrite"))
    assert rc == 0 and (out / "lightfield.npz").is_file() and not (out / "views" / "mine.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r", "s"]       # no temporary left beside it


def test_calibrate_refuses_an_existing_out_file(session, tmp_path, capsys):
    out = tmp_path / "cal.npz"
    out.write_bytes(b"my old calibration")
    refused(capsys, "calibrate", session, "--out", out, match="--out exists and is not empty")
    assert out.read_bytes() == b"my old calibration"


def test_capture_and_simulate_refuse_a_folder_with_orphaned_frames(tmp_path, capsys):
    out = tmp_path / "s"
    (out / "frames").mkdir(parents=True)
    (out / "frames" / "shot_n0_r0.tif").write_bytes(b"an orphaned frame")
    before = snapshot(out)
    refused(capsys, *CAPTURE, "--size", "8x8", "--out", out, match="--out exists and is not empty")
    refused(capsys, "simulate", "dead-leaves:1:8x8", "--shots", "1", "--out", out, match="--out exists")
    assert snapshot(out) == before
    assert main([*CAPTURE, "--size", "8x8", "--darks", "0", "--overwrite", "--out", str(out)]) == 0
    assert (out / "session.json").is_file() and (out / "frames" / "shot_n0_r0.tif").read_bytes()[:2] in (b"II", b"MM")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


def test_permission_denied_is_one_line(tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root ignores file permissions")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        refused(capsys, "simulate", "dead-leaves:1:8x8", "--shots", "1", "--out", ro / "s", match="permission denied")
    finally:
        ro.chmod(0o700)


def test_overwrite_never_replaces_an_input(session, tmp_path, capsys):
    before = snapshot(session)
    for out in (session, tmp_path):                  # the session itself, and a folder holding it
        refused(capsys, *recon(session, out, "--overwrite"), match="is or holds the input")
    refused(capsys, "simulate", session / "truth" / "lightfield.npz", "--shots", "1", "--overwrite", "--out",
            session / "truth", match="is or holds the input")
    assert snapshot(session) == before


def test_a_model_config_out_of_range_is_refused_before_the_network_is_built(session, tmp_path, capsys):
    from recon.models import save_model
    from recon.unrolled import ModelConfig, UnrolledHQS

    save_model(tmp_path / "m", UnrolledHQS(ModelConfig(iterations=1, features=4)), {"n_shots": [2]})
    doc = json.loads((tmp_path / "m.json").read_text())
    doc["config"]["features"] = 10 ** 9                # would allocate terabytes of weights
    (tmp_path / "m.json").write_text(json.dumps(doc))
    t = time.perf_counter()
    refused(capsys, "reconstruct", session, "--calibration", session / "truth" / "calibration.npz", "--model",
            tmp_path / "m.safetensors", "--out", tmp_path / "r", match="m.json: config.features: expected an integer")
    assert time.perf_counter() - t < 10 and not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv, option", [
    (["train", "c.toml", "--device", "tpu9"], "--device"), (["train", "c.toml", "--steps", "0"], "--steps"),
    (["train", "c.toml", "--threads", "0"], "--threads"), (["bench", "--threads", "-1"], "--threads"),
    (["bench", "--seed", "-1"], "--seed"),
])
def test_train_and_bench_options_are_range_checked(tmp_path, capsys, argv, option):
    refused(capsys, *argv, "--out", tmp_path / "out", match=f"argument {option}: expected")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv", [["capture", "--views", "0x0", "--out", "x"], ["reconstruct"], ["no-such-command"]])
def test_usage_errors_are_one_line(argv, capsys):
    """An option argparse refuses gets one line naming the option and pointing to --help, exit 2."""
    from lfcam.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and err[0].startswith("lfcam") and "--help" in err[0]
