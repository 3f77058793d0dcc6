"""How wide should the self-ensemble's border band be (``recon.symmetry.BORDER_BAND``)?

Within the band only the unflipped members (identity, transpose) are averaged, because the
members that flip an axis reconstruct the image border worse. On the validation light field
(whole, noiseless, independent ψ with seed 0) this reconstructs each of the 8 members once and
prints

* each member's mean squared error on the four 1-pixel border lines of the image (all views and
  colours) and inside them;
* the 8-member ensemble's PSNR (and without the 1-pixel frame) for each band width in
  ``--bands``, after the model's own consistency steps and clip; the 2-member ensemble for
  reference;
* with ``--consistency-steps``, the 8-member ensemble at the default band
  (``recon.symmetry.BORDER_BAND``) after each of these numbers of consistency steps instead (0:
  clipped only), to choose the model's ``consistency_steps``.

    .venv/bin/python benchmarks/border_band.py --model cf-hqs-n3-noiseless --shots 3

The whole light field is reconstructed untiled (it fits in memory: 434×625 at F = 48 needs
~2 GB); tiled inference gives the same to float rounding (recon.tiling).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from optics.layout import channels_to_lf, psi_to_channels
from optics.sensing import SensingOperator
from recon.metrics import psnr
from recon.models import load_model
from recon.symmetry import SYMMETRIES, self_ensemble, symmetry_label, transform_channels
from recon.train import Validator


def border_errors(rec: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """MSE of ``rec`` against ``truth`` (``[U, V, H, W, 3]``) on each 1-px border line and inside;
    NaN pixels of ``rec`` (not reconstructed by a member) are left out, a line of them gives NaN."""
    sq = (rec.astype(np.float64) - truth) ** 2
    lines = {"top": sq[:, :, 0], "bottom": sq[:, :, -1], "left": sq[:, :, :, 0], "right": sq[:, :, :, -1],
             "inside": sq[:, :, 1:-1, 1:-1]}
    return {k: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for k, v in lines.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--val", default="../shared/data/lightfields/val/Begonia")
    ap.add_argument("--model", default="cf-hqs-n3-noiseless", help="shipped model name or weights file")
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--bands", type=int, nargs="+", default=list(range(9)))
    ap.add_argument("--consistency-steps", type=int, nargs="*", default=[],
                    help="also print the default band's PSNR after each of these numbers of consistency steps")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model = load_model(a.model).eval()
    c = model.config
    val = Validator(a.val, a.shots, 0, c.views, "RGGB")
    I = val.shots[None]
    psi = psi_to_channels(val.psi)[None]
    op = SensingOperator(psi)
    print(f"{a.model}, N = {a.shots}, {a.val}, whole light field, "
          f"{c.consistency_steps} consistency steps", flush=True)

    outputs: list[torch.Tensor] = []     # each member's raw output, in SYMMETRIES order

    def record(I_g, psi_g):
        t = time.time()
        with torch.no_grad():
            out = model.iterate(SensingOperator(psi_g), I_g)
        outputs.append(out)
        print(f"  member {len(outputs)}: {time.time() - t:.0f} s", flush=True)
        return out

    def replay():
        it = iter(outputs)
        return lambda I_g, psi_g: next(it)

    def finish(V: torch.Tensor, steps: int | None = None) -> np.ndarray:
        with torch.no_grad():
            V = model.finish(op, V, I, steps)
        return channels_to_lf(V[0], c.views).numpy()

    self_ensemble(record, I, psi, c.views, 8, c.colours, border_band=0)

    print("\nper member, back-transformed and clipped: MSE x 1e3 on each 1-px border line")
    print(f"{'member':<34s} {'top':>7s} {'bottom':>7s} {'left':>7s} {'right':>7s} {'inside':>7s}")
    H, W = I.shape[-2:]
    for g, out in zip(SYMMETRIES, outputs):
        # a flipped even axis was reconstructed one pixel short: its last line is missing
        back = transform_channels(out, g, c.views, c.colours, inverse=True).clamp(0, 1)
        full = torch.full((1, back.shape[1], H, W), float("nan"))
        full[..., :back.shape[-2], :back.shape[-1]] = back
        e = border_errors(channels_to_lf(full[0], c.views).numpy(), val.truth)
        label = symmetry_label(g)
        print(f"{label:<34s} " + " ".join(f"{1e3 * v:7.2f}" if np.isfinite(v) else f"{'-':>7s}"
                                          for v in e.values()))

    print("\nself-ensemble: PSNR (dB) / without the 1-px frame")
    two = finish(self_ensemble(replay(), I, psi, c.views, 2, c.colours, border_band=0))
    print(f"{'2 members':<34s} {psnr(two, val.truth):.3f} / {psnr(two, val.truth, 1):.3f}")
    for band in a.bands:
        rec = finish(self_ensemble(replay(), I, psi, c.views, 8, c.colours, border_band=band))
        print(f"{f'8 members, border band {band}':<34s} {psnr(rec, val.truth):.3f} / "
              f"{psnr(rec, val.truth, 1):.3f}", flush=True)
    for steps in a.consistency_steps:
        rec = finish(self_ensemble(replay(), I, psi, c.views, 8, c.colours), steps)
        print(f"{f'8 members, {steps} consistency steps':<34s} {psnr(rec, val.truth):.3f} / "
              f"{psnr(rec, val.truth, 1):.3f}", flush=True)


if __name__ == "__main__":
    main()
