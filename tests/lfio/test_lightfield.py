import json

import cv2
import numpy as np
import pytest

from lfio.lightfield import LightFieldError, detect_layout, load, load_npz, read_views, save_npz, write_views


def _write_grid(folder, names, R, C, shape=(6, 7), channels=3, dtype=np.uint8, seed=0):
    """Write an R×C grid; pixel (0,0,channel 0) encodes the view index so crops can be checked."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    top = 255 if dtype == np.uint8 else 65535
    truth = {}
    for r in range(R):
        for c in range(C):
            img = rng.integers(0, top, size=shape + (channels,), dtype=dtype)
            img[0, 0, :] = r * C + c
            cv2.imwrite(str(folder / names(r, c)), img)
            truth[(r, c)] = img
    return truth


LAYOUTS = {
    "lytro": lambda r, c: f"lf_{r + 1}_{c + 1}.png",
    "linkoping": lambda r, c: f"TM_{r + 1:02d}_{c + 1:02d}.png",
    "hci": lambda r, c: f"input_Cam{r * 9 + c:03d}.png",
}


@pytest.mark.parametrize("layout,grid", [("lytro", 8), ("linkoping", 7), ("hci", 9)])
def test_each_layout_is_detected_and_centrally_cropped(tmp_path, layout, grid):
    truth = _write_grid(tmp_path / layout, LAYOUTS[layout], grid, grid)
    assert detect_layout(tmp_path / layout) == layout
    lf, meta = read_views(tmp_path / layout, (5, 5))
    assert lf.shape == (5, 5, 6, 7, 3) and lf.dtype == np.float32
    r0 = (grid - 5) // 2
    assert meta["crop_start"] == [r0, r0]
    # BGR on disk -> RGB in memory, scaled by 255
    src = truth[(r0 + 1, r0 + 2)]
    assert np.allclose(lf[1, 2], src[..., ::-1] / 255.0)


def test_rgba_and_16_bit(tmp_path):
    truth = _write_grid(tmp_path / "a", LAYOUTS["lytro"], 5, 5, channels=4, dtype=np.uint16)
    lf, _ = read_views(tmp_path / "a", (5, 5))
    bgr = truth[(3, 4)][..., :3]
    assert np.allclose(lf[3, 4], bgr[..., ::-1] / 65535.0)


def test_missing_view_mixed_sizes_unknown_layout(tmp_path):
    _write_grid(tmp_path / "m", LAYOUTS["lytro"], 5, 5)
    (tmp_path / "m" / "lf_3_3.png").unlink()
    with pytest.raises(LightFieldError, match="missing"):
        read_views(tmp_path / "m", (5, 5))
    _write_grid(tmp_path / "s", LAYOUTS["lytro"], 5, 5)
    cv2.imwrite(str(tmp_path / "s" / "lf_2_2.png"), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(LightFieldError, match="differs"):
        read_views(tmp_path / "s", (5, 5))
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / "view.png").write_bytes(b"x")
    with pytest.raises(LightFieldError, match="unknown light field layout"):
        read_views(tmp_path / "u")
    with pytest.raises(LightFieldError, match="only 5x5"):
        read_views(tmp_path / "s", (7, 7))


def test_corrupt_view_file(tmp_path):
    _write_grid(tmp_path / "c", LAYOUTS["lytro"], 5, 5)
    (tmp_path / "c" / "lf_1_1.png").write_bytes(b"not a png")
    with pytest.raises(LightFieldError, match="corrupt"):
        read_views(tmp_path / "c")


def test_npz_and_png_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    lf = rng.random((5, 5, 4, 6, 3)).astype(np.float32)
    save_npz(tmp_path / "x.npz", lf, {"note": "hi"})
    back, meta = load_npz(tmp_path / "x.npz")
    assert np.array_equal(back, lf) and meta["note"] == "hi" and meta["format_version"] == 1
    write_views(tmp_path / "views", lf)
    again, m = read_views(tmp_path / "views", (5, 5))
    assert m["layout"] == "lytro"
    assert np.abs(again - lf).max() <= 0.5 / 65535 + 1e-7
    # overwriting replaces the folder as a whole
    write_views(tmp_path / "views", lf[:, :, :2])
    assert read_views(tmp_path / "views")[0].shape == (5, 5, 2, 6, 3)


def test_bad_npz_files(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"garbage")
    with pytest.raises(LightFieldError, match="corrupt"):
        load_npz(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(LightFieldError, match="no 'lf'"):
        load_npz(tmp_path / "other.npz")
    np.savez(tmp_path / "shape.npz", lf=np.zeros((5, 5, 4, 4)), meta=np.array(json.dumps({})))
    with pytest.raises(LightFieldError, match="expected shape"):
        load_npz(tmp_path / "shape.npz")
    bad = np.zeros((5, 5, 2, 2, 3), np.float32)
    bad[0, 0, 0, 0, 0] = np.nan
    with pytest.raises(LightFieldError, match="NaN"):
        save_npz(tmp_path / "nan.npz", bad)
    assert not (tmp_path / "nan.npz").exists()
    with pytest.raises(LightFieldError, match="no such"):
        load(tmp_path / "nowhere")


def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch):
    lf = np.zeros((5, 5, 2, 2, 3), np.float32)
    save_npz(tmp_path / "keep.npz", lf, {"v": 1})

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", boom)
    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(KeyboardInterrupt):
        save_npz(tmp_path / "keep.npz", lf + 1, {"v": 2})
    assert load_npz(tmp_path / "keep.npz")[1]["v"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["keep.npz"]


def test_npz_crop_and_scene_specs_are_not_files(tmp_path):
    big = np.random.default_rng(0).random((7, 7, 3, 3, 3)).astype(np.float32)
    save_npz(tmp_path / "big.npz", big)
    crop, _ = load(tmp_path / "big.npz", (5, 5))
    assert np.array_equal(crop, big[1:6, 1:6])
    for spec in ("dead-leaves:4:20x24", "dead-leaves:x"):      # the file formats render no scene
        with pytest.raises(LightFieldError, match=r"scene spec.*read by scenes\.source\.load") as e:
            load(spec)
        assert "\n" not in str(e.value)


def test_written_files_get_ordinary_permissions(tmp_path):
    import os
    import stat

    lf = np.zeros((5, 5, 2, 2, 3), np.float32)
    save_npz(tmp_path / "p.npz", lf)
    write_views(tmp_path / "v", lf)
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE((tmp_path / "p.npz").stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE((tmp_path / "v").stat().st_mode) == 0o777 & ~mask
