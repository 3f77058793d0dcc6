"""Time and score every reconstruction configuration a user can pick, and chart speed against accuracy.

For each light field and each N in --shots, simulates N noiseless shots through the forward model
(independent ψ, as in training; seed --seed), then reconstructs them with every configuration:
min-norm, hqs-tv at 10, 20 and 30 iterations, ss-hqs, and every shipped cf-hqs model that serves N
at self-ensemble 1, 2 and 8, with and without consistency steps, plus the intermediate iterates
k = 1..K-1 of each cf-hqs model ("anytime" points; kept off the front unless the model was trained
with a loss on every iterate). --quick keeps a handful per N.

Accuracy is PSNR (global, all views and RGB) and EPI-SSIM against the truth. Time is the
reconstruction's wall-clock seconds (--clock cpu: this process's CPU time) with --threads threads,
every configuration in the same process, scaled to one light field of 376x541 px x 5x5 views by the
number of pixels. The work is per pixel, so the scaling is close to linear; small crops overstate
the times somewhat (per-call overheads are scaled too: at 48x64 the learned models by about 30 %,
hqs-tv by up to 1.4-1.8x; docs/benchmarks.md).

--optics MODEL renders the shots through a learned-optics model's CFA and a draw of its mask
distribution (through its own CCM model) instead; the configurations stay the shipped ones. A shipped
model trained with learned optics is always measured on the shots through its own optics, at x1 and
its shipped settings, drawn as a star labelled "learned optics" and kept off the front (another
camera); --stability sweeps it through its own optics too.

LIGHTFIELD: a folder of views, a light field .npz, dead-leaves[:SEED[:HxW]], or "sample" (the
shipped Begonia crop). Default: dead-leaves:1 and sample, both at --size (centre crop).

Writes into --out: bench.csv (first line "# date, machine, threads"), bench.json,
speed_accuracy.png (PSNR against seconds per light field, log x, colour = method, marker = N,
Pareto front per N, the model ladder draft -> standard -> best of each N at the models' shipped
settings, and each model's anytime curve V_1 .. V_K) and bench.html (the chart, the table and what it means; open it in a browser).

    lfcam bench --quick --out bench_out
    lfcam bench ../shared/data/lightfields/val/Begonia dead-leaves:1 --size 48x64 --threads 1 --out b
"""
from __future__ import annotations

import argparse

from lfio import schema as sc

NAME = "bench"
HELP = "time and score every reconstruction configuration; chart PSNR against seconds per light field"

