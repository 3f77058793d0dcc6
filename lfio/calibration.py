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

Behind a one-colour-per-pixel CFA (Bayer) two thirds of ``psi`` are zeros. ``load(path,
compact=True)`` (what ``lfcam reconstruct`` uses) streams ``psi`` from the file view by view into
a :class:`CompactPsi` — a third of the memory, the dense array never held — and skips ``psi_std``;
for a 2000×3000 sensor at N = 3 that is 1.8 GB instead of 5.4 GB (+ 5.4 GB of ``psi_std``).
"""
from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lfio import schema
from lfio.atomic import atomic_path
from lfio.errors import CalibrationError, SchemaError

FORMAT_VERSION = 1


@dataclass
class CompactPsi:
    """ψ of a sensor whose pixels each see one colour, held without the structural zeros.

    ``values [N, U, V, H, W]`` float32 is ψ at each pixel's own colour, ``colour [H, W]`` int8 that
    colour (0 R, 1 G, 2 B): dense ``psi[n, u, v, y, x, c] = values[n, u, v, y, x] · [c = colour[y, x]]``.
    """
    values: np.ndarray
    colour: np.ndarray

    @property
    def shape(self) -> tuple[int, ...]:
        return (*self.values.shape, 3)

    @property
    def ndim(self) -> int:
        return 6

    def dense(self, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """The dense ψ ``[N, U, V, h, w, 3]`` of a window of the sensor (exact)."""
        onehot = self.colour[rows, cols, None] == np.arange(3, dtype=self.colour.dtype)
        out: np.ndarray = self.values[:, :, :, rows, cols, None] * onehot
        return out

    @classmethod
    def from_dense(cls, psi: np.ndarray) -> "CompactPsi | None":
        """The compact form of a dense ``psi [N, U, V, H, W, 3]``, or None if a pixel sees two colours."""
        seen = np.zeros(psi.shape[3:], bool)
        for block in psi.reshape(-1, *psi.shape[3:]):
            seen |= block != 0
        if seen.sum(-1).max(initial=0) > 1:
            return None
        return cls(values=psi.sum(-1, dtype=np.float32), colour=_colour_index(seen))


def _colour_index(seen: np.ndarray) -> np.ndarray:
    """``seen [H, W, 3]`` (at most one True per pixel) → colour index ``[H, W]`` int8 (0 where none)."""
    index: np.ndarray = (seen[..., 1] * np.int8(1) + seen[..., 2] * np.int8(2)).astype(np.int8)
    return index


def _read_psi_compact(path: Path) -> CompactPsi | None:
    """Stream ``psi`` out of the ``.npz`` one [H, W, 3] view at a time into a :class:`CompactPsi`.

    None when the array is not a C-ordered float [N, U, V, H, W, 3] or some pixel sees two colours
    (a mono sensor): the caller then loads it densely.
    """
    with zipfile.ZipFile(path) as zf, zf.open("psi.npy") as f:
        version = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) \
            else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(f)
        if fortran or len(shape) != 6 or shape[-1] != 3 or dtype.kind != "f":
            return None
        N, U, V, H, W, _ = shape
        values = np.empty((N, U, V, H, W), np.float32)
        seen = np.zeros((H, W, 3), bool)
        nbytes = H * W * 3 * dtype.itemsize
        flat = values.reshape(N * U * V, H, W)
        for k in range(N * U * V):
            buf = f.read(nbytes)
            if len(buf) != nbytes:
                raise CalibrationError(f"{path}: psi is truncated")
            view = np.frombuffer(buf, dtype).reshape(H, W, 3)
            seen |= view != 0
            view.sum(-1, dtype=np.float32, out=flat[k])
    if seen.sum(-1).max(initial=0) > 1:
        return None
    return CompactPsi(values=values, colour=_colour_index(seen))


@dataclass
class Calibration:
    psi: np.ndarray | CompactPsi
    dark: np.ndarray
    flat: np.ndarray
    bad_pixels: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict[str, Any])
    psi_std: np.ndarray | None = None

    @property
    def n_shots(self) -> int:
        return self.psi.shape[0]

    @property
    def views(self) -> tuple[int, int]:
        return int(self.psi.shape[1]), int(self.psi.shape[2])

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.psi.shape[3]), int(self.psi.shape[4])

    @property
    def exposure(self) -> float:
        return float(self.meta.get("exposure", 1.0))

    @property
    def cfa(self) -> str:
        return str(self.meta.get("cfa", self.meta.get("sensor", {}).get("cfa", "RGGB")))

    def validate(self, where: str = "calibration") -> None:
        p = self.psi
        if p.ndim != 6 or p.shape[-1] != 3:
            raise CalibrationError(f"{where}: psi must be [N, U, V, H, W, 3], got {list(p.shape)}")
        H, W = self.shape
        for name in ("dark", "flat", "bad_pixels"):
            a = getattr(self, name)
            if a.shape != (H, W):
                raise CalibrationError(f"{where}: {name} is {list(a.shape)}, expected [{H}, {W}]")
            if name != "bad_pixels" and not np.isfinite(a).all():
                raise CalibrationError(f"{where}: {name} contains NaN or infinite values")
        if self.psi_std is not None and self.psi_std.shape != p.shape:
            raise CalibrationError(f"{where}: psi_std shape {list(self.psi_std.shape)} differs from psi")
        if isinstance(p, CompactPsi):
            p = p.values
        if not all(np.isfinite(p[n]).all() for n in range(p.shape[0])):   # per shot: bounded temporaries
            raise CalibrationError(f"{where}: psi contains NaN or infinite values")


def save(path: str | Path, cal: Calibration) -> None:
    """Write atomically (an existing file is replaced only once the new one is complete)."""
    cal.validate(str(path))
    if isinstance(cal.psi, CompactPsi):
        raise TypeError("save() takes a dense psi (a CompactPsi is an in-memory form for reconstruction)")
    meta = dict(cal.meta)
    meta["format_version"] = FORMAT_VERSION
    arrays = {"psi": cal.psi.astype(np.float32, copy=False), "dark": cal.dark.astype(np.float32),
              "flat": cal.flat.astype(np.float32), "bad_pixels": cal.bad_pixels.astype(bool),
              "meta": np.array(json.dumps(meta))}
    if cal.psi_std is not None:
        arrays["psi_std"] = cal.psi_std.astype(np.float32)
    with atomic_path(path, suffix=".npz") as tmp:
        _savez_fast(tmp, arrays)


def _savez_fast(path: Path, arrays: dict[str, np.ndarray], level: int = 1) -> None:
    """``np.savez_compressed`` at zlib level 1 instead of 6: ψ of 5×5 views of 434×625 (81 MB)
    is written in 4 s instead of 16 s, for a file of 31.7 MB instead of 29.7 MB. np.load reads it."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as zf:
        for name, a in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)


