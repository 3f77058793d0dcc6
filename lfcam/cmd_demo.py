"""Run the whole pipeline end to end on the simulated bench, with the shipped models.

1. capture a calibration session (dark, flat-field and point-source shots) on the simulated
   bench, and calibrate ψ from it;
2. capture N shots of a dead-leaves scene with the same bench (same mask, same stage);
3. reconstruct with the shipped CF-HQS model for N (if any) and with the classical baselines,
   using the calibrated ψ and, for comparison, the bench's true ψ;
4. evaluate each against the true scene, and write a summary picture.

Everything goes under --out (default demo_out/); the printed table is also in summary.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

NAME = "demo"
HELP = "run capture -> calibrate -> reconstruct -> evaluate on the simulated bench"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_out", help="output folder (default demo_out/; replaced pieces are rewritten)")
    p.add_argument("--shots", type=int, default=3, help="number of shots N (default 3)")
    p.add_argument("--size", default="96x128", help="simulated sensor HxW (default 96x128)")
    p.add_argument("--seed", type=int, default=1, help="bench seed: mask, scene, noise (default 1)")
    p.add_argument("--methods", default="cf-hqs,hqs-tv,min-norm",
                   help="comma-separated methods to compare (default cf-hqs,hqs-tv,min-norm)")


def _step(title: str):
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def run(a: argparse.Namespace) -> int:
    import shutil

    from lfcam.cli import main as lfcam
    from lfcam.errors import UserError
    from recon.methods import make_method
    from recon.models import ModelError

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("calibration_session", "shots_session", "truth_cal", "truth_shots", "recon"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    common = ["--camera", "sim", "--stage", "sim", "--light", "sim", "--shots", str(a.shots),
              "--size", a.size, "--seed", str(a.seed), "--no-progress"]
    timings = {}

    t = _step("1. calibration session on the simulated bench")
    if lfcam(["capture", *common, "--plan", "calibration", "--out", str(out / "calibration_session"),
              "--truth", str(out / "truth_cal")]) != 0:
        raise UserError("capturing the calibration session failed")
    timings["capture calibration"] = time.perf_counter() - t

    t = _step("2. calibrate psi")
    cal = out / "calibration.npz"
    if lfcam(["calibrate", str(out / "calibration_session"), "--out", str(cal)]) != 0:
        raise UserError("calibration failed")
    timings["calibrate"] = time.perf_counter() - t

    t = _step(f"3. capture {a.shots} shots of a scene")
    if lfcam(["capture", *common, "--plan", "shots", "--out", str(out / "shots_session"),
              "--truth", str(out / "truth_shots")]) != 0:
        raise UserError("capturing the shots failed")
    timings["capture shots"] = time.perf_counter() - t

    truth_lf = out / "truth_shots" / "lightfield.npz"
    rows = []
    first = True
    for method in a.methods.split(","):
        try:
            make_method(method, a.shots)
        except ModelError as e:
            print(f"\n(skipping {method}: {e})")
            continue
        variants = [("calibrated", cal)]
        if first:   # the best method also with the bench's true ψ: what calibration costs
            variants.append(("true", out / "truth_shots" / "calibration.npz"))
            first = False
        for psi_name, cal_path in variants:
            dest = out / "recon" / f"{method}-{psi_name}"
            t = _step(f"4. reconstruct with {method}, {psi_name} psi")
            if lfcam(["reconstruct", str(out / "shots_session"), "--calibration", str(cal_path),
                      "--method", method, "--out", str(dest)]) != 0:
                raise UserError(f"reconstruction with {method} failed")
            elapsed = time.perf_counter() - t
            res = _evaluate(dest / "lightfield.npz", truth_lf)
            rows.append({"method": method, "psi": psi_name, "seconds": round(elapsed, 2), **res})
    _summary_picture(out, rows, truth_lf)
    (out / "summary.json").write_text(json.dumps({"timings": timings, "results": rows}, indent=2))
    print("\n== summary (PSNR against the true scene)")
    print(f"{'method':<10} {'psi':<11} {'PSNR':>8} {'SSIM':>7} {'EPI-SSIM':>9} {'time':>7}")
    for r in rows:
        print(f"{r['method']:<10} {r['psi']:<11} {r['psnr']:>6.2f}dB {r['ssim']:>7.4f} {r['epi_ssim']:>9.4f} {r['seconds']:>6.1f}s")
    print(f"\nwrote {out}/ (sessions, calibration.npz, calibration_report.png, recon/*/preview.png, summary.png)")
    return 0


def _evaluate(recon_path: Path, truth_path: Path) -> dict:
    from lfio.lightfield import load_npz
    from recon import metrics

    rec, _ = load_npz(recon_path)
    truth, _ = load_npz(truth_path)
    return {"psnr": round(metrics.psnr(rec, truth), 3), "ssim": round(metrics.ssim(rec, truth), 4),
            "epi_ssim": round(metrics.epi_ssim(rec, truth), 4)}


def _summary_picture(out: Path, rows: list[dict], truth_path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lfio.atomic import atomic_path
    from lfio.lightfield import load_npz
    from recon.pipeline import preview

    truth, _ = load_npz(truth_path)
    panels = [("truth", preview(truth))]
    for r in rows:
        rec, _ = load_npz(out / "recon" / f"{r['method']}-{r['psi']}" / "lightfield.npz")
        panels.append((f"{r['method']} ({r['psi']} ψ): {r['psnr']:.2f} dB", preview(rec)))
    cols = 3
    nrows = -(-len(panels) // cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.4 * nrows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (title, img) in zip(axes.flat, panels):
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
    fig.suptitle("central view, horizontal EPI (below), vertical EPI (right)", fontsize=10)
    fig.tight_layout()
    with atomic_path(out / "summary.png", suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)
