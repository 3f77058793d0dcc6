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


def test_a_periodic_spec_holds_the_tile_and_round_trips():
    g = torch.Generator().manual_seed(2)
    t = torch.rand(4, 4, 3, generator=g)
    spec = cfa.periodic_spec(t)
    assert spec.startswith("periodic:4x4:") and len(spec.split(",")) == 48
    assert cfa.period(spec) == 4 and cfa.period("RGGB") == 2 and cfa.period("mono") == 1
    back = cfa.make(spec, (9, 7))
    assert back.shape == (9, 7, 3)
    assert torch.allclose(back[4:8, 4:7], t[:, :3], atol=5e-7)
    assert cfa.period_of(back.numpy()) == 4 and cfa.period_of(cfa.bayer((6, 6)).numpy()) == 2
    assert cfa.periodic_spec(cfa.tile(spec)) == spec                     # a fixed point: 6 decimals
    assert cfa.describe(spec).startswith("periodic 4x4") and cfa.describe("RGGB") == "RGGB"


def test_a_cfa_table_gives_the_spec_of_its_tile():
    t = torch.tensor([[[1.0, 0.25, 0.0], [0.5, 0.5, 0.5]], [[0.0, 0.0, 1.0], [0.123456, 0.9, 0.1]]])
    rows = ["row,col,R,G,B"] + [f"{i},{j},{t[i, j, 0]:.6f},{t[i, j, 1]:.6f},{t[i, j, 2]:.6f}"
                                for i in range(2) for j in range(2)]
    assert cfa.spec_from_csv("\n".join(reversed(rows[1:])).join([rows[0] + "\n", "\n"])) == cfa.periodic_spec(t)
    with pytest.raises(ValueError, match="every pixel"):
        cfa.spec_from_csv("\n".join(rows[:-1]))
    with pytest.raises(ValueError, match="header"):
        cfa.spec_from_csv("\n".join(rows[1:]))


@pytest.mark.parametrize("bad", ["periodic:4x4:0.5", "periodic:2x3:" + ",".join(["0.5"] * 18),
                                 "periodic:1x1:0.5,2,0.5", "periodic:1x1:0.5,nan,0.5", "periodic:9x9:" + ",".join(["1"] * 243),
                                 "periodic:oops"])
def test_a_bad_periodic_spec_is_refused(bad):
    with pytest.raises(ValueError, match="bad periodic CFA"):
        cfa.make(bad, (4, 4))
