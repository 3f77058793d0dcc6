"""Is a learned reconstructor indifferent to the Bayer phase and to flips of the scene, and does
averaging over flips (a geometric self-ensemble) help?

The sensing model is equivariant under the flips and transposes of the light field: flipping
the sensor's columns with the view columns (ψ with them) maps the shot of a light field to the
shot of the flipped light field (training augments with exactly these, recon/data.py). The
prior is only approximately equivariant. On the validation light field (noiseless, independent
ψ, seed 0, whole light field) this prints

* the PSNR behind each Bayer phase (the shipped models were trained behind RGGB);
* the PSNR of each of the 8 flips/transposes (transform, reconstruct, transform back);
* the PSNR of their average.

    .venv/bin/python benchmarks/equivariance.py --model cf-hqs-n1 --shots 1
"""
from __future__ import annotations

import argparse
import itertools
import time

import torch

from optics.cfa import BAYER_PHASES
from recon.methods import make_method
from recon.metrics import psnr
from recon.tiling import reconstruct_tiled
from recon.train import Validator

# (flip columns, flip rows, transpose): the dihedral group of the square, identity first
TRANSFORMS = tuple(itertools.product((False, True), repeat=3))


def transform(x: torch.Tensor, g: tuple[bool, bool, bool], views: tuple[int, int] | None,
              inverse: bool = False) -> torch.Tensor:
    """Apply ``g`` (or its inverse) to ``x [..., h, w]``; with ``views``, ``x`` is channel-first
    ``[..., U·V·3, h, w]`` and the view axes move with the spatial ones."""
    flip_cols, flip_rows, transpose = g
    if views:
        x = x.reshape(*x.shape[:-3], *views, 3, *x.shape[-2:])     # [..., U, V, 3, h, w]
        cols, rows = (-1, -4), (-2, -5)
    else:
        cols, rows = (-1,), (-2,)
    steps = ["t", "f"] if inverse else ["f", "t"]
    for s in steps:
        if s == "f":
            dims = (cols if flip_cols else ()) + (rows if flip_rows else ())
            x = x.flip(dims) if dims else x
        elif transpose:
            x = x.transpose(-1, -2)
            x = x.transpose(-4, -5) if views else x
    return x.reshape(*x.shape[:-5], -1, *x.shape[-2:]) if views else x


class Transformed:
    """``method`` run on the transformed problem, its output transformed back."""

    def __init__(self, method, g, views):
        self.method, self.g, self.views, self.margin = method, g, views, method.margin

    def __call__(self, shots, psi):
        r = self.method(transform(shots, self.g, None).contiguous(),
                        transform(psi, self.g, self.views).contiguous())
        return transform(r, self.g, self.views, inverse=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--val", default="../shared/data/lightfields/val/Begonia")
    ap.add_argument("--model", default="cf-hqs-n1")
    ap.add_argument("--shots", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    method = make_method("cf-hqs", a.shots, a.model)
    views = (5, 5)
    print(f"{a.model}, N = {a.shots}, {a.val}, whole light field")

    def run(fn, val):
        return reconstruct_tiled(fn, val.shots, val.psi, margin=method.margin, tile=160)

    for phase in BAYER_PHASES:
        t = time.time()
        val = Validator(a.val, a.shots, 0, views, phase)
        print(f"Bayer {phase}: {psnr(run(method, val), val.truth):.2f} dB ({time.time() - t:.0f} s)", flush=True)
    val = Validator(a.val, a.shots, 0, views, "RGGB")
    total = None
    for g in TRANSFORMS:
        rec = run(Transformed(method, g, views), val)
        total = rec if total is None else total + rec
        label = ", ".join(n for n, on in zip(("flip columns", "flip rows", "transpose"), g) if on) or "identity"
        print(f"{label:<34s} {psnr(rec, val.truth):.2f} dB", flush=True)
    print(f"{'mean of the 8 (self-ensemble)':<34s} {psnr(total / len(TRANSFORMS), val.truth):.2f} dB")


if __name__ == "__main__":
    main()
