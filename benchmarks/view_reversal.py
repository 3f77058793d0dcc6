"""Does averaging in the reconstruction of the view-reversed problem help?

Reversing the order of the views along both angular axes (``recon.symmetry.reverse_views``, ψ
with them) maps a sensing problem onto another exactly and negates every disparity. Whether the
average of the two reconstructions helps depends on whether a light field with its disparities
negated is still one the network knows: occlusions say no (an occluder then has the disparity of
something behind it). For each light field this reconstructs, noiseless with independent ψ
(seed 0, Bayer RGGB), the problem as given, its transpose (the shipped 2-member ensemble) and the
view-reversed problem, and prints the PSNR (and without the 1-px frame) of

* each alone, and the mean of the given and the transposed one (the shipped self-ensemble of 2);
* the mean of the given and the reversed one;
* all four (given, transposed, and both reversed),

each after the model's own consistency steps and clip.

    .venv/bin/python benchmarks/view_reversal.py --model cf-hqs-n1-noiseless --shots 1 \\
        --lf ../shared/data/lightfields/val/Begonia dead-leaves:7:256x256

``--crop S`` keeps the top-left S×S pixels of each light field (whole light fields by default; a
training light field gives figures on a scene the model has learnt, which tell little).
"""
from __future__ import annotations

import argparse
import time

import torch

from optics.layout import channels_to_lf, psi_to_channels
from optics.sensing import SensingOperator
from recon.metrics import psnr
from recon.models import load_model
from recon.symmetry import reverse_views, transform_channels, transform_shots
from recon.train import Validator

TRANSPOSE = (False, False, True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="cf-hqs-n1-noiseless", help="shipped model name or weights file")
    ap.add_argument("--shots", type=int, default=1)
    ap.add_argument("--lf", nargs="+", default=["../shared/data/lightfields/val/Begonia", "dead-leaves:7:256x256"],
                    help="light fields: folders of views, .npz files or dead-leaves[:SEED[:HxW]]")
    ap.add_argument("--crop", type=int, default=0, help="keep the top-left CROP x CROP pixels (0: whole)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model = load_model(a.model).eval()
    c = model.config
    print(f"{a.model}, N = {a.shots}, {c.consistency_steps} consistency steps; PSNR (dB) / without the 1-px frame")
    for source in a.lf:
        t = time.time()
        val = Validator(source, a.shots, 0, c.views, "RGGB")
        I, psi, truth = val.shots[None], psi_to_channels(val.psi)[None], val.truth
        if a.crop:
            I, psi, truth = I[..., :a.crop, :a.crop], psi[..., :a.crop, :a.crop], truth[:, :, :a.crop, :a.crop]
        op = SensingOperator(psi)

        def solve(reverse: bool, transpose: bool) -> torch.Tensor:
            p = reverse_views(psi, c.views, c.colours) if reverse else psi
            s = I
            if transpose:
                p, s = transform_channels(p, TRANSPOSE, c.views, c.colours), transform_shots(I, TRANSPOSE)
            with torch.no_grad():
                out = model.iterate(SensingOperator(p), s)
            if transpose:
                out = transform_channels(out, TRANSPOSE, c.views, c.colours, inverse=True)
            return reverse_views(out, c.views, c.colours) if reverse else out

        given, transposed = solve(False, False), solve(False, True)
        reversed_, both = solve(True, False), solve(True, True)

        def score(*members: torch.Tensor) -> str:
            V = sum(members) / len(members)
            with torch.no_grad():
                V = model.finish(op, V, I)
            rec = channels_to_lf(V[0], c.views).numpy()
            return f"{psnr(rec, truth):.3f} / {psnr(rec, truth, 1):.3f}"

        print(f"\n{val.name} ({truth.shape[3]}x{truth.shape[2]} px, {time.time() - t:.0f} s)")
        for label, members in [("given", [given]), ("reversed", [reversed_]),
                               ("given + transposed (shipped 2)", [given, transposed]),
                               ("given + reversed", [given, reversed_]),
                               ("all four", [given, transposed, reversed_, both])]:
            print(f"  {label:<32s} {score(*members)}", flush=True)


if __name__ == "__main__":
    main()
