"""Inference at any size: overlapping tiles whose margin covers the receptive field.

The data steps act per pixel and every convolution sees at most ``margin`` pixels of
context through the whole network, so each tile's core equals the untiled result up to
float rounding. Memory is bounded by the tile size, not the sensor size.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from lfio.calibration import CompactPsi
from optics.layout import channels_to_lf, psi_to_channels
from recon.engine import tune_allocator

Reconstructor = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def auto_tile(shape: tuple[int, int], max_pixels: int = 2 ** 20, tile: int = 512) -> int:
    """Tile core size for a sensor ``shape``: the whole image up to ``max_pixels`` (no overlap
    work at all), else ``tile`` (memory then stays bounded by the tile, not the sensor)."""
    H, W = shape
    if H * W <= max_pixels:
        m = max(H, W)
        return m + m % 2
    return tile


def _starts(n: int, core: int) -> list[int]:
    return list(range(0, n, core)) if n > core else [0]


def reconstruct_tiled(fn: Reconstructor, shots: torch.Tensor | np.ndarray,
                      psi: torch.Tensor | np.ndarray | CompactPsi,
                      margin: int, tile: int = 256, device: str | torch.device = "cpu",
                      progress: Callable[[int, int], None] | None = None) -> np.ndarray:
    """Run ``fn`` over tiles; returns the light field ``[U, V, H, W, 3]`` float32.

    ``shots [N, H, W]``; ``psi [N, U, V, H, W, 3]`` (file layout, sliced per tile so the
    channel-first copy of ψ never exists at full size); ``fn(shots [1, N, h, w],
    psi [1, N, C, h, w]) → [1, C, h, w]``. ``tile`` is the core size in pixels. A
    :class:`~lfio.calibration.CompactPsi` is expanded to dense per tile only.
    """
    if tile % 2 or margin % 2:
        raise ValueError(f"tile ({tile}) and margin ({margin}) must be even (stride-2 priors keep their phase)")
    tune_allocator()      # a fresh feature map per layer, without page faults (recon.engine)
    shots = torch.as_tensor(shots)
    if isinstance(psi, CompactPsi):
        window = lambda rows, cols: torch.from_numpy(psi.dense(rows, cols))   # noqa: E731
    else:
        psi = torch.as_tensor(psi)
        window = lambda rows, cols: psi[:, :, :, rows, cols]   # noqa: E731
    N, U, V, H, W, L = psi.shape
    if shots.shape != (N, H, W):
        raise ValueError(f"shots {list(shots.shape)} do not match psi {list(psi.shape)}")
    out = np.empty((U, V, H, W, L), np.float32)
    ys, xs = _starts(H, tile), _starts(W, tile)
    total = len(ys) * len(xs)
    done = 0
    for y in ys:
        for x in xs:
            y0, y1 = max(0, y - margin), min(H, y + tile + margin)
            x0, x1 = max(0, x - margin), min(W, x + tile + margin)
            p = psi_to_channels(window(slice(y0, y1), slice(x0, x1)).to(device, torch.float32))[None]
            s = shots[None, :, y0:y1, x0:x1].to(device, torch.float32)
            with torch.no_grad():
                r = fn(s, p)[0]
            cy, cx = y - y0, x - x0
            h, w = min(tile, H - y), min(tile, W - x)
            core = r[:, cy:cy + h, cx:cx + w]
            out[:, :, y:y + h, x:x + w] = channels_to_lf(core, (U, V), L).cpu().numpy()
            done += 1
            if progress:
                progress(done, total)
    return out
