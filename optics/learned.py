"""Learned optics (Section VI-B): a learnable CFA and a learned distribution of mask transmittances.

With a fixed Bayer CFA (transmittance 1/3) and a uniform CCM (1/2), the device passes 1/6 of the
light, which a noisy sensor punishes. Both are learned here, jointly with the network:

* :class:`LearnedCFA`: a periodic 4×4 tile of transmittances per colour, 48 parameters,
  initialised U(0, 1) and projected back onto [0, 1] after every optimiser step;
* :class:`MaskDistribution`: the distribution 𝒟 of a mask pixel's three transmittances, the
  direct image of 𝒩(0, I) under a small MLP. Every draw of a mask (or of an independent ψ) is a
  fresh sample of 𝒟; a physical mask is one fixed sample;
* :func:`kozachenko_leonenko_entropy`: the differential entropy of 𝒟 estimated from samples,
  the regulariser that keeps 𝒟 from collapsing into a poor local minimum.

:class:`LearnedOptics` holds both and draws ψ ``[N, U, V, H, W, 3]`` through the builders of
:mod:`optics.modulation` (independent, pinhole Eq. 6, interpolated Eq. 18), differentiably with
respect to both the CFA tile and the MLP.
"""
from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from optics import cfa as cfa_mod, modulation

LEARNED_CCM_MODELS = ("independent", "pinhole", "interpolated")


class LearnedCFA(nn.Module):
    """A periodic ``period × period`` CFA, one transmittance in [0, 1] per pixel of the tile and colour.

    ``tile [period, period, 3]`` is the parameter (48 values for the paper's 4×4). ``forward(shape)``
    returns the CFA ``[H, W, 3]`` in the layout of :func:`optics.cfa.bayer`, so the sensing operator
    and every ψ builder take it unchanged.
    """

    def __init__(self, period: int = 4, seed: int = 0):
        super().__init__()
        if period < 1:
            raise ValueError(f"a CFA period must be >= 1, not {period}")
        g = torch.Generator().manual_seed(seed)
        self.tile = nn.Parameter(torch.rand(period, period, 3, generator=g))

    @property
    def period(self) -> int:
        return self.tile.shape[0]

    def forward(self, shape: tuple[int, int]) -> torch.Tensor:
        return cfa_mod.periodic(self.tile, shape)

    @torch.no_grad()
    def project_(self) -> None:
        """Clamp the tile onto [0, 1], the transmittances a filter can have (after each optimiser step)."""
        self.tile.clamp_(0.0, 1.0)


