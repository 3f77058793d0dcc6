import pytest
import torch

from optics import cfa


@pytest.mark.parametrize("phase", cfa.BAYER_PHASES)
def test_bayer_is_one_hot_with_two_greens(phase):
    c = cfa.bayer((6, 8), phase)
    assert c.shape == (6, 8, 3)
    assert torch.all(c.sum(-1) == 1)
    counts = c.sum((0, 1))
    assert counts[1] == 2 * counts[0] == 2 * counts[2]
    # the 2x2 tile reads the phase name row-major
    names = "RGB"
    tile = "".join(names[int(c[y, x].argmax())] for y in range(2) for x in range(2))
    assert tile == phase


def test_periodic_repeats_any_tile_and_mono():
    tile = torch.rand(3, 3, 3)
    c = cfa.periodic(tile, (7, 5))
    assert torch.equal(c[3:6, 3:5], tile[:, :2])
    assert torch.equal(cfa.mono((2, 2)), torch.ones(2, 2, 3))


def test_unknown_pattern_is_refused():
    with pytest.raises(ValueError, match="unknown Bayer pattern"):
        cfa.bayer((2, 2), "RGBG")
