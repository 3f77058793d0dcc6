"""The sensing operator Ψ (Eq. 5 / Eq. 32) and the HQS data steps (Eqs. 29–34).

Ψ is block-diagonal: one ``N × C`` block Ψ_x per pixel (C = U·V·3). It is stored as the
modulation field in channel-first layout ``psi [B, N, C, H, W]`` and never built densely.
Shapes: a light field is ``[B, C, H, W]``, a measurement ``[B, N, H, W]``, the per-pixel
Gram matrix G = ΨΨᵀ ``[B, N, N, H, W]``. μ may be a float or a tensor broadcastable to
``[B, 1, 1, 1]``.

Behind a colour filter array where each pixel sees one colour (Bayer, periodic k×k), two
thirds of ψ are structural zeros. Inference (no autograd) then runs the data step on a
colour-compact copy: ψ at each pixel's own colour ``[B, N, U·V, P]`` and that colour's index;
it reads a third of the memory and updates V in place. Training keeps the dense path.
A light field in channels-last layout (``V [B, C, H, W]`` stored as ``[B, H, W, C]``, the layout in
which the prior's convolutions run fastest on the CPU) is solved in that layout, on a pixel-major
copy of ψ (:meth:`SensingOperator.pixel_major`), so that it never needs converting between them.
"""
from __future__ import annotations

from typing import TypeAlias

import torch

MU_MIN = 1e-2
Mu: TypeAlias = "float | torch.Tensor"   # μ: a float, a 0-d tensor or one value per batch item


def _as_mu(mu: Mu, like: torch.Tensor) -> torch.Tensor:
    """μ (a float, a 0-d tensor or one value per batch item ``[B]``) shaped to broadcast
    against ``like`` of shape ``[B, ...]``."""
    m = torch.as_tensor(mu, dtype=like.dtype, device=like.device)
    return m.reshape(-1, *([1] * (like.dim() - 1)))


def solve_small(G: torch.Tensor, mu: Mu, r: torch.Tensor) -> torch.Tensor:
    """Solve ``(G + μI) y = r`` per pixel for a symmetric ``G [B, N, N, H, W]``, ``r [B, N, H, W]``.

    N ≤ 3 uses closed-form inverses (adjugate / determinant); larger N falls back to
    ``torch.linalg.solve``.
    """
    N = G.shape[1]
    m = _as_mu(mu, r[:, 0])
    if N == 1:
        return r / (G[:, 0] + m)
    if N == 2:
        a = G[:, 0, 0] + m
        b = G[:, 0, 1]
        d = G[:, 1, 1] + m
        det = a * d - b * b
        y0 = (d * r[:, 0] - b * r[:, 1]) / det
        y1 = (a * r[:, 1] - b * r[:, 0]) / det
        return torch.stack((y0, y1), 1)
    if N == 3:
        a, b, c = G[:, 0, 0] + m, G[:, 0, 1], G[:, 0, 2]
        d, e = G[:, 1, 1] + m, G[:, 1, 2]
        f = G[:, 2, 2] + m
        # cofactors of the symmetric matrix [[a b c] [b d e] [c e f]]
        A = d * f - e * e
        Bc = c * e - b * f
        Cc = b * e - c * d
        D = a * f - c * c
        E = b * c - a * e
        F = a * d - b * b
        det = a * A + b * Bc + c * Cc
        r0, r1, r2 = r[:, 0], r[:, 1], r[:, 2]
        y0 = (A * r0 + Bc * r1 + Cc * r2) / det
        y1 = (Bc * r0 + D * r1 + E * r2) / det
        y2 = (Cc * r0 + E * r1 + F * r2) / det
        return torch.stack((y0, y1, y2), 1)
    eye = torch.eye(N, dtype=G.dtype, device=G.device)
    Gm = G.permute(0, 3, 4, 1, 2) + _as_mu(mu, G) * eye   # [B, H, W, N, N]
    y: torch.Tensor = torch.linalg.solve(Gm, r.permute(0, 2, 3, 1).unsqueeze(-1)).squeeze(-1)
    return y.permute(0, 3, 1, 2)


def is_pixel_major(x: torch.Tensor) -> bool:
    """True for a light field ``[B, C, H, W]`` in channels-last layout (and not also NCHW-contiguous):
    the data steps then run on it in that layout."""
    return x.dim() == 4 and not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last)


