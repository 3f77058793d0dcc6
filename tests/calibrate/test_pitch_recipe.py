"""docs/real-rig.md section 5: the stage-to-mask pitch measured with the calibration plan, on the simulated bench.

Two calibration positions a known stage distance apart; the parametric fit's mask offsets say how many mask
pixels that was. The bench is built with a pitch other than the default, so the recipe must find the bench's."""
import numpy as np
import pytest


def test_two_calibration_positions_measure_the_mask_pitch(tmp_path):
    from lfcam.cli import main
    from lfio.calibration import load

    true_pitch = 12.0                                    # the simulated bench's own; lfcam's default is 10
    common = ["--camera", "sim", "--stage", "sim", "--light", "sim", "--size", "40x48", "--no-progress"]
    assert main(["capture", *common, "--plan", "calibration", "--positions", "500,500", "530,530",
                 "--mask-zero-um", "500,500", "--mask-pitch-um", str(true_pitch), "--out", str(tmp_path / "pc")]) == 0
    assert main(["calibrate", str(tmp_path / "pc"), "--model", "parametric", "--out", str(tmp_path / "pc.npz"),
                 "--quiet", "--no-progress"]) == 0
    # the recipe, as the document gives it
    m = load(tmp_path / "pc.npz").meta
    off = np.array(m["model"]["geometry"]["offsets"])        # fitted mask offsets, mask pixels [row, col]
    um = np.array([p["um"] for p in m["stage_positions"]])   # stage read-back, µm
    pitch = (um[1] - um[0]) / (off[1] - off[0])
    assert pitch == pytest.approx([true_pitch, true_pitch], rel=0.03)
