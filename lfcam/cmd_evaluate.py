"""Compare a reconstruction with a ground truth light field.

Reports PSNR (global MSE over all views and RGB, values in [0, 1] — the paper's convention),
PSNR with a 15-pixel border crop, SSIM, EPI-SSIM (docs/metrics.md) and a per-view PSNR map.
RECON and GROUND_TRUTH are each a reconstruction folder (holding lightfield.npz or
lightfield.h5), an .npz or .h5 file, or a folder of views.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from lfcam.errors import UserError

NAME = "evaluate"
HELP = "PSNR, SSIM and EPI-SSIM of a reconstruction against a ground truth"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("recon", help="reconstruction: OUT folder, .npz or folder of views")
    p.add_argument("truth", help="ground truth: .npz or folder of views (the central views are used)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _load(path: str, views=None):
    from scenes.source import load

    p = Path(path)
    if p.is_dir():
        p = next((p / n for n in ("lightfield.npz", "lightfield.h5") if (p / n).is_file()), p)
    if p.suffix == ".h5":
        from lfio.interchange import read_h5
        lf = read_h5(p)[0]
        if views is None:
            return lf
        (U, V), (u, v) = lf.shape[:2], views         # the central views, as for the other sources
        if u > U or v > V:
            raise UserError(f"{p}: has {U}x{V} views, fewer than the {u}x{v} to compare")
        return lf[(U - u) // 2:(U - u) // 2 + u, (V - v) // 2:(V - v) // 2 + v]
    if views is None:
        if p.suffix == ".npz":
            from lfio.lightfield import load_npz
            return load_npz(p)[0]
        return load(p)[0]
    return load(p, views)[0]


def run(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from recon import metrics

    steps = ["read", "PSNR", "SSIM", "EPI-SSIM", "per-view PSNR"]
    bar = tqdm(total=len(steps), desc="evaluate", unit="step", leave=False, disable=True if a.no_progress else None)

    def step(name):
        bar.set_postfix_str(name, refresh=True)

    step("read")
    rec = _load(a.recon)
    truth = _load(a.truth, tuple(rec.shape[:2]))
    if rec.shape != truth.shape:
        bar.close()
        raise UserError(f"shapes differ: reconstruction {list(rec.shape)} vs ground truth {list(truth.shape)}")
    bar.update(1)
    res = {}
    with bar:
        step("PSNR")
        res["psnr"] = metrics.psnr(rec, truth)
        res["psnr_crop15"] = metrics.psnr(rec, truth, crop=15) if min(rec.shape[2:4]) > 30 else None
        bar.update(1)
        step("SSIM")
        res["ssim"] = metrics.ssim(rec, truth)
        bar.update(1)
        step("EPI-SSIM")
        res["epi_ssim"] = metrics.epi_ssim(rec, truth)
        bar.update(1)
        step("per-view PSNR")
        res["per_view_psnr"] = metrics.per_view_psnr(rec, truth).round(3).tolist()
        bar.update(1)
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"PSNR            {res['psnr']:.3f} dB")
    if res["psnr_crop15"] is not None:
        print(f"PSNR (crop 15)  {res['psnr_crop15']:.3f} dB")
    print(f"SSIM            {res['ssim']:.4f}")
    print(f"EPI-SSIM        {res['epi_ssim']:.4f}")
    print("per-view PSNR (dB), rows u, columns v:")
    for row in res["per_view_psnr"]:
        print("  " + " ".join(f"{x:6.2f}" for x in row))
    return 0
