"""Calibration end to end: session → :class:`lfio.calibration.Calibration` (+ a summary for the report)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lfio.calibration import Calibration, CalibrationError
from lfio.session import Session

from calibrate import checks, darkflat, gains as gains_mod, parametric, pointsource, response, select
from calibrate.frames import CalibrationSession, mask_pitch_um

MODELS = ("per-pixel", "parametric", "auto")
GAIN_MODEL_MAX_RESIDUAL = 0.3     # above this crop-fit residual the LED gains fall back to the flat-only solve


@dataclass
class Summary:
    model: str
    selection: dict | None
    gains: gains_mod.LedGains
    repeatability: dict
    timings: dict
    warnings: list[str] = field(default_factory=list)
    psi_pp: np.ndarray | None = None          # per-pixel estimate (for the report's residual maps)
    par: parametric.ParametricModel | None = None
    flat_measured: np.ndarray | None = None
    dead: np.ndarray | None = None
    hot: np.ndarray | None = None


def _sel(cfa: np.ndarray, good: np.ndarray) -> tuple[np.ndarray, ...]:
    return np.nonzero((cfa > 0) & good[..., None])


def calibrate(path, model: str = "auto", log=print, kinds: tuple[str, ...] | None = None) -> tuple[Calibration, Summary]:
    if model not in MODELS:
        raise CalibrationError(f"unknown model {model!r}; expected one of {', '.join(MODELS)}")
    from optics.cfa import make

    t0 = time.time()
    tm = {}
    session = Session.open(path)
    cs = CalibrationSession(session)
    H, W = cs.shape
    N, (U, V) = cs.n_shots, cs.views
    log(f"calibration session {cs.root}: N = {N} stage positions, {U}x{V} views, {H}x{W} sensor, "
        f"{cs.repeats} repeat(s), CFA {cs.cfa}")
    cfa = make(cs.cfa, (H, W)).numpy()
    dark = darkflat.master_dark(cs)
    hot = darkflat.hot_pixels(dark)
    hot = np.zeros((H, W), bool) if hot is None else hot
    ff = darkflat.flat_field(cs, dark, hot)
    bad = hot | ff.dead | ff.saturated
    tm["dark_flat_s"] = time.time() - t0
    pd = pointsource.load_points(cs, dark, bad)
    bad |= pd.saturated
    good = ~bad
    tm["points_s"] = time.time() - t0 - sum(tm.values())
    warnings: list[str] = []
    if pd.dropped:
        warnings.append(f"{len(pd.dropped)} point frame(s) rejected as outliers: {', '.join(pd.dropped[:3])}"
                        + (" …" if len(pd.dropped) > 3 else ""))
    # An ideal CFA records nothing of the other colours: zero those entries (their measurement is noise).
    onehot = bool(((cfa == 0) | (cfa == 1)).all() and (cfa.sum(-1) == 1).all())
    P, Pvar = pd.mean, pd.var
    if onehot:
        off = (cfa == 0)
        cross = float(np.abs(P[..., off[..., 0] & good, 0]).mean() / max(P[..., cfa[..., 0] > 0, 0].mean(), 1e-30)) \
            if 0 in cs.colours else 0.0
        if cross > 0.05:
            warnings.append(f"the CFA lets {cross:.1%} of red through on other pixels: crosstalk kept in psi")
        else:
            P = P * cfa
            Pvar = Pvar * cfa
            if pd.split is not None:
                pd.split = (pd.split[0] * cfa, pd.split[1] * cfa)
    kinds = kinds or ("pinhole", "interpolated")
    if model == "auto" and pd.split is None:
        raise CalibrationError(f"{cs.root}: --model auto needs at least 2 repeats of every point frame to "
                               f"hold some out (this session has 1); choose --model per-pixel or parametric")
    # 1. Geometry, mask and the *relative* LED gains on a central crop, from the point frames alone: every
    #    view sees the same mask, so the gains are what makes the views consistent (the flat field alone
    #    cannot separate neighbouring views whose ψ are nearly collinear, as with interpolated optics).
    #    With auto, the crop is fitted on the even repeats (A) and scored on the odd ones (B).
    box = parametric.crop_box((H, W))
    crop = lambda a: np.ascontiguousarray(a[..., box[0], box[1], :])
    fit_src = pd.split[0] if model == "auto" else P
    par_c, scores, fit_c = parametric.fit(crop(fit_src), good[box], cfa[box], kinds=kinds, fit_gains=True,
                                          log=log, outer=4)
    tm["crop_fit_s"] = time.time() - t0 - sum(tm.values())
    g_flat = None
    if par_c.residual_rms < GAIN_MODEL_MAX_RESIDUAL:
        k = par_c.gains.astype(np.float64)
        n_ent = max(1, int(good[box].sum()) * N // max(1, len(cs.colours)))
        k_std = k * par_c.residual_rms / np.sqrt(n_ent)
        g, scale = gains_mod.scale_gains(P, k, k_std, ff.per_shot, good, cs.colours)
    else:
        warnings.append(f"the parametric model fits the point frames poorly ({par_c.residual_rms:.1%} residual): "
                        f"LED gains from the flat field alone (ill-conditioned for smooth optics)")
        g = gains_mod.solve_gains(P, Pvar, ff.per_shot, good, cs.colours)
        scale = None
    ginv = np.nan_to_num(1.0 / g.gain)[None, :, :, None, None, :]          # [1, U, V, 1, 1, 3]
    psi_pp = (P * ginv).astype(np.float32)
    var_pp = (Pvar * ginv ** 2 + (psi_pp * np.nan_to_num(g.std / g.gain)[None, :, :, None, None, :]) ** 2)
    tm["gains_s"] = time.time() - t0 - sum(tm.values())
    log(f"  LED gains ({g.method}): {np.nanmin(g.gain):.3f}..{np.nanmax(g.gain):.3f} "
        f"(flat residual {g.residual_rms:.3%})")
    rep = checks.repeatability(cs, pd)
    warnings += rep["messages"]
    sel = _sel(cfa, good)
    selection = None
    par = None
    fitter = None
    if model == "auto":
        sel_c = _sel(cfa[box], good[box])
        psi_A = crop(pd.split[0]) * ginv
        psi_B = crop(pd.split[1]) * ginv
        nB = pd.repeats // 2
        var_B = pd.noise.var(crop(pd.split[1])) / nB * ginv ** 2 * (cfa[box] if onehot else 1)
        pred = parametric.render(par_c, cs.views, cfa[box])
        pred = pred * np.nan_to_num(par_c.gains / g.gain, nan=0.0)[None, :, :, None, None, :]
        selection = select.held_out(psi_A, psi_B, pred, var_B, sel_c)
        selection["parametric_kind"] = par_c.kind
        selection["kind_fit_residuals"] = scores
        selection["region"] = [[box[0].start, box[0].stop], [box[1].start, box[1].stop]]
        del pred, psi_A, psi_B, var_B
        model_used = selection["choice"]
        log(f"  held-out residual: per-pixel {selection['per_pixel']:.3%}, parametric ({par_c.kind}) "
            f"{selection['parametric']:.3%}, noise floor {selection['noise_floor_B']:.3%} -> {model_used}")
        tm["select_s"] = time.time() - t0 - sum(tm.values())
    else:
        model_used = model
    if model_used == "parametric":
        # 2. Mask and response over the whole sensor at the crop's geometry (gains applied: ψ absolute).
        resp0 = response.from_flat(ff.per_shot, good, cfa)
        par, fitter = parametric.fit_full(psi_pp, good, cfa, par_c, response0=resp0, log=log)
        par.gains = g.gain
        tm["parametric_s"] = time.time() - t0 - sum(tm.values())
        psi = parametric.render(par, cs.views, cfa)
        psi_std = fitter.std()
        flat_resp = np.where(good, par.response, np.where(ff.dead, 0.0, par.response)).astype(np.float32)
    else:
        psi = psi_pp
        psi_std = np.sqrt(var_pp).astype(np.float32)
        flat_resp = response.from_flat(ff.per_shot, good, cfa)
        flat_resp = np.where(ff.dead, 0.0, flat_resp).astype(np.float32)
        par = par_c
    tm["render_s"] = time.time() - t0 - sum(tm.values())
    # consistency with the flat field: Σψ must reproduce it
    pred_flat = psi.sum(axis=(1, 2, 5))
    fres = float(np.sqrt(((pred_flat - ff.per_shot)[:, good] ** 2).mean() / (ff.per_shot[:, good] ** 2).mean()))
    pitch = mask_pitch_um(session)
    positions = []
    for n, p in enumerate(cs.shot_positions()):
        e = {"shot": n, "um": None if p is None else list(p)}
        z = (session.manifest.get("stage_to_mask") or {}).get("zero_um")
        if p is not None and pitch and z is not None:
            e["mask_px"] = [(a - b) / pitch for a, b in zip(p, z)]
        positions.append(e)
    model_meta = {"kind": model_used, "requested": model}
    if model_used == "parametric":
        model_meta.update(par.to_json())
        model_meta["ccm"] = par.kind
    elif par is not None:
        model_meta["parametric_fit"] = par.to_json()
    meta = {
        "model": model_meta,
        "sensor": session.manifest["sensor"], "cfa": cs.cfa, "mask_id": session.manifest.get("mask_id", ""),
        "stage_positions": positions, "stage_to_mask": session.manifest.get("stage_to_mask"),
        "exposure": 1.0, "gain": 1.0,
        "units": "psi per second of exposure at camera gain 1 (normalised DN: (DN - dark)/(white - black))",
        "views": [U, V],
        "residuals": {"flat_field_rms": fres, "led_gain_solve_rms": g.residual_rms,
                      "held_out": selection,
                      "parametric_fit_rms": None if par is None else par.residual_rms},
        "led_gains": g.to_json(), "noise_model": {**pd.noise.to_json(), "exposure_s": float(cs.points[0].exposure) * float(cs.points[0].gain or 1.0),
                        "units": "var(P) = read_var + shot_slope * P for one point frame at exposure_s (P per s)"},
        "repeats": pd.repeats,
        "outliers": {"rejected_sample_fraction": pd.rejected_fraction, "dropped_frames": pd.dropped},
        "bad_pixels": {"hot": int(hot.sum()), "dead": int(ff.dead.sum()), "saturated": int((ff.saturated | pd.saturated).sum())},
        "repeatability": rep, "warnings": warnings,
        "session": str(cs.root), "software": "lfcam calibrate",
    }
    dk = dark.at(1.0)
    dk = np.full((H, W), float(dk)) if np.isscalar(dk) else dk
    cal = Calibration(psi=psi.astype(np.float32), dark=dk.astype(np.float32), flat=flat_resp,
                      bad_pixels=bad, meta=meta, psi_std=psi_std.astype(np.float32))
    tm["total_s"] = time.time() - t0
    meta["timings"] = {k: round(v, 3) for k, v in tm.items()}
    summary = Summary(model=model_used, selection=selection, gains=g, repeatability=rep, timings=tm,
                      warnings=warnings, psi_pp=psi_pp, par=par, flat_measured=ff.per_shot, dead=ff.dead, hot=hot)
    return cal, summary