def load(path: str | Path, compact: bool = False) -> Calibration:
    """Read a calibration file. ``compact=True``: ψ as a :class:`CompactPsi` when the sensor has
    one colour per pixel (streamed, the dense array never held) and no ``psi_std``."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such calibration file")
    try:
        _check_headers(path)
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("psi", "dark", "flat", "bad_pixels", "meta") if k not in z]
            if missing:
                raise CalibrationError(f"{path}: not a calibration file (missing {', '.join(missing)})")
            psi = _read_psi_compact(path) if compact else None
            if psi is None:
                psi = z["psi"].astype(np.float32, copy=False)
            std = z["psi_std"] if "psi_std" in z and not compact else None
            cal = Calibration(psi=psi, dark=z["dark"], flat=z["flat"], bad_pixels=z["bad_pixels"].astype(bool),
                              meta=json.loads(str(z["meta"])), psi_std=std)
    except CalibrationError:
        raise
    except Exception as e:
        raise CalibrationError(f"{path}: corrupt or unreadable calibration file ({str(e)[:200]})") from None
    version = cal.meta.get("format_version", 0) if isinstance(cal.meta, dict) else 0
    if isinstance(version, int) and version > FORMAT_VERSION:
        raise CalibrationError(f"{path}: format version {cal.meta['format_version']} is newer than this lfcam")
    try:
        cal.meta = schema.validate(cal.meta, schema.CALIBRATION_META, str(path), "meta")
    except SchemaError as e:
        raise CalibrationError(str(e)) from None
    cal.validate(str(path))
    return cal


def _check_headers(path: Path) -> None:
    """Shapes, dtypes and sizes of the arrays from their headers, before any is loaded."""
    try:
        h = schema.npz_headers(path)
    except Exception as e:    # zip / npy header damage comes in many types
        raise CalibrationError(f"{path}: corrupt or unreadable calibration file ({str(e)[:200]})") from None
    missing = [k for k in ("psi", "dark", "flat", "bad_pixels", "meta") if k not in h]
    if missing:
        raise CalibrationError(f"{path}: not a calibration file (missing {', '.join(missing)})")
    try:
        schema.check_meta_header(h, str(path))
        shape, dtype = h["psi"]
        schema.check_psi_shape(shape, str(path))
    except SchemaError as e:
        raise CalibrationError(str(e)) from None
    if dtype.kind != "f":
        raise CalibrationError(f"{path}: psi has dtype {dtype}, expected float")
    H, W = shape[3:5]
    for name in ("dark", "flat", "bad_pixels"):
        s, dt = h[name]
        if s != (H, W) or dt.kind not in "fiub":
            raise CalibrationError(f"{path}: {name} is a {dt} array {list(s)}, expected numbers [{H}, {W}]")
    if "psi_std" in h and (h["psi_std"][0] != shape or h["psi_std"][1].kind != "f"):
        raise CalibrationError(f"{path}: psi_std is {list(h['psi_std'][0])}, expected float {list(shape)}")


def check_matches(cal: Calibration, n_shots: int, shape: tuple[int, int], cfa: str,
                  where: str = "calibration") -> None:
    """Refuse a calibration whose N, sensor geometry or CFA differs from the session's."""
    if cal.n_shots != n_shots:
        raise CalibrationError(f"{where}: calibrated for N = {cal.n_shots} shots but the session has {n_shots}")
    if tuple(cal.shape) != tuple(shape):
        raise CalibrationError(f"{where}: calibrated for a {cal.shape[0]}x{cal.shape[1]} sensor "
                               f"but the session's frames are {shape[0]}x{shape[1]}")
    if cal.cfa.upper() != cfa.upper():
        raise CalibrationError(f"{where}: calibrated with CFA {_short(cal.cfa)} but the session's sensor is "
                               f"{_short(cfa)}")


def _short(cfa: str) -> str:
    """A CFA spec for a message: a periodic tile's spec holds all its values (optics.cfa)."""
    return cfa if len(cfa) <= 24 else f"{cfa[:24]}... ({len(cfa.split(','))} values)"


def check_session_geometry(cal: Calibration, mask_id: str, shot_offsets_px: list[Any], tolerance_px: float = 0.5,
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
