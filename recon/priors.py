"""Learned proximal operators (Eq. 35): ``Prox(L) = L + δ·Res_θ(L)``.

All residual branches map a light field ``[B, C, H, W]`` (C = U·V·Λ, channels ordered
(u, v, colour)) to a residual of the same shape.

* ``conv2d`` — the paper's: 4 convolutions 3×3, F filters, ELU, the last back to C channels.
* ``separable4d`` — per layer a spatial 3×3 (over x, per view) then an angular 3×3 (over u, per pixel).
* ``multiscale`` — ours: the conv2d branch with its middle layers at half resolution
  (strided conv down, transposed conv up) and a full-resolution skip, for a larger receptive
  field at about half the FLOPs of conv2d at the same F.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


class Conv2dResidual(nn.Module):
    def __init__(self, channels: int, features: int = 128, layers: int = 4):
        super().__init__()
        if layers < 2:
            raise ValueError("conv2d prior needs at least 2 layers")
        dims = [channels] + [features] * (layers - 1) + [channels]
        self.convs = nn.ModuleList(nn.Conv2d(a, b, 3, padding=1) for a, b in zip(dims[:-1], dims[1:]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, conv in enumerate(self.convs):
            x = conv(x)
            if i < len(self.convs) - 1:
                x = F.elu(x)
        return x

    @staticmethod
    def receptive_radius(layers: int) -> int:
        return layers


class Separable4dResidual(nn.Module):
    """Spatio-angular separable convolutions on ``[B, U, V, F, H, W]`` feature maps."""

    def __init__(self, views: tuple[int, int], colours: int = 3, features: int = 32, layers: int = 4):
        super().__init__()
        self.views = views
        self.colours = colours
        dims = [colours] + [features] * (layers - 1) + [colours]
        self.spatial = nn.ModuleList(nn.Conv2d(a, b, 3, padding=1) for a, b in zip(dims[:-1], dims[1:]))
        self.angular = nn.ModuleList(nn.Conv2d(b, b, 3, padding=1) for b in dims[1:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, C, H, W = x.shape
        U, V = self.views
        f = x.reshape(B, U, V, self.colours, H, W)
        n = len(self.spatial)
        for i in range(n):
            Fc = f.shape[3]
            # spatial: per view, over (H, W)
            s = self.spatial[i](f.reshape(B * U * V, Fc, H, W))
            Fo = s.shape[1]
            # angular: per pixel, over (U, V)
            a = s.reshape(B, U, V, Fo, H, W).permute(0, 4, 5, 3, 1, 2).reshape(B * H * W, Fo, U, V)
            a = self.angular[i](a)
            f = a.reshape(B, H, W, Fo, U, V).permute(0, 4, 5, 3, 1, 2)
            if i < n - 1:
                f = F.elu(f)
        return f.reshape(B, C, H, W)

    @staticmethod
    def receptive_radius(layers: int) -> int:
        return layers


class MultiScaleResidual(nn.Module):
    """conv(C→F) · down(F→F, stride 2) · conv(F→F) · up(F→F, ×2) + skip · conv(F→C)."""

    def __init__(self, channels: int, features: int = 64, layers: int = 4):
        super().__init__()
        self.inp = nn.Conv2d(channels, features, 3, padding=1)
        self.down = nn.Conv2d(features, features, 3, stride=2, padding=1)
        self.mid = nn.ModuleList(nn.Conv2d(features, features, 3, padding=1) for _ in range(max(layers - 3, 1)))
        self.up = nn.ConvTranspose2d(features, features, 4, stride=2, padding=1)
        self.out = nn.Conv2d(features, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        H, W = x.shape[-2:]
        a = F.elu(self.inp(x))
        pad_h, pad_w = H % 2, W % 2
        b = F.pad(a, (0, pad_w, 0, pad_h), mode="replicate") if (pad_h or pad_w) else a
        b = F.elu(self.down(b))
        for conv in self.mid:
            b = F.elu(conv(b))
        b = self.up(b)[..., :H, :W]
        return self.out(F.elu(a + b))

    @staticmethod
    def receptive_radius(layers: int) -> int:
        return 2 + 2 * (1 + max(layers - 3, 1)) + 2 + 1


PRIORS = {"conv2d": Conv2dResidual, "separable4d": Separable4dResidual, "multiscale": MultiScaleResidual}


def make_residual(kind: str, views: tuple[int, int], colours: int, features: int, layers: int) -> nn.Module:
    if kind not in PRIORS:
        raise ValueError(f"unknown prior {kind!r}; expected one of {', '.join(PRIORS)}")
    if kind == "separable4d":
        return Separable4dResidual(views, colours, features, layers)
    return PRIORS[kind](views[0] * views[1] * colours, features, layers)


def receptive_radius(kind: str, layers: int) -> int:
    """Pixels of context on each side that one proximal operator sees."""
    return PRIORS[kind].receptive_radius(layers)


class LearnedProx(nn.Module):
    """Eq. 35 with a learned scale: ``V = L + δ·Res_θ(L)`` (δ initialised to 0.1)."""

    def __init__(self, residual: nn.Module, delta_init: float = 0.1):
        super().__init__()
        self.residual = residual
        self.delta = nn.Parameter(torch.tensor(float(delta_init)))

    def forward(self, L: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled():
            return L + self.delta * self.residual(L)
        return self.residual(L).mul_(self.delta).add_(L)   # inference: one pass, no new tensor
