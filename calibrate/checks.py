"""Stage repeatability and mask-moved checks.

* :func:`repeatability` (calibration session): the read-back stage positions of the frames of each
  stage position n must agree (spread in µm and mask pixels), and the images of the repeats must
  not have moved (every repeat's sum over views and colours is registered against the mean;
  :func:`calibrate.register.register_mosaic`). Beyond ``tol_px`` the stage is flagged.
* :func:`check_session` (``lfcam calibrate --check CAL SESSION``, a shots session):
  the session must match the calibration (N, sensor, CFA) and be taken at the stage positions the
  calibration was made at (else :class:`lfio.calibration.CalibrationError`); then the mask texture
  in its frames is compared with what CAL predicts. A flat frame is predicted as ``t·g·Σψ``; a
  scene shot is divided by the predicted flat, and the ratio (the scene, as a Lambertian scene would
  be seen) must be free of mask texture: the ratio's high-frequency roughness is evaluated with
  the predicted texture shifted by trial offsets; a clear minimum away from zero means the mask
  moved.
"""
from __future__ import annotations

import numpy as np

from calibrate.frames import mask_pitch_um, stage_position
from lfio.calibration import Calibration, CalibrationError, check_matches
from lfio.session import Session


def _best_trial_shift(score, score0: float, search: float, step: float):
    """Minimise ``score((dy, dx))`` over a grid of trial mask shifts in [−search, search] (px);
    ``score0`` is the score of no shift. Returns (best shift [2], its score)."""
    best = (score0, np.zeros(2))
    grid = np.arange(-search, search + 1e-9, step)
    for dy in grid:
        for dx in grid:
            if dy == 0 and dx == 0:
                continue
            v = score((dy, dx))
            if v < best[0]:
                best = (v, np.array([dy, dx]))
    return best[1], best[0]

def _um_to_px(session: Session, cal: Calibration | None = None) -> float | None:
    p = mask_pitch_um(session)
    if p is None and cal is not None:
        p = (cal.meta.get("stage_to_mask") or {}).get("mask_pitch_um")
    return float(p) if p else None


def repeatability(cs, pd, tol_px: float = 0.1) -> dict:
    pitch = _um_to_px(cs.session)
    out = {"tolerance_px": tol_px, "per_shot": [], "flagged": False, "messages": []}
    from calibrate.register import register_mosaic
    from optics.cfa import tile as cfa_tile

    tile = cfa_tile(cs.cfa).numpy()
    # sub-lattices for a one-hot CFA (Bayer); any other is registered directly
    tile = tile if ((tile == 0) | (tile == 1)).all() and (tile.sum(-1) == 1).all() and (tile < 1).any() else None
    for n in range(cs.n_shots):
        recs = [r for k, rs in cs.groups.items() if k[0] == n for r in rs] + cs.flat_by_shot.get(n, [])
        ps = np.array([p for p in (stage_position(r) for r in recs) if p is not None])
        spread_um = float(np.abs(ps - np.median(ps, 0)).max()) if len(ps) else 0.0
        entry = {"shot": n, "readback_spread_um": round(spread_um, 4)}
        if pitch:
            entry["readback_spread_px"] = round(spread_um / pitch, 4)
        img_shift = 0.0
        if pd.repeat_sums is not None and pd.repeat_sums.shape[1] > 1:
            mean = pd.repeat_sums[n].mean(0)
            for r in range(pd.repeat_sums.shape[1]):
                s, _ = register_mosaic(mean, pd.repeat_sums[n, r], tile)
                img_shift = max(img_shift, float(np.abs(s).max()))
            entry["image_shift_px"] = round(img_shift, 4)
        worst = max(img_shift, entry.get("readback_spread_px", 0.0))
        if worst > tol_px:
            out["flagged"] = True
            out["messages"].append(f"stage position {n}: the mask did not return to the same place between frames "
                                   f"(up to {worst:.3f} mask px > {tol_px} px): the stage is not repeatable")
        out["per_shot"].append(entry)
    return out


def _hf(img: np.ndarray, good: np.ndarray, period: int) -> float:
    from scipy.ndimage import gaussian_filter

    tot, cnt = 0.0, 0
    for py in range(period):
        for px in range(period):
            sub = img[py::period, px::period]
            g = good[py::period, px::period]
            lo = gaussian_filter(np.where(g, sub, np.median(sub[g])), 2.0)
            d = (sub - lo)[g]
            tot += float((d ** 2).sum())
            cnt += d.size
    return tot / max(cnt, 1)


