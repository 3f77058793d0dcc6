"""The reconstruction methods a user can pick, behind one interface.

A method is a callable ``(shots [B, N, h, w], psi [B, N, C, h, w]) → light field [B, C, h, w]``
with a ``margin`` (pixels of context per side; tiles overlap by this much) and a ``name``.
"""
from __future__ import annotations

import torch

from recon.baselines import HQSTV, MinNorm
from recon.models import ModelError, default_model_name, load_model, model_card as net_card, shipped_models
from recon.names import CLASSICAL, LEARNED, METHODS  # noqa: F401  (defined without torch for the CLI)
from recon.symmetry import check_ensemble_size


class LearnedMethod:
    """An unrolled network as a method. ψ and the shots come at the reference scale
    (:func:`recon.pipeline.training_scale`); a model trained with learned optics gets both
    multiplied by ``psi_scale`` (:func:`recon.pipeline.model_scale`), the scale it was trained at."""

    def __init__(self, model, name: str):
        from recon.pipeline import model_scale

        self.model = model
        self.name = name
        self.psi_scale = model_scale(model)

    @property
    def margin(self) -> int:
        return self.model.receptive_radius     # follows changes of the model's settings

    def __call__(self, shots: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        k = self.psi_scale
        with torch.no_grad():
            return self.model(shots, psi) if k == 1.0 else self.model(shots * k, psi * k)


def make_method(method: str, n_shots: int, model: str | None = None, device: str = "cpu",
                views: tuple[int, int] = (5, 5), self_ensemble: int | None = None):
    """Build a method; learned ones load ``model`` or the shipped model for ``n_shots``.

    ``self_ensemble`` (1, 2, 4 or 8) overrides the model's own setting (recon.symmetry)."""
    if method not in METHODS:
        raise ModelError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if self_ensemble is not None and method in CLASSICAL:
        raise ModelError(f"--self-ensemble applies to the learned methods ({', '.join(LEARNED)}), not {method}")
    if method == "min-norm":
        return MinNorm()
    if method == "hqs-tv":
        return HQSTV(views=views)
    name = model or default_model_name(method, n_shots)
    if model is None and name not in shipped_models():
        raise ModelError(
            f"no shipped {method} model for N = {n_shots} shots (shipped: {', '.join(shipped_models()) or 'none'}); "
            f"pass --model PATH, or use a method that needs no weights: {', '.join(CLASSICAL)}")
    net = load_model(name, device)
    trained = net_card(name).get("n_shots")
    if trained and n_shots not in trained:
        import sys
        print(f"warning: model {name} was trained for N in {trained}, the session has N = {n_shots}; "
              f"expect lower quality", file=sys.stderr)
    if net.config.method != method:
        raise ModelError(f"model {name} is a {net.config.method} model, not {method}")
    if tuple(net.config.views) != tuple(views):
        raise ModelError(f"model {name} reconstructs {net.config.views} views, the calibration has {views}")
    if self_ensemble is not None:
        try:
            check_ensemble_size(self_ensemble)
        except ValueError as e:
            raise ModelError(str(e)) from None
        net.config.self_ensemble = self_ensemble
    return LearnedMethod(net, name)
