"""Unrolled half-quadratic splitting (Eqs. 27–35): CF-HQS and SS-HQS.

``V_0 = 0``; for k = 1..K: ``L_k = data step(V_{k−1})`` (closed form, Eq. 31 via Eq. 33, or a
single gradient step, Eq. 30), ``V_k = Prox_k(L_k)``; output ``clip(V_K, 0, 1)``, or, with
``consistency_steps``, V_K projected onto the shots and [0, 1] (for noiseless shots). With
``self_ensemble`` > 1, V_K is first averaged over that many flips/transposes of the problem.
Weights are not shared across iterations. μ_k is learned (init 1, clamped to [1e-2, 1e2]);
SS-HQS also learns its step size δ_k (init 0.05).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
import torch.nn as nn

from optics.sensing import MU_MIN, SensingOperator
from recon.priors import LearnedProx, make_residual, receptive_radius
from recon.symmetry import check_ensemble_size, self_ensemble

MU_MAX = 1e2
DATA_STEPS = ("closed-form", "gradient")


@dataclass
class ModelConfig:
    """The size and kind of an unrolled network (what the JSON beside the weights holds)."""

    data_step: str = "closed-form"     # "closed-form" (CF-HQS) or "gradient" (SS-HQS)
    iterations: int = 12               # K
    prior: str = "conv2d"              # conv2d | separable4d | multiscale
    features: int = 128                # F
    layers: int = 4
    views: tuple[int, int] = (5, 5)
    colours: int = 3
    mu_init: float = 1.0
    prox_delta_init: float = 0.1
    step_init: float = 0.05            # SS-HQS gradient step δ_k
    # after the last iteration, this many alternating projections onto the shots and [0, 1]
    # (SensingOperator.project_onto_shots): for noiseless shots only; no parameters
    consistency_steps: int = 0
    # average the output over this many flips/transposes of the problem (recon.symmetry):
    # 1, 2, 4 or 8; costs that many forward passes; no parameters
    self_ensemble: int = 1
    extra: dict = field(default_factory=dict)   # free-form (training N, notes)

    @property
    def method(self) -> str:
        return "cf-hqs" if self.data_step == "closed-form" else "ss-hqs"

    @property
    def channels(self) -> int:
        return self.views[0] * self.views[1] * self.colours

    def to_json(self) -> dict:
        d = asdict(self)
        d["views"] = list(self.views)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "ModelConfig":
        d = dict(d)
        d["views"] = tuple(d["views"])
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        return cls(**known)


class UnrolledHQS(nn.Module):
    """Maps shots ``I [B, N, H, W]`` and ``psi [B, N, C, H, W]`` to a light field ``[B, C, H, W]``."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        if config.data_step not in DATA_STEPS:
            raise ValueError(f"unknown data step {config.data_step!r}; expected one of {DATA_STEPS}")
        check_ensemble_size(config.self_ensemble)
        self.config = config
        K = config.iterations
        self.prox = nn.ModuleList(
            LearnedProx(make_residual(config.prior, config.views, config.colours, config.features, config.layers),
                        config.prox_delta_init)
            for _ in range(K))
        self.mu = nn.Parameter(torch.full((K,), float(config.mu_init)))
        if config.data_step == "gradient":
            self.step = nn.Parameter(torch.full((K,), float(config.step_init)))
        # stop after this many iterations (an "anytime" output V_k, k < K); None: all K. A setting
        # of inference, not of the model: it is not saved with the weights
        self.stop_after: int | None = None
        # run inference on the CPU with the light field in channels-last layout through all K
        # iterations (see memory_format); an inference setting, not saved with the weights
        self.channels_last: bool = True

    def mus(self) -> torch.Tensor:
        return self.mu.clamp(MU_MIN, MU_MAX)

    @torch.no_grad()
    def project_(self) -> None:
        """Keep the μ parameters inside [MU_MIN, MU_MAX] (call after each optimiser step).

        The forward pass clamps μ, and a clamp passes no gradient to a value beyond it: a μ that
        an update pushed below 1e-2 would never move again, however the data changed (noisy
        fine-tunes did exactly this). Held at the bound, its gradient flows again.
        """
        self.mu.clamp_(MU_MIN, MU_MAX)

    @property
    def receptive_radius(self) -> int:
        """Context (pixels per side) the whole network uses: the data steps are per pixel.

        Rounded up to even, so that tiles keep the phase of the stride-2 layers of ``multiscale``
        (and of the Bayer pattern).
        """
        K = self.config.iterations if self.stop_after is None else self.stop_after
        r = K * receptive_radius(self.config.prior, self.config.layers)
        if self.config.self_ensemble > 1:
            r += 1      # a flipped member may leave out a tile's last pixel (recon.symmetry)
        return r + r % 2

    def memory_format(self, I: torch.Tensor) -> torch.memory_format:
        """The layout of the light field inside the iterations on the shots ``I``.

        ``torch.channels_last`` for inference (no autograd) on the CPU with the closed-form data
        step and a conv2d or multiscale prior, unless :attr:`channels_last` is off: the prior's
        convolutions then read and write NHWC maps directly (oneDNN's own layout, no reorder of
        the 75-channel input and output per convolution), and the data step, per pixel, runs on
        the same memory (:meth:`optics.sensing.SensingOperator.data_step`). The light field is
        laid out once per reconstruction and given back in NCHW by :meth:`forward`. Otherwise
        (training, CUDA, the gradient step, separable4d) ``torch.contiguous_format``.
        """
        c = self.config
        if (self.channels_last and I.device.type == "cpu" and not torch.is_grad_enabled()
                and c.data_step == "closed-form" and c.prior in ("conv2d", "multiscale")):
            return torch.channels_last
        return torch.contiguous_format

    def initial(self, op: SensingOperator, I: torch.Tensor) -> torch.Tensor:
        """``V_0 = 0 [B, C, H, W]`` in the layout of :meth:`memory_format`."""
        B, N, C, H, W = op.psi.shape
        return torch.zeros(B, C, H, W, dtype=I.dtype, device=I.device).contiguous(
            memory_format=self.memory_format(I))

    def forward(self, I: torch.Tensor, psi: torch.Tensor, clip: bool = True) -> torch.Tensor:
        c = self.config
        op = SensingOperator(psi)   # one operator: its Gram / compact form serve the projection too
        if c.self_ensemble > 1:
            V = self_ensemble(lambda I_g, psi_g: self.iterate(SensingOperator(psi_g), I_g),
                              I, psi, c.views, c.self_ensemble, c.colours)
        else:
            V = self.iterate(op, I)
        return self.finish(op, V, I, clip=clip).contiguous()

    def finish(self, op: SensingOperator, V: torch.Tensor, I: torch.Tensor, steps: int | None = None,
               clip: bool = True) -> torch.Tensor:
        """The output from ``V [B, C, H, W]`` (V_K, or its self-ensemble mean): projected ``steps``
        times (default: the model's ``consistency_steps``) onto the shots ``I`` of ``op`` and
        [0, 1]; with no steps, clipped to [0, 1] (unless ``clip`` is False)."""
        steps = self.config.consistency_steps if steps is None else steps
        if steps:
            return op.project_onto_shots(V, I, steps)
        return V.clamp(0, 1) if clip else V

    def iterate(self, op: SensingOperator, I: torch.Tensor) -> torch.Tensor:
        """The K unrolled iterations on the shots ``I`` of ``op``: ``V_K [B, C, H, W]``, not clipped
        (``V_k`` after k = ``stop_after`` iterations when that is set), in the layout of
        :meth:`memory_format`."""
        V = self.initial(op, I)
        L = V
        mus = self.mus()
        K = len(self.prox) if self.stop_after is None else self.stop_after
        if not 1 <= K <= len(self.prox):
            raise ValueError(f"stop_after = {self.stop_after}: expected 1..{len(self.prox)} iterations")
        for k, prox in enumerate(self.prox[:K]):
            if self.config.data_step == "closed-form":
                L = op.data_step(V, I, mus[k], overwrite=True)   # V is not needed after this
            else:
                L = op.gradient_step(L, V, I, mus[k], self.step[k])
            V = prox(L)
        return V

    def flops_per_pixel(self, size: int = 32) -> float:
        """FLOPs (2 per multiply-add) of the convolutions per sensor pixel, measured with hooks."""
        count = [0]

        def hook(m, inp, out):
            k = m.kernel_size[0] * m.kernel_size[1]
            if isinstance(m, nn.ConvTranspose2d):
                count[0] += 2 * inp[0].numel() * m.out_channels * k // m.groups
            else:
                count[0] += 2 * out.numel() * (m.in_channels // m.groups) * k

        handles = [m.register_forward_hook(hook) for m in self.modules()
                   if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))]
        try:
            with torch.no_grad():
                self.prox[0].residual(torch.zeros(1, self.config.channels, size, size))
        finally:
            for h in handles:
                h.remove()
        return float(count[0] * self.config.iterations / (size * size))

    def gflop_per_lightfield(self, shape: tuple[int, int] = (376, 541)) -> float:
        """GFLOP of the convolutions for one light field of ``shape`` (H, W) pixels; the default
        is the paper's Lytro size, the unit the benchmarks and model cards compare models in."""
        return self.flops_per_pixel() * shape[0] * shape[1] / 1e9


