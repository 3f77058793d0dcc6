"""Benchmark: one HQS data step on a 376×541 light field with 5×5 views, N = 1, 2, 3.

    .venv/bin/python benchmarks/data_step.py [--threads 2] [--repeats 5]

Compares the closed form (Eq. 31 via Eq. 33, blocked, N ≤ 3 closed-form inverses) with
* a dense per-pixel 75×75 solve (torch.linalg.solve, batched; timed on a subset of pixels
  and scaled to the whole sensor, since all pixels at once would need 4.6 GB), and
* conjugate gradient with 50 iterations on (ΨᵀΨ + μI) L = ΨᵀI + μV (matrix-free, the generic
  approach of inverse-problem libraries).
Reports the error of each against a float64 dense solve (on the subset of pixels), and how
close the closed form comes to the memory floor: bytes it must move (ψ, V, I, G read once,
L written once) divided by the copy bandwidth measured in the same run.
"""
from __future__ import annotations

import argparse
import time

import torch

from optics import cfa, modulation
from optics.layout import psi_to_channels
from optics.sensing import MU_MIN, SensingOperator

H, W, VIEWS = 376, 541, (5, 5)


def best_time(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def copy_bandwidth(repeats):
    a = torch.rand(64 * 2 ** 20 // 4 * 4)   # 256 MB
    b = torch.empty_like(a)
    t = best_time(lambda: b.copy_(a), repeats)
    return 2 * a.numel() * 4 / t


def cg(op, V, I, mu, iters=50):
    rhs = op.A_adjoint(I) + mu * V
    x = V.clone()
    r = rhs - (op.A_adjoint(op.A(x)) + mu * x)
    p = r.clone()
    rs = (r * r).sum()
    for _ in range(iters):
        Ap = op.A_adjoint(op.A(p)) + mu * p
        alpha = rs / (p * Ap).sum()
        x = x + alpha * p
        r = r - alpha * Ap
        rs_new = (r * r).sum()
        p = r + (rs_new / rs) * p
        rs = rs_new
    return x


def dense(psi_px, V_px, I_px, mu):
    """psi_px [P, N, C], V_px [P, C], I_px [P, N] → L [P, C] by a 75×75 solve per pixel."""
    A = psi_px
    M = A.transpose(1, 2) @ A + mu * torch.eye(A.shape[2], dtype=A.dtype)
    rhs = (A.transpose(1, 2) @ I_px[..., None])[..., 0] + mu * V_px
    return torch.linalg.solve(M, rhs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--subset", type=int, default=4096, help="pixels for the dense solve and the error check")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    bw = copy_bandwidth(a.repeats)
    print(f"threads {a.threads}; copy bandwidth {bw / 1e9:.1f} GB/s; sensor {W}x{H}, {VIEWS[0]}x{VIEWS[1]} views, μ = {MU_MIN}")
    print(f"{'N':>2} {'closed form':>12} {'floor':>8} {'floor/cf':>9} {'Eq.34 err':>10} {'cf err':>9}"
          f" {'dense (scaled)':>15} {'dense/cf':>9} {'CG-50':>8} {'CG/cf':>7} {'CG err':>9}")
    mu = MU_MIN
    for N in (1, 2, 3):
        g = torch.Generator().manual_seed(N)
        psi = psi_to_channels(modulation.independent(N, VIEWS, cfa.bayer((H, W)), g))[None]
        V = torch.rand(1, 75, H, W, generator=g)
        I = torch.rand(1, N, H, W, generator=g) * 10
        op = SensingOperator(psi)
        op.gram()
        with torch.no_grad():
            t_cf = best_time(lambda: op.data_step(V, I, mu), a.repeats)
            L = op.data_step(V, I, mu)
            L34 = op.data_step_eq34(V, I, mu)
            t_cg = best_time(lambda: cg(op, V, I, mu), 1)
            Lcg = cg(op, V, I, mu)
        bytes_moved = 4 * (psi.numel() + V.numel() + I.numel() + op.gram().numel() + L.numel())
        t_floor = bytes_moved / bw
        # dense on a subset of pixels, in float64 for the reference and float32 for the timing
        idx = torch.randperm(H * W, generator=g)[:a.subset]
        P = psi.reshape(N, 75, -1)[:, :, idx].permute(2, 0, 1)
        Vp = V.reshape(75, -1)[:, idx].T
        Ip = I.reshape(N, -1)[:, idx].T
        t_dense = best_time(lambda: dense(P, Vp, Ip, mu), 1) * (H * W) / a.subset
        ref = dense(P.double(), Vp.double(), Ip.double(), mu)

        def err(X):
            Xp = X.reshape(75, -1)[:, idx].T.double()
            return float((Xp - ref).norm() / ref.norm())

        print(f"{N:>2} {t_cf * 1e3:>9.1f} ms {t_floor * 1e3:>5.1f} ms {t_floor / t_cf:>9.2f} {err(L34):>10.1e} "
              f"{err(L):>9.1e} {t_dense:>12.1f} s {t_dense / t_cf:>9.0f} {t_cg:>6.2f} s {t_cg / t_cf:>7.0f} {err(Lcg):>9.1e}",
              flush=True)


if __name__ == "__main__":
    main()
