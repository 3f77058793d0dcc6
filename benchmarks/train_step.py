"""Seconds per training step of each config on this machine, so that runs trained side by side
(whose logged hours include the other jobs' share of the cores) compare per hour of one core.

    .venv/bin/python benchmarks/train_step.py configs/cf-hqs-n1.toml configs/sweep/*.toml [--steps 5]

Each step is the whole of a training step as `lfcam train` runs it: patches (real and dead
leaves), fresh ψ, the shots, forward, L1 loss, backward, clipping, Adam. Run it with nothing else
busy (pause trainers with kill -STOP / -CONT); it prints the median of --steps after 2 warm-ups.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from recon.data import PatchSampler
from recon.train import PRECISIONS, load_config, train_step
from recon.unrolled import UnrolledHQS


def step_seconds(path: str, steps: int, overrides: list[str] = ()) -> tuple[float, float]:
    """Median seconds of ``recon.train.train_step`` for the config at ``path``, and its GFLOP/LF."""
    cfg = load_config(path, overrides)
    model = UnrolledHQS(cfg.model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr, betas=cfg.optim.betas, eps=cfg.optim.eps)
    sampler = PatchSampler(cfg.data, seed=0)
    gen = torch.Generator().manual_seed(1)
    times = []
    for i in range(steps + 2):
        t = time.perf_counter()
        train_step(model, model, opt, sampler, gen, cfg, cfg.data.n_shots[i % len(cfg.data.n_shots)], "cpu")
        times.append(time.perf_counter() - t)
    return float(np.median(times[2:])), model.gflop_per_lightfield()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("configs", nargs="+")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--precision", nargs="+", default=["fp32"], choices=PRECISIONS,
                    help="time each config at each of these (run.precision); bf16 needs a CPU with AMX to pay")
    ap.add_argument("--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
                    help="config overrides applied to every config (e.g. model.features=128)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    print(f"{'config':<34s} {'K':>3s} {'F':>4s} {'prior':<12s} {'GFLOP/LF':>9s} {'prec':>5s} {'s/step':>7s} {'h/1000':>7s}")
    for path in a.configs:
        for precision in a.precision:
            overrides = [*a.set, f"run.precision='{precision}'"]
            cfg = load_config(path, overrides)
            s, gflop = step_seconds(path, a.steps, overrides)
            print(f"{path:<34s} {cfg.model.iterations:>3d} {cfg.model.features:>4d} {cfg.model.prior:<12s} "
                  f"{gflop:9.0f} {precision:>5s} {s:7.2f} {s * 1000 / 3600:7.2f}", flush=True)


if __name__ == "__main__":
    main()
