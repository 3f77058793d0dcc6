"""LED gains from the flat field, by least squares: what makes ψ absolute.

A point frame measures ``P_n(x, u, λ) = g(u, λ) · ψ_n(x, u, λ)`` with g the unknown intensity of
LED u in colour λ (there are U·V·3 of them). The flat panel lights every view in every colour with
radiance 1, so each pixel and stage position gives one linear equation in ``a = 1/g``::

    F_n(x) = Σ_{u,λ} a(u, λ) · P_n(x, u, λ)

solved over all good pixels and positions by least squares (normal equations, U·V·3 unknowns).
The noise in the regressors P biases plain least squares towards zero (errors in variables); the
known variance of P̄ is subtracted from the normal matrix's diagonal to remove that bias.
Returns g and its standard error; ψ = P / g.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lfio.calibration import CalibrationError


@dataclass
class LedGains:
    gain: np.ndarray        # [U, V, 3] (NaN for colours the CFA does not record)
    std: np.ndarray         # [U, V, 3]
    residual_rms: float     # relative RMS of the flat-field equations
    method: str = "flat field least squares"

    def to_json(self) -> dict:
        return {"gain": np.nan_to_num(self.gain, nan=0.0).round(6).tolist(),
                "std": np.nan_to_num(self.std, nan=0.0).round(6).tolist(),
                "flat_residual_rms": self.residual_rms, "method": self.method}


def solve_gains(P: np.ndarray, P_var: np.ndarray | None, flat: np.ndarray, good: np.ndarray,
                colours: list[int]) -> LedGains:
    """``P [N, U, V, H, W, 3]`` point responses, ``flat [N, H, W]``, ``good`` bool [H, W]."""
    N, U, V, H, W, _ = P.shape
    cols = [(u, v, c) for c in colours for u in range(U) for v in range(V)]
    K = len(cols)
    AtA = np.zeros((K, K))
    Atb = np.zeros(K)
    btb = 0.0
    gidx = np.flatnonzero(good.ravel())
    for n in range(N):
        X = np.stack([P[n, u, v, :, :, c].ravel()[gidx] for u, v, c in cols]).astype(np.float64)   # [K, M]
        b = flat[n].ravel()[gidx]
        AtA += X @ X.T
        Atb += X @ b
        btb += b @ b
        if P_var is not None:
            AtA -= np.diag([P_var[n, u, v, :, :, c].ravel()[gidx].astype(np.float64).sum() for u, v, c in cols])
    try:
        a = np.linalg.solve(AtA, Atb)
    except np.linalg.LinAlgError:
        raise CalibrationError("the LED gains cannot be solved from the flat field (singular system: "
                               "are the point frames of different views identical?)") from None
    if not (a > 0).all():
        bad = cols[int(np.argmin(a))]
        raise CalibrationError(f"the LED gain solve gives a non-positive intensity for view {bad[:2]} colour "
                               f"{'RGB'[bad[2]]}: the flat field and the point frames disagree")
    M = len(gidx) * N
    rss = max(btb - 2 * a @ Atb + a @ AtA @ a, 0.0)
    dof = max(1, M - K)
    s2 = rss / dof
    cov = s2 * np.linalg.inv(AtA)
    a_std = np.sqrt(np.clip(np.diag(cov), 0, None))
    gain = np.full((U, V, 3), np.nan)
    std = np.full((U, V, 3), np.nan)
    for i, (u, v, c) in enumerate(cols):
        gain[u, v, c] = 1.0 / a[i]
        std[u, v, c] = a_std[i] / a[i] ** 2
    return LedGains(gain=gain, std=std, residual_rms=float(np.sqrt(rss / max(btb, 1e-300))))


def scale_gains(P: np.ndarray, rel: np.ndarray, rel_std: np.ndarray | None, flat: np.ndarray, good: np.ndarray,
                colours: list[int]) -> tuple[LedGains, np.ndarray]:
    """Absolute LED gains from relative ones: one scale per colour from the flat field.

    ``rel [U, V, 3]`` are the gains up to one factor per colour (from the point frames through the
    shared mask, :mod:`calibrate.parametric`); the flat gives ``F_n(x) = Σ_λ a_λ Σ_u P_n(x, u, λ)/rel(u, λ)``,
    len(colours) unknowns, well conditioned whatever the optics. Returns (gains, scale s_λ = 1/a_λ)."""
    N = P.shape[0]
    gidx = np.flatnonzero(good.ravel())
    X = np.stack([(P[..., c] / rel[None, :, :, None, None, c]).sum((1, 2)).reshape(N, -1)[:, gidx].ravel()
                  for c in colours]).astype(np.float64)                       # [C, M]
    b = flat.reshape(N, -1)[:, gidx].ravel().astype(np.float64)
    AtA = X @ X.T
    a = np.linalg.solve(AtA, X @ b)
    if not (a > 0).all():
        raise CalibrationError("the flat field and the point frames disagree: the scale of psi per colour "
                               "comes out non-positive")
    res = b - a @ X
    s2 = float(res @ res) / max(1, b.size - len(colours))
    a_std = np.sqrt(np.clip(np.diag(s2 * np.linalg.inv(AtA)), 0, None))
    scale = np.full(3, np.nan)
    gain = np.full(rel.shape, np.nan)
    std = np.full(rel.shape, np.nan)
    for i, c in enumerate(colours):
        scale[c] = 1.0 / a[i]
        gain[..., c] = rel[..., c] * scale[c]
        rs = rel_std[..., c] / rel[..., c] if rel_std is not None else 0.0
        std[..., c] = gain[..., c] * np.sqrt(rs ** 2 + (a_std[i] / a[i]) ** 2)
    return LedGains(gain=gain, std=std, residual_rms=float(np.sqrt((res @ res) / max(b @ b, 1e-300))),
                    method="point frames through the shared mask (relative) + flat field (scale per colour)"), scale