def _shift_mosaic(img: np.ndarray, s, period: int) -> np.ndarray:
    from scipy.ndimage import shift as nd_shift

    out = np.empty_like(img)
    for py in range(period):
        for px in range(period):
            out[py::period, px::period] = nd_shift(img[py::period, px::period], np.asarray(s) / period,
                                                   order=3, mode="nearest")
    return out


def texture_offset(I: np.ndarray, F: np.ndarray, good: np.ndarray, period: int,
                   search: float = 2.0, step: float = 0.5) -> tuple[np.ndarray, float, float]:
    """The shift of the mask texture in ``I`` relative to the predicted flat ``F`` (sensor px).

    Returns (shift, roughness at zero, roughness at the shift) of ``I / F(shifted)``.
    """
    g = good & (F > 0.05 * np.median(F[good]))
    def score(shift):
        Fs = F if shift is None else _shift_mosaic(F, shift, period)
        return _hf(np.where(g, I / np.where(g, Fs, 1), 0), g, period)

    r0 = score(None)
    shift, r = _best_trial_shift(score, r0, search, step)
    return shift, r0, r


def _dark_corrected_shots(session: Session):
    """Shots ``[N, H, W]`` per unit exposure and gain, dark-corrected with the declipped darks of the session
    (:mod:`calibrate.darkflat`), and their exposure · gain."""
    from calibrate.darkflat import DarkModel, _find_clip

    s = session.sensor
    recs = session.by_role("shot")
    idx = sorted({r.shot for r in recs})
    darks = session.by_role("dark")
    dm = DarkModel(black=float(s.black_level))
    if darks:
        raw = np.stack([session.read_frame(r) for r in darks]).astype(np.float64)
        _find_clip(dm, raw)
        dark = dm.declip(raw).mean(0)
    else:
        dark = float(s.black_level)
    out, te = [], []
    for n in idx:
        rs = [r for r in recs if r.shot == n]
        t = float(rs[0].exposure) * float(rs[0].gain or 1.0)
        f = np.mean([dm.declip(session.read_frame(r).astype(np.float64)) for r in rs], axis=0)
        out.append((f - dark) / (s.white_level - s.black_level) / t)
        te.append((t, len(rs)))
    return np.stack(out), te


def consistency_offset(I: np.ndarray, F: np.ndarray, var: np.ndarray, good: np.ndarray, period: int,
                       search: float = 2.0, step: float = 0.5) -> tuple[np.ndarray, float, float, int]:
    """The mask shift that makes N ≥ 2 shots of one scene most consistent with the predicted flats.

    A shot is ``I_n = Σ ψ_n·L``; for the (mostly Lambertian) scene, ``I_n / F_n ≈ L(x)`` on each colour's
    sub-lattice, the *same* for every stage position n, whatever the scene's texture: the scene cancels
    between shots and only the mask's texture in ``F_n`` remains. The statistic is the noise-weighted spread
    over n of ``log I_n − log F_n(δ)`` (weights ``I²/var(I)``, the photon-transfer noise of the calibration),
    i.e. a χ² over the pixels, for trial shifts δ of all predicted flats together. This works with the
    smooth textures of interpolated optics too, where a single shot's ratio carries too little texture.
    Returns (δ*, χ²/dof at 0, χ²/dof at δ*, dof)."""
    N, H, W = I.shape
    b = int(np.ceil(search)) + 3
    inner = np.zeros((H, W), bool)
    inner[b:H - b, b:W - b] = True
    ok = good & inner & (I > 0).all(0) & (F > 0.05 * np.median(F[:, good])).all(0)
    w = np.where(ok[None], I ** 2 / np.maximum(var, 1e-30), 0.0)
    logI = np.log(np.where(ok[None], I, 1.0))

    def chi2(Fs):
        y = logI - np.log(np.where(ok[None], np.maximum(Fs, 1e-12), 1.0))
        ybar = (w * y).sum(0) / np.maximum(w.sum(0), 1e-30)
        return float((w * (y - ybar) ** 2).sum())

    dof = int(ok.sum()) * (N - 1)
    c0 = chi2(F)
    shift, c = _best_trial_shift(
        lambda sh: chi2(np.stack([_shift_mosaic(F[n], sh, period) for n in range(N)])), c0, search, step)
    return shift, c0 / max(dof, 1), c / max(dof, 1), dof


