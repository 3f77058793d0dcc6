"""scenes.source.load: scene specs rendered here, light-field files read through lfio."""
import numpy as np
import pytest

from lfio.lightfield import LightFieldError, save_npz
from scenes import dead_leaves
from scenes.source import is_scene_spec, load


def test_a_scene_spec_renders_its_seed_size_and_views():
    lf, meta = load("dead-leaves:4:20x24")
    assert lf.shape == (5, 5, 20, 24, 3) and lf.dtype == np.float32
    assert meta == {"source": "dead-leaves", "seed": 4, "shape": [20, 24]}
    assert np.array_equal(lf, dead_leaves((20, 24), (5, 5), 4))
    small, _ = load("dead-leaves:4:20x24", (3, 3))
    assert small.shape == (3, 3, 20, 24, 3)
    assert not np.array_equal(load("dead-leaves:5:20x24")[0], lf)
    default, meta = load("dead-leaves", (1, 1))                      # seed 0, 128x128
    assert default.shape == (1, 1, 128, 128, 3) and meta["seed"] == 0
    assert is_scene_spec("dead-leaves:1") and not is_scene_spec("Begonia")


@pytest.mark.parametrize("spec, match", [
    ("dead-leaves:x", "bad scene spec 'dead-leaves:x': expected dead-leaves"),
    ("dead-leaves:1:8", "bad scene spec"),
    ("dead-leaves:1:8x8:9", "0 <= SEED < 2\\^32"),
    ("dead-leaves:-1:8x8", "0 <= SEED"),
    ("dead-leavesX:1", "bad scene spec"),
    ("dead-leaves:1:8x1000000000", "width 1000000000 px: expected 1 to 16384"),
])
def test_a_bad_scene_spec_is_a_light_field_error(spec, match):
    with pytest.raises(LightFieldError, match=match):
        load(spec, (1, 1))


def test_files_are_read_by_lfio(tmp_path):
    big = np.random.default_rng(0).random((7, 7, 3, 3, 3)).astype(np.float32)
    save_npz(tmp_path / "big.npz", big)
    crop, _ = load(tmp_path / "big.npz", (5, 5))
    assert np.array_equal(crop, big[1:6, 1:6])
    with pytest.raises(LightFieldError, match="no such file or folder"):
        load(tmp_path / "nowhere")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(LightFieldError, match=r"not a light field \(expected a folder of views, an .npz or dead-leaves"):
        load(tmp_path / "notes.txt")