DEFAULT_SIZE = "48x64"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("lightfields", nargs="*", metavar="LIGHTFIELD",
                   help="folder of views, .npz, dead-leaves[:SEED[:HxW]] or sample (default: dead-leaves:1 sample)")
    p.add_argument("--shots", default="1,2,3", help="comma-separated N to bench (default 1,2,3)")
    p.add_argument("--quick", action="store_true", help="a few configurations per N (under 2 minutes at the default size)")
    p.add_argument("--threads", type=sc.count(1, 1024), default=None,
                   help="torch threads for every configuration (default: torch's default, one per core)")
    p.add_argument("--size", default=None,
                   help=f"HxW centre crop of each light field, pixels (default {DEFAULT_SIZE}; with --stability, "
                        "the sweeps' own default)")
    p.add_argument("--methods", default=None,
                   help="comma-separated methods to keep (min-norm, hqs-tv, ss-hqs, cf-hqs; default all)")
    p.add_argument("--seed", type=sc.seed(), default=0, help="seed of ψ (default 0)")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="wall: elapsed time (default); cpu: this process's CPU time, which with --threads 1 is the "
                        "time on an idle core even when other work shares the machine")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (must be empty or new, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace bench files in an existing --out")
    p.add_argument("--stability", action="store_true",
                   help="instead, run the stability sweeps (noise, disparity, ψ model, calibration error, defects)")
    p.add_argument("--save-front", action="store_true",
                   help="also save bench.json as this machine's speed-accuracy front, the one lfcam reconstruct "
                        "--quality/--budget chooses from: $LFCAM_FRONT, else ~/.cache/lfcam/bench.json")
    p.add_argument("--optics", metavar="MODEL", default=None,
                   help="simulate the shots through MODEL's learned optics (its CFA and a draw of its mask "
                        "distribution, seed --seed) instead of independent U(0, 1) x Bayer psi; the configurations "
                        "stay the shipped ones (MODEL's own network is not among them)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_out(out, overwrite: bool) -> None:
    from lfcam.errors import UserError

    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise UserError(f"{out}: exists and is not empty (choose another --out, or pass --overwrite)")


def _parse_shots(text: str) -> list[int]:
    from lfcam.errors import UserError

    try:
        shots = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UserError(f"bad --shots {text!r}: expected comma-separated integers, e.g. 1,2,3") from None
    if not shots or any(n < 1 for n in shots):
        raise UserError(f"bad --shots {text!r}: each N must be at least 1")
    return shots


def _stability(a: argparse.Namespace, shots: list[int]) -> int:
    """``--stability``: the sweeps of :mod:`recon.stability` on the same light fields, N and threads."""
    import importlib.util

    from lfcam.errors import UserError

    if importlib.util.find_spec("recon.stability") is None:
        raise UserError("--stability: the stability sweeps (recon.stability) are not part of this build")
    import torch

    from recon import bench, stability

    try:
        size = bench.parse_size(a.size) if a.size else None
    except ValueError as e:
        raise UserError(str(e)) from None
    keep = [m.strip() for m in a.methods.split(",") if m.strip()] if a.methods else None
    if keep and any(m not in bench.METHOD_ORDER for m in keep):
        raise UserError(f"unknown method in --methods {a.methods!r}; expected {', '.join(bench.METHOD_ORDER)}")
    threads = a.threads or torch.get_num_threads()
    print(f"machine: {bench.machine()}; torch threads: {threads}")
    # each scene with the margin a disparity shear needs around the crop the sweeps reconstruct
    scenes = stability.load_scenes(a.lightfields or bench.DEFAULT_SCENES, size, quick=a.quick)
    cfgs = None if not keep else [c for N in shots for c in stability.stability_configurations(N, a.quick)
                                  if c.method in keep]
    rows = stability.run_stability(scenes, shots, a.out, cfgs, quick=a.quick, threads=threads, size=size,
                                   seed=a.seed, progress=not a.no_progress)
    for line in stability.summary(rows):
        print(line)
    print(f"wrote {a.out}/stability.csv and the charts stability_*.png")
    return 0


def run(a: argparse.Namespace) -> int:
    from pathlib import Path

    from lfcam.errors import UserError

    out = Path(a.out)
    _check_out(out, a.overwrite)
    shots = _parse_shots(a.shots)
    if a.optics and (a.stability or a.save_front):
        raise UserError("--optics benches shots through learned optics; it does not apply to --stability, and "
                        "its figures are not this machine's front (--save-front)")
    if a.stability:
        return _stability(a, shots)

    import torch
    from tqdm import tqdm

    from lfcam import report
    from recon import bench

    try:
        size = bench.parse_size(a.size or DEFAULT_SIZE)
    except ValueError as e:
        raise UserError(str(e)) from None
    keep = None
    if a.methods:
        keep = [m.strip() for m in a.methods.split(",") if m.strip()]
        bad = [m for m in keep if m not in bench.METHOD_ORDER]
        if bad:
            raise UserError(f"unknown method {bad[0]!r} in --methods; expected {', '.join(bench.METHOD_ORDER)}")
    threads = a.threads or torch.get_num_threads()
    if threads < 1:
        raise UserError("--threads must be at least 1")
    optics = None
    if a.optics:
        from recon.models import ModelError, load_optics
        try:
            optics = load_optics(a.optics)
        except ModelError as e:
            raise UserError(str(e)) from None
        print(f"shots through the learned optics of {a.optics} ({optics.ccm}, seed {a.seed})")
    scenes = [bench.load_scene(s, size) for s in (a.lightfields or bench.DEFAULT_SCENES)]

    def selected(N):
        return [c for c in bench.configurations(N, quick=a.quick) if keep is None or c.method in keep]

    print(f"machine: {bench.machine()}; torch threads: {threads}; clock: {a.clock}")
    print(f"scenes: {', '.join(name for name, _ in scenes)} ({size[0]}x{size[1]} px, 5x5 views); N = "
          f"{', '.join(map(str, shots))}; times scaled to 376x541 px x 5x5 views")
    total = sum(len(selected(N)) for N in shots) * len(scenes)
    bar = tqdm(total=total, unit="config", disable=a.no_progress)
    results = []
    for name, lf in scenes:
        for N in shots:
            shots_for = bench.SceneShots(lf, N, a.seed, optics)     # a learned-optics model: through its own
            bench.warm_up(*shots_for.base, threads)
            for cfg in selected(N):
                bar.set_description(f"{name}, N={N}: {cfg.label}"[:60])
                results.append(bench.measure(cfg, *shots_for(cfg), lf, threads, scene=name, clock=a.clock))
                bar.update(1)
    bar.close()
    if not results:
        raise UserError("no configuration to bench (check --methods and --shots)")

    out.mkdir(parents=True, exist_ok=True)
    import json

    from lfio.atomic import atomic_path

    bench.write_csv(results, out / "bench.csv", threads)
    with atomic_path(out / "bench.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(bench.to_json(results, threads), indent=1))
    if a.save_front:
        from recon.budget import default_front_path

        front = default_front_path()
        front.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(front, suffix=".json") as tmp:
            tmp.write_text((out / "bench.json").read_text())
        print(f"saved the front for lfcam reconstruct --quality/--budget: {front}")
    bench.plot_speed_accuracy(results, out / "speed_accuracy.png")
    report.write_bench_page(out / "bench.html", results, chart="speed_accuracy.png", threads=threads)
    print(report.results_table(results))
    print()
    for line in report.plain_sentences(results):
        print(line)
    print(f"\nwrote {out}/bench.csv, bench.json, speed_accuracy.png, bench.html")
    return 0
