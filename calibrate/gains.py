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
    ramps: dict | None = None   # colour -> [b_u, b_v]: the view ramp of 1/g taken from the flat (relative)

    def to_json(self) -> dict:
        return {"gain": np.nan_to_num(self.gain, nan=0.0).round(6).tolist(),
                "std": np.nan_to_num(self.std, nan=0.0).round(6).tolist(),
                "flat_residual_rms": self.residual_rms, "method": self.method,
                "view_ramps": None if self.ramps is None else {"RGB"[c]: r for c, r in self.ramps.items()}}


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
                colours: list[int], ramp: bool = True, ramp_z: float = 2.0) -> tuple[LedGains, np.ndarray]:
    """Absolute LED gains from relative ones: one scale per colour (and a ramp over the views) from the flat.

    ``rel [U, V, 3]`` are the gains up to one factor per colour (from the point frames through the
    shared mask, :mod:`calibrate.parametric`). The flat gives, with ``1/g(u, λ) = (a_λ + b_λ·u' + c_λ·v')/rel(u, λ)``
    (u', v' the view coordinates scaled to [−1, 1])::

        F_n(x) = Σ_λ Σ_u (a_λ + b_λ u' + c_λ v') · P_n(x, u, λ) / rel(u, λ)

    — 3 unknowns per colour, well conditioned whatever the optics (the old 75-unknown flat solve is not).
    The ramp is there because the point frames alone barely fix it: ``m(ξ)·e^{−αξ}``, ``r(x)·e^{αx}``,
    ``k(u)·e^{αγu}`` leave every point frame unchanged except for a factor ``e^{−α·o_n}`` per stage position,
    so the crop fit converges slowly along that mode (measured: ±0.5 % gain ramps across the views on the
    sim bench), while the flat, which weighs every view alike, pins it. Returns (gains, scale s_λ = 1/a_λ)."""
    N, U, V = P.shape[:3]
    gidx = np.flatnonzero(good.ravel())
    uu = np.linspace(-1, 1, U) if U > 1 else np.zeros(1)
    vv = np.linspace(-1, 1, V) if V > 1 else np.zeros(1)
    bases = [np.ones((U, V))]
    if ramp:
        bases += [b for b, J in ((np.broadcast_to(uu[:, None], (U, V)), U), (np.broadcast_to(vv[None, :], (U, V)), V))
                  if J > 1]
    cols = []
    for c in colours:
        Pc = np.ascontiguousarray(P[..., c]).reshape(N, U * V, -1)[:, :, gidx]  # [N, U·V, M/N]
        Wc = np.stack([(b / rel[..., c]).ravel() for b in bases]).astype(Pc.dtype)   # [nb, U·V]
        Xc = np.matmul(Wc[None], Pc)                                            # [N, nb, M/N]
        cols += [Xc[:, j].ravel() for j in range(len(bases))]
    X = np.stack(cols).astype(np.float64)                                      # [C·nb, M]
    b = flat.reshape(N, -1)[:, gidx].ravel().astype(np.float64)
    AtA = X @ X.T
    coef = np.linalg.solve(AtA, X @ b)
    nb = len(bases)
    res = b - coef @ X
    s2 = float(res @ res) / max(1, b.size - len(coef))
    cov = s2 * np.linalg.inv(AtA)
    scale = np.full(3, np.nan)
    gain = np.full(rel.shape, np.nan)
    std = np.full(rel.shape, np.nan)
    ramps = {}
    for i, c in enumerate(colours):
        w = coef[i * nb:(i + 1) * nb].copy()
        C = cov[i * nb:(i + 1) * nb, i * nb:(i + 1) * nb].copy()
        for j in range(1, nb):
            # positive-part shrinkage of each ramp coefficient toward 0 (the crop fit's value): kept where the
            # flat measures it clearly (|b| > ramp_z·σ), dropped below — with smooth (interpolated) optics the
            # flat's ramp is ≈ 1 % uncertain and the crop fit's own ramp is better than that.
            shrink = max(0.0, 1.0 - ramp_z ** 2 * C[j, j] / max(w[j] ** 2, 1e-300))
            w[j] *= shrink
            C[j, :] *= shrink
            C[:, j] *= shrink
        ramps[c] = (w[1:] / w[0]).round(5).tolist()
        inv = sum(wj * bj for wj, bj in zip(w, bases))                         # [U, V] = rel/g
        if not (inv > 0).all() or not w[0] > 0:
            raise CalibrationError("the flat field and the point frames disagree: the scale of psi per colour "
                                   "comes out non-positive")
        scale[c] = 1.0 / w[0]
        gain[..., c] = rel[..., c] / inv
        # variance of inv(u, v) from the coefficients' covariance
        Bm = np.stack([bj for bj in bases], -1)                                # [U, V, nb]
        var_inv = np.einsum("uvi,ij,uvj->uv", Bm, C, Bm)
        rs = rel_std[..., c] / rel[..., c] if rel_std is not None else 0.0
        std[..., c] = gain[..., c] * np.sqrt(rs ** 2 + var_inv / inv ** 2)
    out = LedGains(gain=gain, std=std, residual_rms=float(np.sqrt((res @ res) / max(b @ b, 1e-300))),
                   method="point frames through the shared mask (relative) + flat field (scale and view ramp "
                          "per colour)")
    out.ramps = ramps
    return out, scale
