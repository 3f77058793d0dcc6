"""Seconds per 376×541, 5×5-view light field of small CF-HQS architectures (random weights), for
choosing the draft rung of the model ladder (docs/training.md).

    .venv/bin/python benchmarks/draft_timing.py [--shots 1 3] [--threads 1 2] [--repeats 5]
        [--arch K:F:LAYERS ...] [--engine eager channels-last]

Each time is one whole reconstruction through ``recon.pipeline.run``, the call ``lfcam
reconstruct`` makes: ψ in the compact form a calibration is read in, expanded and laid out per
tile, the K closed-form data steps and proximal operators of ``recon.methods.LearnedMethod``, the
clip, the progress hooks, the copy back into ``[U, V, H, W, 3]``; no file is read or written.
Shots and ψ are simulated as ``lfcam bench`` simulates them (independent ψ, noiseless), from a
random light field (the time does not depend on the content), each model laid out for each
``--engine`` (recon.engine). min-norm (one data step, no prior) is the floor. Per configuration:
one untimed warm-up, then ``--repeats`` runs; printed are the medians of wall time (perf_counter)
and of this process's CPU time (process_time, which sums the threads), and the calling thread's
CPU time (thread_time). On a shared machine, wall time overstates the time on idle cores. At one
thread the CPU time is close to the time on an idle core. At T threads, OpenMP's calling thread
runs every serial part and its share of each parallel region, so its CPU time estimates the wall
time on T idle cores (from below, by the waits at the regions' ends: run it with
OMP_WAIT_POLICY=PASSIVE, or a waiting thread spins and its CPU time counts the wait).
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from lfio.calibration import CompactPsi
from recon.baselines import MinNorm
from recon.bench import simulate_shots
from recon.methods import LearnedMethod
from recon.pipeline import Inputs, run
from recon.unrolled import ModelConfig, UnrolledHQS

try:
    from recon.engine import ENGINES, prepare
except ImportError:                      # a tree without engines: NCHW only
    ENGINES, prepare = ("eager",), lambda model, engine: model

H, W, VIEWS = 376, 541, (5, 5)
DEFAULT_ARCHS = [f"{k}:{f}:{n}" for k in (1, 2, 3, 4) for f in (8, 12, 16, 24) for n in (2, 3)]


def parse_arch(text: str) -> tuple[int, int, int]:
    k, f, n = (int(v) for v in text.split(":"))
    return k, f, n


def random_model(K: int, features: int, layers: int) -> UnrolledHQS:
    torch.manual_seed(0)
    return UnrolledHQS(ModelConfig(iterations=K, features=features, layers=layers, views=VIEWS)).eval()


def time_method(method, inputs: Inputs, repeats: int) -> tuple[float, float, float]:
    """Median wall, process CPU and calling-thread CPU seconds of ``recon.pipeline.run`` (after
    one untimed run)."""
    progress = lambda done, total: None   # noqa: E731  (the hooks lfcam reconstruct's bar adds)
    run(method, inputs, "cpu", 0, progress)
    times: list[tuple[float, float, float]] = []
    for _ in range(repeats):
        w, c, m = time.perf_counter(), time.process_time(), time.thread_time()
        run(method, inputs, "cpu", 0, progress)
        times.append((time.perf_counter() - w, time.process_time() - c, time.thread_time() - m))
    wall, cpu, main = (statistics.median(col) for col in zip(*times))
    return wall, cpu, main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shots", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--arch", nargs="+", default=DEFAULT_ARCHS, metavar="K:F:LAYERS")
    ap.add_argument("--engine", nargs="+", default=[e for e in ENGINES if e != "auto"], choices=ENGINES,
                    help="time each model with each of these engines (default: each one by name)")
    a = ap.parse_args()
    lf = np.random.default_rng(0).random((*VIEWS, H, W, 3), dtype=np.float32)
    print(f"# {H}x{W}, {VIEWS[0]}x{VIEWS[1]} views, random weights, median of {a.repeats}; wall / cpu seconds")
    print(f"{'arch':<26s} {'GFLOP/LF':>8s} {'N':>2s} " + " ".join(
        f"{f'{t}T wall':>8s} {f'{t}T cpu':>8s} {f'{t}T main':>8s}" for t in a.threads))
    for N in a.shots:
        shots, psi = simulate_shots(lf, N)
        inputs = Inputs(shots=shots, psi=CompactPsi.from_dense(psi))
        rows = [("min-norm", 0.0, MinNorm())]
        for spec in a.arch:
            K, F, n = parse_arch(spec)
            for engine in a.engine:
                method = LearnedMethod(random_model(K, F, n), spec)
                prepare(method.model, engine)
                rows.append((f"K{K} F{F} L{n} {engine}", method.model.gflop_per_lightfield(), method))
        for label, gflop, method in rows:
            cells = []
            for t in a.threads:
                torch.set_num_threads(t)
                cells.append(" ".join(f"{x:8.3f}" for x in time_method(method, inputs, a.repeats)))
            print(f"{label:<26s} {gflop:8.1f} {N:>2d} " + " ".join(cells), flush=True)


if __name__ == "__main__":
    main()
