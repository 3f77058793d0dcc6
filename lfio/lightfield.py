"""The light-field file formats.

* ``*.npz``: ``lf`` float32 ``[U, V, H, W, 3]`` in [0, 1], ``meta`` (JSON string with
  ``format_version``). Loaded with ``allow_pickle=False``.
* a folder of 16-bit PNG views ``lf_R_C.png`` (R = u + 1, C = v + 1).

Readers accept the common folder layouts (auto-detected or stated):

============  ======================  ===========================================
layout        file names              indices
============  ======================  ===========================================
``lytro``     ``lf_R_C.png``          R, C 1-based (Stanford / Kalantari)
``linkoping`` ``TM_RR_CC.png``        RR, CC two digits, 1-based
``hci``       ``input_CamNNN.png``    NNN = row·G + col, 0-based, square G×G grid
============  ======================  ===========================================

RGBA is reduced to RGB, 8- and 16-bit files are scaled to [0, 1], and a central U×V crop
of an R×C grid starts at 0-based index ((R − U) // 2, (C − V) // 2).
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from lfio import schema
from lfio.atomic import atomic_dir, atomic_path
from lfio.errors import LightFieldError, SchemaError

FORMAT_VERSION = 1
LAYOUTS = {
    "lytro": re.compile(r"^lf_(\d+)_(\d+)\.png$", re.I),
    "linkoping": re.compile(r"^TM_(\d\d)_(\d\d)\.png$", re.I),
    "hci": re.compile(r"^input_Cam(\d+)\.png$", re.I),
}


def _index_views(folder: Path, layout: str) -> dict[tuple[int, int], Path]:
    """Map 0-based (row, col) grid positions to files for one layout."""
    pat = LAYOUTS[layout]
    found: dict[int, Path] | dict[tuple[int, int], Path] = {}
    files = {}
    for p in folder.iterdir():
        m = pat.match(p.name)
        if m:
            files[tuple(int(g) for g in m.groups())] = p
    if layout == "hci":
        if not files:
            return {}
        n = max(k[0] for k in files) + 1
        g = int(round(math.sqrt(n)))
        if g * g != n:
            raise LightFieldError(f"{folder}: HCI layout with {n} cameras is not a square grid")
        return {(k[0] // g, k[0] % g): p for k, p in files.items()}
    found = {(r - 1, c - 1): p for (r, c), p in files.items()}
    return found


def detect_layout(folder: str | Path) -> str:
    """The layout of a folder of views (see the module table); raises :class:`LightFieldError`."""
    folder = Path(folder)
    counts = {name: sum(1 for p in folder.iterdir() if pat.match(p.name)) for name, pat in LAYOUTS.items()}
    best = max(counts, key=lambda name: counts[name])
    if counts[best] == 0:
        raise LightFieldError(
            f"{folder}: unknown light field layout: no lf_R_C.png, TM_RR_CC.png or input_CamNNN.png files")
    return best


def read_image(path: Path) -> np.ndarray:
    """One view as float32 RGB ``[H, W, 3]`` in [0, 1] (8/16-bit, grey/RGB/RGBA)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise LightFieldError(f"{path}: cannot be read as an image (missing or corrupt)")
    if img.dtype == np.uint8:
        scale = 255.0
    elif img.dtype == np.uint16:
        scale = 65535.0
    else:
        raise LightFieldError(f"{path}: unsupported pixel type {img.dtype} (expected 8 or 16 bit)")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise LightFieldError(f"{path}: {img.shape[2]} channels (expected 1, 3 or 4)")
    return img.astype(np.float32) / scale


