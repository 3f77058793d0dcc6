"""calibrate.pipeline: the named stages are timed and logged, and the result is pinned to a reference.

Any change to the arithmetic of the pipeline moves the reference figures (they agree to ~1e-12 between 1
and 2 threads); a change that is meant to move them is checked against the bench's truth first."""
import re

import numpy as np
import pytest

# auto on the pinhole bench (tests/calibrate/conftest.py): Σψ per shot, Σ psi_std, Σ flat, bad pixels,
# flat-field residual (ψ 0.856 % from the bench's truth)
REFERENCE = ([12668.89164740406, 12651.35427354183], 108.34889892372303, 3069.007073223591, 7,
             0.008124752374469666)


def test_stages_are_timed_and_the_result_matches_the_reference(pinhole_bench):
    from calibrate.pipeline import calibrate

    lines = []
    cal, summ = calibrate(pinhole_bench["cal"], model="auto", log=lines.append)
    assert summ.model == "parametric"
    stages = ["dark_flat", "points", "crop_fit", "gains", "select", "parametric", "render", "checks"]
    assert list(summ.timings) == [f"{s}_s" for s in stages] + ["total_s"]
    assert cal.meta["timings"]["total_s"] >= sum(cal.meta["timings"][f"{s}_s"] for s in stages) - 0.01
    for s in stages + ["total"]:
        assert sum(line.startswith(f"  {s.replace('_', ' ')}: ") and line.endswith(" s") for line in lines) == 1
    # numbers for people: no float repr (7+ significant digits) and no -0.0 in the log
    long = [line for line in lines for x in re.findall(r"-?\d+\.\d+", line)
            if len(x.lstrip("-").replace(".", "").lstrip("0")) >= 7 or x == "-0.0"]
    assert not long, long
    assert any(line.startswith("  registration: view shift (") for line in lines)
    psi_sums, std_sum, flat_sum, n_bad, flat_rms = REFERENCE
    assert cal.psi.astype(np.float64).sum((1, 2, 3, 4, 5)) == pytest.approx(psi_sums, rel=1e-6)
    assert cal.psi_std.astype(np.float64).sum() == pytest.approx(std_sum, rel=1e-6)
    assert cal.flat.astype(np.float64).sum() == pytest.approx(flat_sum, rel=1e-6)
    assert int(cal.bad_pixels.sum()) == n_bad
    assert cal.meta["residuals"]["flat_field_rms"] == pytest.approx(flat_rms, rel=1e-6)


def test_an_open_session_keeps_its_verify_setting(pinhole_bench, tmp_path):
    """A Session opened with verify=False is used as given (not re-opened with checksums on)."""
    import shutil

    from calibrate.pipeline import calibrate
    from lfio.session import Session

    root = tmp_path / "cal"
    shutil.copytree(pinhole_bench["cal"], root)
    manifest = root / "session.json"
    text = manifest.read_text()
    sha = Session.open(root).by_role("dark")[0].sha256
    manifest.write_text(text.replace(sha, ("0" if sha[0] != "0" else "1") + sha[1:]))   # one frame "corrupt"
    with pytest.raises(Exception, match="sha256|checksum"):
        calibrate(root, model="per-pixel", log=lambda *a: None)
    cal, _ = calibrate(Session.open(root, verify=False), model="per-pixel", log=lambda *a: None)
    assert np.isfinite(cal.psi).all()
