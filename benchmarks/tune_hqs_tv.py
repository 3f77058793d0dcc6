"""Tune the classical HQS-TV baseline on the validation light field and report its PSNR.

    .venv/bin/python benchmarks/tune_hqs_tv.py --val ../shared/data/lightfields/val/Begonia

Grid search on a central crop (fast), then the best parameters on the whole light field,
for N = 1, 2, 3 (independent ψ, seed 0, noiseless — the quality-bar protocol).
"""
from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
import torch

from optics import cfa, modulation
from optics.layout import channels_to_lf, lf_to_channels, psi_to_channels
from optics.sensing import SensingOperator
from recon.baselines import HQSTV, HQSTVParams
from recon.metrics import psnr
from recon.tiling import reconstruct_tiled
from scenes.source import load


def measure(truth, n_shots, params, tile=None):
    U, V, H, W, _ = truth.shape
    psi = modulation.independent(n_shots, (U, V), cfa.bayer((H, W)), torch.Generator().manual_seed(0))
    shots = SensingOperator(psi_to_channels(psi)[None]).A(lf_to_channels(torch.from_numpy(truth))[None])[0]
    m = HQSTV(params, (U, V))
    if tile:
        rec = reconstruct_tiled(m, shots, psi, margin=m.margin, tile=tile)
    else:
        rec = channels_to_lf(m(shots[None], psi_to_channels(psi)[None])[0], (U, V)).numpy()
    return psnr(rec, truth)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--val", default="../shared/data/lightfields/val/Begonia")
    ap.add_argument("--crop", type=int, default=96)
    ap.add_argument("--full", action="store_true", help="also measure the whole light field")
    a = ap.parse_args()
    torch.set_num_threads(1)
    lf, _ = load(a.val)
    H, W = lf.shape[2:4]
    c = a.crop
    crop = np.ascontiguousarray(lf[:, :, H // 2 - c // 2:H // 2 + c // 2, W // 2 - c // 2:W // 2 + c // 2])
    best = None
    grid = itertools.product([0.02, 0.05, 0.2], [1.3, 1.6], [0.02, 0.05, 0.1], [12, 20])
    for mu0, growth, tvw, K in grid:
        p = HQSTVParams(iterations=K, mu_start=mu0, mu_growth=growth, tv_weight=tvw)
        t = time.time()
        v = measure(crop, 1, p)
        print(f"mu0={mu0} growth={growth} tv={tvw} K={K}: {v:.2f} dB ({time.time() - t:.1f}s)", flush=True)
        if best is None or v > best[0]:
            best = (v, p)
    print("best on crop:", best)
    if a.full:
        for n in (1, 2, 3):
            t = time.time()
            print(f"N={n}: whole {a.val}: {measure(lf, n, best[1], tile=256):.2f} dB ({time.time() - t:.0f}s)", flush=True)


if __name__ == "__main__":
    main()