def read_views(folder: str | Path, views: tuple[int, int] = (5, 5), layout: str = "auto") -> tuple[np.ndarray, dict[str, Any]]:
    """Read the central ``views`` of a folder of sub-aperture images.

    Returns ``(lf [U, V, H, W, 3] float32, meta)``; meta records the layout, grid and crop.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise LightFieldError(f"{folder}: no such folder of views")
    if layout == "auto":
        layout = detect_layout(folder)
    elif layout not in LAYOUTS:
        raise LightFieldError(f"unknown layout {layout!r}; expected auto, {', '.join(LAYOUTS)}")
    index = _index_views(folder, layout)
    if not index:
        raise LightFieldError(f"{folder}: no views in the {layout} layout")
    R = max(k[0] for k in index) + 1
    C = max(k[1] for k in index) + 1
    U, V = views
    if U > R or V > C:
        raise LightFieldError(f"{folder}: asked for {U}x{V} views but the grid is only {R}x{C}")
    r0, c0 = (R - U) // 2, (C - V) // 2
    out = None
    for u in range(U):
        for v in range(V):
            key = (r0 + u, c0 + v)
            if key not in index:
                raise LightFieldError(f"{folder}: view row {key[0]}, column {key[1]} (0-based) is missing")
            img = read_image(index[key])
            if out is None:
                try:
                    schema.check_lf_shape((U, V) + img.shape, str(folder))
                except SchemaError as e:
                    raise LightFieldError(str(e)) from None
                out = np.empty((U, V) + img.shape, np.float32)
            elif img.shape != out.shape[2:]:
                raise LightFieldError(
                    f"{index[key]}: size {img.shape[1]}x{img.shape[0]} differs from the other views "
                    f"({out.shape[3]}x{out.shape[2]})")
            out[u, v] = img
    if out is None:
        raise LightFieldError(f"{folder}: no views asked for ({U}x{V})")
    meta: dict[str, Any] = {"source": str(folder), "layout": layout, "grid": [R, C], "crop_start": [r0, c0]}
    return out, meta


def check_lf(lf: np.ndarray, where: str = "light field") -> None:
    """Raise :class:`LightFieldError` unless ``lf`` is a finite ``[U, V, H, W, 3]`` array."""
    if lf.ndim != 5 or lf.shape[-1] != 3:
        raise LightFieldError(f"{where}: expected shape [U, V, H, W, 3], got {list(lf.shape)}")
    if not np.isfinite(lf).all():
        raise LightFieldError(f"{where}: contains NaN or infinite values")


def save_npz(path: str | Path, lf: np.ndarray, meta: dict[str, Any] | None = None, compress: bool = False) -> None:
    """Write ``lf [U, V, H, W, 3]`` and ``meta`` atomically to ``path`` (.npz).

    Uncompressed by default: for 5×5 views of 376×541, 61 MB in 0.15 s against 18 MB in
    13.6 s with zlib (``compress=True``)."""
    check_lf(lf, str(path))
    meta = dict(meta or {})
    meta["format_version"] = FORMAT_VERSION
    with atomic_path(path, suffix=".npz") as tmp:
        (np.savez_compressed if compress else np.savez)(tmp, lf=lf.astype(np.float32), meta=np.array(json.dumps(meta)))


def load_npz(path: str | Path) -> tuple[np.ndarray, dict[str, Any]]:
    """Read a light-field ``.npz``; returns ``(lf, meta)``."""
    path = Path(path)
    if not path.is_file():
        raise LightFieldError(f"{path}: no such file")
    try:
        headers = schema.npz_headers(path)     # shapes first: nothing allocated before they are checked
        if "lf" not in headers:
            raise LightFieldError(f"{path}: not a light field file (no 'lf' array)")
        schema.check_lf_shape(headers["lf"][0], str(path))
        schema.check_meta_header(headers, str(path))
        if headers["lf"][1].kind not in "fiu":
            raise LightFieldError(f"{path}: lf has dtype {headers['lf'][1]}, expected numbers")
        with np.load(path, allow_pickle=False) as z:
            lf = z["lf"].astype(np.float32)
            meta = json.loads(str(z["meta"])) if "meta" in z else {}
        meta = schema.validate(meta, schema.LIGHTFIELD_META, str(path), "meta")
    except (LightFieldError, SchemaError) as e:
        raise LightFieldError(str(e)) from None
    except Exception as e:  # zip/npy corruption comes in many types
        raise LightFieldError(f"{path}: corrupt or unreadable light field file ({str(e)[:200]})") from None
    check_lf(lf, str(path))
    return lf, meta


def write_views(folder: str | Path, lf: np.ndarray) -> None:
    """Write ``lf [U, V, H, W, 3]`` as 16-bit PNG views ``lf_R_C.png`` (replaces the folder atomically)."""
    import cv2

    check_lf(lf, str(folder))
    U, V = lf.shape[:2]
    with atomic_dir(folder) as tmp:
        for u in range(U):
            for v in range(V):
                img = np.round(np.clip(lf[u, v], 0, 1) * 65535).astype(np.uint16)
                if not cv2.imwrite(str(tmp / f"lf_{u + 1}_{v + 1}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                    raise LightFieldError(f"{folder}: cannot write view {u + 1},{v + 1}")


def view_grid(source: str | Path, layout: str = "auto") -> tuple[int, int]:
    """The (rows, columns) of views a folder or ``.npz`` light field holds."""
    p = Path(source)
    if p.is_dir():
        index = _index_views(p, detect_layout(p) if layout == "auto" else layout)
        if not index:
            raise LightFieldError(f"{p}: no views in the {layout} layout")
        return max(k[0] for k in index) + 1, max(k[1] for k in index) + 1
    if p.suffix == ".npz" and p.is_file():
        return tuple(load_npz(p)[0].shape[:2])
    raise LightFieldError(f"{p}: not a light field (expected a folder of views or an .npz)")


def load(source: str | Path, views: tuple[int, int] = (5, 5), layout: str = "auto") -> tuple[np.ndarray, dict[str, Any]]:
    """Load a light field from a folder of views or an ``.npz`` (files only: procedural scene specs
    such as ``dead-leaves[:SEED[:HxW]]`` are rendered by :func:`scenes.source.load`)."""
    s = str(source)
    if s.startswith("dead-leaves"):
        raise LightFieldError(f"{s}: a scene spec, not a light field file; scene specs are read by scenes.source.load")
    p = Path(s)
    if p.is_dir():
        return read_views(p, views, layout)
    if p.suffix == ".npz":
        lf, meta = load_npz(p)
        if lf.shape[:2] != tuple(views):
            U, V = views
            R, C = lf.shape[:2]
            if U > R or V > C:
                raise LightFieldError(f"{p}: has {R}x{C} views, fewer than the {U}x{V} asked for")
            r0, c0 = (R - U) // 2, (C - V) // 2
            lf = lf[r0:r0 + U, c0:c0 + V]
        return lf, meta
    if not p.exists():
        raise LightFieldError(f"{p}: no such file or folder")
    raise LightFieldError(f"{p}: not a light field (expected a folder of views or an .npz)")
