"""``auto`` model selection by held-out residual over repeats.

The repeats of every point-source frame are split in two disjoint halves A (even repeats) and B
(odd repeats). Both models are fitted on A; each predicts B:

* per-pixel: the prediction is ψ_A itself, so its residual is the noise of A and B together;
* parametric: the prediction is the model fitted to A, so its residual is the noise of B plus the
  model's own error (small when the optics follow the model, large with per-pixel defects).

Residual = RMS(ψ_B − prediction) / RMS(ψ_B) over the recorded colours of good pixels. The model with
the smaller held-out residual wins. The noise floor (RMS of B's own noise, from the noise model)
is reported too, so that ``sqrt(residual² − floor²)`` reads as each model's error.
"""
from __future__ import annotations

import numpy as np


def rel_rms(a: np.ndarray, b: np.ndarray, sel: np.ndarray) -> float:
    d = (a - b)[..., sel[0], sel[1], sel[2]]
    ref = b[..., sel[0], sel[1], sel[2]]
    return float(np.sqrt((d.astype(np.float64) ** 2).mean() / (ref.astype(np.float64) ** 2).mean()))


def held_out(psi_A: np.ndarray, psi_B: np.ndarray, pred_par: np.ndarray, var_B: np.ndarray,
             sel: np.ndarray) -> dict:
    ref2 = float((psi_B[..., sel[0], sel[1], sel[2]].astype(np.float64) ** 2).mean())
    floor = float(np.sqrt(var_B[..., sel[0], sel[1], sel[2]].astype(np.float64).mean() / ref2))
    r_pp = rel_rms(psi_A, psi_B, sel)
    r_par = rel_rms(pred_par, psi_B, sel)
    choice = "parametric" if r_par < r_pp else "per-pixel"
    return {"per_pixel": r_pp, "parametric": r_par, "noise_floor_B": floor, "choice": choice,
            "per_pixel_error_est": float(np.sqrt(max(r_pp ** 2 - floor ** 2, 0))),
            "parametric_error_est": float(np.sqrt(max(r_par ** 2 - floor ** 2, 0)))}
