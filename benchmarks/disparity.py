"""Measure the disparity between neighbouring views: real light fields vs dead-leaves scenes.

    .venv/bin/python benchmarks/disparity.py ../shared/data/lightfields/train/* [--dead-leaves 4]

Block matching: 32×32 windows of luma (Hann-weighted) of the central view against its
right and lower neighbours, sub-pixel shift by OpenCV phase correlation; windows with a weak
correlation peak (textureless) are dropped. Prints percentiles of |d| in pixels per view, and of
the signed d (positive: a point moves right / down from view to view, as a nearer dead leaf does),
which says whether a light field's disparities lean one way.
"""
from __future__ import annotations

import argparse

import cv2
import numpy as np

from scenes import dead_leaves
from scenes.source import load


def shifts(lf: np.ndarray, win: int = 32, step: int = 24, min_response: float = 0.3) -> np.ndarray:
    U, V = lf.shape[:2]
    uc, vc = U // 2, V // 2
    grey = lambda im: (im[..., 0] * 0.299 + im[..., 1] * 0.587 + im[..., 2] * 0.114).astype(np.float32)
    c = grey(lf[uc, vc])
    right, down = grey(lf[uc, vc + 1]), grey(lf[uc + 1, vc])
    hann = cv2.createHanningWindow((win, win), cv2.CV_32F)
    out = []
    H, W = c.shape
    for y in range(0, H - win, step):
        for x in range(0, W - win, step):
            a = c[y:y + win, x:x + win]
            if a.std() < 0.02:
                continue
            (dx, _), r1 = cv2.phaseCorrelate(a, right[y:y + win, x:x + win], hann)
            (_, dy), r2 = cv2.phaseCorrelate(a, down[y:y + win, x:x + win], hann)
            if r1 > min_response:
                out.append(dx)
            if r2 > min_response:
                out.append(dy)
    return np.array(out)


def report(name: str, signed: np.ndarray) -> None:
    d = np.abs(signed)
    p = np.percentile(d, [50, 90, 99]) if d.size else [np.nan] * 3
    q = np.percentile(signed, [5, 50, 95]) if d.size else [np.nan] * 3
    print(f"{name:<28} windows {d.size:5d}  |d| median {p[0]:.2f}  90% {p[1]:.2f}  99% {p[2]:.2f}  "
          f"share > 0.5 px {np.mean(d > 0.5):.0%}  > 1.5 px {np.mean(d > 1.5):.0%}  "
          f"signed d 5% {q[0]:+.2f}  median {q[1]:+.2f}  95% {q[2]:+.2f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("lightfields", nargs="*")
    ap.add_argument("--dead-leaves", type=int, default=4, help="number of dead-leaves scenes (256x256)")
    a = ap.parse_args()
    for p in a.lightfields:
        lf, _ = load(p)
        report(p.rstrip("/").split("/")[-1], shifts(lf))
    if a.dead_leaves:
        d = np.concatenate([shifts(dead_leaves((256, 256), (5, 5), seed=s)) for s in range(a.dead_leaves)])
        report("dead leaves (default config)", d)


if __name__ == "__main__":
    main()