def check_session(cal: Calibration, session: Session, cal_path: str = "calibration",
                  pos_tol_px: float = 0.5, moved_tol_px: float = 0.25) -> dict:
    """Compare a shots session with a calibration; raises on a mismatch, returns the report."""
    s = session.sensor
    shots, recs = session.shots()
    N = shots.shape[0]
    check_matches(cal, N, tuple(s.shape), s.cfa, where=str(cal_path))
    pitch = _um_to_px(session, cal)
    report = {"positions": [], "mask_moved": False, "messages": [], "texture": []}
    cal_pos = cal.meta.get("stage_positions") or []
    for n, r in enumerate(recs):
        p = stage_position(r)
        if p is None or n >= len(cal_pos) or not cal_pos[n] or cal_pos[n].get("um") is None:
            continue
        c = np.array(cal_pos[n]["um"], float)
        d_um = float(np.abs(np.array(p) - c).max())
        d_px = d_um / pitch if pitch else None
        report["positions"].append({"shot": n, "session_um": list(p), "calibration_um": c.tolist(),
                                    "diff_um": d_um, "diff_px": d_px})
        too_far = (d_px is not None and d_px > pos_tol_px) or (d_px is None and d_um > 2.0)
        if too_far:
            diff = f"{d_px:.2f} mask px" if d_px is not None else f"{d_um:.2f} µm"
            raise CalibrationError(
                f"{session.root}/{r.file}: shot {n} was taken at stage position {[round(float(x), 3) for x in p]} µm but "
                f"{cal_path} was calibrated at {[round(float(x), 3) for x in c]} µm ({diff} apart): recalibrate at "
                f"the shots' positions")
        if d_px is not None and d_px > 0.05:
            report["messages"].append(f"shot {n}: the stage came back {d_px:.3f} mask px away from the calibrated "
                                      f"position (repeatability)")
    from optics.cfa import period as cfa_period

    period = cfa_period(cal.cfa)         # 1 mono, 2 Bayer, 4 a learned tile: the texture moves, the CFA does not
    good = ~cal.bad_pixels
    scale = np.array([float(r.exposure) * float(r.gain or 1.0) for r in recs]) / cal.exposure
    F = cal.psi.sum(axis=(1, 2, 5)) * scale[:, None, None]            # predicted flat per shot [N, H, W]
    nm = cal.meta.get("noise_model") or {}
    if N >= 2 and "read_var" in nm and "shot_slope" in nm and nm.get("exposure_s"):
        # all shots together: the scene cancels between stage positions (consistency_offset)
        P, te = _dark_corrected_shots(session)
        Fp = cal.psi.sum(axis=(1, 2, 5))                                # per unit exposure, like P
        t = np.array([x[0] for x in te])[:, None, None]
        reps = np.array([x[1] for x in te])[:, None, None]
        # the calibration's photon transfer, var(P) = a + b·P for frames at the point exposure t_p, is
        # σ_r²/t_p² + P/(g·c·t_p) in these units; at the shots' exposure t it becomes a·t_p²/t² + b·P·t_p/t
        tp = float(nm["exposure_s"])
        var = (float(nm["read_var"]) * tp ** 2 / t ** 2 + float(nm["shot_slope"]) * np.clip(P, 0, None) * tp / t) / reps
        sh, c0, c1, dof = consistency_offset(P, Fp, var, good, period)
        # the shift must explain a clear part of the inconsistency: ≥ 3 % of χ² and ≥ 25 in total (a trial shift
        # of a correct calibration only ever adds misalignment, so χ² at 0 is the minimum when nothing moved)
        gain = (c0 - c1) * dof
        moved = bool(np.abs(sh).max() >= moved_tol_px and c1 < 0.97 * c0 and gain > 25)
        report["texture"].append({"method": "consistency of the N shots with the predicted flats (chi2/dof)",
                                  "shift_px": sh.tolist(), "chi2_dof": c0, "chi2_dof_at_shift": c1, "dof": dof,
                                  "moved": moved})
        if moved:
            report["mask_moved"] = True
            report["messages"].append(f"the shots are consistent with the calibration's flats only with the mask "
                                      f"shifted by {sh.tolist()} px (chi2/dof {c0:.2f} -> {c1:.2f}): the mask "
                                      f"moved since calibration")
        return report
    for n in range(N):
        sh, r0, r1 = texture_offset(shots[n], F[n], good, period)
        moved = bool(np.abs(sh).max() >= moved_tol_px and r1 < 0.9 * r0)
        report["texture"].append({"shot": n, "shift_px": sh.tolist(), "roughness": r0, "roughness_at_shift": r1,
                                  "moved": moved})
        if moved:
            report["mask_moved"] = True
            report["messages"].append(f"shot {n}: the mask texture in the frame is shifted by {sh.tolist()} px from "
                                      f"what the calibration predicts: the mask moved since calibration")
    return report