def _pairwise_dots(q: torch.Tensor, block: int) -> torch.Tensor:
    """``G[b, n, m, x] = Σ_c q[b, n, c, x] q[b, m, c, x]`` for ``q [B, N, C, P]`` → ``[B, N, N, P]``.

    In pixel blocks, one symmetric pair (n, m) at a time (a plain einsum is ~20× slower on CPU:
    it permutes q into a batched matmul of tiny matrices).
    """
    N, P = q.shape[1], q.shape[-1]
    rows = []
    for s in range(0, P, block):
        b = q[..., s:s + block]
        pair = {}
        for n in range(N):
            for m in range(n, N):
                pair[n, m] = (b[:, n] * b[:, m]).sum(1)
        rows.append(torch.stack([torch.stack([pair[min(n, m), max(n, m)] for m in range(N)], 1)
                                 for n in range(N)], 1))
    return torch.cat(rows, -1)


class SensingOperator:
    """Ψ for a batch of modulation fields ``psi [B, N, C, H, W]`` (deepinv-style physics object)."""

    def __init__(self, psi: torch.Tensor, compact: bool = True):
        """``compact=False`` keeps inference on the dense ψ too (for comparisons)."""
        if psi.dim() != 5:
            raise ValueError(f"psi must be [B, N, C, H, W], got {list(psi.shape)}")
        self.psi = psi
        self._gram: torch.Tensor | None = None
        # False: not tried yet; None: not available (or disabled)
        self._compact: tuple[torch.Tensor, torch.Tensor] | None | bool = False if compact else None
        self._pixel_major: tuple[torch.Tensor, torch.Tensor | None] | None = None

    block = 4096  # pixels per block in data_step (ψ block of N·C·4096 floats stays in cache)

    @property
    def n_shots(self) -> int:
        return self.psi.shape[1]

    def A(self, L: torch.Tensor) -> torch.Tensor:
        """Forward: ``I_n(x) = Σ_c ψ_n(x, c) L(x, c)``; ``[B, C, H, W] → [B, N, H, W]``."""
        return torch.einsum("bnchw,bchw->bnhw", self.psi, L)

    def A_adjoint(self, I: torch.Tensor) -> torch.Tensor:
        """Adjoint: ``(ΨᵀI)(x, c) = Σ_n ψ_n(x, c) I_n(x)``; ``[B, N, H, W] → [B, C, H, W]``."""
        return torch.einsum("bnchw,bnhw->bchw", self.psi, I)

    def gram(self) -> torch.Tensor:
        """Per-pixel Gram matrix G = ΨΨᵀ ``[B, N, N, H, W]`` (cached: ψ is fixed over iterations)."""
        if self._gram is None:
            B, N, C, H, W = self.psi.shape
            q = self.psi.reshape(B, N, C, H * W)
            # inference: the same products without the structural zeros (training skips the
            # compaction, which its dense data step would not use)
            compact = None if torch.is_grad_enabled() else self.colour_compact()
            if compact is not None:
                q = compact[0]
            self._gram = _pairwise_dots(q, self.block).reshape(B, N, N, H, W)
        return self._gram

    def colour_compact(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """ψ at each pixel's one colour, or None when some pixel sees several colours (mono sensor).

        Returns ``(psi_c [B, N, U·V, P], colour [B, 1, 1, P] int64)`` with P = H·W, so that
        ``psi[b, n, 3·k + colour[b, 0, 0, x], x] = psi_c[b, n, k, x]`` and ψ is zero at the other
        colours. Computed once (ψ is fixed over the iterations).
        """
        if self._compact is False:
            self._compact = None
            B, N, C, H, W = self.psi.shape
            if C % 3 == 0:
                q = self.psi.reshape(B, N, C // 3, 3, H * W)
                psi_c = torch.empty(B, N, C // 3, H * W, dtype=q.dtype, device=q.device)
                seen = torch.zeros(B, 3, H * W, dtype=torch.bool, device=q.device)   # colours each pixel sees
                for n in range(N):
                    for k in range(C // 3):
                        seen |= q[:, n, k].ne(0)
                        torch.sum(q[:, n, k], 1, out=psi_c[:, n, k])   # exact: the other two terms are 0
                if int(seen.sum(1).max()) <= 1:
                    colour = seen[:, 1].to(torch.int64) + 2 * seen[:, 2].to(torch.int64)
                    self._compact = (psi_c, colour.reshape(B, 1, 1, H * W))
        return None if isinstance(self._compact, bool) else self._compact

    def data_step(self, V: torch.Tensor, I: torch.Tensor, mu: Mu, overwrite: bool = False) -> torch.Tensor:
        """Closed-form ``argmin_L ½‖I − ΨL‖² + μ/2 ‖L − V‖²`` (Eq. 31, via Eq. 33).

        Computed as ``L = V + Ψᵀ (G + μI)⁻¹ (I − ΨV)``, algebraically equal to Eq. 34 but without
        its cancellation of large terms (Eq. 34 loses ~3 digits in float32 at μ = 1e-2).
        Pixels are processed in blocks of :attr:`block` so that each block of ψ is read from
        memory once and reused from cache for ΨV and Ψᵀy.

        ``overwrite=True`` lets inference write L into V's memory (V is not needed afterwards);
        it is ignored when autograd records.
        """
        grad = torch.is_grad_enabled() and (any(t.requires_grad for t in (self.psi, V, I))
                                            or isinstance(mu, torch.Tensor) and mu.requires_grad)
        if not grad and is_pixel_major(V):
            return self._data_step_pixel_major(V if overwrite else V.clone(), I, mu)
        if not V.is_contiguous():
            V, overwrite = V.contiguous(), True    # the blocks below are views of V's memory
        if not grad and self.colour_compact() is not None:
            return self._data_step_compact(V if overwrite else V.clone(), I, mu)
        B, N, C, H, W = self.psi.shape
        P = H * W
        psi = self.psi.reshape(B, N, C, P)
        v = V.reshape(B, C, P)
        i = I.reshape(B, N, P)
        g = self.gram().reshape(B, N, N, P)
        out = None if grad else torch.empty_like(v)
        parts = []
        for s in range(0, P, self.block):
            e = min(P, s + self.block)
            pb, vb = psi[..., s:e], v[..., s:e]
            r = i[..., s:e] - (pb * vb[:, None]).sum(2)
            y = solve_small(g[..., s:e, None], mu, r[..., None])[..., 0]       # [B, N, p]
            if out is None:
                parts.append(vb + (pb * y[:, :, None]).sum(1))
            elif N == 1:
                torch.addcmul(vb, pb[:, 0], y, out=out[..., s:e])
            else:
                torch.add(vb, (pb * y[:, :, None]).sum(1), out=out[..., s:e])
        res = torch.cat(parts, -1) if out is None else out
        return res.reshape(B, C, H, W)

    def _data_step_compact(self, V: torch.Tensor, I: torch.Tensor, mu: Mu) -> torch.Tensor:
        """The data step on the colour-compact ψ, in place on ``V [B, C, H, W]`` (no autograd).

        Per pixel block: gather V at each pixel's colour (``[B, U·V, p]``), form the residual
        ``I − ΨV``, solve the N×N system, add ``Ψᵀy`` and scatter back; the other colours of L
        equal V's, since ψ is zero there.
        """
        compact = self.colour_compact()
        assert compact is not None, "the caller checked colour_compact()"
        psi_c, colour = compact
        B, N, K, P = psi_c.shape
        H, W = V.shape[-2:]
        v = V.reshape(B, K, 3, P)
        i = I.reshape(B, N, P)
        g = self.gram().reshape(B, N, N, P)
        step = self.block
        tmp = torch.empty(B, K, min(step, P), dtype=V.dtype, device=V.device)
        r = torch.empty(B, N, min(step, P), dtype=V.dtype, device=V.device)
        for s in range(0, P, step):
            e = min(P, s + step)
            pb = psi_c[..., s:e]
            index = colour[..., s:e].expand(B, K, 1, e - s)
            vb = torch.gather(v[..., s:e], 2, index)[:, :, 0]      # [B, K, p]
            t, rb = tmp[..., :e - s], r[..., :e - s]
            for n in range(N):
                torch.sum(torch.mul(pb[:, n], vb, out=t), 1, out=rb[:, n])
            torch.sub(i[..., s:e], rb, out=rb)
            y = solve_small(g[..., s:e, None], mu, rb[..., None])[..., 0]   # [B, N, p]
            for n in range(N):
                vb.addcmul_(pb[:, n], y[:, n, None])
            v[..., s:e].scatter_(2, index, vb[:, :, None])
        return V

    def pixel_major(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """ψ with the pixel as its outer axis, for light fields in channels-last layout.

        ``(psi_c [B, P, N, U·V], colour [B, P, 1, 1] int64)`` from the colour-compact ψ, or
        ``(psi [B, P, N, C], None)`` when there is none (mono sensor). Computed once.
        """
        if self._pixel_major is None:
            compact = self.colour_compact()
            if compact is not None:
                psi_c, colour = compact
                self._pixel_major = (psi_c.permute(0, 3, 1, 2).contiguous(),
                                     colour.reshape(colour.shape[0], -1, 1, 1))
            else:
                B, N, C, H, W = self.psi.shape
                self._pixel_major = (self.psi.reshape(B, N, C, H * W).permute(0, 3, 1, 2).contiguous(), None)
        return self._pixel_major

    def _data_step_pixel_major(self, V: torch.Tensor, I: torch.Tensor, mu: Mu) -> torch.Tensor:
        """The data step in place on a channels-last ``V [B, C, H, W]`` (no autograd).

        The same algebra as :meth:`_data_step_compact` (or the dense step on a mono sensor), over
        pixel blocks of V's memory ``[B, P, C]``: the light field stays in the layout in which the
        prior's convolutions read and write it (:mod:`recon.engine`).
        """
        psi_p, colour = self.pixel_major()
        B, P, N, K = psi_p.shape
        v = V.permute(0, 2, 3, 1).reshape(B, P, -1)        # a view: V is channels-last contiguous
        i = I.reshape(B, N, P) if I.is_contiguous() else I.contiguous().reshape(B, N, P)
        g = self.gram().reshape(B, N, N, P)
        step = self.block
        tmp = torch.empty(B, min(step, P), K, dtype=V.dtype, device=V.device)
        r = torch.empty(B, N, min(step, P), dtype=V.dtype, device=V.device)
        for s in range(0, P, step):
            e = min(P, s + step)
            pb = psi_p[:, s:e]                               # [B, p, N, K]
            if colour is not None:
                vv = v[:, s:e].view(B, e - s, K, 3)
                index = colour[:, s:e].expand(B, e - s, K, 1)
                vb = torch.gather(vv, 3, index)[..., 0]     # [B, p, K]: V at each pixel's colour
            else:
                vb = v[:, s:e]
            t, rb = tmp[:, :e - s], r[..., :e - s]
            for n in range(N):
                torch.sum(torch.mul(pb[:, :, n], vb, out=t), -1, out=rb[:, n])
            torch.sub(i[..., s:e], rb, out=rb)
            y = solve_small(g[..., s:e, None], mu, rb[..., None])[..., 0]   # [B, N, p]
            for n in range(N):
                vb.addcmul_(pb[:, :, n], y[:, n, :, None])
            if colour is not None:
                vv.scatter_(3, index, vb[..., None])
        return V

    def project_onto_shots(self, L: torch.Tensor, I: torch.Tensor, steps: int, mu: float = 1e-4) -> torch.Tensor:
        """Alternating projections (POCS) onto ``{L : ΨL = I}`` and the box ``[0, 1]``, ``steps`` times.

        The first projection is the data step with μ → 0 (μ = 1e-4 keeps pixels whose ψ rows are
        nearly dependent well-posed); the second a clamp. For noiseless shots the result explains
        them and is a valid light field, and it is no farther from any such light field than ``L``
        (the POCS property). With noisy shots it fits the noise: leave it off there.
        ``L [B, C, H, W]``, ``I [B, N, H, W]``.
        """
        for _ in range(steps):
            L = self.data_step(L, I, mu).clamp(0, 1)
        return L

    def data_step_eq34(self, V: torch.Tensor, I: torch.Tensor, mu: Mu) -> torch.Tensor:
        """Eq. 34 as written: ``Z = ΨᵀI/μ + V``, ``L = Z − Ψᵀ(G + μI)⁻¹ΨZ`` (kept for comparison)."""
        Z = self.A_adjoint(I) / _as_mu(mu, V) + V
        return Z - self.A_adjoint(solve_small(self.gram(), mu, self.A(Z)))

    def gradient_step(self, L: torch.Tensor, V: torch.Tensor, I: torch.Tensor, mu: Mu, delta: Mu) -> torch.Tensor:
        """Single gradient step on the quadratic (Eq. 30): ``L − δ (Ψᵀ(ΨL − I) + μ(L − V))``."""
        m = _as_mu(mu, L)
        d = _as_mu(delta, L)
        grad = self.A_adjoint(self.A(L) - I) + m * (L - V)
        return L - d * grad

    def prox_l2(self, z: torch.Tensor, y: torch.Tensor, gamma: Mu) -> torch.Tensor:
        """deepinv naming: ``argmin_x ½‖Ψx − y‖² + 1/(2γ)‖x − z‖²`` = :meth:`data_step` with μ = 1/γ."""
        return self.data_step(z, y, 1.0 / torch.as_tensor(gamma))

    def quadratic(self, L: torch.Tensor, V: torch.Tensor, I: torch.Tensor, mu: Mu) -> torch.Tensor:
        """The data-step objective ``Q(L) = ½‖I − ΨL‖² + μ/2‖L − V‖²`` per batch item ``[B]``."""
        m = _as_mu(mu, L)
        r = I - self.A(L)
        return 0.5 * (r ** 2).sum((1, 2, 3)) + 0.5 * (m * (L - V) ** 2).sum((1, 2, 3))
