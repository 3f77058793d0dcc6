"""benchmarks/optics_table.py (Table 4): the learned row renders through the model's own optics,
the shots carry the exact Eq. 36 noise, and a missing model is a dash with a note."""
import csv
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lfio.lightfield import save_npz
from optics import noise
from optics.layout import lf_to_channels, psi_to_channels
from optics.learned import LearnedOptics
from optics.sensing import SensingOperator
from recon.models import save_model
from recon.unrolled import ModelConfig, UnrolledHQS
from scenes.source import load

_spec = importlib.util.spec_from_file_location(
    "lfcam_optics_table", Path(__file__).resolve().parents[2] / "benchmarks" / "optics_table.py")
table = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = table
_spec.loader.exec_module(table)


def _optics(seed: int = 1) -> LearnedOptics:
    optics = LearnedOptics("interpolated", seed=seed)
    optics.mask.fit_uniform_(20, seed=seed)
    with torch.no_grad():
        optics.cfa.tile[0, 0] = 0.0             # a filter that passes nothing: a mark of this tile
    return optics


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A tiny learned-optics model (card: g = 0.33, N = 1) and a tiny fixed-optics one."""
    d = tmp_path_factory.mktemp("optics_table")
    torch.manual_seed(0)
    learned = UnrolledHQS(ModelConfig(iterations=1, features=8))
    learned.optics = _optics()
    save_model(d / "learned", learned, {"optics": learned.optics.to_json(), "n_shots": [1], "noise": "g=0.33",
                                        "steps": 7})
    fixed = UnrolledHQS(ModelConfig(iterations=1, features=8))
    save_model(d / "fixed", fixed, {"n_shots": [1, 2], "noise": "none"})
    return d / "learned.safetensors", d / "fixed.safetensors"


def test_the_learned_row_renders_through_the_models_own_cfa(models):
    lf, _ = load("dead-leaves:2:16x16", (5, 5))
    cell = table.Cell(0.33, 2)
    optics = table.learned_optics(str(models[0]), "interpolated")
    assert torch.equal(optics.cfa.tile, _optics().cfa.tile)          # the model file's tile, not a fresh one
    shots, psi = table.render(lf, cell, 0, "interpolated", optics)
    assert np.all(psi[..., 0::4, 0::4, :] == 0) and psi[..., 1::4, 1::4, :].min() > 0
    _, bayer_psi = table.render(lf, cell, 0, "interpolated")           # the fixed row: RGGB, red at (0, 0)
    assert bayer_psi[..., 0::2, 0::2, 0].min() > 0 and np.all(bayer_psi[..., 0::2, 0::2, 1:] == 0)

    swapped = table.learned_optics(str(models[0]), "interpolated")
    with torch.no_grad():
        swapped.cfa.tile.copy_(torch.from_numpy(bayer_psi[0, 0, 0, :4, :4] > 0).float())
    other, _ = table.render(lf, cell, 0, "interpolated", swapped)       # same mask draw and noise, Bayer filters
    assert np.abs(other - shots).mean() > 0.1 * np.abs(shots).mean()
    again, _ = table.render(lf, cell, 0, "interpolated", optics)
    assert np.array_equal(again, shots)                                 # seeded

    independent = table.learned_optics(str(models[0]), "independent")
    assert independent.ccm == "independent" and torch.equal(independent.cfa.tile, optics.cfa.tile)


@pytest.mark.parametrize("gain", [1.0, 0.33])
def test_the_shots_carry_the_exact_eq36_noise(gain):
    """On a constant scene the shots are whole numbers of the Eq. 36 quantisation step (Eq. 37 would
    be continuous), and their spread about the noiseless shots is optics.noise.variance."""
    lf = np.full((5, 5, 32, 32, 3), 0.5, np.float32)
    shots, psi = table.render(lf, table.Cell(gain, 2), 3, "interpolated")
    clean = SensingOperator(psi_to_channels(torch.from_numpy(psi))[None]).A(
        lf_to_channels(torch.from_numpy(lf))[None])[0].double().numpy()
    values = shots.astype(np.float64)
    gaps = np.diff(np.unique(values))
    gaps = gaps[np.abs(gaps / np.median(gaps) - 1) < 0.2]               # neighbouring levels: one DN apart
    step = gaps.mean()                                                  # one DN at the reference scale
    dn = (values - values.min()) / step                                 # away from float32's ulp at ~4000 DN
    assert len(gaps) > 100 and np.abs(dn - np.round(dn)).max() < 0.05
    sensor = noise.SensorNoise(gain=gain)
    # reference scale → sensor units (1 = full well at gain 1): one DN is 1/(g·B) there
    to_sensor = 1.0 / (step * gain * sensor.levels)
    var = noise.variance(torch.from_numpy(clean * to_sensor), sensor).numpy() / to_sensor ** 2
    z = (shots - clean) / np.sqrt(var)
    assert abs(z.mean()) < 0.1 and abs(z.var() - 1) < 0.1, (z.mean(), z.var())


def test_the_table_has_a_dash_and_a_note_where_a_model_is_missing(models, tmp_path, capsys):
    learned, fixed = models
    lf, _ = load("dead-leaves:4:16x16", (5, 5))
    save_npz(tmp_path / "begonia.npz", lf)
    argv = ["--learned", str(learned), "--learned", str(tmp_path / "absent.safetensors"),
            "--fixed", f"g=0.33,N=1:{fixed}", "--fixed", f"g=0.33,N=2:{fixed}", "--gains", "0.33",
            "--shots", "1", "2", "--begonia", str(tmp_path / "begonia.npz"), "--dead-leaves", "1",
            "--dead-leaves-size", "16x16", "--out", str(tmp_path / "t"), "--quiet"]
    assert table.main(argv) == 0
    text = (tmp_path / "t.txt").read_text()
    assert text.startswith("fixed against learned optics (paper Table 4), 20")       # dated
    assert "command: .venv/bin/python benchmarks/optics_table.py --learned" in text
    assert "g = 0.33, N = 2, learned optics: — (no learned-optics model for g = 0.33, N = 2" in text
    assert "absent.safetensors: left out" in text and "(step 7, trained at noise g=0.33)" in text

    rows = list(csv.DictReader(line for line in (tmp_path / "t.csv").open() if not line.startswith("#")))
    assert [(r["n_shots"], r["scene"]) for r in rows] == [
        ("1", "begonia"), ("1", "dead leaves 1"), ("1", "Average"), ("2", "begonia"), ("2", "dead leaves 1"),
        ("2", "Average")]
    n1 = [r for r in rows if r["n_shots"] == "1"]
    for r in n1:
        assert float(r["delta_db"]) == pytest.approx(float(r["learned_psnr_db"]) - float(r["fixed_psnr_db"]),
                                                     abs=2e-3)
    assert float(n1[2]["fixed_psnr_db"]) == pytest.approx(np.mean([float(r["fixed_psnr_db"]) for r in n1[:2]]),
                                                          abs=1e-3)
    n2 = [r for r in rows if r["n_shots"] == "2"]
    assert all(r["learned_psnr_db"] == "" and r["delta_db"] == "" and r["fixed_psnr_db"] for r in n2)
    line = next(t for t in text.splitlines() if t.startswith("begonia "))
    assert line.split()[5:] == ["—", "—"] and float(line.split()[4]) > 0    # N = 2: fixed, then dashes

    assert table.main(argv[:-3] + ["--out", str(tmp_path / "u"), "--quiet"]) == 0     # seeds fixed: the same
    assert (tmp_path / "u.csv").read_text().split("\n")[4:] == (tmp_path / "t.csv").read_text().split("\n")[4:]
