import numpy as np
import pytest
import torch

from lfio.calibration import Calibration, CalibrationError, CompactPsi, load, save
from optics import cfa, modulation


def _calibration(cfa_map, N=2, shape=(6, 8), std=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    psi = modulation.independent(N, (3, 3), cfa_map, g).numpy()
    H, W = shape
    return Calibration(psi=psi, dark=np.zeros((H, W), np.float32), flat=np.ones((H, W), np.float32),
                       bad_pixels=np.zeros((H, W), bool), meta={"cfa": "RGGB", "exposure": 0.5},
                       psi_std=(0.01 * psi) if std else None)


def test_compact_load_streams_bayer_psi_without_its_zeros(tmp_path):
    cal = _calibration(cfa.bayer((6, 8), "GRBG"))
    save(tmp_path / "c.npz", cal)
    got = load(tmp_path / "c.npz", compact=True)
    assert isinstance(got.psi, CompactPsi) and got.psi_std is None
    assert got.psi.values.shape == (2, 3, 3, 6, 8) and got.psi.values.dtype == np.float32
    assert got.n_shots == 2 and got.views == (3, 3) and got.shape == (6, 8)
    assert np.array_equal(got.psi.dense(), cal.psi)                             # exact
    assert np.array_equal(got.psi.dense(slice(1, 4), slice(2, 7)), cal.psi[:, :, :, 1:4, 2:7])
    assert np.array_equal(got.psi.colour[:2, :2], [[1, 0], [2, 1]])             # G R / B G
    dense = load(tmp_path / "c.npz")
    assert isinstance(dense.psi, np.ndarray) and dense.psi_std is not None
    assert CompactPsi.from_dense(cal.psi).values.tobytes() == got.psi.values.tobytes()


def test_mono_psi_stays_dense(tmp_path):
    cal = _calibration(cfa.mono((6, 8)), std=False)
    save(tmp_path / "m.npz", cal)
    got = load(tmp_path / "m.npz", compact=True)
    assert isinstance(got.psi, np.ndarray) and np.array_equal(got.psi, cal.psi)
    assert CompactPsi.from_dense(cal.psi) is None


def test_compact_load_refuses_nan_and_a_corrupt_file(tmp_path):
    cal = _calibration(cfa.bayer((6, 8)))
    cal.psi[1, 0, 0, 2, 2, 0] = np.nan          # at a pixel's own colour (R at an even row/column)
    np.savez_compressed(tmp_path / "nan.npz", psi=cal.psi, dark=cal.dark, flat=cal.flat,
                        bad_pixels=cal.bad_pixels, meta=np.array("{}"))
    with pytest.raises(CalibrationError, match="NaN"):
        load(tmp_path / "nan.npz", compact=True)
    good = tmp_path / "good.npz"
    save(good, _calibration(cfa.bayer((6, 8))))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CalibrationError, match="corrupt"):
        load(cut, compact=True)
