"""The calibration file ``*.npz`` (loaded with ``allow_pickle=False``).

Arrays:

* ``psi`` float32 ``[N, U, V, H, W, 3]``: a noiseless normalised frame (exposure ``meta.exposure``)
  is ``I_n = Σ_{u,v,c} psi[n,u,v,:,:,c] · lf[u,v,:,:,c]``. Absolute: a uniform white scene of
  radiance 1 gives ``I_n = Σ_{u,v,c} psi[n,u,v,:,:,c]``.
* ``psi_std`` float32, same shape (optional): the per-element uncertainty of ``psi``.
* ``dark`` float32 ``[H, W]`` (DN), ``flat`` float32 ``[H, W]`` (relative response, mean 1),
  ``bad_pixels`` bool ``[H, W]``.
* ``meta``: JSON string with ``format_version``, ``model`` (kind and parameters), ``sensor``
  (as in the session), ``cfa``, ``mask_id``, ``stage_positions`` (per shot), ``exposure`` (s, the
  exposure time ψ refers to: a session shot at exposure t scales ψ by t / exposure), ``residuals``.

Writers: ``calibrate`` and the simulators (the true ψ). Readers: ``recon``, ``calibrate --check``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lfio.atomic import atomic_path

FORMAT_VERSION = 1


class CalibrationError(ValueError):
    """A calibration file that is missing, corrupt, or does not match a session."""


@dataclass
class Calibration:
    psi: np.ndarray
    dark: np.ndarray
    flat: np.ndarray
    bad_pixels: np.ndarray
    meta: dict = field(default_factory=dict)
    psi_std: np.ndarray | None = None

    @property
    def n_shots(self) -> int:
        return self.psi.shape[0]

    @property
    def views(self) -> tuple[int, int]:
        return tuple(self.psi.shape[1:3])  # type: ignore[return-value]

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.psi.shape[3:5])  # type: ignore[return-value]

    @property
    def exposure(self) -> float:
        return float(self.meta.get("exposure", 1.0))

    @property
    def cfa(self) -> str:
        return self.meta.get("cfa", self.meta.get("sensor", {}).get("cfa", "RGGB"))

    def validate(self, where: str = "calibration") -> None:
        p = self.psi
        if p.ndim != 6 or p.shape[-1] != 3:
            raise CalibrationError(f"{where}: psi must be [N, U, V, H, W, 3], got {list(p.shape)}")
        H, W = self.shape
        for name in ("dark", "flat", "bad_pixels"):
            a = getattr(self, name)
            if a.shape != (H, W):
                raise CalibrationError(f"{where}: {name} is {list(a.shape)}, expected [{H}, {W}]")
        if self.psi_std is not None and self.psi_std.shape != p.shape:
            raise CalibrationError(f"{where}: psi_std shape {list(self.psi_std.shape)} differs from psi")
        if not all(np.isfinite(p[n]).all() for n in range(p.shape[0])):   # per shot: bounded temporaries
            raise CalibrationError(f"{where}: psi contains NaN or infinite values")


def save(path: str | Path, cal: Calibration) -> None:
    """Write atomically (an existing file is replaced only once the new one is complete)."""
    cal.validate(str(path))
    meta = dict(cal.meta)
    meta["format_version"] = FORMAT_VERSION
    arrays = {"psi": cal.psi.astype(np.float32, copy=False), "dark": cal.dark.astype(np.float32),
              "flat": cal.flat.astype(np.float32), "bad_pixels": cal.bad_pixels.astype(bool),
              "meta": np.array(json.dumps(meta))}
    if cal.psi_std is not None:
        arrays["psi_std"] = cal.psi_std.astype(np.float32)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


def load(path: str | Path) -> Calibration:
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such calibration file")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("psi", "dark", "flat", "bad_pixels", "meta") if k not in z]
            if missing:
                raise CalibrationError(f"{path}: not a calibration file (missing {', '.join(missing)})")
            cal = Calibration(psi=z["psi"].astype(np.float32, copy=False), dark=z["dark"], flat=z["flat"],
                              bad_pixels=z["bad_pixels"].astype(bool), meta=json.loads(str(z["meta"])),
                              psi_std=z["psi_std"] if "psi_std" in z else None)
    except CalibrationError:
        raise
    except Exception as e:
        raise CalibrationError(f"{path}: corrupt or unreadable calibration file ({e})") from None
    if cal.meta.get("format_version", 0) > FORMAT_VERSION:
        raise CalibrationError(f"{path}: format version {cal.meta['format_version']} is newer than this lfcam")
    cal.validate(str(path))
    return cal


def check_matches(cal: Calibration, n_shots: int, shape: tuple[int, int], cfa: str,
                  where: str = "calibration") -> None:
    """Refuse a calibration whose N, sensor geometry or CFA differs from the session's."""
    if cal.n_shots != n_shots:
        raise CalibrationError(f"{where}: calibrated for N = {cal.n_shots} shots but the session has {n_shots}")
    if tuple(cal.shape) != tuple(shape):
        raise CalibrationError(f"{where}: calibrated for a {cal.shape[0]}x{cal.shape[1]} sensor "
                               f"but the session's frames are {shape[0]}x{shape[1]}")
    if cal.cfa.upper() != cfa.upper():
        raise CalibrationError(f"{where}: calibrated with CFA {cal.cfa} but the session's sensor is {cfa}")


def check_session_geometry(cal: Calibration, mask_id: str, shot_offsets_px: list, tolerance_px: float = 0.5,
                           where: str = "calibration") -> None:
    """Refuse a calibration made with another mask, or at other stage positions than the shots.

    ``shot_offsets_px``: per shot n, the mask offset ``[row, col]`` (mask pixels) the session
    recorded, or None where it recorded none. Checks only what both sides recorded.
    """
    cal_id = cal.meta.get("mask_id") or ""
    if cal_id and mask_id and cal_id != mask_id:
        raise CalibrationError(f"{where}: made with mask {cal_id!r} but the session used mask {mask_id!r}")
    positions = cal.meta.get("stage_positions") or []
    for n, got in enumerate(shot_offsets_px):
        if got is None or n >= len(positions) or not isinstance(positions[n], dict):
            continue
        want = positions[n].get("mask_px")
        if want is None:
            continue
        d = max(abs(float(a) - float(b)) for a, b in zip(got, want))
        if d > tolerance_px:
            raise CalibrationError(
                f"{where}: shot {n} was taken at mask offset ({got[0]:.2f}, {got[1]:.2f}) px but the calibration's "
                f"shot {n} is at ({want[0]:.2f}, {want[1]:.2f}) px: recalibrate at the session's stage positions")
