"""Non-learned reconstructors behind the same interface as the networks.

* :class:`MinNorm` — one closed-form data step from V = 0 (Eq. 31 with a tiny μ): the
  regularised minimum-norm solution ``Ψᵀ(G + μI)⁻¹ I``.
* :class:`HQSTV` — iterative HQS whose proximal step is total-variation denoising over space
  and views jointly (4-D isotropic TV, per colour; scikit-image's Chambolle solver), with
  μ_k growing geometrically. Its parameters were tuned on the validation light field
  (docs/baselines.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from optics.layout import channels_to_lf, lf_to_channels
from optics.sensing import MU_MIN, SensingOperator


class MinNorm:
    name = "min-norm"
    margin = 0   # per pixel: tiles need no overlap

    def __init__(self, mu: float = MU_MIN):
        self.mu = mu

    def __call__(self, shots: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        op = SensingOperator(psi)
        V = torch.zeros(psi.shape[0], psi.shape[2], *psi.shape[3:], dtype=psi.dtype, device=psi.device)
        return op.data_step(V, shots, self.mu).clamp(0, 1)


@dataclass
class HQSTVParams:
    iterations: int = 30
    mu_start: float = 0.02
    mu_growth: float = 1.2
    tv_weight: float = 0.05      # Chambolle's weight at step k is tv_weight / √μ_k
    tv_iters: int = 30


class HQSTV:
    """HQS with a 4-D TV proximal operator; ``margin`` is the context used for tiling."""

    name = "hqs-tv"

    def __init__(self, params: HQSTVParams | None = None, views: tuple[int, int] = (5, 5)):
        self.p = params or HQSTVParams()
        self.views = views
        # TV couples all pixels, so tiling hqs-tv is an approximation; 32 px of context per side
        # keeps tile seams below the method's own error (docs/baselines.md).
        self.margin = 32

    def prox(self, L: torch.Tensor, mu: float) -> torch.Tensor:
        from skimage.restoration import denoise_tv_chambolle

        # float32: scikit-image then computes in float32, 3.5× faster than float64 at the same result
        lf = channels_to_lf(L[0], self.views).cpu().numpy().astype(np.float32)   # [U, V, h, w, 3]
        w = self.p.tv_weight / np.sqrt(mu)
        out = np.stack([denoise_tv_chambolle(lf[..., c], weight=w, max_num_iter=self.p.tv_iters)
                        for c in range(lf.shape[-1])], -1)
        return lf_to_channels(torch.from_numpy(out).to(L.dtype))[None].to(L.device)

    def __call__(self, shots: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        if shots.shape[0] != 1:
            raise ValueError("hqs-tv reconstructs one light field at a time")
        op = SensingOperator(psi)
        V = torch.zeros(1, psi.shape[2], *psi.shape[3:], dtype=psi.dtype, device=psi.device)
        mu = self.p.mu_start
        for _ in range(self.p.iterations):
            L = op.data_step(V, shots, mu)
            V = self.prox(L, mu)
            mu *= self.p.mu_growth
        return V.clamp(0, 1)
