"""Adaptive compute per tile: a tile stops iterating once its light field stops changing.

An unrolled model (:class:`recon.unrolled.UnrolledHQS`) runs K iterations on every tile. Flat
regions settle in fewer iterations than occlusion edges, so :class:`AdaptiveMethod` watches the
relative update ``‖V_k − V_{k−1}‖ / ‖V_k‖`` of each tile after each iteration and stops that tile
when it falls below ``threshold`` (not before ``min_iterations``); the tile's output is then its
``V_k``, finished as the model finishes ``V_K`` (clip, or its consistency steps).

:func:`iterates` yields ``V_1 … V_K`` one at a time with the model's own parameters and the data
step of :mod:`optics.sensing`; :meth:`UnrolledHQS.iterate` is the same loop run to its end.
Training with a loss on every iterate (``optim.anytime`` in :mod:`recon.train`) uses it too.
"""
from __future__ import annotations

from typing import Iterator

import torch

from optics.sensing import SensingOperator


def iterates(model, op: SensingOperator, I: torch.Tensor, k_max: int | None = None) -> Iterator[torch.Tensor]:
    """``V_k [B, C, H, W]`` for k = 1..``k_max`` (default: the model's K), not clipped.

    ``model``: an :class:`~recon.unrolled.UnrolledHQS`; ``op``: the sensing operator of ψ
    ``[B, N, C, H, W]``; ``I [B, N, H, W]`` the shots. Gradients flow when enabled.
    """
    V = model.initial(op, I)     # in the layout the model iterates in (UnrolledHQS.memory_format)
    L = V
    mus = model.mus()
    K = len(model.prox) if k_max is None else k_max
    for k, prox in enumerate(model.prox[:K]):
        if model.config.data_step == "closed-form":
            L = op.data_step(V, I, mus[k])
        else:
            L = op.gradient_step(L, V, I, mus[k], model.step[k])
        V = prox(L)
        yield V


def relative_update(V: torch.Tensor, V_prev: torch.Tensor) -> float:
    """``‖V − V_prev‖ / ‖V‖`` over the whole tensor (0 when both are zero)."""
    n = float(V.norm())
    return float((V - V_prev).norm()) / n if n > 0 else 0.0


class AdaptiveMethod:
    """A learned method (``recon.methods`` interface) whose tiles stop iterating when settled.

    ``learned``: a :class:`recon.methods.LearnedMethod` (self-ensemble 1). ``threshold``: the
    relative update below which a tile stops; ``min_iterations``: iterations every tile runs.
    After a reconstruction, ``used`` lists the iterations each tile ran and
    :attr:`skipped_fraction` is the share of tile-iterations saved against K per tile.
    """

    def __init__(self, learned, threshold: float, min_iterations: int = 3):
        if learned.model.config.self_ensemble != 1:
            raise ValueError("adaptive compute runs one pass per tile: self-ensemble must be 1")
        self.model = learned.model
        self.psi_scale = learned.psi_scale          # learned optics: their own ψ scale (recon.pipeline.model_scale)
        self.name = f"{learned.name} adaptive<{threshold:g}"
        self.threshold = threshold
        self.min_iterations = min_iterations
        self.used: list[int] = []

    @property
    def margin(self) -> int:
        return self.model.receptive_radius

    @property
    def skipped_fraction(self) -> float:
        K = self.model.config.iterations
        return 1.0 - sum(self.used) / (K * len(self.used)) if self.used else 0.0

    def __call__(self, shots: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        if self.psi_scale != 1.0:
            shots, psi = shots * self.psi_scale, psi * self.psi_scale
        op = SensingOperator(psi)
        with torch.no_grad():
            V_prev, k = None, 0
            for k, V in enumerate(iterates(self.model, op, shots), start=1):
                if V_prev is not None and k >= self.min_iterations and relative_update(V, V_prev) < self.threshold:
                    break
                V_prev = V
            self.used.append(k)
            return self.model.finish(op, V, shots).contiguous()
