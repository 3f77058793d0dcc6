"""Write a session's frames as DNG files, so that raw editors (darktable, RawTherapee, Lightroom)
and LibRaw open them.

    lfcam dng SESSION --out DIR [--role shot]

Each frame becomes DIR/NAME.dng: the mosaic as 16-bit DN with the session's CFA phase
(CFARepeatPatternDim / CFAPattern), black and white levels, exposure time and ISO (100 × gain).
Frames stored as float (noiseless simulations, white level 1) are scaled to 0..65535. The session
itself is only read; a mono (CFA-less) session cannot be written as a CFA DNG and is refused.
"""
from __future__ import annotations

import argparse

from lfcam.errors import UserError

NAME = "dng"
HELP = "write a session's frames as DNG files (CFA tags) for raw editors"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session directory")
    p.add_argument("--out", required=True, help="folder for the DNG files (refused if it exists and is not empty, "
                                                 "unless --overwrite)")
    p.add_argument("--role", default="all", help="only the frames of this role: shot, dark, flat, point (default all)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out once the new one is complete")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _as_dn(frame, sensor):
    """``(uint16 mosaic, black, white)`` of a frame read as float64 DN."""
    import numpy as np

    integral = sensor.white_level > 1 and np.all(frame == np.round(frame)) and frame.min() >= 0 \
        and frame.max() <= 65535
    if integral:
        return frame.astype(np.uint16), sensor.black_level, sensor.white_level
    # float frames: map [black, white] onto [0, 65535]
    scale = 65535.0 / (sensor.white_level - sensor.black_level)
    dn = np.clip(np.round((frame - sensor.black_level) * scale), 0, 65535).astype(np.uint16)
    return dn, 0.0, 65535.0


def run(a: argparse.Namespace) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from lfio.atomic import check_output, output_dir
    from lfio.dng import write_dng
    from lfio.session import Session

    session = Session.open(a.session)
    sensor = session.sensor
    if sensor.cfa.lower() == "mono" or len(sensor.cfa) != 4:
        from optics.cfa import describe
        raise UserError(f"{a.session}: the sensor's CFA is {describe(sensor.cfa)!r}; a CFA DNG needs a Bayer phase "
                        f"such as RGGB")
    frames = session.frames if a.role == "all" else session.by_role(a.role)
    if not frames:
        roles = sorted({f.role for f in session.frames})
        raise UserError(f"{a.session}: no frames of role {a.role!r} (roles here: {', '.join(roles) or 'none'})")
    if min(sensor.shape) < 22:
        raise UserError(f"{a.session}: frames of {sensor.shape[0]}x{sensor.shape[1]} are below the 22x22 pixels "
                        f"LibRaw accepts")
    check_output(a.out, a.overwrite)
    model = f"lfcam {(session.manifest.get('devices') or {}).get('camera', {}).get('kind', 'camera')}"
    with output_dir(a.out, a.overwrite) as out:
        for rec in tqdm(frames, desc="dng", unit="frame", leave=False, disable=True if a.no_progress else None):
            dn, black, white = _as_dn(session.read_frame(rec), sensor)
            write_dng(Path(out) / (Path(rec.file).stem + ".dng"), dn, sensor.cfa, (black,) * 4, int(round(white)),
                      model=model, exposure_s=rec.exposure, iso=round(100 * rec.gain))
    print(f"wrote {len(frames)} DNG file(s) to {a.out}/ ({sensor.shape[1]}x{sensor.shape[0]}, CFA {sensor.cfa})")
    return 0
