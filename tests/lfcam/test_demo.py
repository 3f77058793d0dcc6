"""lfcam demo: the sample scene and report.html, on outputs made small (the full demo takes minutes)."""
import argparse
import re

import numpy as np
import pytest

from lfcam import cmd_demo
from lfcam.cli import main
from lfio.lightfield import load_npz, save_npz
from recon import bench


def test_sample_scene_is_the_shipped_crop(tmp_path):
    p = cmd_demo._sample_scene(tmp_path / "scene.npz", "64x80")
    lf, meta = load_npz(p)
    _, full = bench.load_scene("sample")
    assert lf.shape == (5, 5, 64, 80, 3) and full.shape == (5, 5, 128, 160, 3)
    np.testing.assert_array_equal(lf, full[:, :, 32:96, 40:120])
    assert meta["source"].endswith("begonia_sample.npz")


def test_a_scene_larger_than_the_sample_is_a_user_error(tmp_path, capsys):
    assert main(["demo", "--scene", "sample", "--size", "256x256", "--out", str(tmp_path / "d")]) == 2
    assert "--scene sample" in capsys.readouterr().err


@pytest.fixture()
def demo_out(tmp_path):
    """The files a demo run leaves, at 16x20 px: truth, calibration, two reconstructions, a bench."""
    from recon.simulate import simulate

    out = tmp_path / "demo"
    _, truth = bench.load_scene("dead-leaves:2", (16, 20))
    simulate(truth, out / "truth_shots", 3, seed=1)
    rows = []
    for k, method in enumerate(("cf-hqs", "min-norm")):
        rec = np.clip(truth + np.random.default_rng(k).normal(0, 0.05 * (k + 1), truth.shape), 0, 1)
        save_npz(out / "recon" / f"{method}-calibrated" / "lightfield.npz", rec.astype(np.float32))
        rows.append({"method": method, "psi": "calibrated", "psnr": 25.0 - 10 * k, "ssim": 0.8, "epi_ssim": 0.7,
                     "seconds": 2.0})
    results = [bench.Result(c, 20.0 + i, 0.5, 0.1, 10.0 + i, "demo scene", (5, 5, 16, 20))
               for i, c in enumerate(bench.configurations(3, quick=True)[:3])]
    bench.plot_speed_accuracy(results, out / "bench" / "speed_accuracy.png")
    a = argparse.Namespace(scene="dead-leaves", seed=1, shots=3, bench_size="16x20")
    cmd_demo._report(out, a, "16x20", rows, out / "truth_shots" / "truth" / "lightfield.npz",
                     out / "truth_shots" / "truth" / "calibration.npz", {"capture": 1.0, "calibrate": 3.0}, results)
    return out


def test_demo_writes_a_self_contained_report(demo_out):
    html = (demo_out / "report.html").read_text(encoding="utf-8")
    assert "cf-hqs (calibrated ψ): 25.00 dB" in html and "How fast" in html and "Speed against accuracy" in html
    assert html.count("<img") == 1 + 2 * 2 + 1       # truth, view + error/PSNR per method, chart (no report png)
    srcs = re.findall(r'src="([^"]*)"', html)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)


def test_demo_report_renders_whole_in_a_browser(demo_out, images_loaded):
    assert images_loaded(demo_out / "report.html") == (6, 6)


def test_demo_with_learned_optics_says_which_in_the_report_and_summary(tmp_path, demo_out):
    from optics.learned import LearnedOptics
    from recon.models import save_model
    from recon.unrolled import ModelConfig, UnrolledHQS

    model = UnrolledHQS(ModelConfig(iterations=2, features=8))
    model.optics = LearnedOptics("interpolated", seed=1)
    save_model(tmp_path / "learned", model, {"optics": model.optics.to_json(), "n_shots": [3]})
    a = argparse.Namespace(scene="dead-leaves", seed=1, shots=3, bench_size="16x20",
                           optics=str(tmp_path / "learned.safetensors"), optics_seed=4)
    optics = cmd_demo._optics(a)
    assert optics["mask_seed"] == 4 and len(optics["sha256"]) == 64 and optics["cfa"].startswith("periodic 4x4")
    rows = [{"method": "min-norm", "psi": "calibrated", "psnr": 15.0, "ssim": 0.5, "epi_ssim": 0.4, "seconds": 1.0}]
    cmd_demo._report(demo_out, a, "16x20", rows, demo_out / "truth_shots" / "truth" / "lightfield.npz",
                     demo_out / "truth_shots" / "truth" / "calibration.npz", {"capture": 1.0}, None, optics)
    html = (demo_out / "report.html").read_text(encoding="utf-8")
    assert "learned optics of" in html and optics["sha256"][:12] in html and "RGGB" not in html
    assert "seed 4" in html and "learned optics</title>" in html
    assert cmd_demo._optics(argparse.Namespace(optics=None)) is None


def test_demo_optics_of_a_model_without_them_is_one_line(tmp_path, capsys):
    from recon.models import save_model
    from recon.unrolled import ModelConfig, UnrolledHQS

    save_model(tmp_path / "plain", UnrolledHQS(ModelConfig(iterations=2, features=8)))
    assert main(["demo", "--optics", str(tmp_path / "plain.safetensors"), "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip()
    assert "fixed optics" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "d").exists()
