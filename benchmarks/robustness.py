"""Benchmark: reconstruction PSNR across CCM models and noise levels (robustness of shipped models).

    .venv/bin/python benchmarks/robustness.py [--lightfield ../shared/data/lightfields/val/Begonia]
        [--crop 128] [--shots 3] [--models cf-hqs-n3 runs/cf-hqs-n23/model.safetensors] [--tv]
        [--self-ensemble 1 2]

For each CCM model (independent, interpolated, pinhole) and noise level (none, low), simulates N
shots of a central crop of the light field with `lfcam simulate`, reconstructs with each model
(each at every --self-ensemble size given; by default at its own setting, and HQS-TV with
--tv) with `lfcam reconstruct` using the true ψ, and prints the PSNR that
`lfcam evaluate` reports. Everything goes through the CLI, as a user would run it.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

LFCAM = [sys.executable, "-m", "lfcam.cli"]


def lfcam(*args: str) -> str:
    return subprocess.run([*LFCAM, *args], check=True, capture_output=True, text=True).stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lightfield", default="../shared/data/lightfields/val/Begonia")
    ap.add_argument("--crop", type=int, default=128, help="central crop size in pixels")
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--models", nargs="+", default=["cf-hqs-n3"])
    ap.add_argument("--tv", action="store_true", help="also HQS-TV (slow)")
    ap.add_argument("--ccm", nargs="+", default=["independent", "interpolated", "pinhole"])
    ap.add_argument("--noise", nargs="+", default=["none", "low"])
    ap.add_argument("--self-ensemble", nargs="+", type=int, default=[],
                    help="run each model at each of these self-ensemble sizes (default: the model's own)")
    a = ap.parse_args()

    import numpy as np

    from lfio.lightfield import save_npz
    from scenes.source import load

    sizes = a.self_ensemble or [None]
    methods = [(["--model", m] + (["--self-ensemble", str(k)] if k else []), m + (f" x{k}" if k else ""))
               for m in a.models for k in sizes] + ([(["--method", "hqs-tv"], "hqs-tv")] if a.tv else [])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        lf, _ = load(a.lightfield)
        H, W = lf.shape[2:4]
        y, x = (H - a.crop) // 2, (W - a.crop) // 2
        save_npz(tmp / "lf.npz", np.ascontiguousarray(lf[:, :, y:y + a.crop, x:x + a.crop]))
        print(f"{Path(a.lightfield).name}, central {a.crop}x{a.crop}, N = {a.shots}; PSNR (dB) by lfcam evaluate")
        print(f"{'ccm':<13} {'noise':<6} " + " ".join(f"{m[1][-28:]:>28}" for m in methods))
        for ccm in a.ccm:
            for noise in a.noise:
                s = tmp / f"s_{ccm}_{noise}"
                lfcam("simulate", str(tmp / "lf.npz"), "--shots", str(a.shots), "--ccm", ccm,
                      "--noise", noise, "--out", str(s))
                row = []
                for k, (flags, _) in enumerate(methods):
                    r = tmp / f"r_{ccm}_{noise}_{k}"
                    lfcam("reconstruct", str(s), "--calibration", str(s / "truth/calibration.npz"),
                          *flags, "--out", str(r))
                    res = json.loads(lfcam("evaluate", str(r), str(s / "truth/lightfield.npz"), "--json"))
                    row.append(res["psnr"])
                print(f"{ccm:<13} {noise:<6} " + " ".join(f"{v:>28.2f}" for v in row), flush=True)


if __name__ == "__main__":
    main()
