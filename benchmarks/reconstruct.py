"""Benchmark: time and peak memory to reconstruct a whole 376×541 light field (5×5 views).

    .venv/bin/python benchmarks/reconstruct.py [--threads 2] [--quick] [--big]

For each method and model size, and N = 1 and 3: the wall time of the full reconstruction
(untiled, as `lfcam reconstruct` runs it at this size with --tile 544), the compute floor
(the same convolutions timed alone on the same input size, in the same process), the ratio
floor/achieved, and the peak resident memory of a fresh process. Each figure is the best of
``--repeats`` runs (floor and reconstruction alternate in the same process), since a shared
2-core machine has noisy timings. ``--big`` also reconstructs
a 2000×3000 sensor with tiles of 256 from the colour-compact ψ that ``lfcam reconstruct`` holds,
and reports its peak memory (target ≤ 8 GB).
Weights are random: speed and memory do not depend on their values.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import time

H, W = 376, 541
CONFIGS = {
    "paper conv2d K12 F128": dict(iterations=12, features=128, prior="conv2d"),
    "shipped conv2d K8 F48": dict(iterations=8, features=48, prior="conv2d"),
    "multiscale K8 F64": dict(iterations=8, features=64, prior="multiscale"),
}


def _measure(kind, cfg, n_shots, threads, shape, tile, repeats, q):
    import torch

    from lfio.calibration import CompactPsi
    from optics import cfa, modulation
    from recon.baselines import HQSTV, MinNorm
    from recon.methods import LearnedMethod
    from recon.tiling import reconstruct_tiled
    from recon.unrolled import ModelConfig, UnrolledHQS

    torch.set_num_threads(threads)
    h, w = shape
    g = torch.Generator().manual_seed(0)
    if tile is None:
        psi = modulation.independent(n_shots, (5, 5), cfa.bayer((h, w)), g)
    else:
        # what `lfcam reconstruct` holds for a Bayer sensor: ψ streamed from the calibration file
        # into its colour-compact form (lfio.calibration.CompactPsi), never the dense array
        values = torch.rand(n_shots, 5, 5, h, w, generator=g).numpy()
        colour = cfa.bayer((h, w)).argmax(-1).to(torch.int8).numpy()
        psi = CompactPsi(values=values, colour=colour)
    shots = torch.rand(n_shots, h, w, generator=g) * 10
    floor = None
    if kind == "learned":
        model = UnrolledHQS(ModelConfig(**cfg)).eval()
        method = LearnedMethod(model, "bench")
    else:
        method = MinNorm() if kind == "min-norm" else HQSTV()
    floors, totals = [], []
    for _ in range(repeats):
        if kind == "learned" and tile is None:
            x = torch.rand(1, 75, h, w)
            with torch.no_grad():
                t = time.perf_counter()
                for prox in model.prox:
                    prox.residual(x)
                floors.append(time.perf_counter() - t)
            del x
        t = time.perf_counter()
        reconstruct_tiled(method, shots, psi, margin=method.margin, tile=tile or max(h, w) + (max(h, w) % 2))
        totals.append(time.perf_counter() - t)
    floor = min(floors) if floors else None
    total = min(totals)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20   # GB (ru_maxrss is KiB)
    q.put({"seconds": total, "floor": floor, "peak_gb": rss})


def measure(kind, cfg, n_shots, threads, shape=(H, W), tile=None, repeats=1):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_measure, args=(kind, cfg, n_shots, threads, shape, tile, repeats, q))
    p.start()
    res = q.get()
    p.join()
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="skip the paper-size model and HQS-TV")
    ap.add_argument("--big", action="store_true", help="also a 2000x3000 sensor, tiled (memory check)")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs per figure")
    ap.add_argument("--big-shots", type=int, nargs="+", default=[1, 3], help="N for --big")
    ap.add_argument("--json", help="write the rows to this file")
    a = ap.parse_args()
    rows = []
    print(f"{W}x{H}, 5x5 views, {a.threads} threads; floor = the prior's convolutions alone")
    print(f"{'method':<26} {'N':>2} {'time':>9} {'floor':>9} {'floor/time':>10} {'peak RSS':>9}")
    jobs = [("min-norm", None), ("hqs-tv", None)] + [("learned", c) for c in CONFIGS]
    for kind, name in jobs:
        if a.quick and (kind == "hqs-tv" or (name or "").startswith("paper")):
            continue
        for n in (1, 3):
            r = measure(kind, CONFIGS.get(name), n, a.threads, repeats=a.repeats)
            label = name or kind
            ratio = f"{r['floor'] / r['seconds']:.2f}" if r["floor"] else "-"
            floor = f"{r['floor']:.2f} s" if r["floor"] else "-"
            print(f"{label:<26} {n:>2} {r['seconds']:>7.2f} s {floor:>9} {ratio:>10} {r['peak_gb']:>7.2f} GB", flush=True)
            rows.append(dict(method=label, n_shots=n, **r))
    if a.big:
        for n in a.big_shots:
            r = measure("learned", CONFIGS["shipped conv2d K8 F48"], n, a.threads, shape=(2000, 3000), tile=256)
            print(f"2000x3000, shipped model, N={n}, tiles of 256: {r['seconds']:.1f} s, "
                  f"peak RSS {r['peak_gb']:.2f} GB", flush=True)
            rows.append(dict(method="shipped 2000x3000 tiled", n_shots=n, **r))
    if a.json:
        rounded = [{k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()} for r in rows]
        with open(a.json, "w") as f:
            json.dump({"date": time.strftime("%Y-%m-%d"), "threads": a.threads, "rows": rounded}, f, indent=1)


if __name__ == "__main__":
    main()
