"""Export a model's learned optics as files a photolithography shop can work from.

MODEL is a model trained with learned optics (``data.optics = "learned"``), a file or a shipped
name. DIR receives:

* ``cfa.csv``: the learned CFA tile, one row per tile pixel (``row, col, R, G, B``: the
  transmittance in [0, 1] of that filter for each colour), repeated periodically over the sensor
  at the sensor's pixel pitch;
* ``mask.png``: one sampled mask instance, a 16-bit RGB PNG, one image pixel per mask pixel,
  transmittance = value / 65535 per colour;
* ``mask.json``: the mask's physical size (pixel pitch in µm, shape in pixels, size in mm),
  the seed of the sample, and the sensor, views, shots and geometry it was sized for.

    lfcam export-optics runs/learned-n3-g033/best.safetensors --out optics-n3 --pitch-um 10

``--travel-px 16`` sizes the mask for a stage travelling ±16 mask px, as the simulated bench's: the
mask it writes for ``--sensor HxW --views U --seed S`` is the one ``lfcam capture --optics MODEL
--optics-seed S`` renders on a bench of that size.
"""
from __future__ import annotations

import argparse

from lfio import schema as sc

NAME = "export-optics"
HELP = "write a model's learned CFA (CSV) and one mask instance (16-bit PNG + JSON) for fabrication"


def _shape(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW, got {text!r}") from None
    if not (8 <= h <= 20000 and 8 <= w <= 20000):
        raise argparse.ArgumentTypeError(f"sensor sides must be 8..20000 pixels, got {text!r}")
    return h, w


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < v < 1e4:
        raise argparse.ArgumentTypeError(f"expected a pitch in (0, 10000) µm, got {text!r}")
    return v


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="model file or shipped name, trained with learned optics")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write (refused if not empty, unless --overwrite)")
    p.add_argument("--sensor", type=_shape, default=(512, 512), metavar="HxW",
                   help="sensor pixels the mask must cover in every view and shot (default 512x512)")
    p.add_argument("--views", type=sc.count(1, sc.MAX_VIEWS), default=5, help="U = V views (default 5)")
    p.add_argument("--shots", type=sc.count(1, sc.MAX_SHOTS), default=None, metavar="N",
                   help="shots the mask is sized for (its stage travel; default the most the model trained on)")
    p.add_argument("--travel-px", type=sc.nonneg_float("mask pixels >= 0 and <= 4096", 4096.0), default=None, metavar="M",
                   help="size the mask for a stage that travels ±M mask px around its centre instead of the "
                        "shots' offsets (the simulated bench: 16)")
    p.add_argument("--pitch-um", type=_positive, default=10.0, help="mask pixel pitch in µm (default 10, the bench's)")
    p.add_argument("--seed", type=sc.seed(), default=0, help="seed of the mask sample (default 0)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out as a whole")


def run(a: argparse.Namespace) -> int:
    import json
    import sys

    import cv2
    import numpy as np

    from lfio.atomic import check_output, output_dir
    from recon.models import load_optics, model_card

    check_output(a.out, a.overwrite, inputs=(a.model,))
    optics = load_optics(a.model)
    card = model_card(a.model)
    n_shots = a.shots or max(card.get("n_shots") or [1])
    views = (a.views, a.views)
    tile = optics.cfa.tile.detach().double().clamp(0, 1).numpy()
    if a.travel_px is None:
        geom = optics.geometry(n_shots)
    else:
        from optics.modulation import MaskGeometry
        m = float(a.travel_px)
        geom = MaskGeometry(view_shift=optics.view_shift, offsets=[(-m, -m), (m, m)])
    shape = geom.mask_shape(views, a.sensor)
    if optics.ccm == "independent":
        print(f"note: {a.model} was trained with independent ψ, not a mask at a distance: the mask is "
              "sized for the paper's geometry, 8 mask px per view", file=sys.stderr)
    mask = optics.mask_instance(shape, a.seed).double().numpy()      # 16-bit values already
    png = np.round(mask * 65535).astype(np.uint16)
    with output_dir(a.out, a.overwrite) as out:
        rows = ["row,col,R,G,B"] + [f"{i},{j},{tile[i, j, 0]:.6f},{tile[i, j, 1]:.6f},{tile[i, j, 2]:.6f}"
                                    for i in range(tile.shape[0]) for j in range(tile.shape[1])]
        (out / "cfa.csv").write_text("\n".join(rows) + "\n")
        if not cv2.imwrite(str(out / "mask.png"), np.ascontiguousarray(png[..., ::-1])):   # OpenCV writes BGR
            raise OSError(f"{out / 'mask.png'}: could not be written")
        geometry = geom.to_json()
        side = {"file": "mask.png", "shape_px": list(shape), "pitch_um": a.pitch_um,
                "size_mm": [shape[0] * a.pitch_um / 1000, shape[1] * a.pitch_um / 1000],
                "seed": a.seed, "channels": ["R", "G", "B"], "encoding": "transmittance = value / 65535",
                "mean_transmittance": [float(v) for v in mask.reshape(-1, 3).mean(0)],
                "sized_for": {"sensor_px": list(a.sensor), "views": list(views), "n_shots": n_shots,
                              "ccm": optics.ccm, "view_shift_px": geometry["view_shift"],
                              **({"stage_offsets_px": geometry["offsets"]} if a.travel_px is None else
                                 {"stage_travel_px": a.travel_px})},
                "cfa": {"file": "cfa.csv", "period": int(tile.shape[0]),
                        "note": "one filter per sensor pixel, the tile repeated over the sensor"},
                "model": str(a.model)}
        (out / "mask.json").write_text(json.dumps(side, indent=2) + "\n")
    print(f"learned CFA {tile.shape[0]}x{tile.shape[1]} -> {a.out}/cfa.csv (mean transmittance {tile.mean():.3f})")
    print(f"mask {shape[0]}x{shape[1]} px at {a.pitch_um:g} µm ({side['size_mm'][0]:.2f} x {side['size_mm'][1]:.2f} mm), "
          f"seed {a.seed} -> {a.out}/mask.png, {a.out}/mask.json")
    return 0