WIDENABLE_PRIORS = ("conv2d", "multiscale")


def _copy_widened_convs(source: nn.Module, target: nn.Module) -> None:
    """Copy every convolution of ``source`` into the old-channel block of its namesake in
    ``target``, zeroing the weights by which an old channel would read a new one."""
    src = dict(source.named_modules())
    for name, m in target.named_modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            w_s, w_t = src[name].weight, m.weight
            # Conv2d weights are [out, in, kh, kw]; ConvTranspose2d weights are [in, out, kh, kw]
            o, i = (0, 1) if isinstance(m, nn.Conv2d) else (1, 0)
            O, I = w_s.shape[o], w_s.shape[i]
            old_out = w_t.narrow(o, 0, O)
            old_out.zero_()
            old_out.narrow(i, 0, I).copy_(w_s)
            if m.bias is not None:
                m.bias[:O].copy_(src[name].bias)


@torch.no_grad()
def copy_grown(source: UnrolledHQS, target: UnrolledHQS) -> None:
    """Load a smaller trained model into ``target``, wider (more features F) and/or deeper (more
    iterations K), so that it computes the same function, or nearly (deeper: below).

    ``target`` must agree with ``source`` on everything else.

    * Wider: every convolution's block for the old channels is copied; the weights by which an
      old channel would read a new one are zeroed, and the new channels keep ``target``'s random
      init. The new channels are thus computed but read by nothing: the output is unchanged,
      while their outgoing weights receive gradients at once (``d loss / d w = upstream ×
      activation``), so training grows into the width.
    * Deeper (closed-form data step only): the extra iterations come after the old ones. Their
      proximal operators are copies of the last one with δ = 0, so each passes its input through
      unchanged while δ gets a gradient (``Res_θ(L)``, a trained denoiser's correction) from the
      first step; their μ is MU_MAX, so each extra data step moves V_K only as far as a data step
      with μ = 100 does (a nudge towards the shots).

    μ, δ (and SS-HQS's step sizes) of the old iterations are copied.
    """
    s, t = source.config, target.config
    keys = ("data_step", "prior", "layers", "views", "colours")
    differ = [k for k in keys if getattr(s, k) != getattr(t, k)]
    if differ or t.features < s.features or t.iterations < s.iterations:
        fewer = "fewer features" if t.features < s.features else "fewer iterations"
        raise ValueError(f"cannot grow a model into this one: {', '.join(differ) or fewer} differ "
                         f"({s.to_json()} → {t.to_json()})")
    if s.features < t.features and s.prior not in WIDENABLE_PRIORS:
        raise ValueError(f"widening is implemented for priors {', '.join(WIDENABLE_PRIORS)}, not {s.prior!r}")
    if s.iterations < t.iterations and s.data_step != "closed-form":
        raise ValueError(f"deepening is implemented for the closed-form data step, not {s.data_step!r}")
    K = s.iterations
    for k, p_t in enumerate(target.prox):
        p_s = source.prox[min(k, K - 1)]
        _copy_widened_convs(p_s, p_t)
        p_t.delta.copy_(p_s.delta if k < K else torch.zeros_like(p_s.delta))
    target.mu[:K].copy_(source.mu)
    target.mu[K:] = MU_MAX
    if t.data_step == "gradient":
        target.step.copy_(source.step)
