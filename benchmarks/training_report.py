"""Summarise training runs: validation PSNR against training hours and against inference cost.

    .venv/bin/python benchmarks/training_report.py runs/* [--png docs/training_curves.png]

Reads each run's log.csv and model.json; prints, per run, the model size, its GFLOP per
376×541 light field, the latest validation PSNR, the hours it took, and PSNR per training
hour; draws PSNR vs hours for all runs in one plot (the architecture-per-FLOP comparison).
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def load_run(d: Path):
    from recon.unrolled import ModelConfig, UnrolledHQS

    log = d / "log.csv"
    meta = d / "model.json"
    if not log.is_file() or not meta.is_file():
        return None
    model_json = json.loads(meta.read_text())
    cfg = ModelConfig.from_json(model_json["config"])
    model = UnrolledHQS(cfg)
    vals = [(int(r["step"]), float(r["hours"]), float(r["val_psnr"])) for r in csv.DictReader(log.open())
            if r["val_psnr"]]
    run_cfg = json.loads((d / "config.json").read_text()) if (d / "config.json").is_file() else {}
    # runs without a config record were validated at their largest training N
    card_n = model_json["card"].get("n_shots") or [1]
    val_shots = run_cfg.get("run", {}).get("val_shots", max(card_n))
    return {"run": d.name, "config": cfg, "params": sum(p.numel() for p in model.parameters()),
            "gflop": model.gflop_per_lightfield(), "vals": vals, "val_shots": val_shots}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--png", default="docs/training_curves.png")
    a = ap.parse_args()
    runs = [r for r in (load_run(Path(p)) for p in a.runs if Path(p).is_dir()) if r and r["vals"]]
    print(f"{'run':<26} {'N':>2} {'method':<7} {'K':>3} {'F':>4} {'prior':<11} {'params':>9} {'GFLOP/LF':>9} "
          f"{'steps':>6} {'hours':>6} {'val dB':>7}")
    for r in runs:
        c = r["config"]
        s, h, v = r["vals"][-1]
        print(f"{r['run']:<26} {r['val_shots']:>2} {c.method:<7} {c.iterations:>3} {c.features:>4} {c.prior:<11} {r['params']:>9,} "
              f"{r['gflop']:>9.0f} {s:>6} {h:>6.2f} {v:>7.2f}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # one panel per validation N: PSNRs at N = 1 and N = 3 do not share a scale
    shots = sorted({r["val_shots"] for r in runs})
    fig, axes = plt.subplots(1, len(shots), figsize=(6 * len(shots), 4.5), squeeze=False)
    for ax, n in zip(axes[0], shots):
        mine = [r for r in runs if r["val_shots"] == n]
        colours = plt.cm.tab20(range(len(mine)))
        for r, colour in zip(mine, colours):
            ax.plot([v[1] for v in r["vals"]], [v[2] for v in r["vals"]], "o-", ms=3, color=colour,
                    label=f"{r['run']} ({r['gflop']:.0f} GFLOP/LF)")
        ax.set_title(f"validated at N = {n}")
        ax.set_xlabel("training hours (one CPU thread, logged wall time)")
        ax.set_ylabel("validation PSNR, Begonia (dB)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(a.png, dpi=90)
    print(f"wrote {a.png}")


if __name__ == "__main__":
    main()
