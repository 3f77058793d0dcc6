import json

import cv2
import numpy as np
import pytest
import torch

from lfcam.cli import main
from lfio import calibration as calib_io
from optics import modulation
from optics.learned import LearnedOptics
from recon.models import save_model
from recon.unrolled import ModelConfig, UnrolledHQS


@pytest.fixture
def learned_model(tmp_path):
    """A tiny, randomly initialised model with learned optics, saved as safetensors + JSON."""
    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    model.optics = LearnedOptics("interpolated", seed=3, view_shift=(2.0, 2.0))
    save_model(tmp_path / "learned", model, {"optics": model.optics.to_json(), "n_shots": [1, 2]})
    return tmp_path / "learned.safetensors", model.optics


def test_export_writes_cfa_csv_16_bit_mask_png_and_its_physical_size(tmp_path, learned_model, capsys):
    path, optics = learned_model
    out = tmp_path / "fab"
    assert main(["export-optics", str(path), "--out", str(out), "--sensor", "16x20", "--views", "3",
                 "--pitch-um", "7.5", "--seed", "4"]) == 0
    rows = (out / "cfa.csv").read_text().splitlines()
    assert rows[0] == "row,col,R,G,B" and len(rows) == 1 + 16
    csv = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    tile = optics.cfa.tile.detach().numpy()
    assert np.allclose(csv[:, 2:], tile.reshape(16, 3), atol=1e-6)
    assert (csv[5, 0], csv[5, 1]) == (1, 1)

    side = json.loads((out / "mask.json").read_text())
    shape = optics.mask_shape(2, (3, 3), (16, 20))          # sized for the most shots the card names
    assert side["shape_px"] == list(shape) and side["pitch_um"] == 7.5 and side["seed"] == 4
    assert side["size_mm"] == pytest.approx([shape[0] * 0.0075, shape[1] * 0.0075])
    png = cv2.imread(str(out / "mask.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (*shape, 3)
    with torch.no_grad():
        mask = optics.draw_mask(shape, torch.Generator().manual_seed(4)).numpy()
    assert np.abs(png[..., ::-1] / 65535 - mask).max() <= 0.5 / 65535 + 1e-7   # RGB, 16-bit quantised
    assert "mask" in capsys.readouterr().out


def test_export_of_a_model_without_learned_optics_is_one_line(tmp_path, capsys):
    save_model(tmp_path / "plain", UnrolledHQS(ModelConfig(iterations=2, features=8)))
    assert main(["export-optics", str(tmp_path / "plain.safetensors"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "fixed optics" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_simulate_renders_shots_through_the_learned_optics(tmp_path, learned_model):
    path, optics = learned_model
    out = tmp_path / "s"
    assert main(["simulate", "dead-leaves:1:16x16", "--shots", "2", "--views", "3", "--optics", str(path),
                 "--seed", "5", "--no-progress", "--out", str(out)]) == 0
    cal = calib_io.load(out / "truth" / "calibration.npz")
    with torch.no_grad():
        psi = optics.psi(2, (3, 3), (16, 16), torch.Generator().manual_seed(5)).numpy()
    assert np.allclose(cal.psi, psi * modulation.aperture_fraction((3, 3)), atol=1e-6)
    assert cal.meta["model"]["learned_optics"] == optics.to_json()
    # the learned CFA is in ψ: its transmittance is not Bayer's one-hot; the session and calibration name it
    assert float((cal.psi.sum(axis=(0, 1, 2)) > 0).mean()) == 1.0
    from lfio.session import Session
    from optics.cfa import periodic_spec
    assert Session.open(out).sensor.cfa == cal.cfa == periodic_spec(optics.cfa.tile)
