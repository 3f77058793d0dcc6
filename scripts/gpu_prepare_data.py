"""Prepare the training data for a GPU round: the central 5×5 views of each light field,
cropped to the centre, as 8-bit PNG views in gpu_data/ (ignored by git; pass it to the device
tool with carry=["gpu_data"]). The device machine cannot see ../shared, and what travels is
limited to 64 MiB, hence the crop.

    .venv/bin/python scripts/gpu_prepare_data.py [--crop 224x320]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from lfio.lightfield import load


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="../shared/data/lightfields")
    ap.add_argument("--out", default="gpu_data")
    ap.add_argument("--crop", default="224x320")
    a = ap.parse_args()
    ch, cw = (int(t) for t in a.crop.split("x"))
    for split in ("train", "val"):
        for src in sorted(Path(a.data, split).iterdir()):
            lf, _ = load(src)
            H, W = lf.shape[2:4]
            y0, x0 = max(0, (H - ch) // 2), max(0, (W - cw) // 2)
            lf = lf[:, :, y0:y0 + ch, x0:x0 + cw]
            dest = Path(a.out, split, src.name)
            dest.mkdir(parents=True, exist_ok=True)
            for u in range(lf.shape[0]):
                for v in range(lf.shape[1]):
                    img = np.round(lf[u, v] * 255).astype(np.uint8)
                    cv2.imwrite(str(dest / f"lf_{u + 1}_{v + 1}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            print(dest, lf.shape)


if __name__ == "__main__":
    main()
