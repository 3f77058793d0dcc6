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

    def to_json(self) -> dict:
        return {"gain": np.nan_to_num(self.gain, nan=0.0).round(6).tolist(),
                "std": np.nan_to_num(self.std, nan=0.0).round(6).tolist(),
                "flat_residual_rms": self.residual_rms}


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
