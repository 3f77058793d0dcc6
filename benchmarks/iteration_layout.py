"""Benchmark: a whole reconstruction with the light field in NCHW or in channels-last layout.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/iteration_layout.py \\
        [--models cf-hqs-n1,cf-hqs-n3] [--size 376x541] [--rounds 5]

:class:`recon.unrolled.UnrolledHQS` runs inference on the CPU with the light field in
channels-last layout through all K iterations (its ``channels_last`` setting, on by default):
the prior's convolutions read and write NHWC maps and the data step runs on the same memory.
For each shipped model, on the central ``--size`` of the validation light field Begonia, from
noiseless shots of independent ψ (seed 0, the model's own N = its card's largest), this times
:func:`recon.pipeline.run` (as ``lfcam reconstruct`` runs it) with the setting off (NCHW) and on,
alternating, ``--rounds`` times, in CPU time of the process (user + sys, ``getrusage``: two
training runs share this machine), one thread, and prints the medians, the ratio, and the max
abs difference between the two light fields. ``--parts`` first times the pieces on a random
light field of ``--size``, the same way: one closed-form data step (N = 1 and 3) on an NCHW and
on a channels-last light field, the conversion of the light field each way, and the first prior
of ``cf-hqs-n1`` on a channels-last light field with its weights as loaded and in channels-last.
"""
from __future__ import annotations

import argparse
import resource
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

VAL = ROOT.parent / "shared/data/lightfields/val/Begonia"


def cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def timed(fn, rounds: int) -> list[float]:
    fn()                                           # warm-up
    out = []
    for _ in range(rounds):
        t = cpu()
        fn()
        out.append(cpu() - t)
    return out


def parts(size: tuple[int, int], rounds: int) -> None:
    import copy

    from optics import cfa, modulation
    from optics.layout import psi_to_channels
    from optics.sensing import SensingOperator
    from recon.engine import tune_allocator
    from recon.models import load_model

    tune_allocator()
    g = torch.Generator().manual_seed(0)
    h, w = size
    cl = torch.channels_last
    V = torch.rand(1, 75, h, w, generator=g)
    Vc = V.contiguous(memory_format=cl)
    print(f"# parts on {h}x{w}, CPU s per call, medians of {rounds} (min-max)")
    rows: dict[str, list[float]] = {}
    with torch.no_grad():
        for N in (1, 3):
            psi = psi_to_channels(modulation.independent(N, (5, 5), cfa.bayer((h, w)), g))[None].contiguous()
            I = torch.rand(1, N, h, w, generator=g)
            op = SensingOperator(psi)
            op.data_step(Vc.clone(), I, 0.5)        # Gram, compact and pixel-major ψ: once per reconstruction
            a, b = V.clone(), Vc.clone()
            for _ in range(rounds):                # alternating
                rows.setdefault(f"data step N = {N}, NCHW", []).extend(timed(lambda: op.data_step(a, I, 0.5, True), 1))
                rows.setdefault(f"data step N = {N}, channels-last", []).extend(
                    timed(lambda: op.data_step(b, I, 0.5, True), 1))
        for _ in range(rounds):
            rows.setdefault("light field NCHW -> channels-last", []).extend(
                timed(lambda: V.contiguous(memory_format=cl), 1))
            rows.setdefault("light field channels-last -> NCHW", []).extend(timed(lambda: Vc.contiguous(), 1))
        prox = load_model("cf-hqs-n1").prox[0].eval()
        prox_cl = copy.deepcopy(prox).to(memory_format=cl)
        for _ in range(rounds):
            rows.setdefault("prior, channels-last maps, weights as loaded", []).extend(timed(lambda: prox(Vc), 1))
            rows.setdefault("prior, channels-last maps, channels-last weights", []).extend(
                timed(lambda: prox_cl(Vc), 1))
    for name, ts in rows.items():
        print(f"{name:50s} {statistics.median(ts):.4f} ({min(ts):.4f}-{max(ts):.4f})")


def main() -> None:
    from recon import bench
    from recon.methods import LearnedMethod
    from recon.models import load_model, model_card
    from recon.pipeline import Inputs, run

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="cf-hqs-n1,cf-hqs-n3")
    ap.add_argument("--size", default="376x541", help="central crop HxW of Begonia")
    ap.add_argument("--scene", default=str(VAL))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--parts", action="store_true", help="first time the data step, conversions and prior alone")
    a = ap.parse_args()
    torch.set_num_threads(1)
    size = bench.parse_size(a.size)
    if a.parts:
        parts(size, a.rounds)
    _, lf = bench.load_scene(a.scene, size)
    print(f"# {a.scene} central {size[0]}x{size[1]}, 1 thread, CPU time, medians of {a.rounds} alternating rounds")
    print("| model | N | NCHW (CPU s) | channels-last through (CPU s) | ratio | max abs diff |")
    print("|---|---|---|---|---|---|")
    for name in filter(None, a.models.split(",")):
        net = load_model(name)
        n_shots = max(model_card(name).get("n_shots") or [1])
        shots, psi = bench.simulate_shots(lf, n_shots)
        method = LearnedMethod(net, name)
        times: dict[bool, list[float]] = {False: [], True: []}
        out: dict[bool, np.ndarray] = {}
        for r in range(a.rounds + 1):              # round 0 warms up (primitives, the heap)
            for cl in (False, True) if r % 2 else (True, False):
                net.channels_last = cl
                t = cpu()
                out[cl] = run(method, Inputs(shots=shots, psi=psi))
                if r:
                    times[cl].append(cpu() - t)
        t0, t1 = statistics.median(times[False]), statistics.median(times[True])
        diff = float(np.abs(out[True] - out[False]).max())
        print(f"| {name} | {n_shots} | {t0:.2f} | {t1:.2f} | {t1 / t0:.3f} | {diff:.1e} |", flush=True)
        print(f"#   {name} NCHW: {' '.join(f'{t:.2f}' for t in times[False])}; "
              f"channels-last: {' '.join(f'{t:.2f}' for t in times[True])}", flush=True)


if __name__ == "__main__":
    main()
