"""Run the whole pipeline end to end on the simulated bench, with the shipped models.

1. capture a calibration session (dark, flat-field and point-source shots) on the simulated
   bench, and calibrate ψ from it;
2. capture N shots of a scene with the same bench (same mask, same stage): a dead-leaves scene
   (default, the fastest), or with --scene sample the shipped crop of the real light field Begonia
   (scenes/data/README.md);
3. reconstruct with the shipped CF-HQS model for N (if any) and with the classical baselines,
   using the calibrated ψ and, for comparison, the bench's true ψ;
4. evaluate each against the true scene, and write a summary picture;
5. time and score every quick-bench configuration for N on a small crop of the scene
   (``lfcam bench --quick``), for the speed-accuracy chart;
6. write report.html: one self-contained page (open it in a browser) with the views and EPIs of
   the truth and of each method, error maps, per-view PSNR, the calibration verdict and residuals,
   the time of each stage, the speed-accuracy chart, and what the numbers mean.

With --optics MODEL (a model trained with learned optics, ``data.optics = "learned"``) the bench's
CFA is the model's learned 4×4 tile and its mask the instance of the model's mask distribution that
``lfcam export-optics`` writes (seed --optics-seed): capture, calibrate and reconstruct run on those
optics, cf-hqs reconstructs with MODEL's network from the calibrated ψ, and the report says which
optics were used. The speed-accuracy bench (5) then renders its shots through the same optics.

Everything goes under --out (default demo_out/); the printed table is also in summary.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from lfio import schema as sc

NAME = "demo"
HELP = "run capture -> calibrate -> reconstruct -> evaluate on the simulated bench; writes report.html"

SCENES = ("dead-leaves", "sample")
DEFAULT_SIZES = {"dead-leaves": "96x128", "sample": "128x160"}
BENCH_SIZE = "48x64"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_out",
                   help="output folder (default demo_out/; refused if it exists and is not empty, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out: the new one is built beside it and swapped in whole")
    p.add_argument("--shots", type=sc.count(1, sc.MAX_SHOTS), default=3, help="number of shots N (default 3)")
    p.add_argument("--scene", choices=SCENES, default="dead-leaves",
                   help="dead-leaves (default, fastest) or sample (the shipped crop of the real light field Begonia)")
    p.add_argument("--size", type=_size_text, default=None,
                   help="simulated sensor HxW (default 96x128 for dead-leaves, 128x160 for the sample; "
                        "the sample is cropped to a smaller size)")
    p.add_argument("--seed", type=sc.seed(), default=1, help="bench seed: mask, scene, noise (default 1)")
    p.add_argument("--methods", default="cf-hqs,hqs-tv,min-norm",
                   help="comma-separated methods to compare (default cf-hqs,hqs-tv,min-norm)")
    p.add_argument("--bench-size", type=_size_text, default=BENCH_SIZE,
                   help=f"HxW centre crop the speed-accuracy bench runs on (default {BENCH_SIZE})")
    p.add_argument("--no-bench", action="store_true", help="skip the speed-accuracy bench (no chart in the report)")
    p.add_argument("--optics", metavar="MODEL", default=None,
                   help="run the bench with MODEL's learned optics (its 4x4 CFA and a mask instance of its mask "
                        "distribution, as lfcam export-optics writes them) instead of RGGB Bayer and a U(0, 1) mask; "
                        "cf-hqs then reconstructs with MODEL's network from the calibrated psi")
    p.add_argument("--optics-seed", type=sc.seed(), default=0, metavar="S",
                   help="seed of the learned mask instance (default 0, export-optics' default)")


def _size_text(text: str) -> str:
    h, w = sc.hw_size()(text)       # range-checked; the capture command parses it again
    return f"{h}x{w}"


def _step(title: str):
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def run(a: argparse.Namespace) -> int:
    from lfio.atomic import output_dir

    optics = _optics(a)          # a model without learned optics is refused before anything is written
    with output_dir(a.out, a.overwrite) as out:     # an old --out stays whole until the new one is
        return _run(a, out, optics)


def _run(a: argparse.Namespace, out: Path, optics: dict | None = None) -> int:
    from lfcam.cli import main as lfcam
    from lfcam.errors import UserError
    from recon.methods import make_method
    from recon.models import ModelError
    size = a.size or DEFAULT_SIZES[a.scene]
    common = ["--camera", "sim", "--stage", "sim", "--light", "sim", "--shots", str(a.shots),
              "--size", size, "--seed", str(a.seed), "--no-progress"]
    if optics is not None:
        common += ["--optics", str(a.optics), "--optics-seed", str(a.optics_seed)]
        print(f"learned optics of {a.optics}: {optics['cfa']}, mask instance seed {a.optics_seed}")
    scene_args = []
    if a.scene == "sample":
        scene_args = ["--scene", str(_sample_scene(out / "scene" / "begonia_sample.npz", size))]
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

    t = _step(f"3. capture {a.shots} shots of a scene ({a.scene})")
    if lfcam(["capture", *common, *scene_args, "--plan", "shots", "--out", str(out / "shots_session"),
              "--truth", str(out / "truth_shots")]) != 0:
        raise UserError("capturing the shots failed")
    timings["capture shots"] = time.perf_counter() - t

    truth_lf = out / "truth_shots" / "lightfield.npz"
    rows = []
    first = True
    for method in a.methods.split(","):
        # with learned optics the network is the optics model's own (it only sees the calibrated ψ)
        model = ["--model", str(a.optics)] if optics is not None and method == "cf-hqs" else []
        try:
            make_method(method, a.shots, *(model[1:]))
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
                      "--method", method, *model, "--out", str(dest)]) != 0:
                raise UserError(f"reconstruction with {method} failed")
            elapsed = time.perf_counter() - t
            timings[f"reconstruct {method} ({psi_name} psi)"] = elapsed
            res = _evaluate(dest / "lightfield.npz", truth_lf)
            rows.append({"method": method, "psi": psi_name, "seconds": round(elapsed, 2), **res,
                         **({"model": str(a.optics)} if model else {})})
    _summary_picture(out, rows, truth_lf)
    bench_results = None
    if not a.no_bench:
        t = _step(f"5. quick speed-accuracy bench, N = {a.shots}, {a.bench_size} crop")
        bench_results = _quick_bench(out / "bench", truth_lf, a.shots, a.bench_size, a.scene, a.optics)
        timings["speed-accuracy bench"] = time.perf_counter() - t
    (out / "summary.json").write_text(json.dumps({"timings": timings, "results": rows,
                                                  **({} if optics is None else {"optics": optics})}, indent=2))
    _step("6. report")
    _report(out, a, size, rows, truth_lf, cal, timings, bench_results, optics)
    print("\n== summary (PSNR against the true scene)")
    print(f"{'method':<10} {'psi':<11} {'PSNR':>8} {'SSIM':>7} {'EPI-SSIM':>9} {'time':>7}")
    for r in rows:
        print(f"{r['method']:<10} {r['psi']:<11} {r['psnr']:>6.2f}dB {r['ssim']:>7.4f} {r['epi_ssim']:>9.4f} {r['seconds']:>6.1f}s")
    if optics is not None:
        print(f"optics: learned, {a.optics} (sha256 {optics['sha256'][:12]}...), mask seed {a.optics_seed}")
    print(f"\nwrote {a.out}/ (sessions, calibration.npz, calibration_report.png, recon/*/preview.png, summary.png, "
          f"bench/)\nopen {a.out}/report.html in a browser")
    return 0


def _optics(a) -> dict | None:
    """What the report and summary.json say of --optics: the model, its sha256, the CFA and the mask seed
    (a model without learned optics is one line)."""
    if not a.optics:
        return None
    from lfcam.errors import UserError
    from lfio.session import sha256_file
    from optics.cfa import describe, periodic_spec
    from recon.models import ModelError, load_optics, resolve

    try:
        optics = load_optics(a.optics)
        digest = sha256_file(resolve(a.optics))
    except ModelError as e:
        raise UserError(str(e)) from None
    t = optics.transmittance()
    return {"model": str(a.optics), "sha256": digest, "mask_seed": a.optics_seed, "ccm_trained": optics.ccm,
            "cfa": describe(periodic_spec(optics.cfa.tile)), "mean_transmittance": round(t["device"], 4)}


def _sample_scene(path: Path, size: str) -> Path:
    """The shipped Begonia sample, centre-cropped to ``size``, as a light field file for the bench."""
    from lfcam.errors import UserError
    from lfio.lightfield import save_npz
    from recon.bench import load_scene, parse_size

    try:
        _, lf = load_scene("sample", parse_size(size))
    except Exception as e:     # a size larger than the sample
        raise UserError(f"--scene sample: {e}") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    save_npz(path, lf, {"source": "scenes/data/begonia_sample.npz", "crop": size})
    return path


def _quick_bench(dest: Path, truth_path: Path, n_shots: int, size: str, scene: str, optics_model=None):
    """``lfcam bench --quick`` for N on a centre crop of the demo's true scene: results, and
    dest/bench.csv and dest/speed_accuracy.png. ``optics_model``: render the shots through that
    model's learned optics (``lfcam bench --optics``)."""
    import numpy as np
    import torch

    from lfio.lightfield import load_npz
    from recon import bench

    lf, _ = load_npz(truth_path)
    h, w = bench.parse_size(size)
    H, W = lf.shape[2:4]
    h, w = min(h, H), min(w, W)
    y, x = (H - h) // 2, (W - w) // 2
    lf = np.ascontiguousarray(lf[:, :, y:y + h, x:x + w])
    name = "demo scene (Begonia sample)" if scene == "sample" else "demo scene (dead leaves)"
    optics = None
    if optics_model:
        from recon.models import load_optics
        optics = load_optics(optics_model)
    results = bench.run_bench([(name, lf)], [n_shots], quick=True, threads=torch.get_num_threads(), optics=optics)
    dest.mkdir(parents=True, exist_ok=True)
    bench.write_csv(results, dest / "bench.csv")
    bench.plot_speed_accuracy(results, dest / "speed_accuracy.png")
    print(f"   {len(results)} configurations; wrote {dest}/bench.csv and speed_accuracy.png")
    return results


