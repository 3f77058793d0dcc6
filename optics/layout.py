"""Conversions between the user layout ``[..., U, V, H, W, 3]`` and channel-first ``[..., U·V·3, H, W]``."""
from __future__ import annotations

import torch


def lf_to_channels(lf: torch.Tensor) -> torch.Tensor:
    """``[..., U, V, H, W, 3]`` → ``[..., U·V·3, H, W]`` with channels ordered (u, v, colour)."""
    *lead, U, V, H, W, L = lf.shape
    n = len(lead)
    perm = list(range(n)) + [n, n + 1, n + 4, n + 2, n + 3]
    return lf.permute(*perm).reshape(*lead, U * V * L, H, W)


def channels_to_lf(x: torch.Tensor, views: tuple[int, int], colours: int = 3) -> torch.Tensor:
    """``[..., U·V·3, H, W]`` → ``[..., U, V, H, W, 3]`` (inverse of :func:`lf_to_channels`)."""
    *lead, C, H, W = x.shape
    U, V = views
    if C != U * V * colours:
        raise ValueError(f"{C} channels do not match {U}x{V} views x {colours} colours")
    n = len(lead)
    y = x.reshape(*lead, U, V, colours, H, W)
    perm = list(range(n)) + [n, n + 1, n + 3, n + 4, n + 2]
    return y.permute(*perm)


def psi_to_channels(psi: torch.Tensor) -> torch.Tensor:
    """ψ ``[..., N, U, V, H, W, 3]`` → ``[..., N, U·V·3, H, W]``."""
    return lf_to_channels(psi)


def channels_to_psi(x: torch.Tensor, views: tuple[int, int]) -> torch.Tensor:
    """ψ ``[..., N, U·V·3, H, W]`` → ``[..., N, U, V, H, W, 3]``."""
    return channels_to_lf(x, views)
