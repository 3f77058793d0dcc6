"""The gain of ``lfcam adapt`` against minutes of adaptation, on the simulated bench.

Runs what a lab would run, through the command line:

1. ``lfcam demo --shots N --methods cf-hqs --no-bench`` builds a bench: a calibration session,
   ``lfcam calibrate``'s calibration, a shot session of dead leaves and its truth;
2. ``lfcam reconstruct`` of the shot session with the automatic choice (the shipped model);
3. ``lfcam adapt CALIBRATION --minutes M`` for each M of ``--minutes`` in turn, each one resuming
   the previous (``--resume``: the minutes are totals), then ``lfcam reconstruct --model`` with the
   adapted model and the PSNR against the truth.

Writes ``OUT/adapt_chart.csv`` (minutes, steps, bench PSNR, the card's validation PSNR) and
``OUT/adapt_chart.png``. The minutes are wall-clock minutes, so on a loaded machine fewer steps
fit in them: the csv records the steps.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/adapt_chart.py --out /tmp/adapt_chart       # about 70 min
"""
from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from lfio.lightfield import load_npz
from recon.metrics import psnr

LFCAM = [sys.executable, "-m", "lfcam"]


def _lfcam(args: list[str], log: Path) -> None:
    """Run one lfcam command, its output appended to ``log``; raise with the log's tail on failure."""
    with log.open("a") as f:
        rc = subprocess.call([*LFCAM, *args], stdout=f, stderr=subprocess.STDOUT)
    if rc != 0:
        tail = log.read_text().splitlines()[-5:]
        raise SystemExit(f"lfcam {args[0]} failed (rc {rc}); the end of {log}:\n" + "\n".join(tail))


def _bench_psnr(demo: Path, model: Path | None, dest: Path, log: Path) -> float:
    """PSNR (dB) of the demo's shot session reconstructed by ``model`` (None: the automatic choice)."""
    args = ["reconstruct", str(demo / "shots_session"), "--calibration", str(demo / "calibration.npz"),
            "--out", str(dest), "--overwrite", "--no-progress"]
    if model is not None:
        args += ["--model", str(model)]
    _lfcam(args, log)
    rec, _ = load_npz(dest / "lightfield.npz")
    truth, _ = load_npz(demo / "truth_shots" / "lightfield.npz")
    return psnr(np.asarray(rec), np.asarray(truth))


def _chart(rows: list[dict], path: Path, shots: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = [r["minutes"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    ax.plot(m, [r["bench_psnr"] for r in rows], "o-", label="bench shots (dead leaves)")
    ax.plot(m, [r["val_psnr"] for r in rows], "s--", label="validation windows (Begonia)")
    for r in rows[1:]:
        ax.annotate(f"{r['steps']} steps", (r["minutes"], r["bench_psnr"]), textcoords="offset points",
                    xytext=(0, -14), ha="center", fontsize=7)
    ax.set_xlabel("minutes of lfcam adapt (wall clock)")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title(f"lfcam adapt on the simulated bench, N = {shots}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="working folder (bench, models, results)")
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--minutes", default="5,15,30,60", help="comma-separated total minutes, increasing")
    a = ap.parse_args()
    minutes = [float(x) for x in a.minutes.split(",")]
    if any(b <= c for c, b in zip(minutes, minutes[1:])) or minutes[0] <= 0:
        raise SystemExit("--minutes must be positive and increasing")
    a.out.mkdir(parents=True, exist_ok=True)
    log = a.out / "commands.log"
    demo, adapted = a.out / "demo", a.out / "adapted"
    if not (demo / "calibration.npz").is_file():
        _lfcam(["demo", "--shots", str(a.shots), "--methods", "cf-hqs", "--no-bench", "--out", str(demo)], log)

    rows = [{"minutes": 0.0, "steps": 0, "bench_psnr": _bench_psnr(demo, None, a.out / "r_0", log), "val_psnr": None}]
    for i, m in enumerate(minutes):
        _lfcam(["adapt", str(demo / "calibration.npz"), "--shots", str(a.shots), "--minutes", str(m),
                "--out", str(adapted), "--no-progress", *(["--resume"] if i else [])], log)
        card = json.loads((adapted / "model.json").read_text())["card"]["adapted"]
        if i == 0:
            rows[0]["val_psnr"] = card["val_psnr_before"]
        rows.append({"minutes": m, "steps": card["steps"],
                     "bench_psnr": _bench_psnr(demo, adapted / "model.safetensors", a.out / f"r_{m:g}", log),
                     "val_psnr": card["val_psnr_after"]})
        print(f"{m:5g} min  {card['steps']:5d} steps  bench {rows[-1]['bench_psnr']:.2f} dB  "
              f"validation {card['val_psnr_after']:.2f} dB (before: bench {rows[0]['bench_psnr']:.2f}, "
              f"validation {rows[0]['val_psnr']:.2f})", flush=True)

    with (a.out / "adapt_chart.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()})
    _chart(rows, a.out / "adapt_chart.png", a.shots)
    print(f"wrote {a.out / 'adapt_chart.csv'} and {a.out / 'adapt_chart.png'}")


if __name__ == "__main__":
    main()
