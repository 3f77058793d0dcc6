"""Colour filter arrays: Bayer in any phase, any periodic k×k pattern, or none (mono).

A CFA is returned as a transmittance ``[H, W, 3]`` (float, one value per colour).
A Bayer CFA is one-hot per pixel.

A CFA is named by a *spec*, the string a session's sensor and a calibration record: a Bayer phase
(``RGGB`` …), ``mono``, or a periodic tile of transmittances (a learned CFA, :mod:`optics.learned`)
written out in full, ``periodic:KxK:t,t,…`` with the K·K·3 transmittances in [0, 1] listed row by
row, pixel by pixel, R G B (the order of ``lfcam export-optics``' ``cfa.csv``), at most 6 decimals.
The spec holds the whole tile so that every reader (calibrate, reconstruct) knows the CFA from the
session alone, as it knows a Bayer phase.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    import numpy as np

from optics.names import BAYER_PHASES  # noqa: F401  (defined without torch for the CLI)

_COLOUR_INDEX = {"R": 0, "G": 1, "B": 2}
PERIODIC_PREFIX = "periodic:"
MAX_PERIOD = 8           # a spec of 8·8·3 values at 6 decimals is < 2 kB, the schema's limit


def pattern_tile(pattern: str) -> torch.Tensor:
    """The 2×2 tile ``[2, 2, 3]`` of a Bayer phase name such as ``"RGGB"`` (row-major)."""
    p = pattern.upper()
    if p not in BAYER_PHASES:
        raise ValueError(f"unknown Bayer pattern {pattern!r}; expected one of {', '.join(BAYER_PHASES)}")
    tile = torch.zeros(2, 2, 3)
    for k, ch in enumerate(p):
        tile[k // 2, k % 2, _COLOUR_INDEX[ch]] = 1.0
    return tile


def periodic(tile: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """Repeat a ``[k, k', 3]`` tile over a sensor of ``shape = (H, W)``; returns ``[H, W, 3]``.

    Differentiable with respect to ``tile`` (a learnable CFA is just a parameter tile).
    """
    if tile.dim() != 3 or tile.shape[-1] != 3:
        raise ValueError(f"a CFA tile must be [k, k, 3], got {list(tile.shape)}")
    H, W = shape
    ky, kx = tile.shape[:2]
    reps = (-(-H // ky), -(-W // kx), 1)
    return tile.repeat(*reps)[:H, :W]


def bayer(shape: tuple[int, int], pattern: str = "RGGB") -> torch.Tensor:
    """A Bayer CFA ``[H, W, 3]`` (one-hot per pixel) in the given phase."""
    return periodic(pattern_tile(pattern), shape)


def mono(shape: tuple[int, int]) -> torch.Tensor:
    """No CFA: every pixel passes every colour, ``[H, W, 3]`` of ones."""
    return torch.ones(*shape, 3)


def _decimal(v: float) -> str:
    text = f"{min(max(float(v), 0.0), 1.0):.6f}".rstrip("0").rstrip(".")
    return text or "0"


def periodic_spec(tile: "torch.Tensor | np.ndarray | list[Any]") -> str:
    """The spec ``periodic:KxK:…`` of a ``[K, K, 3]`` tile (a tensor or array), rounded to 6 decimals and
    clamped onto [0, 1]: :func:`make` of it is the tile to within 5e-7."""
    t = torch.as_tensor(tile, dtype=torch.float64).detach().cpu()
    if t.dim() != 3 or t.shape[0] != t.shape[1] or t.shape[-1] != 3 or not 1 <= t.shape[0] <= MAX_PERIOD:
        raise ValueError(f"a periodic CFA tile must be [K, K, 3] with K <= {MAX_PERIOD}, got {list(t.shape)}")
    k = t.shape[0]
    return f"{PERIODIC_PREFIX}{k}x{k}:" + ",".join(_decimal(v) for v in t.reshape(-1).tolist())


def spec_from_csv(text: str) -> str:
    """The spec of a ``cfa.csv`` as ``lfcam export-optics`` writes it (``row,col,R,G,B``, one line per
    tile pixel): what a lab that ordered the filter knows of its CFA."""
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    if not lines or lines[0].replace(" ", "").lower() != "row,col,r,g,b":
        raise ValueError("a CFA table starts with the header row,col,R,G,B")
    cells: dict[tuple[int, int], list[float]] = {}
    for ln in lines[1:]:
        try:
            i, j, *rgb = ln.split(",")
            cells[int(i), int(j)] = [float(v) for v in rgb]
        except ValueError:
            raise ValueError(f"bad CFA table line {ln.strip()[:60]!r}: expected row,col,R,G,B") from None
    k = int(round(len(cells) ** 0.5))
    if k * k != len(cells) or set(cells) != {(i, j) for i in range(k) for j in range(k)} \
            or any(len(v) != 3 for v in cells.values()):
        raise ValueError(f"a CFA table lists every pixel of a square tile once, with R, G and B; got {len(cells)} rows")
    return periodic_spec([[cells[i, j] for j in range(k)] for i in range(k)])


def tile(spec: str) -> torch.Tensor:
    """The repeating tile ``[k, k, 3]`` of a spec: 1×1 for mono, 2×2 for a Bayer phase."""
    s = spec.strip()
    if s.lower() == "mono":
        return torch.ones(1, 1, 3)
    if not s.lower().startswith(PERIODIC_PREFIX):
        return pattern_tile(s)
    try:
        size, values = s[len(PERIODIC_PREFIX):].split(":")
        ky, kx = (int(v) for v in size.lower().split("x"))
        vals = [float(v) for v in values.split(",")]
    except ValueError:
        raise ValueError(f"bad periodic CFA {s[:40]!r}...: expected periodic:KxK:t,t,... (K·K·3 transmittances)") from None
    if not (ky == kx and 1 <= ky <= MAX_PERIOD) or len(vals) != ky * kx * 3:
        raise ValueError(f"bad periodic CFA {s[:40]!r}...: a square tile of side 1 to {MAX_PERIOD} needs "
                         f"K·K·3 values, got {len(vals)} for {ky}x{kx}")
    t = torch.tensor(vals, dtype=torch.float64)
    if not bool(torch.isfinite(t).all()) or float(t.min()) < 0 or float(t.max()) > 1:
        raise ValueError(f"bad periodic CFA {s[:40]!r}...: transmittances must lie in [0, 1]")
    return t.reshape(ky, kx, 3).float()


def period(spec: str) -> int:
    """The side of a spec's repeating tile (1 mono, 2 Bayer, K periodic): the sub-lattices on which each
    pixel sees the same filter."""
    return int(tile(spec).shape[0])


def period_of(cfa: "torch.Tensor | np.ndarray") -> int:
    """The smallest k ≤ ``MAX_PERIOD`` with ``cfa [H, W, 3]`` (array or tensor) k-periodic along both axes:
    1 mono, 2 Bayer, 4 the learned tile (``MAX_PERIOD`` if none is)."""
    import numpy as np

    c = np.asarray(cfa)
    for k in range(1, MAX_PERIOD + 1):
        if np.array_equal(c[k:], c[:-k]) and np.array_equal(c[:, k:], c[:, :-k]):
            return k
    return MAX_PERIOD


def describe(spec: str) -> str:
    """A short name of a spec for messages: the phase, ``mono``, or ``periodic 4x4 (mean T 0.49)``."""
    if not spec.strip().lower().startswith(PERIODIC_PREFIX):
        return spec
    t = tile(spec)
    return f"periodic {t.shape[0]}x{t.shape[1]} (mean transmittance {float(t.mean()):.3f})"


def make(spec: str, shape: tuple[int, int]) -> torch.Tensor:
    """A CFA from a spec (see the module docstring): a Bayer phase (``RGGB`` …), ``mono`` or
    ``periodic:KxK:…``. ``ValueError`` for anything else."""
    if spec.lower() == "mono":
        return mono(shape)
    if spec.strip().lower().startswith(PERIODIC_PREFIX):
        return periodic(tile(spec), shape)
    return bayer(shape, spec)
