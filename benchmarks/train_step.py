"""Seconds per training step of each config on this machine, so that runs trained side by side
(whose logged hours include the other jobs' share of the cores) compare per hour of one core.

    .venv/bin/python benchmarks/train_step.py configs/cf-hqs-n1.toml configs/draft-n1.toml [--steps 5]

Each step is the whole of a training step as `lfcam train` runs it: patches (real and dead
leaves), fresh ψ, the shots, forward, L1 loss, backward, clipping, Adam. Run it with nothing else
busy (pause trainers with kill -STOP / -CONT); it prints the median of --steps after 2 warm-ups.
On a machine that cannot be quietened, ``--clock cpu`` times this process's CPU (one thread: the
time on an idle core). For a config with ``optim.teacher`` (or ``--set optim.teacher=...``) each
step is timed with the teacher's reconstruction of the batch and, alternately, without it.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from recon.data import PatchSampler
from recon.train import PRECISIONS, load_config, load_teacher, train_step
from recon.unrolled import UnrolledHQS

CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def step_seconds(path: str, steps: int, overrides: list[str] = (), clock: str = "wall") -> tuple[float, float, float | None]:
    """Median seconds of ``recon.train.train_step`` for the config at ``path``, its GFLOP/LF, and,
    for a config with a teacher, the median seconds of the same step with the teacher (else None);
    the first then leaves the teacher out."""
    now = CLOCKS[clock]
    cfg = load_config(path, overrides)
    model = UnrolledHQS(cfg.model)
    teacher = load_teacher(cfg, "cpu") if cfg.optim.teacher else None
    opt = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr, betas=cfg.optim.betas, eps=cfg.optim.eps)
    sampler = PatchSampler(cfg.data, seed=0)
    gen = torch.Generator().manual_seed(1)
    times: dict[bool, list[float]] = {False: [], True: []}
    for i in range((steps + 2) * (2 if teacher else 1)):
        taught = teacher is not None and i % 2 == 1
        t = now()
        train_step(model, model, opt, sampler, gen, cfg, cfg.data.n_shots[i % len(cfg.data.n_shots)], "cpu",
                   teacher if taught else None)
        times[taught].append(now() - t)
    with_teacher = float(np.median(times[True][2:])) if teacher else None
    return float(np.median(times[False][2:])), model.gflop_per_lightfield(), with_teacher


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("configs", nargs="+")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--precision", nargs="+", default=["fp32"], choices=PRECISIONS,
                    help="time each config at each of these (run.precision); bf16 needs a CPU with AMX to pay")
    ap.add_argument("--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
                    help="config overrides applied to every config (e.g. model.features=128)")
    ap.add_argument("--clock", default="wall", choices=tuple(CLOCKS),
                    help="wall (perf_counter, default) or cpu (this process's CPU time)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    print(f"{'config':<34s} {'K':>3s} {'F':>4s} {'prior':<12s} {'GFLOP/LF':>9s} {'prec':>5s} {'s/step':>7s} {'h/1000':>7s}"
          f" {'+teacher':>8s}  teacher")
    for path in a.configs:
        for precision in a.precision:
            overrides = [*a.set, f"run.precision='{precision}'"]
            cfg = load_config(path, overrides)
            s, gflop, taught = step_seconds(path, a.steps, overrides, a.clock)
            print(f"{path:<34s} {cfg.model.iterations:>3d} {cfg.model.features:>4d} {cfg.model.prior:<12s} "
                  f"{gflop:9.0f} {precision:>5s} {s:7.2f} {s * 1000 / 3600:7.2f} "
                  f"{'-' if taught is None else f'{taught:.2f}':>8s}  {cfg.optim.teacher or '-'}", flush=True)


if __name__ == "__main__":
    main()
