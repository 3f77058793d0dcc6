"""Calibration accuracy and speed on the simulated bench (issue 6).

For each bench optics (Eq. 6 ``pinhole`` and Eqs. 7–19 ``interpolated``): capture the default
calibration plan (2 repeats) on the sim rig, calibrate with per-pixel, parametric and auto, and report

* the relative RMS error of ψ against the bench's true ψ (good pixels, recorded colours);
* the PSNR of a min-norm reconstruction (optics.sensing data step, V = 0, μ = 1e-2) of a scene shot
  with the calibrated ψ vs with the true ψ;
* the time to calibrate.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/calibration.py            # 376x541, 5x5, N = 3
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/calibration.py --shape 96x128 --optics pinhole
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def rel_err(psi, truth_psi, bad):
    sel = np.broadcast_to((~bad)[None, None, None, :, :, None] & (truth_psi != 0), psi.shape)
    d = (psi - truth_psi)[sel]
    return float(np.sqrt((d.astype(np.float64) ** 2).mean() / (truth_psi[sel].astype(np.float64) ** 2).mean()))


def min_norm(psi: np.ndarray, shots: np.ndarray, mu: float = 1e-2) -> np.ndarray:
    from optics.layout import channels_to_lf, psi_to_channels
    from optics.sensing import SensingOperator

    p = psi_to_channels(torch.from_numpy(psi))[None]                 # [1, N, C, H, W]
    I = torch.from_numpy(shots)[None]
    op = SensingOperator(p)
    L = op.data_step(torch.zeros(1, p.shape[2], *shots.shape[1:]), I, mu)
    return channels_to_lf(L[0], psi.shape[1:3]).clamp(0, 1).numpy()


def psnr(a, b):
    return float(10 * np.log10(1.0 / np.mean((a.astype(np.float64) - b) ** 2)))


def run(optics: str, shape, views, n_shots, models, seed, log):
    from capture.acquire import acquire
    from capture.plans import calibration_plan, default_positions_um, shots_plan
    from calibrate.pipeline import calibrate
    from lfio.session import Session
    from sim_device.rig import open_sim_rig

    tmp = Path(tempfile.mkdtemp(prefix="lfcam-calbench-"))
    t = time.time()
    with open_sim_rig(shape=shape, views=views, model=optics, seed=seed) as rig:
        pos = default_positions_um(n_shots, rig.mapping)
        acquire(tmp / "cal", calibration_plan(pos, views), rig.camera, rig.stage, rig.light, rig.mapping,
                progress=False, cover=rig.cover, on_frame=rig.on_frame)
        offs = rig.truth_offsets()[0]
        truth = rig.bench.truth_calibration(offs)
        rig.bench.covered = False
        acquire(tmp / "shots", shots_plan(pos, 0.02), rig.camera, rig.stage, rig.light, rig.mapping,
                progress=False, cover=rig.cover)
        lf = np.clip(rig.bench.lf * rig.bench.scene_radiance, 0, 1)
    log(f"[{optics}] captured in {time.time() - t:.0f} s")
    s = Session.open(tmp / "shots")
    shots, recs = s.shots()
    shots = shots / np.array([r.exposure * r.gain for r in recs], np.float32)[:, None, None]
    ref_psnr = psnr(min_norm(truth.psi, shots), lf)
    rows = []
    for m in models:
        t = time.time()
        cal, summ = calibrate(tmp / "cal", model=m, log=lambda *a: None)
        dt = time.time() - t
        bad = cal.bad_pixels | truth.bad_pixels
        row = {"optics": optics, "model": m, "chosen": summ.model,
               "ccm": summ.par.kind if summ.par is not None and summ.model == "parametric" else None,
               "psi_rel_rms": rel_err(cal.psi, truth.psi, bad),
               "per_pixel_rel_rms": rel_err(summ.psi_pp, truth.psi, bad),
               "psnr_true_psi": ref_psnr, "psnr_calibrated": psnr(min_norm(cal.psi, shots), lf),
               "seconds": dt, "held_out": summ.selection}
        row["psnr_drop_db"] = row["psnr_true_psi"] - row["psnr_calibrated"]
        rows.append(row)
        log(f"[{optics}] {m:10s} -> {summ.model:10s} {row['ccm'] or '':12s} ψ rel RMS {row['psi_rel_rms']:.3%}  "
            f"PSNR {row['psnr_calibrated']:.2f} dB (true ψ {ref_psnr:.2f}, drop {row['psnr_drop_db']:+.3f})  "
            f"{dt:.1f} s")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shape", default="376x541")
    ap.add_argument("--views", type=int, default=5)
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--optics", default="pinhole,interpolated")
    ap.add_argument("--models", default="per-pixel,parametric,auto")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the rows as JSON here")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    shape = tuple(int(x) for x in a.shape.split("x"))
    rows = []
    for o in a.optics.split(","):
        rows += run(o, shape, (a.views, a.views), a.shots, a.models.split(","), a.seed, print)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
