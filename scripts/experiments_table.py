"""Write docs/experiments.md: one line per training run in runs/.

    .venv/bin/python scripts/experiments_table.py [--runs runs] [--out docs/experiments.md]

Each line gives the run, its parent (``lineage.json``: parent run and the step it was forked or
grown at), the last logged step (``log.csv``), the best validation PSNR with its step and shot
count (``log.csv`` and ``config.json``'s ``run.val_shots``), and the finding, from :data:`FINDINGS`
(what the run showed, one sentence each; docs/training.md has the context). A run that ships a
model says so (from ``SHIPS`` in scripts/ship_models.py). The table reads only these small files,
so it can be rebuilt after a run's checkpoints are removed.
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FINDINGS = {
    "learned-n3-g033": "in progress; learned 4x4 CFA and mask distribution at g = 0.33, N = 3: validation 24.08 -> "
                       "24.63 dB by step 750, then 24.23-24.57 (lr x 0.1 from 1750 no help); Table 4 at step 750: "
                       "-0.36 dB against fixed optics (target +1)",
    "cam-n1": "camera family (interpolated/pinhole masks, vignetting, PRNU, gains, Eq. 37 noise) at N = 1 from "
              "cf-hqs-n1: 25.29 -> 25.32 dB in 1000 steps on Begonia through interpolated ψ at low noise; no better "
              "default, ended",
    "cam-n3-wide": "cam-n3 with the noise gain drawn from [0.08, 4] instead of [0.25, 4]: validation 24.92 -> 24.74 dB "
                   "over 750 steps, the same decline as cam-n3 on the whole Begonia; ended (the domain check sends "
                   "g = 0.1 shots to hqs-tv instead)",
    "cf-hqs-n1": "reference K = 8, F = 48 conv2d at N = 1 from scratch; plateaus at 25.2 dB from step 1000",
    "ss-hqs-n1": "SS-HQS twin of cf-hqs-n1: 21.87 dB against CF-HQS 25.04 at step 500 (+3.2 dB for the closed form)",
    "cf-hqs-n1-syn50": "half the patches dead leaves instead of a quarter: −0.08 dB after 900 steps",
    "cf-hqs-n1-nat": "natural-texture dead leaves + angular windows together: −0.35 dB after 1500 steps",
    "ms-hqs-n1": "multiscale prior F = 64: +0.1 dB over conv2d at equal steps, +0.2 at the plateau, 14 % more FLOPs",
    "ms-hqs-n1-anneal": "lr 1e-4 on ms-hqs-n1: no gain (25.30–25.34 dB)",
    "sweep-k4-f32": "size sweep: K = 4, F = 32, 100 GFLOP; 25.05 dB after 1000 steps",
    "sweep-k6-f32": "size sweep: K = 6, F = 32, 150 GFLOP; 25.13 dB after 1000 steps in 0.16 h (N = 1 is not "
                    "size-limited)",
    "sweep-k12-f32": "size sweep: K = 12, F = 32 costs what K = 8, F = 48 costs and is no better",
    "cf-hqs-n23": "N ∈ {2, 3} per batch, warm-started from cf-hqs-n1: the mainline every noiseless model descends from",
    "cf-hqs-n23-anneal": "lr 1e-3 → 1e-4: +0.25 dB at N = 3 (29.41 → 29.66)",
    "cf-hqs-n23-robust": "ψ mix (independent ½, interpolated ¼, pinhole ¼) + low noise on ⅓: interpolated + "
                         "noise stayed at 17 dB while three μ sat below the clamp",
    "cf-hqs-n23-robust2": "heavier mix (interpolated + noisy 1/6) and μ projected onto its clamp from 8470: "
                          "interpolated + low noise 17.4 → 26.1 dB",
    "cf-hqs-n23-robust2-anneal": "lr 1e-4 on the robust mix: the robust N = 2 default",
    "cf-hqs-n2-robust-anneal": "robust N = 2 specialist: +0.24 dB on noiseless Begonia but worse in all six "
                               "robustness cases (−0.03 … −0.64 dB): not shipped",
    "cf-hqs-n3-robust-anneal": "robust N = 3 specialist: better than the mixed model in all six robustness cases "
                               "(+0.27 … +0.43 dB)",
    "cf-hqs-n2-anneal": "N = 2 specialist at lr 1e-4 from step 10100: 29.46 dB; forking later gave 0.1 dB more",
    "cf-hqs-n2-anneal2": "N = 2 specialist from step 11128: 29.56 dB; fixing N adds what the mixed model spent on "
                         "the other N",
    "cf-hqs-n3-anneal": "N = 3 specialist from step 11128: 30.02 dB",
    "cf-hqs-n23-shear": "refocus d ~ U(−0.5, 0.5) at N = 3 with dead leaves in the mix: −0.05 dB, within the noise",
    "cf-hqs-n23-p64": "the paper's 64×64 patches (batch 4): −0.13 dB against 48×48 × 8",
    "cf-hqs-n23-bf16": "bf16 on AMX: the same loss and PSNR as fp32 (29.824 / 29.823 dB) 1.6× faster; the mainline "
                       "from 12109",
    "cf-hqs-n23-f128": "the paper's width F = 128 grown from F = 48: per step as fast a learner, 1.8× the cost "
                       "per hour; plateau at 30.1 dB like F = 48",
    "cf-hqs-n3-f128-anneal": "F = 128 N = 3 anneal: 30.17 dB, below the F = 48 anneal's 30.26",
    "cf-hqs-n3-f128": "F = 128 N = 3 specialist: 30.305 dB as shipped against 30.289 for F = 48 at 4.4× the cost: "
                      "not shipped",
    "cf-hqs-n3-f128-dc": "consistency steps inside training: the same as adding them at inference (30.27–30.30 dB)",
    "cf-hqs-n2-anneal3": "N = 2 specialist of the bf16 mainline at 17111: 29.80 dB",
    "cf-hqs-n3-anneal3": "N = 3 specialist of the bf16 mainline at 17111: 30.19–30.26 dB",
    "cf-hqs-n3-anneal5": "N = 3 specialist 3200 steps later, with weight averaging: 30.245 dB",
    "cf-hqs-n1-from23": "N = 1 specialist of the N = 2, 3 mainline: 27.19 dB where cf-hqs-n1 stalled at 25.2 "
                        "(training at more shots first transfers)",
    "cf-hqs-n1-anneal4": "the same fork at lr 1e-4 from the start: 26.82 dB, behind lr 1e-3 then 1e-4",
    "cf-hqs-n1-ema": "weight averaging 0.999 at lr 1e-4: smooths the curve (27.25 dB), does not lift it",
    "cf-hqs-n3-ema": "weight averaging at N = 3, lr 1e-4: 30.229 dB against 30.21–30.26 raw",
    "cf-hqs-n1-robust": "robust N = 1 specialist: +1.8 / +1.2 dB over cf-hqs-n1 on independent / pinhole ψ, "
                        "−1.7 dB on interpolated: not shipped",
    "cf-hqs-n1-real": "last leg on real light fields alone (no dead leaves): 27.28 → 27.83 dB",
    "cf-hqs-n2-real": "last leg on real light fields alone at N = 2: 29.79 → 30.05 dB",
    "cf-hqs-n3-real": "last leg on real light fields alone at N = 3: 30.25 → 30.59 dB",
    "cf-hqs-n23-real": "the mainline on real light fields alone: 30.59 dB at N = 3, level with the N = 3 specialist",
    "cf-hqs-n1-real2": "N = 1 specialist of the real-only mainline: 27.81 dB, below the other lineage's 27.86",
    "cf-hqs-n3-real2": "N = 3 anneal of the real-only mainline: 30.595 dB, +0.005 over cf-hqs-n3-real",
    "cf-hqs-n1-real-aw": "random 5×5 angular windows of the real grids: +0.02 dB (27.85)",
    "cf-hqs-n1-drop": "pixel dropout 0.05 (for zero-shot self-supervision): −0.5 dB plain; dropped",
    "cf-hqs-n1-k12": "grown from K = 8 to 12 iterations (copy_grown): +0.08 dB in 250 steps, then flat",
    "cf-hqs-n1-k16": "K = 16: no better than K = 12 for twice the cost of K = 8",
    "cf-hqs-n3-k12": "K = 12 at N = 3: +0.017 dB in 500 steps",
    "cf-hqs-n1-zoom": "patches rescaled by s ~ log-U(0.75, 1.33): −0.05 dB",
    "cf-hqs-n1-shear": "refocus d ~ U(−0.5, 0.5) px per view step on real patches: +0.3 dB where depth and width "
                       "gave nothing",
    "cf-hqs-n1-shear1": "refocus widened to U(−1, 1): 28.40 dB, flat by 2750",
    "cf-hqs-n1-shear15": "refocus widened to U(−1.5, 1.5): less than U(−1, 1)",
    "cf-hqs-n1-shear1-lr3": "lr 3e-4 on the refocused data: 28.47 dB; the in-focus centre of Begonia lost 0.46 dB",
    "cf-hqs-n1-shear-p50": "half the patches left unsheared: +0.08 dB and part of the in-focus centre back",
    "cf-hqs-n3-shear1": "refocus U(−1, 1) at N = 3: 30.68 dB, +0.09",
    "draft-n3": "draft rung for N = 3 (K = 2, F = 24, 3 layers, 31 GFLOP), from scratch, anytime loss, distilled half "
                "from cf-hqs-n3: 21.02 dB at step 500 (then 20.61 / 20.06 / 20.23 at 750 / 1000 / 1250), "
                "0.93 s CPU per 376×541 light field at one thread",
    "standard-n3": "anytime fine-tune of cf-hqs-n3 (lr 1e-4, weights 1,1,1,2,2,3,4,16 on V_1..V_8): V_8 29.11 dB, "
                   "−0.13; on the 48×64 Begonia crop V_4 28.08 dB (+3.3 over cf-hqs-n3's) and V_7 32.90 (+0.19) but "
                   "V_1..V_3 still 5–8 dB, robustness −0.2…−0.3 dB on independent and pinhole ψ, +0.1 on "
                   "interpolated: not shipped",
    "standard-n1": "cf-hqs-n3 warm-started at N = 1 with the robust mix and an anytime loss (lr 2e-4): 25.62 dB "
                   "single pass against 25.23 for the first cf-hqs-n1; ×2 on the 128² crop +1.4 dB on independent, "
                   "+0.9 on pinhole, equal on interpolated ψ; V_4..V_7 on the front",
    "draft-n2": "draft-n3 warm-started at N = 2, anytime, distilled half from cf-hqs-n2 (lr 3e-4, 750 steps): 19.98 dB "
                "at step 500, 0.85 s CPU per 376×541 light field; draft-n1 run at N = 2 gives 20.28",
    "draft-n1": "draft rung for N = 1 (K = 2, F = 24, 3 layers), from scratch, anytime loss, distilled half from "
                "cf-hqs-n1: 21.69 dB at step 2500, 1.12 s CPU per 376×541 light field at one thread",
}


def ships(root: Path = ROOT) -> dict[str, str]:
    """Run name → the model name it ships as, read from SHIPS in scripts/ship_models.py."""
    src = (root / "scripts" / "ship_models.py").read_text()
    return {run: name for name, run in re.findall(r'\("([\w-]+)", "([\w-]+)", \d, "\w+"\)', src)}


def run_row(run: Path, shipped: dict[str, str]) -> list[str]:
    """The table cells of one run folder: run, parent, steps, best validation, finding."""
    parent, since = "–", -1
    lin = run / "lineage.json"
    if lin.is_file():
        d = json.loads(lin.read_text())
        parent = f"{Path(d['parent']).name} @ {d['step']}" + (" (warm start)" if d.get("restart") else "")
        if not d.get("restart"):
            since = int(d["step"])          # a fork's log.csv begins with its parent's rows
    steps, best = "–", "–"
    log = run / "log.csv"
    if log.is_file():
        with log.open() as f:
            rows = list(csv.DictReader(f))
        if rows:
            steps = rows[-1]["step"]
        vals = [(float(r["val_psnr"]), r["step"]) for r in rows if r.get("val_psnr") and int(r["step"]) > since]
        if vals:
            psnr, step = max(vals)
            n = ""
            cfg = run / "config.json"
            if cfg.is_file():
                run_cfg = json.loads(cfg.read_text())["run"]
                n = f", N = {run_cfg.get('val_shots', '?')}"
                ccm, noise = run_cfg.get("val_ccm"), run_cfg.get("val_noise")
                if ccm not in (None, "independent") or noise not in (None, "none"):
                    n += f", {ccm or 'independent'} ψ, {noise or 'no'} noise"
            best = f"{psnr:.2f} dB @ {step}{n}"
    finding = FINDINGS.get(run.name, "in progress")
    if run.name in shipped:
        finding = f"**ships as {shipped[run.name]}**" + (f"; {finding}" if finding else "")
    return [f"`{run.name}`", parent, steps, best, finding]


def table(runs: Path, root: Path = ROOT) -> str:
    """docs/experiments.md as text."""
    shipped = ships(root)
    lines = [
        "# Experiments",
        "",
        "One line per training run under `runs/` (generated by `scripts/experiments_table.py` from each run's",
        "`lineage.json`, `log.csv` and `config.json`). Best validation: PSNR on the whole Begonia light field,",
        "noiseless, independent ψ seed 0 unless the line names another ψ model and noise, one member and no",
        "consistency steps, at the run's validation shot count N. A parent `@ step` is where the run was",
        "forked (`scripts/fork_run.py`), or the warm start (`--init`: the parent's weights copied, or grown",
        "to a wider or deeper model) that counts its steps afresh. The recipe and what the findings mean",
        "are in `docs/training.md`.",
        "",
        "| run | parent | steps | best validation | finding |",
        "|---|---|---|---|---|",
    ]
    for run in sorted(p for p in runs.iterdir() if p.is_dir() and (p / "log.csv").is_file()):
        lines.append("| " + " | ".join(run_row(run, shipped)) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=Path, default=ROOT / "runs")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "experiments.md")
    a = ap.parse_args(argv)
    text = table(a.runs)
    a.out.write_text(text)
    missing = sorted(p.name for p in a.runs.iterdir() if p.is_dir() and (p / "log.csv").is_file()
                     and p.name not in FINDINGS)
    print(f"wrote {a.out} ({text.count(chr(10)) - 10} runs)"
          + (f"; no finding yet for {', '.join(missing)}" if missing else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
