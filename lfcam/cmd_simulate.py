"""Simulate a capture: render N shots of a light field through the forward model.

LIGHTFIELD is a folder of views (Lytro lf_R_C.png, Linköping TM_RR_CC.png, HCI input_CamNNN.png),
an .npz, or dead-leaves[:SEED[:HxW]] (a procedural scene). Writes a session directory in the
format lfcam capture writes, plus SESSION/truth/calibration.npz (the exact ψ used) and
SESSION/truth/lightfield.npz, so that reconstruct and evaluate can be run on it:

    lfcam simulate dead-leaves:1 --shots 2 --out s1
    lfcam reconstruct s1 --calibration s1/truth/calibration.npz --method min-norm --out r1
    lfcam evaluate r1 s1/truth/lightfield.npz
"""
from __future__ import annotations

import argparse

from lfio import schema as sc

NAME = "simulate"
HELP = "render shots of a light field through the forward model, as a session"


def configure(p: argparse.ArgumentParser) -> None:
    from optics.names import CCM_MODELS

    p.add_argument("lightfield", help="folder of views, .npz, or dead-leaves[:SEED[:HxW]]")
    p.add_argument("--shots", type=sc.count(1, sc.MAX_SHOTS), required=True, metavar="N",
                   help="number of shots N (1, 2, 3, ...)")
    p.add_argument("--views", type=sc.count(1, sc.MAX_VIEWS), default=5, help="U = V views (central crop; default 5)")
    p.add_argument("--ccm", default="independent", choices=CCM_MODELS, help="mask model (default independent)")
    p.add_argument("--noise", default="none", help="none, low (g=1.0), high (g=0.33) or g=GAIN (default none)")
    p.add_argument("--cfa", default="RGGB", help="Bayer phase RGGB/GRBG/GBRG/BGGR or mono (default RGGB)")
    p.add_argument("--optics", metavar="MODEL", default=None,
                   help="render through the learned CFA and mask of a model trained with learned optics "
                        "(a fresh mask sample drawn from --seed); --ccm and --cfa are then the model's")
    p.add_argument("--seed", type=sc.seed(), default=0, help="seed of ψ and noise (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="SESSION",
                   help="session directory to write (refused if it exists and is not empty, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out: the new session is written beside it and swapped in whole")


def run(a: argparse.Namespace) -> int:
    from tqdm import tqdm

    from lfcam.errors import UserError
    from lfio.atomic import check_output, output_dir

    check_output(a.out, a.overwrite, inputs=(a.lightfield,))
    # a bar over the steps (the numerical imports take seconds on their own)
    steps = ["import", "read light field", "render shots", "write frames", "write truth/calibration.npz",
             "write truth/lightfield.npz"]
    bar = tqdm(total=len(steps), desc="simulate", unit="step", leave=False, disable=True if a.no_progress else None)

    def progress(step: str) -> None:
        bar.n = steps.index(step)
        bar.set_postfix_str(step)          # refreshes

    with bar:
        progress("import")
        from optics import noise
        from recon.simulate import simulate
        from scenes.source import load

        try:
            noise.parse(a.noise)
        except ValueError as e:
            raise UserError(str(e)) from None
        optics = None
        if a.optics:
            from recon.models import load_optics
            optics = load_optics(a.optics)
        progress("read light field")
        lf, meta = load(a.lightfield, (a.views, a.views))
        with output_dir(a.out, a.overwrite) as out:
            simulate(lf, out, a.shots, a.ccm, a.noise, a.seed, a.cfa, meta, progress=progress, optics=optics)
        bar.n = len(steps)
    U, V, H, W, _ = lf.shape
    how = a.ccm if optics is None else f"learned optics of {a.optics}, {optics.ccm}"
    print(f"simulated {a.shots} shot(s) of {W}x{H}, {U}x{V} views ({how}, noise {a.noise}) -> {a.out}")
    print(f"truth: {a.out}/truth/calibration.npz, {a.out}/truth/lightfield.npz")
    return 0
