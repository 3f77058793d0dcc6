"""The parametric model of ψ: one mask pattern m(ξ, λ), the view shift γ and the stage offsets.

    ψ_n(x, u, λ) = r(x) · CFA(x, λ) · [B_n(γ, o_n) m](x, u, λ)

B is the light-throughput operator of :mod:`optics.modulation` — ``pinhole`` (Eq. 6: view u sees
the mask translated by γ·u + o_n) or ``interpolated`` (Eqs. 7–19, no pinholes) — computed by
:func:`optics.modulation.throughput_matrices`; the final ψ is rendered by
:func:`optics.modulation.separable`. Nothing of the physics is re-implemented here: this module
only applies those matrices (and their transposes) to fit the parameters. r(x) is the sensor's
own response (PRNU × vignetting, :mod:`calibrate.response`), common to every view and shot.

Fit (variable projection, all in closed form except the geometry):

1. **Registration.** Every view of every shot is registered against the central view of shot 0
   (:func:`calibrate.register.register_mosaic`, OpenCV phase correlation on the CFA sub-lattices,
   refined by least squares); the shifts are fitted by ``s(n, u) = γ ⊙ (u − u_c) + o_n`` (robust
   least squares) — the initial geometry.
2. **Mask.** Given the geometry and r, m solves a linear least-squares problem (Jacobi-
   preconditioned conjugate gradients on the normal equations, a faint ridge toward the mean
   transmittance for mask pixels no view sees).
3. **Response.** Given m, r(x) is a per-pixel ratio of sums (closed form), normalised to mean 1.
4. **Geometry.** γ and every o_n are refined by Levenberg–Marquardt on the residual, with the
   Jacobian by central differences of the throughput matrices. 2–4 repeat until the cost stalls.

Residuals are measured on the good pixels' recorded colours only (the CFA's zeros carry no data).
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import torch

from lfio.calibration import CalibrationError
from optics import modulation as om


@dataclass
class ParametricModel:
    kind: str                              # "pinhole" or "interpolated"
    geometry: om.MaskGeometry              # explicit origin
    mask: np.ndarray                       # [Hm, Wm, 3]
    response: np.ndarray                   # r(x) [H, W], mean 1 over good pixels
    residual_rms: float                    # relative RMS residual of the fit
    registration: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    gains: np.ndarray | None = None        # [U, V, 3] relative LED gains k (geometric mean 1 per colour)

    def to_json(self) -> dict:
        return {"kind": self.kind, "geometry": self.geometry.to_json(), "mask_shape": list(self.mask.shape),
                "fit_residual_rms": self.residual_rms, "registration": self.registration}


class _Op:
    """Applies the optics throughput matrices for one geometry to masks, in a compact data layout.

    Data vectors hold, for every shot and view, the entries (pixel, colour) selected by ``sel``
    (recorded colours of good pixels) — ``[N, U, V, K]``.
    """

    def __init__(self, views, shape, mask_shape, cfa: np.ndarray, good: np.ndarray, kind: str):
        self.views = tuple(views)
        self.shape = tuple(shape)
        self.mask_shape = tuple(mask_shape)
        self.kind = kind
        H, W = shape
        sel = (cfa > 0) & good[..., None]                      # [H, W, 3]
        h, w, c = np.nonzero(sel)
        self.pix = torch.as_tensor(h * W + w)                   # pixel of each entry
        self.h, self.w, self.c = h, w, c
        self.idx_whc = torch.as_tensor(w * (H * 3) + h * 3 + c)  # index in a [W, H, 3] image
        self.cfa_val = torch.as_tensor(cfa[h, w, c], dtype=torch.float32)
        self.K = len(h)
        self.n_pix = H * W
        # A 2×2 one-hot CFA (Bayer): each pixel records one colour, fixed by its row and column parity, so the
        # products are computed per parity block and colour only (≈ 3× less work than all three colours).
        tile = cfa[:2, :2]
        self.bayer = (H >= 2 and W >= 2 and bool(((cfa == 0) | (cfa == 1)).all()) and bool((cfa.sum(-1) == 1).all())
                      and bool((np.tile(tile, (-(-H // 2), -(-W // 2), 1))[:H, :W] == cfa).all()))
        if self.bayer:
            self.tile_c = tile.argmax(-1)                                       # [2, 2] colour of each parity
            self.Hp = ((H + 1) // 2, H // 2)
            self.Wp = ((W + 1) // 2, W // 2)
        self._axes: OrderedDict[tuple, _AxisMats] = OrderedDict()

    AXIS_CACHE = 64            # axes kept by build(): a geometry step needs ≈ 4·(2 + 2N) of them

    def build(self, geometry: om.MaskGeometry, shots=None) -> dict[int, "_ShotMats"]:
        """Throughput matrices per shot (optionally only ``shots``), all views of an axis stacked
        (:class:`_ShotMats`).

        Each axis of each shot depends only on that axis' view shift, pitch, origin and offset, so the axes
        are kept in a small cache: a finite-difference step of one offset builds one new axis of one shot,
        and the products that a step does not use (transposes, squares) are never formed."""
        g = geometry
        origin = g.resolved_origin(self.views)
        idx = range(g.n_shots) if shots is None else shots
        return {n: _ShotMats(*(self._axis(a, g.view_shift[a], g.pitch[a], origin[a], g.offsets[n][a])
                               for a in (0, 1))) for n in idx}

    def _axis(self, a: int, view_shift: float, pitch: float, origin: float, offset: float) -> "_AxisMats":
        key = (a, float(view_shift), float(pitch), float(origin), float(offset))
        cache = self._axes
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        beta = om.throughput_1d(self.views[a], self.shape[a], self.mask_shape[a], view_shift, pitch, origin, offset,
                                interpolated=(self.kind == "interpolated"))
        cache[key] = out = _AxisMats(beta)
        while len(cache) > self.AXIS_CACHE:
            cache.popitem(last=False)
        return out

    @staticmethod
    def squared(mats: dict[int, "_ShotMats"]) -> dict[int, "_ShotMats"]:
        """The same matrices with every entry squared (for the normal equations' diagonal)."""
        return {n: m.squared() for n, m in mats.items()}

    @property
    def gather(self) -> torch.Tensor:
        """Index ``[U, V, K]`` of every selected entry in the stacked image ``[V·W, U·H·3]``."""
        if getattr(self, "_gather", None) is None:
            U, V = self.views
            H, W = self.shape
            base = torch.as_tensor(self.w * (U * H * 3) + self.h * 3 + self.c)
            uu = torch.arange(U)[:, None, None] * (H * 3)
            vv = torch.arange(V)[None, :, None] * (W * U * H * 3)
            self._gather = (base[None, None, :] + uu + vv).reshape(-1)
        return self._gather

    @property
    def gather_bayer(self) -> torch.Tensor:
        """Index ``[U, V, K]`` of every selected entry in the concatenated parity blocks ``(a, b)``, block ``(a, b)``
        being ``[V·W_b, U·H_a]`` (rows a = h % 2, columns b = w % 2)."""
        if getattr(self, "_gather_b", None) is None:
            U, V = self.views
            a, b = self.h % 2, self.w % 2
            Ha = np.array(self.Hp)[a]
            Wb = np.array(self.Wp)[b]
            sizes = [V * self.Wp[bb] * U * self.Hp[aa] for aa in (0, 1) for bb in (0, 1)]
            offs = np.concatenate([[0], np.cumsum(sizes)[:-1]])
            off = offs[a * 2 + b]
            base = off + (self.w // 2) * (U * Ha) + self.h // 2
            uu = np.arange(U)[:, None, None] * Ha[None, None, :]
            vv = np.arange(V)[None, :, None] * (Wb * U * Ha)[None, None, :]
            self._gather_b = torch.as_tensor((base[None, None, :] + uu + vv).reshape(-1))
            self._bayer_sizes = sizes
            # the inverse map for the transpose: block position → entry (or a trailing zero slot), so that the
            # scatter is a gather too (index_select is ≈ 2× faster than index_copy_ here)
            inv = torch.full((int(sum(sizes)),), self._gather_b.numel(), dtype=torch.long)
            inv[self._gather_b] = torch.arange(self._gather_b.numel())
            self._scatter_b = inv
        return self._gather_b

    def _forward_bayer(self, m: torch.Tensor, mats_n: "_ShotMats") -> torch.Tensor:
        """All parity blocks of one shot, concatenated (see :attr:`gather_bayer`)."""
        sBy, sBx = mats_n.y.par, mats_n.x.par
        U, V = self.views
        Hm, Wm, L = m.shape
        _ = self.gather_bayer
        out = torch.empty(int(sum(self._bayer_sizes)))
        pos = 0
        for a in (0, 1):
            cols = [int(self.tile_c[a, 0]), int(self.tile_c[a, 1])]
            uc = sorted(set(cols))
            mc = m[:, :, uc[0]:uc[-1] + 1] if uc[-1] - uc[0] == len(uc) - 1 else m[:, :, uc]
            t = sBy[a] @ mc.reshape(Hm, Wm * len(uc))                                       # [U·H_a, Wm·c]
            t = t.reshape(U * self.Hp[a], Wm, len(uc)).permute(1, 2, 0)                       # [Wm, c, U·H_a]
            for b in (0, 1):
                tb = t[:, uc.index(cols[b])].contiguous()                                      # [Wm, U·H_a]
                n = V * self.Wp[b] * U * self.Hp[a]
                torch.mm(sBx[b], tb, out=out[pos:pos + n].view(V * self.Wp[b], U * self.Hp[a]))
                pos += n
        return out

    def _adjoint_bayer(self, z: torch.Tensor, mats_n: "_ShotMats", acc: torch.Tensor) -> None:
        """Transpose of :meth:`_forward_bayer`, accumulated into ``acc [Hm, Wm, 3]``."""
        sByT, sBxT = mats_n.y.parT, mats_n.x.parT
        U, V = self.views
        Hm, Wm, _ = acc.shape
        pos = 0
        for a in (0, 1):
            cols = [int(self.tile_c[a, 0]), int(self.tile_c[a, 1])]
            uc = sorted(set(cols))
            t = torch.empty(len(uc), Wm, U * self.Hp[a])
            for b in (0, 1):
                n = V * self.Wp[b] * U * self.Hp[a]
                blk = z[pos:pos + n].reshape(V * self.Wp[b], U * self.Hp[a])
                pos += n
                ci = uc.index(cols[b])
                if b == 0 or cols[1] != cols[0]:
                    torch.mm(sBxT[b], blk, out=t[ci])                                          # [Wm, U·H_a]
                else:
                    t[ci] += sBxT[b] @ blk
            t = t.permute(2, 1, 0).reshape(U * self.Hp[a], Wm * len(uc))
            if uc[-1] - uc[0] == len(uc) - 1:
                acc[:, :, uc[0]:uc[-1] + 1] += (sByT[a] @ t).reshape(Hm, Wm, len(uc))
            else:
                acc[:, :, uc] += (sByT[a] @ t).reshape(Hm, Wm, len(uc))

    def _stacked(self, m: torch.Tensor, mats_n) -> torch.Tensor:
        """``B m`` for every view of one shot as ``[V·W, U·H·3]``."""
        By, Bx = mats_n.y.full, mats_n.x.full
        U, V = self.views
        H, W = self.shape
        Hm, Wm, L = m.shape
        t = torch.sparse.mm(By, m.reshape(Hm, Wm * L))                          # [U·H, Wm·3]
        t = t.reshape(U * H, Wm, L).permute(1, 0, 2).reshape(Wm, U * H * L)     # [Wm, U·H·3]
        return torch.sparse.mm(Bx, t)                                            # [V·W, U·H·3]

    def forward_shot(self, m: torch.Tensor, mats_n, scale: torch.Tensor | None, out: torch.Tensor | None = None,
                     factor: torch.Tensor | None = None) -> torch.Tensor:
        """``[U, V, K]``: scale · CFA · (B m) at the selected entries for one shot (into ``out`` when given;
        ``factor``: :meth:`_factor` of ``scale``, when the caller has it)."""
        U, V = self.views
        if self.bayer:
            z = torch.index_select(self._forward_bayer(m, mats_n), 0, self.gather_bayer)
        else:
            z = torch.index_select(self._stacked(m, mats_n).reshape(-1), 0, self.gather)
        f = self._factor(scale) if factor is None else factor
        return torch.mul(z.reshape(U, V, self.K), f, out=out) if out is not None else z.reshape(U, V, self.K) * f

    def _factor(self, scale):
        """CFA × scale; ``scale`` is None, per entry ``[K]`` or per view and entry ``[U, V, K]``."""
        return self.cfa_val if scale is None else self.cfa_val * scale

    def forward(self, m, mats, scale=None) -> torch.Tensor:
        """``[N, U, V, K]``: :meth:`forward_shot` of every shot in ``mats``."""
        U, V = self.views
        out = torch.empty(len(mats), U, V, self.K)
        f = self._factor(scale)
        for i, n in enumerate(sorted(mats)):
            self.forward_shot(m, mats[n], scale, out=out[i], factor=f)
        return out

    def adjoint(self, res: torch.Tensor, mats, scale: torch.Tensor | None) -> torch.Tensor:
        """Transpose of :meth:`forward`: ``[N, U, V, K] → [Hm, Wm, 3]``."""
        U, V = self.views
        H, W = self.shape
        Hm, Wm = self.mask_shape
        f = self._factor(scale)
        if self.bayer:
            acc = torch.zeros(Hm, Wm, 3)
            _ = self.gather_bayer
            buf = torch.zeros(U * V * self.K + 1)              # the entries, then a zero for the empty slots
            for i, n in enumerate(sorted(mats)):
                torch.mul(res[i], f, out=buf[:-1].view(U, V, self.K))
                self._adjoint_bayer(torch.index_select(buf, 0, self._scatter_b), mats[n], acc)
            return acc
        acc = torch.zeros(Hm, Wm * 3)
        for i, n in enumerate(sorted(mats)):
            ByT, BxT = mats[n].y.fullT, mats[n].x.fullT
            z = torch.zeros(V * W * U * H * 3)
            z[self.gather] = (res[i] * f).reshape(-1)
            t = torch.sparse.mm(BxT, z.reshape(V * W, U * H * 3))                # [Wm, U·H·3]
            t = t.reshape(Wm, U * H, 3).permute(1, 0, 2).reshape(U * H, Wm * 3)
            acc += torch.sparse.mm(ByT, t)
        return acc.reshape(Hm, Wm, 3)

    def render_full(self, m: torch.Tensor, mats, scale_img: np.ndarray, cfa: np.ndarray) -> np.ndarray:
        """Dense ``[N, U, V, H, W, 3]`` (used for the uncertainty map: with squared matrices)."""
        U, V = self.views
        H, W = self.shape
        out = np.zeros((len(mats), U, V, H, W, 3), np.float32)
        for i, n in enumerate(sorted(mats)):
            z = self._stacked(m, mats[n]).reshape(V, W, U, H, 3).permute(2, 0, 3, 1, 4).numpy()
            out[i] = z * (cfa * scale_img[..., None])
        return out


class _AxisMats:
    """The throughput matrices of one axis of one shot, every view stacked, from β ``[J, n, n_mask]``
    (:func:`optics.modulation.throughput_1d`), each formed on first use:

    * ``full`` ``[J·n, n_mask]`` (COO) and ``fullT`` its transpose: the general path;
    * ``par[a]`` ``[J·n_a, n_mask]``, the rows of parity a of every view, and ``parT[a]`` its transpose (both
      CSR): the Bayer path (:meth:`_Op._forward_bayer`).

    ``squared()`` is the same with every (float32) entry squared."""

    def __init__(self, beta: np.ndarray | None, base: "_AxisMats | None" = None):
        self._beta = beta
        self._base = base
        self._made: dict[object, object] = {}
        self._sq: _AxisMats | None = None

    def _get(self, key, make):
        if key not in self._made:
            self._made[key] = make()
        return self._made[key]

    def _rows(self, a: int | None) -> np.ndarray:
        b = self._beta
        return (b if a is None else b[:, a::2]).reshape(-1, b.shape[2])

    @property
    def full(self) -> torch.Tensor:
        return self._get("full", lambda: _square(self._base.full) if self._base is not None else _coo(self._rows(None)))

    @property
    def fullT(self) -> torch.Tensor:
        return self._get("fullT", lambda: _square(self._base.fullT) if self._base is not None else self.full.t().coalesce())

    @property
    def par(self) -> list[torch.Tensor]:
        return self._get("par", lambda: [_square(b) for b in self._base.par] if self._base is not None
                         else [_csr(_coo(self._rows(a))) for a in (0, 1)])

    @property
    def parT(self) -> list[torch.Tensor]:
        return self._get("parT", lambda: [_square(b) for b in self._base.parT] if self._base is not None
                         else [_csr(_coo(self._rows(a)).t().coalesce()) for a in (0, 1)])

    def squared(self) -> "_AxisMats":
        if self._sq is None:
            self._sq = _AxisMats(None, base=self)
        return self._sq


@dataclass
class _ShotMats:
    """One shot's throughput matrices: axis ``y`` (rows, views u) and ``x`` (columns, views v)."""
    y: _AxisMats
    x: _AxisMats

    def squared(self) -> "_ShotMats":
        return _ShotMats(self.y.squared(), self.x.squared())


def _coo(a: np.ndarray) -> torch.Tensor:
    """Sparse float32 COO of a dense 2-D array (its nonzeros, in row-major order: coalesced already)."""
    idx = np.nonzero(a)
    return torch.sparse_coo_tensor(torch.as_tensor(np.stack(idx), dtype=torch.long),
                                   torch.as_tensor(a[idx], dtype=torch.float32), a.shape,
                                   check_invariants=False, is_coalesced=True)


def _square(b: torch.Tensor) -> torch.Tensor:
    if b.layout == torch.sparse_csr:
        return torch.sparse_csr_tensor(b.crow_indices(), b.col_indices(), b.values() ** 2, b.shape,
                                       check_invariants=False)
    return torch.sparse_coo_tensor(b.indices(), b.values() ** 2, b.shape, check_invariants=False, is_coalesced=True)


def _csr(b: torch.Tensor) -> torch.Tensor:
    """CSR with ``@``: ≈ 2–3× faster than COO ``torch.sparse.mm`` for these products (measured)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return b.to_sparse_csr()


def _compact(op: _Op, psi: np.ndarray) -> torch.Tensor:
    """``[N, U, V, H, W, 3]`` → ``[N, U, V, K]`` at the selected entries."""
    return torch.as_tensor(np.ascontiguousarray(psi[..., op.h, op.w, op.c]), dtype=torch.float32)


# ---------------------------------------------------------------------------------------------
# initial geometry by registration
# ---------------------------------------------------------------------------------------------

def _detrend(img: np.ndarray, good: np.ndarray, period: int, sigma: float = 12.0) -> np.ndarray:
    """Remove what is fixed on the sensor and smooth (vignetting): the low-pass of each CFA sub-lattice."""
    from scipy.ndimage import gaussian_filter

    out = np.zeros_like(img, dtype=np.float64)
    for py in range(period):
        for px in range(period):
            sub = img[py::period, px::period].astype(np.float64)
            w = good[py::period, px::period].astype(np.float64)
            lo = gaussian_filter(sub * w, sigma / period) / np.maximum(gaussian_filter(w, sigma / period), 1e-6)
            out[py::period, px::period] = np.where(w > 0, sub - lo, 0.0)
    return out


def register_views(psi: np.ndarray, cfa_tile: np.ndarray | None, good: np.ndarray) -> dict:
    """Mask shifts (sensor px) between neighbouring views and between shots, by registration.

    Views far apart see differently blurred textures (interpolated optics) and share the sensor's fixed
    pattern, so registering every view against one reference is unreliable; neighbours along the
    central row and column of every shot are registered instead (``pairs_v``/``pairs_u``: the shift of
    view (u, v+1) relative to (u, v), and of (u+1, v) relative to (u, v)), and the central view of every
    shot against that of shot 0 (``shot_shifts``). ``shifts [N, U, V, 2]`` chains them along the central
    row and column (NaN elsewhere), for the report."""
    from calibrate.register import register_mosaic

    N, U, V, H, W, _ = psi.shape
    period = 1 if cfa_tile is None else cfa_tile.shape[0]
    uc, vc = U // 2, V // 2
    mos = lambda n, u, v: _detrend(psi[n, u, v].sum(-1), good, period)
    pairs_v = np.full((N, V - 1, 2), np.nan)
    pairs_u = np.full((N, U - 1, 2), np.nan)
    ncc_v = np.zeros((N, V - 1))
    ncc_u = np.zeros((N, U - 1))
    shot_shifts = np.zeros((N, 2))
    shot_ncc = np.ones(N)
    centre = [mos(n, uc, vc) for n in range(N)]
    for n in range(N):
        row = [centre[n] if v == vc else mos(n, uc, v) for v in range(V)]
        col = [centre[n] if u == uc else mos(n, u, vc) for u in range(U)]
        for v in range(V - 1):
            pairs_v[n, v], ncc_v[n, v] = register_mosaic(row[v], row[v + 1], cfa_tile)
        for u in range(U - 1):
            pairs_u[n, u], ncc_u[n, u] = register_mosaic(col[u], col[u + 1], cfa_tile)
        if n > 0:
            shot_shifts[n], shot_ncc[n] = register_mosaic(centre[0], centre[n], cfa_tile)
    shifts = np.full((N, U, V, 2), np.nan)
    for n in range(N):
        cv = np.concatenate([[0.0], np.cumsum(pairs_v[n][:, 1])])
        cu = np.concatenate([[0.0], np.cumsum(pairs_u[n][:, 0])])
        shifts[n, uc, :, 1] = shot_shifts[n, 1] + cv - cv[vc]
        shifts[n, uc, :, 0] = shot_shifts[n, 0]
        shifts[n, :, vc, 0] = shot_shifts[n, 0] + cu - cu[uc]
        shifts[n, :, vc, 1] = shot_shifts[n, 1]
    return {"pairs_v": pairs_v, "pairs_u": pairs_u, "ncc_v": ncc_v, "ncc_u": ncc_u,
            "shot_shifts": shot_shifts, "shot_ncc": shot_ncc, "shifts": shifts}


def fit_linear_geometry(reg: dict, min_ncc: float = 0.2) -> tuple[np.ndarray, np.ndarray, int]:
    """γ (per axis) = median neighbour shift over reliable pairs; o_n = shift of shot n's central view."""
    gamma = np.zeros(2)
    used = 0
    for a, (pairs, ncc) in enumerate(((reg["pairs_u"], reg["ncc_u"]), (reg["pairs_v"], reg["ncc_v"]))):
        ok = ncc > min_ncc
        if not ok.any():
            ok = ncc > -np.inf
        gamma[a] = float(np.median(pairs[..., a][ok])) if pairs.size else 0.0
        used += int(ok.sum())
    return gamma, reg["shot_shifts"].copy(), used


# ---------------------------------------------------------------------------------------------
# the fit
# ---------------------------------------------------------------------------------------------

class ParametricFitter:
    """Fits mask, response r(x), optionally the per-(view, colour) gains k, and the geometry.

    With ``fit_gains`` the data are ``D = k(u, λ) · r(x) · CFA · B m`` (point frames whose LED
    intensities are unknown): k is solved in closed form with the others, normalised to a geometric
    mean of 1 per colour (the scale per colour is the flat field's job, :mod:`calibrate.gains`).
    """

    def __init__(self, psi: np.ndarray, good: np.ndarray, cfa: np.ndarray, kind: str = "pinhole",
                 weights: np.ndarray | None = None, log=None, fit_gains: bool = False):
        self.N, U, V, H, W, _ = psi.shape
        self.views = (U, V)
        self.shape = (H, W)
        self.cfa = cfa.astype(np.float32)
        self.good = good
        self.kind = kind
        self.psi = psi
        self.fit_gains = fit_gains
        self.k = torch.ones(U, V, 3)
        self.log = log or (lambda *a: None)
        self.joint = True            # joint Gauss–Newton step (joint_step) instead of alternating m / k / r
        self.joint_steps = 1

    def _setup(self, geometry: om.MaskGeometry, slack: int = 4):
        U, V = self.views
        H, W = self.shape
        g0 = om.MaskGeometry(view_shift=tuple(abs(x) for x in geometry.view_shift), pitch=geometry.pitch,
                             offsets=[tuple(abs(a) for a in o) for o in geometry.offsets])
        margin = [g0.margin(self.views, a) + slack for a in (0, 1)]
        origin = (float(margin[0]), float(margin[1]))
        mshape = tuple(int(math.ceil(origin[a] + (H, W)[a] * geometry.pitch[a] + margin[a])) for a in (0, 1))
        self.geometry = om.MaskGeometry(view_shift=tuple(geometry.view_shift), pitch=tuple(geometry.pitch),
                                        offsets=[tuple(o) for o in geometry.offsets], origin=origin)
        self.op = _Op(self.views, self.shape, mshape, self.cfa, self.good, self.kind)
        self.D = _compact(self.op, self.psi)
        self.r = torch.ones(self.op.n_pix)
        self.mask_shape = mshape

    # -- sub-problems ---------------------------------------------------------------------
    def _kscale(self):
        """Gains at the selected entries ``[U, V, K]`` (None when gains are not fitted)."""
        if not self.fit_gains:
            return None
        return self.k[:, :, torch.as_tensor(self.op.c)]

    def _scale(self):
        rs = self.r[self.op.pix]
        ks = self._kscale()
        return rs if ks is None else rs * ks

    def solve_mask(self, mats, m0: torch.Tensor | None, iters: int = 25, tol: float = 1e-5) -> torch.Tensor:
        op = self.op
        sc = self._scale()
        sq = _Op.squared(mats)
        diag = op.adjoint(torch.ones_like(self.D), sq, sc ** 2)
        alpha = 1e-4 * float(diag[diag > 0].median()) if (diag > 0).any() else 1e-6
        mbar = torch.as_tensor([float(self.D[..., op.c == c].mean()) if (op.c == c).any() else 0.5
                                for c in range(3)])
        mbar = mbar.clamp_min(1e-12).expand(*self.mask_shape, 3)
        Minv = 1.0 / (diag + alpha)
        b = op.adjoint(self.D, mats, sc) + alpha * mbar
        x = mbar.clone() if m0 is None else m0.clone()
        Ax = lambda p: op.adjoint(op.forward(p, mats, sc), mats, sc) + alpha * p
        r = b - Ax(x)
        z = Minv * r
        p = z.clone()
        rz = float((r * z).sum())
        bn = float((b * Minv * b).sum()) + 1e-300
        for _ in range(iters):
            Ap = Ax(p)
            a = rz / float((p * Ap).sum())
            x = x + a * p
            r = r - a * Ap
            z = Minv * r
            rz_new = float((r * z).sum())
            if rz_new / bn < tol ** 2:
                break
            p = z + (rz_new / rz) * p
            rz = rz_new
        self._var_diag = diag + alpha
        return x

    def solve_response(self, m, mats):
        op = self.op
        Q = op.forward(m, mats, self._kscale())                # [N, U, V, K] without r
        num = torch.zeros(op.n_pix, dtype=torch.float64)
        den = torch.zeros(op.n_pix, dtype=torch.float64)
        num.index_add_(0, op.pix, (self.D * Q).sum((0, 1, 2)).double())
        den.index_add_(0, op.pix, (Q * Q).sum((0, 1, 2)).double())
        r = torch.where(den > 0, num / den.clamp_min(1e-300), torch.zeros_like(num))
        good = torch.as_tensor(self.good.ravel())
        mean = float(r[good].mean())
        self.r = (r / mean).float()
        return m * mean

    def solve_gains(self, m, mats):
        """Closed-form k(u, λ) given m and r; returns m rescaled so that k has geometric mean 1 per colour."""
        if not self.fit_gains:
            return m
        op = self.op
        Q = op.forward(m, mats, self.r[op.pix])                # [N, U, V, K] without k
        c = torch.as_tensor(op.c)
        U, V = self.views
        num = torch.zeros(U, V, 3, dtype=torch.float64)
        den = torch.zeros(U, V, 3, dtype=torch.float64)
        dq = (self.D * Q).sum(0).double()                        # [U, V, K]
        qq = (Q * Q).sum(0).double()
        for ch in range(3):
            sel = c == ch
            if bool(sel.any()):
                num[..., ch] = dq[..., sel].sum(-1)
                den[..., ch] = qq[..., sel].sum(-1)
        k = torch.where(den > 0, num / den.clamp_min(1e-300), torch.ones_like(num))
        k = k.clamp_min(1e-6)
        gm = torch.exp(torch.log(k).mean((0, 1)))                # [3]
        self.k = (k / gm).float()
        return m * gm.float()

    def cost(self, m, mats) -> float:
        res = self.D - self.op.forward(m, mats, self._scale())
        return float((res.double() ** 2).sum())

    def _params(self, g: om.MaskGeometry) -> np.ndarray:
        return np.array(list(g.view_shift) + [c for o in g.offsets for c in o], float)

    def _geom(self, p: np.ndarray) -> om.MaskGeometry:
        return om.MaskGeometry(view_shift=(float(p[0]), float(p[1])), pitch=self.geometry.pitch,
                               offsets=[(float(p[2 + 2 * n]), float(p[3 + 2 * n])) for n in range(self.N)],
                               origin=self.geometry.origin)

    def geometry_step(self, m, mats, lam: float, delta: float = 0.02):
        op = self.op
        sc = self._scale()
        p = self._params(self.geometry)
        F0 = op.forward(m, mats, sc)
        res = (self.D - F0).double()
        P = len(p)
        cols = []
        for j in range(P):
            shots = None if j < 2 else [(j - 2) // 2]
            Fs = []
            for sgn in (1, -1):
                q = p.copy()
                q[j] += sgn * delta
                mt = op.build(self._geom(q), shots)
                Fs.append(torch.stack([op.forward_shot(m, mt[n], sc) for n in sorted(mt)]))
            d = ((Fs[0] - Fs[1]) / (2 * delta)).double()
            if shots is not None:
                full = torch.zeros_like(res)
                full[shots[0]] = d[0]
                d = full
            cols.append(d.reshape(-1))
        Jm = torch.stack(cols, 1)                               # [M, P]
        JtJ = (Jm.T @ Jm).numpy()
        Jtr = (Jm.T @ res.reshape(-1)).numpy()
        c0 = float((res ** 2).sum())
        for _ in range(5):
            A = JtJ + lam * np.diag(np.diag(JtJ) + 1e-12)
            step = np.clip(np.linalg.solve(A, Jtr), -0.5, 0.5)
            mt = op.build(self._geom(p + step))
            c1 = self.cost(m, mt)
            if c1 < c0:
                break
            lam *= 4
        else:
            return mats, lam, c0, np.zeros_like(p), m
        # The mask was fitted to the old geometry, which damps the step: extrapolate along it,
        # scoring each candidate with the mask re-solved (the variable-projection cost).
        best = None
        for a in (1.0, 2.0, 4.0):
            if a > 1 and np.abs(a * step).max() > 1.0:
                break
            g = self._geom(p + a * step)
            mt = op.build(g)
            ma = self.solve_mask(mt, m, iters=6)
            ca = self.cost(ma, mt)
            if best is None or ca < best[0]:
                best = (ca, a, g, mt, ma)
            else:
                break
        ca, a, g, mt, ma = best
        self.geometry = g
        return mt, max(lam / 3, 1e-6), ca, a * step, ma

    def joint_step(self, m, mats, iters: int = 20) -> torch.Tensor:
        """One Gauss–Newton step on mask, response and (when fitted) gains *together*.

        ``D ≈ k(u, λ)·r(x)·CFA·B m`` is bilinear; alternating closed-form solves of m, k and r (block coordinate
        descent) crawls along the coupled modes (a smooth factor traded between r and m, a ramp between k
        and m). Here the linearised problem ``J [δm, δr, δk] = D − model`` is solved by Jacobi-preconditioned
        conjugate gradients on the normal equations (CGLS), whose convergence depends on the square root of
        the conditioning instead. Each iteration costs one throughput product and its transpose, like a mask
        CG iteration. The gauges (r mean 1, k geometric mean 1 per colour) are restored afterwards; the step is
        halved until the cost falls."""
        op = self.op
        pix = op.pix
        cidx = torch.as_tensor(op.c)
        U, V = self.views
        fg = self.fit_gains
        F0 = op.forward(m, mats, None)                                  # CFA·B m at the entries [N, U, V, K]
        rs = self.r[pix]
        if fg:
            ks = self.k[:, :, cidx]
            sc = rs * ks
            Fk, Fr = F0 * ks, F0 * rs
        else:                                                           # ψ absolute: no gains to fit
            sc, Fk, Fr = rs, F0, None
        res = self.D - F0 * sc
        c0 = float((res.double() ** 2).sum())

        def kgather(dk):
            return dk[:, :, cidx]

        def kscatter(y):                                                # [N, U, V, K] → [U, V, 3]
            t = y.sum(0)
            out = torch.zeros(U, V, 3)
            for ch in range(3):
                sel = cidx == ch
                if bool(sel.any()):
                    out[..., ch] = t[..., sel].sum(-1)
            return out

        def rscatter(y):
            out = torch.zeros(op.n_pix)
            out.index_add_(0, pix, y.sum((0, 1, 2)))
            return out

        def Jv(dm, dr, dk):
            out = op.forward(dm, mats, sc) + Fk * dr[pix]
            return out + Fr * kgather(dk) if fg else out

        def JTy(y):
            return (op.adjoint(y, mats, sc), rscatter(y * Fk), kscatter(y * Fr) if fg else torch.zeros(U, V, 3))

        sq = _Op.squared(mats)
        dmd = op.adjoint(torch.ones_like(self.D), sq, sc ** 2)
        drd = rscatter(Fk ** 2)
        dkd = kscatter(Fr ** 2) if fg else torch.ones(U, V, 3)
        lam = 1e-4
        diag = (dmd + lam * float(dmd[dmd > 0].median()) + 1e-12, drd + lam * float(drd[drd > 0].median()) + 1e-12,
                dkd + lam * float(dkd[dkd > 0].median()) + 1e-12)
        ridge = tuple(lam * float(d[d > 0].median()) if bool((d > 0).any()) else 1e-12 for d in (dmd, drd, dkd))
        A = lambda x: tuple(a + rg * b for a, rg, b in zip(JTy(Jv(*x)), ridge, x))
        dot = lambda a, b: sum(float((u * v).sum()) for u, v in zip(a, b))
        b = JTy(res)
        x = tuple(torch.zeros_like(t) for t in b)
        r_ = b
        z = tuple(t / d for t, d in zip(r_, diag))
        pvec = z
        rz = dot(r_, z)
        for _ in range(iters):
            Ap = A(pvec)
            a = rz / max(dot(pvec, Ap), 1e-300)
            x = tuple(u + a * v for u, v in zip(x, pvec))
            r_ = tuple(u - a * v for u, v in zip(r_, Ap))
            z = tuple(t / d for t, d in zip(r_, diag))
            rz_new = dot(r_, z)
            pvec = tuple(u + (rz_new / rz) * v for u, v in zip(z, pvec))
            rz = rz_new
        dm, dr, dk = x
        m0, r0, k0 = m, self.r.clone(), self.k.clone()
        for t in (1.0, 0.5, 0.25):
            mt = m0 + t * dm
            self.r = r0 + t * dr
            if fg:
                self.k = (k0 + t * dk).clamp_min(1e-6)
            if self.cost(mt, mats) < c0:
                break
        else:
            mt, self.r, self.k = m0, r0, k0
        # gauges: r mean 1 over good pixels, k geometric mean 1 per colour
        good = torch.as_tensor(self.good.ravel())
        mean = float(self.r[good].mean())
        self.r = self.r / mean
        mt = mt * mean
        if fg:
            gm = torch.exp(torch.log(self.k).mean((0, 1)))
            self.k = self.k / gm
            mt = mt * gm
        self._var_diag = dmd + ridge[0]
        return mt

    # -- driver ---------------------------------------------------------------------------
    def _alternate(self, m, mats, iters: int):
        if self.joint:
            m = self.solve_mask(mats, m, iters=max(4, iters // 3)) if m is None else m
            for _ in range(self.joint_steps):
                m = self.joint_step(m, mats, iters=iters)
            return m
        m = self.solve_mask(mats, m, iters=iters)
        m = self.solve_gains(m, mats)
        return self.solve_response(m, mats)

    def fit(self, init: om.MaskGeometry, outer: int = 6, registration: dict | None = None,
            mask0: np.ndarray | None = None, response0: np.ndarray | None = None, first_iters: int = 25,
            inner: int = 15, polish: int = 0, gains0: np.ndarray | None = None,
            history0: list | None = None) -> ParametricModel:
        """Alternate mask / gains / response with Levenberg–Marquardt geometry steps (``outer`` of them),
        then ``polish`` more mask / gains / response rounds at the final geometry."""
        self._setup(init)
        if response0 is not None:
            self.r = torch.as_tensor(response0.ravel(), dtype=torch.float32)
        if gains0 is not None and self.fit_gains:
            self.k = torch.as_tensor(gains0, dtype=torch.float32)
        mats = self.op.build(self.geometry)
        m = None
        if mask0 is not None and tuple(mask0.shape[:2]) == tuple(self.mask_shape):
            m = torch.as_tensor(mask0, dtype=torch.float32)
        m = self._alternate(m, mats, first_iters if m is None else inner)
        lam = 1e-3
        hist = []
        D2 = float((self.D.double() ** 2).sum())
        c = self.cost(m, mats)
        hist.append(c)
        for it in range(outer):
            mats, lam, c_geo, step, m = self.geometry_step(m, mats, lam)
            m = self._alternate(m, mats, inner)
            c_new = self.cost(m, mats)
            self.log(f"  {self.kind} fit {it}: rel residual {math.sqrt(c_new / D2):.4%}, "
                     f"view shift {tuple(round(x, 3) for x in self.geometry.view_shift)}, step {np.abs(step).max():.3g}")
            hist.append(c_new)
            if c - c_new < 1e-4 * c and np.abs(step).max() < 2e-3:
                c = c_new
                break
            c = c_new
        for _ in range(polish):
            m = self._alternate(m, mats, inner)
            c = self.cost(m, mats)
            hist.append(c)
        self.mats = mats
        self.m = m
        return ParametricModel(kind=self.kind, geometry=self.geometry, mask=m.numpy(),
                               response=self.r.numpy().reshape(self.shape), residual_rms=math.sqrt(c / D2),
                               registration=registration or {},
                               history=list(history0 or []) + [math.sqrt(h / D2) for h in hist],
                               gains=self.k.numpy().copy() if self.fit_gains else None)

    def std(self) -> np.ndarray:
        """Per-element standard deviation of the fitted ψ, from the residual and the normal equations' diagonal."""
        res = self.D - self.op.forward(self.m, self.mats, self._scale())
        s2 = float((res.double() ** 2).mean())
        var_m = s2 / self._var_diag
        sq = _Op.squared(self.mats)
        var = self.op.render_full(var_m, sq, (self.r ** 2).numpy().reshape(self.shape), self.cfa ** 2)
        return np.sqrt(var)


def render(model: ParametricModel, views, cfa: np.ndarray) -> np.ndarray:
    """ψ ``[N, U, V, H, W, 3]`` of a fitted model, rendered by :func:`optics.modulation.separable`."""
    psi = om.separable(torch.as_tensor(model.mask, dtype=torch.float32), tuple(views),
                       torch.as_tensor(cfa, dtype=torch.float32), model.geometry,
                       interpolated=(model.kind == "interpolated"))
    return (psi * torch.as_tensor(model.response, dtype=torch.float32)[..., None]).numpy()


def initial_geometry(psi: np.ndarray, good: np.ndarray, cfa_tile: np.ndarray | None, pitch=(1.0, 1.0)):
    reg = register_views(psi, cfa_tile, good)
    gamma, offs, used = fit_linear_geometry(reg)
    # view u sees the mask at ξ = origin + x + γ·u + o_n: its image is the texture moved by −(γ·u + o_n)
    gamma, offs = -gamma, -offs
    geom = om.MaskGeometry(view_shift=(float(gamma[0]), float(gamma[1])), pitch=tuple(pitch),
                           offsets=[(float(o[0]), float(o[1])) for o in offs])
    info = {"view_shift": gamma.round(4).tolist(), "offsets": offs.round(4).tolist(),
            "pairs_registered": used, "pairs_total": int(reg["ncc_u"].size + reg["ncc_v"].size),
            "shifts": np.round(reg["shifts"], 4).tolist(), "neighbour_ncc_min": float(min(reg["ncc_u"].min(initial=1),
                                                                                        reg["ncc_v"].min(initial=1)))}
    return geom, info


def registration_input(psi: np.ndarray, cfa: np.ndarray, good: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """What :func:`register_views` registers: ``(tile, psi)``.

    A one-hot CFA (Bayer) is registered per sub-lattice (``tile`` its 2×2 tile, ψ as is), a uniform one
    (mono) directly. Any other CFA ``[H, W, 3]`` (a learned periodic tile of transmittances) puts a
    fixed pattern on the sensor that, with the sensor's PRNU and defects, holds phase correlation at
    zero shift (measured: every view shift ≈ 0 on an interpolated bench). The pattern stays put while
    the mask texture moves from view to view and shot to shot, so each pixel's Σ_λ ψ is divided by its
    geometric mean over every shot and view (``tile`` None, the result in the first colour)."""
    onehot = bool(((cfa == 0) | (cfa == 1)).all() and (cfa.sum(-1) == 1).all())
    if onehot:
        return cfa[:2, :2], psi
    if (cfa == cfa.flat[0]).all():
        return None, psi
    T = psi.sum(-1, dtype=np.float64)                                    # [N, U, V, H, W]
    eps = 1e-3 * float(np.median(T[..., good])) if good.any() else 1e-12
    fixed = np.exp(np.log(np.maximum(T, eps)).mean((0, 1, 2)))           # [H, W]
    out = np.where(good, T / fixed, 0.0).astype(psi.dtype)
    return None, np.stack([out, np.zeros_like(out), np.zeros_like(out)], -1)


def crop_box(shape: tuple[int, int], size: tuple[int, int] = (96, 128)) -> tuple[slice, slice]:
    """The central region (even start, so the CFA phase is kept) where geometry and gains are fitted.

    The geometry (γ, o_n) and the LED gains are global: a crop of a few 10⁴ pixels pins them far
    below the noise of ψ, at a fraction of the cost of the full sensor."""
    out = []
    for n, c in zip(shape, size):
        c = min(n, c)
        a = ((n - c) // 2) & ~1
        out.append(slice(a, a + c))
    return tuple(out)  # type: ignore[return-value]


def _rounded(xs) -> tuple[float, ...]:
    """Mask-pixel values to 3 decimals for the log (and −0.0 as 0.0)."""
    return tuple(round(float(x), 3) + 0.0 for x in xs)


def fit(psi: np.ndarray, good: np.ndarray, cfa: np.ndarray, kinds=("pinhole", "interpolated"),
        init: om.MaskGeometry | None = None, reg_info: dict | None = None, outer: int = 6,
        log=None, warm: ParametricModel | None = None, fit_gains: bool = False,
        polish: int = 2, screen: int = 1) -> tuple[ParametricModel, dict[str, float], ParametricFitter]:
    """Fit every kind in ``kinds`` (geometry by registration + LM, mask, response, optionally the LED
    gains); the best one by residual wins. With several kinds each is first fitted with ``screen`` geometry
    steps, and the winner goes on to ``outer`` steps in all. ``screen`` 0 (mask, response and gains at the
    registered geometry) saves about 1 s on a 96×128 crop and picks the same kind on the Bayer sim benches,
    but through a learned CFA, whose registration is biased, it kept pinhole on interpolated optics (48×64
    bench: residual 2.63 % against 2.84 %, where one step each gives interpolated 2.48 % against 2.67 %)."""
    log = log or (lambda *a: None)
    tile, psi_reg = registration_input(psi, cfa, good)
    if init is None and warm is None:
        init, reg_info = initial_geometry(psi_reg, good, tile)
        log(f"  registration: view shift {_rounded(init.view_shift)}, offsets {[_rounded(o) for o in init.offsets]}")
        if not np.isfinite(np.array([init.view_shift, *init.offsets], dtype=float)).all():
            U, V, H, W = psi.shape[1:5]
            raise CalibrationError(
                f"the point-source views of this {H}x{W}-pixel, {U}x{V}-view session could not be registered "
                f"to one another (no overlap left to correlate); capture a larger sensor window "
                f"(at least 64x64 pixels)")
    best, scores, best_f = None, {}, None
    # with several kinds, a short fit of each (``screen`` geometry steps; 0: at the registered geometry) picks the
    # kind, and the winner goes on
    screen = outer if len(kinds) == 1 else min(screen, outer)
    for kind in kinds:
        f = ParametricFitter(psi, good, cfa, kind=kind, log=log, fit_gains=fit_gains)
        if warm is not None and warm.kind == kind:
            g = om.MaskGeometry(view_shift=warm.geometry.view_shift, pitch=warm.geometry.pitch,
                                offsets=warm.geometry.offsets)
            mdl = f.fit(g, outer=screen, registration=reg_info or warm.registration,
                        response0=warm.response if warm.response.shape == f.shape else None,
                        polish=polish if screen == outer else 0)
        else:
            mdl = f.fit(init, outer=screen, registration=reg_info, polish=polish if screen == outer else 0)
        scores[kind] = mdl.residual_rms
        if best is None or mdl.residual_rms < best.residual_rms:
            best, best_f = mdl, f
    if screen < outer:
        f = ParametricFitter(psi, good, cfa, kind=best.kind, log=log, fit_gains=fit_gains)
        g = om.MaskGeometry(view_shift=best.geometry.view_shift, pitch=best.geometry.pitch,
                            offsets=best.geometry.offsets)
        best = f.fit(g, outer=outer - screen, registration=best.registration, mask0=best.mask,
                     response0=best.response, gains0=best.gains, polish=polish, history0=best.history)
        best_f = f
        scores[best.kind] = best.residual_rms
    return best, scores, best_f


def fit_full(psi: np.ndarray, good: np.ndarray, cfa: np.ndarray, crop_model: ParametricModel,
             response0: np.ndarray | None = None, rounds: int = 3, log=None) -> tuple[ParametricModel, ParametricFitter]:
    """Mask and response over the whole sensor at the geometry fitted on the crop (gains already applied:
    ``psi`` is absolute). ``rounds`` mask / response alternations (CG 24, then 12 iterations)."""
    f = ParametricFitter(psi, good, cfa, kind=crop_model.kind, log=log)
    g = om.MaskGeometry(view_shift=crop_model.geometry.view_shift, pitch=crop_model.geometry.pitch,
                        offsets=crop_model.geometry.offsets)
    mdl = f.fit(g, outer=0, registration=crop_model.registration, response0=response0, first_iters=24,
                inner=12, polish=max(0, rounds - 1))
    return mdl, f