def _report(out: Path, a, size: str, rows: list[dict], truth_path: Path, cal: Path, timings: dict,
            bench_results, optics: dict | None = None) -> None:
    from lfcam import report
    from lfio import calibration as calib_io
    from lfio.lightfield import load_npz

    truth, _ = load_npz(truth_path)
    recons = [(r, load_npz(out / "recon" / f"{r['method']}-{r['psi']}" / "lightfield.npz")[0]) for r in rows]
    scene = ("a crop of the real light field Begonia (scenes/data/README.md)" if a.scene == "sample"
             else f"a dead-leaves scene (seed {a.seed})")
    if optics is None:
        hw = "RGGB Bayer filter, a mask of U(0, 1) transmittances"
    else:
        hw = (f"the learned optics of {optics['model']} (sha256 {optics['sha256'][:12]}…): its {optics['cfa']} "
              f"colour filter and the instance of its learned mask distribution of seed {optics['mask_seed']}, "
              f"as lfcam export-optics writes them for a lab to order; cf-hqs reconstructs with that model's network")
    intro = (f"lfcam simulated a camera with a colour-coded mask on a moving stage ({size} px sensor, "
             f"{report.esc(hw)}, 5×5 views). It captured a calibration session and calibrated the optical modulation ψ from "
             f"it, then captured N = {a.shots} monochrome shot(s) of {report.esc(scene)}, and reconstructed the 5×5-view "
             f"colour light field with each method, from the calibrated ψ (and, for the first method, from the "
             f"bench's true ψ). Every figure below is measured against the true scene.")
    body = report.demo_html(
        intro=intro, rows=rows, truth=truth, recons=recons,
        calibration_meta=calib_io.load(cal, compact=True).meta, calibration_png=out / "calibration_report.png",
        timings=timings, bench_results=bench_results,
        bench_chart=out / "bench" / "speed_accuracy.png" if bench_results else None,
        bench_note=f"lfcam bench --quick on the central {a.bench_size} px of the same scene, N = {a.shots}, "
                   + ("noiseless shots of independent ψ (the training model)" if optics is None else
                      f"noiseless shots through the learned optics (a fresh draw of their {optics['ccm_trained']} ψ)")
                   + "; times scaled to a 376×541 px light field.")
    title = f"lfcam demo: {a.scene}, N = {a.shots}" + ("" if optics is None else ", learned optics")
    report.write_page(out / "report.html", title, body)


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