class MaskDistribution(nn.Module):
    """𝒟: the transmittances ``[..., 3]`` of a mask pixel, ``MLP(s)`` with ``s ~ 𝒩(0, I_d)``.

    Three dense layers ``d → 32 → 32 → 3`` with ReLU between them and a logistic output, so every
    transmittance lies in (0, 1). With the default ``noise_dim = d = 8`` this is
    8·32 + 32 + 32·32 + 32 + 32·3 + 3 = 1443 parameters, the count the paper gives.
    """

    def __init__(self, noise_dim: int = 8, hidden: int = 32, seed: int = 0):
        super().__init__()
        self.noise_dim, self.hidden = noise_dim, hidden
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net = nn.Sequential(nn.Linear(noise_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                     nn.Linear(hidden, 3), nn.Sigmoid())

    def fit_uniform_(self, steps: int = 300, n: int = 512, seed: int = 0, lr: float = 1e-2) -> float:
        """Fit 𝒟 to U(0, 1)³, the fixed optics' mask distribution, by maximising its entropy (the
        uniform law has the most entropy on the cube, 0 nats); returns the last estimate.

        At its random init the MLP's samples all lie within ~0.02 of 0.5: a mask without contrast,
        which a network warm-started on uniform masks cannot use. 300 steps reach Ĥ ≈ 0.05 nats,
        means ≈ 0.5 and standard deviations ≈ 0.3 (U(0, 1): 0.29); a few seconds on one core.
        """
        g = torch.Generator().manual_seed(seed)
        opt = torch.optim.Adam(self.parameters(), lr=lr)
        h = torch.tensor(float("nan"))
        for _ in range(steps):
            h = kozachenko_leonenko_entropy(self((n,), g))
            opt.zero_grad()
            torch.autograd.backward(-h)
            opt.step()
        return float(h.detach())

    def forward(self, shape: tuple[int, ...], generator: torch.Generator | None = None) -> torch.Tensor:
        """A sample of 𝒟 per element of ``shape``: ``[*shape, 3]`` transmittances."""
        p = next(self.parameters())
        s = torch.randn(*shape, self.noise_dim, generator=generator, dtype=p.dtype)
        out: torch.Tensor = self.net(s.to(p.device))
        return out


def kozachenko_leonenko_entropy(samples: torch.Tensor, k: int = 1, subsample: int | None = None,
                                generator: torch.Generator | None = None) -> torch.Tensor:
    """Kozachenko–Leonenko estimate of the differential entropy (nats) of ``samples [n, d]``.

    ``Ĥ = ψ(n) − ψ(k) + log V_d + (d/n) Σ_i log ε_i`` with ε_i the distance from sample i to its
    k-th nearest neighbour and V_d the volume of the unit d-ball. ``subsample``: estimate on that
    many samples drawn at random without replacement (the pairwise distances cost n²).
    Differentiable in ``samples`` (a scalar tensor). Near the edges of a bounded support it is
    biased upwards: +0.15 nats for 2000 samples of U(0, 1)³.
    """
    if samples.dim() != 2:
        raise ValueError(f"samples must be [n, d], got {list(samples.shape)}")
    if subsample is not None and subsample < samples.shape[0]:
        idx = torch.randperm(samples.shape[0], generator=generator)[:subsample].to(samples.device)
        samples = samples[idx]
    n, d = samples.shape
    if not 1 <= k < n:
        raise ValueError(f"need 1 <= k < n, got k = {k} for n = {n}")
    dist = torch.cdist(samples, samples)
    dist = dist + torch.diag(torch.full((n,), math.inf, dtype=dist.dtype, device=dist.device))
    eps = dist.kthvalue(k, dim=1).values.clamp_min(1e-12)
    log_vd = d / 2 * math.log(math.pi) - math.lgamma(d / 2 + 1)
    h: torch.Tensor = (torch.special.digamma(torch.tensor(float(n))) - torch.special.digamma(torch.tensor(float(k)))
                       + log_vd + d * torch.log(eps).mean())
    return h


class LearnedOptics(nn.Module):
    """A learned CFA and mask distribution, seen through a CCM model and mask geometry.

    ``ccm``: ``independent`` (every ψ element a sample of 𝒟), ``pinhole`` or ``interpolated`` (a mask
    ``[Hm, Wm, 3]`` of samples of 𝒟 seen through :class:`optics.modulation.MaskGeometry`, with the
    paper's stage offsets per shot unless ``geometry`` says otherwise).
    """

    def __init__(self, ccm: str = "interpolated", period: int = 4, noise_dim: int = 8, hidden: int = 32,
                 seed: int = 0, view_shift: tuple[float, float] = (8.0, 8.0)):
        super().__init__()
        if ccm not in LEARNED_CCM_MODELS:
            raise ValueError(f"learned optics take a CCM model of {', '.join(LEARNED_CCM_MODELS)}, not {ccm!r}")
        self.ccm, self.seed = ccm, seed
        self.view_shift = (float(view_shift[0]), float(view_shift[1]))
        self.cfa = LearnedCFA(period, seed)
        self.mask = MaskDistribution(noise_dim, hidden, seed + 1)

    def to_json(self) -> dict[str, Any]:
        return {"ccm": self.ccm, "period": self.cfa.period, "noise_dim": self.mask.noise_dim,
                "hidden": self.mask.hidden, "seed": self.seed, "view_shift": list(self.view_shift)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "LearnedOptics":
        return cls(ccm=d["ccm"], period=int(d["period"]), noise_dim=int(d["noise_dim"]), hidden=int(d["hidden"]),
                   seed=int(d.get("seed", 0)), view_shift=tuple(d.get("view_shift", (8.0, 8.0))))

    def project_(self) -> None:
        self.cfa.project_()

    def seen_through(self, ccm: str) -> "LearnedOptics":
        """These optics (the same CFA tile and 𝒟, the same view shift) seen through the CCM model
        ``ccm``; ``self`` when it is already theirs."""
        if ccm == self.ccm:
            return self
        other = LearnedOptics.from_json(dict(self.to_json(), ccm=ccm))
        other.load_state_dict(self.state_dict())
        return other.train(self.training)

    def geometry(self, n_shots: int) -> modulation.MaskGeometry:
        return modulation.MaskGeometry(view_shift=self.view_shift, offsets=modulation.default_offsets(n_shots))

    def mask_shape(self, n_shots: int, views: tuple[int, int], shape: tuple[int, int]) -> tuple[int, int]:
        """The mask ``(Hm, Wm)`` (mask pixels) that covers a sensor of ``shape`` in every view and shot."""
        return self.geometry(n_shots).mask_shape(views, shape)

    def draw_mask(self, mask_shape: tuple[int, int], generator: torch.Generator | None = None) -> torch.Tensor:
        """One mask instance ``[Hm, Wm, 3]``: a sample of 𝒟 per mask pixel."""
        m: torch.Tensor = self.mask(tuple(mask_shape), generator)
        return m

    def mask_instance(self, mask_shape: tuple[int, int], seed: int = 0) -> torch.Tensor:
        """The physical mask of ``seed``: a sample of 𝒟 per mask pixel ``[Hm, Wm, 3]`` float32, clamped onto
        [0, 1] and quantised to 16 bits, exactly the values ``lfcam export-optics`` writes (PNG value / 65535)
        for a mask of this shape and seed, so a bench that renders it sees the mask a lab would order."""
        with torch.no_grad():
            m = self.draw_mask(mask_shape, torch.Generator().manual_seed(seed)).double().clamp(0, 1)
        return (torch.round(m * 65535) / 65535).float()

    def psi(self, n_shots: int, views: tuple[int, int], shape: tuple[int, int],
            generator: torch.Generator | None = None, mask: torch.Tensor | None = None) -> torch.Tensor:
        """ψ ``[N, U, V, H, W, 3]`` of a fresh draw (or of ``mask``, for pinhole/interpolated)."""
        c = self.cfa(shape)
        if self.ccm == "independent":
            U, V = views
            t: torch.Tensor = self.mask((n_shots, U, V, *shape), generator)
            return torch.mul(t, c)
        geometry = self.geometry(n_shots)
        if mask is None:
            mask = self.draw_mask(geometry.mask_shape(views, shape), generator)
        return modulation.separable(mask, views, c, geometry, interpolated=self.ccm == "interpolated")

    def entropy(self, n: int = 1024, generator: torch.Generator | None = None) -> torch.Tensor:
        """Kozachenko–Leonenko entropy (nats) of 𝒟 on ``n`` fresh samples."""
        return kozachenko_leonenko_entropy(self.mask((n,), generator))

    def psi_sum(self, views: tuple[int, int], samples: int = 1 << 16) -> float:
        """The expected Σ_{u,v,c} ψ per pixel and shot of a draw of these optics:
        ``U·V · Σ_c mean_tile(CFA_c) · E[m_c]``, with E[m] from ``samples`` samples of 𝒟 (seed 0).

        Every CCM model gives a ψ element the expectation CFA × E[m] (the view interpolation takes
        convex combinations of mask pixels), so this is the scale at which a network trained with
        these optics saw ψ. Bayer × U(0, 1) has U·V·(1 · 1/2) = U·V/2."""
        with torch.no_grad():
            per_colour = self.mask((samples,), torch.Generator().manual_seed(0)).double().mean(0)   # [3]
            tile = self.cfa.tile.detach().double().mean(dim=(0, 1))                                  # [3]
            return float(views[0] * views[1] * (tile * per_colour.to(tile.device)).sum())

    def transmittance(self) -> dict[str, float]:
        """Mean transmittance of the CFA, of 𝒟 and of both together, per pixel and colour (Bayer ×
        uniform: 1/3 · 1/2 = 1/6), the latter with 𝒟's per-colour means (4096 samples, seed 0)."""
        with torch.no_grad():
            per_colour = self.mask((4096,), torch.Generator().manual_seed(0)).mean(0)     # [3]
            return {"cfa": float(self.cfa.tile.mean()), "mask": float(per_colour.mean()),
                    "device": float((self.cfa.tile * per_colour).mean())}
