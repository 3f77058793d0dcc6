"""Calibration end to end: session → :class:`lfio.calibration.Calibration` (+ a summary for the report).

:func:`calibrate` runs named stages, each timed by :func:`stage` (wall seconds in ``meta["timings"]`` and in
the log, process CPU seconds in ``meta["timings_cpu"]``):

1. :func:`dark_and_flat` — master dark, hot pixels, flat field, dead and saturated pixels;
2. :func:`point_frames` — point-source frames normalised and averaged over repeats, CFA crosstalk;
3. :func:`crop_fit` — geometry, mask and relative LED gains fitted on a central crop;
4. :func:`led_gains` — absolute LED gains, the per-pixel ψ estimate and its variance;
5. :func:`select_model` — (``auto`` only) per-pixel or parametric by held-out residual;
6. :func:`full_model` — the chosen model over the whole sensor (ψ, its std, the flat response);
7. :func:`consistency_checks` — stage repeatability and how well Σψ reproduces the flat field;
8. :func:`metadata` — the calibration file's ``meta``.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from calibrate import checks, darkflat, gains as gains_mod, parametric, pointsource, response, select
from calibrate.frames import CalibrationSession, mask_pitch_um
from lfio.calibration import Calibration, CalibrationError
from lfio.session import Session

MODELS = ("per-pixel", "parametric", "auto")
GAIN_MODEL_MAX_RESIDUAL = 0.3     # above this crop-fit residual the LED gains fall back to the flat-only solve

Log = Callable[[str], object]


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


class Timings(dict):
    """``{stage + "_s": wall seconds}``, with the same stages' process CPU seconds in ``cpu`` (all threads; on a
    busy machine wall ≫ CPU)."""

    def __init__(self) -> None:
        super().__init__()
        self.cpu: dict[str, float] = {}


@contextmanager
def stage(name: str, timings: dict[str, float], log: Log) -> Iterator[None]:
    """Time the block as stage ``name``: seconds into ``timings[name + "_s"]`` (and CPU seconds into
    ``timings.cpu`` for :class:`Timings`) and one log line."""
    t, c = time.perf_counter(), time.process_time()
    try:
        yield
    finally:
        dt = time.perf_counter() - t
        timings[f"{name}_s"] = dt
        if isinstance(timings, Timings):
            timings.cpu[f"{name}_s"] = time.process_time() - c
        log(f"  {name.replace('_', ' ')}: {dt:.1f} s")


@dataclass
class DarkFlat:
    """Stage 1's result: ``dark`` model, ``hot`` [H, W] bool, flat field ``ff``, ``bad`` [H, W] bool."""
    dark: darkflat.DarkModel
    hot: np.ndarray
    ff: darkflat.FlatField
    bad: np.ndarray


@dataclass
class Points:
    """Stage 2's result: the point data ``pd``, ψ-shaped mean ``P`` and variance ``Pvar``
    [N, U, V, H, W, 3] (zeroed off an ideal CFA), ``onehot`` (ideal CFA), ``bad``/``good`` [H, W]."""
    pd: pointsource.PointData
    P: np.ndarray
    Pvar: np.ndarray
    onehot: bool
    bad: np.ndarray
    good: np.ndarray


@dataclass
class CropFit:
    """Stage 3's result: the crop ``box`` (row, column slices), the fitted model and its per-kind scores."""
    box: tuple[slice, slice]
    par: parametric.ParametricModel
    scores: dict

    def crop(self, a: np.ndarray) -> np.ndarray:
        """``a[..., rows, cols, :]`` of the crop, contiguous."""
        return _crop(a, self.box)


def _crop(a: np.ndarray, box: tuple[slice, slice]) -> np.ndarray:
    return np.ascontiguousarray(a[..., box[0], box[1], :])


@dataclass
class Gains:
    """Stage 4's result: LED gains ``g``, 1/gain as [1, U, V, 1, 1, 3] ``ginv``, per-pixel ψ ``psi_pp``
    [N, U, V, H, W, 3] and its variance ``var_pp``."""
    g: gains_mod.LedGains
    ginv: np.ndarray
    psi_pp: np.ndarray
    var_pp: np.ndarray


@dataclass
class FullModel:
    """Stage 6's result: ψ and its std [N, U, V, H, W, 3], flat response [H, W], the parametric model."""
    psi: np.ndarray
    psi_std: np.ndarray
    flat_resp: np.ndarray
    par: parametric.ParametricModel | None


def _sel(cfa: np.ndarray, good: np.ndarray) -> tuple[np.ndarray, ...]:
    return np.nonzero((cfa > 0) & good[..., None])


def dark_and_flat(cs: CalibrationSession, cfa: np.ndarray) -> DarkFlat:
    """Master dark, hot pixels (from the dark), the flat field and its dead / saturated pixels."""
    H, W = cs.shape
    dark = darkflat.master_dark(cs)
    hot = darkflat.hot_pixels(dark)
    hot = np.zeros((H, W), bool) if hot is None else hot
    ff = darkflat.flat_field(cs, dark, hot)
    return DarkFlat(dark=dark, hot=hot, ff=ff, bad=hot | ff.dead | ff.saturated)


def point_frames(cs: CalibrationSession, df: DarkFlat, cfa: np.ndarray, warnings: list[str]) -> Points:
    """Point-source frames, dark-subtracted and averaged over repeats (outlier frames dropped).

    An ideal CFA records nothing of the other colours: those entries are zeroed (their measurement is
    noise), unless red leaks through more than 5 % elsewhere, in which case the crosstalk is kept in ψ.
    """
    pd = pointsource.load_points(cs, df.dark, df.bad)
    bad = df.bad | pd.saturated
    good = ~bad
    if pd.dropped:
        warnings.append(f"{len(pd.dropped)} point frame(s) rejected as outliers: {', '.join(pd.dropped[:3])}"
                        + (" …" if len(pd.dropped) > 3 else ""))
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
    return Points(pd=pd, P=P, Pvar=Pvar, onehot=onehot, bad=bad, good=good)


def crop_fit(pts: Points, cfa: np.ndarray, model: str, kinds: tuple[str, ...], log: Log) -> CropFit:
    """Geometry, mask and the *relative* LED gains on a central crop, from the point frames alone.

    Every view sees the same mask, so the gains are what makes the views consistent (the flat field
    alone cannot separate neighbouring views whose ψ are nearly collinear, as with interpolated optics).
    With ``auto`` the crop is fitted on the even repeats (A) and scored on the odd ones (B).
    """
    import torch

    H, W = pts.good.shape
    box = parametric.crop_box((H, W))
    fit_src = pts.pd.split[0] if model == "auto" else pts.P
    # One thread whatever the caller set: the crop's sparse products take ≈ 0.2 ms each, too little to share,
    # and with a second thread that the machine runs elsewhere each one waits for it (measured on the loaded
    # 2-core machine: 9 s CPU with 1 thread, 1 min 46 s with 2).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        par, scores, _ = parametric.fit(_crop(fit_src, box), pts.good[box], cfa[box], kinds=kinds, fit_gains=True,
                                        log=log, outer=4)
    finally:
        torch.set_num_threads(threads)
    return CropFit(box=box, par=par, scores=scores)


def led_gains(cs: CalibrationSession, pts: Points, ff: darkflat.FlatField, cf: CropFit,
              warnings: list[str]) -> Gains:
    """Absolute LED gains [U, V, 3] and the per-pixel ψ estimate ``P / gain`` with its variance.

    When the crop fit is good (residual below :data:`GAIN_MODEL_MAX_RESIDUAL`) its relative gains are
    scaled to the flat field; otherwise the gains come from the flat field alone (ill-conditioned for
    smooth optics, with a warning).
    """
    N = cs.n_shots
    good, box, par_c = pts.good, cf.box, cf.par
    if par_c.residual_rms < GAIN_MODEL_MAX_RESIDUAL:
        k = par_c.gains.astype(np.float64)
        n_ent = max(1, int(good[box].sum()) * N // max(1, len(cs.colours)))
        k_std = k * par_c.residual_rms / np.sqrt(n_ent)
        # behind a non-one-hot CFA (a learned tile) every pixel's flat mixes all colours, so the flat cannot
        # tell one colour's view ramp from another's (measured: a false −4.5 % green ramp, ψ error 1.79 % against
        # 0.69 % without): the crop fit's relative gains keep their own ramp there
        g, _scale = gains_mod.scale_gains(pts.P, k, k_std, ff.per_shot, good, cs.colours, ramp=pts.onehot)
    else:
        warnings.append(f"the parametric model fits the point frames poorly ({par_c.residual_rms:.1%} residual): "
                        f"LED gains from the flat field alone (ill-conditioned for smooth optics)")
        g = gains_mod.solve_gains(pts.P, pts.Pvar, ff.per_shot, good, cs.colours)
    ginv = np.nan_to_num(1.0 / g.gain)[None, :, :, None, None, :]          # [1, U, V, 1, 1, 3]
    psi_pp = (pts.P * ginv).astype(np.float32)
    var_pp = (pts.Pvar * ginv ** 2 + (psi_pp * np.nan_to_num(g.std / g.gain)[None, :, :, None, None, :]) ** 2)
    return Gains(g=g, ginv=ginv, psi_pp=psi_pp, var_pp=var_pp)


def select_model(cs: CalibrationSession, pts: Points, cf: CropFit, gn: Gains, cfa: np.ndarray) -> dict:
    """Held-out choice between the per-pixel and the parametric model on the crop (``--model auto``).

    Both are built from repeats A and scored against repeats B, relative to B's noise; the returned
    dict (``choice``, residuals, noise floor, the parametric kind, the crop region) goes into ``meta``.
    """
    pd, box, par_c, ginv = pts.pd, cf.box, cf.par, gn.ginv
    sel_c = _sel(cfa[box], pts.good[box])
    psi_A = cf.crop(pd.split[0]) * ginv
    psi_B = cf.crop(pd.split[1]) * ginv
    nB = pd.repeats // 2
    var_B = pd.noise.var(cf.crop(pd.split[1])) / nB * ginv ** 2 * (cfa[box] if pts.onehot else 1)
    pred = parametric.render(par_c, cs.views, cfa[box])
    pred = pred * np.nan_to_num(par_c.gains / gn.g.gain, nan=0.0)[None, :, :, None, None, :]
    selection = select.held_out(psi_A, psi_B, pred, var_B, sel_c)
    selection["parametric_kind"] = par_c.kind
    selection["kind_fit_residuals"] = cf.scores
    selection["region"] = [[box[0].start, box[0].stop], [box[1].start, box[1].stop]]
    return selection


def full_model(cs: CalibrationSession, model_used: str, pts: Points, ff: darkflat.FlatField, cf: CropFit,
               gn: Gains, cfa: np.ndarray, timings: dict[str, float], log: Log) -> FullModel:
    """ψ over the whole sensor with the chosen model.

    ``parametric``: mask and response fitted over the whole sensor at the crop's geometry (gains applied,
    so ψ is absolute), then rendered (stages ``parametric`` and ``render``). ``per-pixel``: ψ is the
    per-pixel estimate itself, its std the square root of the estimate's variance (stage ``render``).
    """
    good = pts.good
    if model_used == "parametric":
        with stage("parametric", timings, log):
            resp0 = response.from_flat(ff.per_shot, good, cfa)
            par, fitter = parametric.fit_full(gn.psi_pp, good, cfa, cf.par, response0=resp0, log=log)
            par.gains = gn.g.gain
        with stage("render", timings, log):
            psi = parametric.render(par, cs.views, cfa)
            psi_std = fitter.std()
            flat_resp = np.where(good, par.response, np.where(ff.dead, 0.0, par.response)).astype(np.float32)
        return FullModel(psi=psi, psi_std=psi_std, flat_resp=flat_resp, par=par)
    with stage("render", timings, log):
        psi_std = np.sqrt(gn.var_pp).astype(np.float32)
        flat_resp = response.from_flat(ff.per_shot, good, cfa)
        flat_resp = np.where(ff.dead, 0.0, flat_resp).astype(np.float32)
    return FullModel(psi=gn.psi_pp, psi_std=psi_std, flat_resp=flat_resp, par=cf.par)


def consistency_checks(cs: CalibrationSession, pts: Points, ff: darkflat.FlatField,
                       fm: FullModel) -> tuple[dict, float]:
    """Stage repeatability between frames (:func:`calibrate.checks.repeatability`) and the relative RMS
    by which Σψ over views and colours misses the measured flat field on good pixels."""
    rep = checks.repeatability(cs, pts.pd)
    pred_flat = fm.psi.sum(axis=(1, 2, 5))
    good = pts.good
    fres = float(np.sqrt(((pred_flat - ff.per_shot)[:, good] ** 2).mean() / (ff.per_shot[:, good] ** 2).mean()))
    return rep, fres


def metadata(session: Session, cs: CalibrationSession, model: str, model_used: str, df: DarkFlat, pts: Points,
             gn: Gains, fm: FullModel, selection: dict | None, rep: dict, fres: float,
             warnings: list[str]) -> dict:
    """The calibration file's ``meta`` (DESIGN.md, calibration format): model, sensor, stage positions
    (µm and, when the stage-to-mask mapping is known, mask pixels), units, residuals, LED gains, noise
    model, outliers, bad-pixel counts, repeatability and warnings."""
    U, V = cs.views
    pd, par, g, ff = pts.pd, fm.par, gn.g, df.ff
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
    noise_exposure_s = float(cs.points[0].exposure) * float(cs.points[0].gain or 1.0)
    return {
        "model": model_meta,
        "sensor": session.manifest["sensor"], "cfa": cs.cfa, "mask_id": session.manifest.get("mask_id", ""),
        "stage_positions": positions, "stage_to_mask": session.manifest.get("stage_to_mask"),
        "exposure": 1.0, "gain": 1.0,
        "units": "psi per second of exposure at camera gain 1 (normalised DN: (DN - dark)/(white - black))",
        "views": [U, V],
        "residuals": {"flat_field_rms": fres, "led_gain_solve_rms": g.residual_rms,
                      "held_out": selection,
                      "parametric_fit_rms": None if par is None else par.residual_rms},
        "led_gains": g.to_json(),
        "noise_model": {**pd.noise.to_json(), "exposure_s": noise_exposure_s,
                        "units": "var(P) = read_var + shot_slope * P for one point frame at exposure_s (P per s)"},
        "repeats": pd.repeats,
        "outliers": {"rejected_sample_fraction": pd.rejected_fraction, "dropped_frames": pd.dropped},
        "bad_pixels": {"hot": int(df.hot.sum()), "dead": int(ff.dead.sum()),
                       "saturated": int((ff.saturated | pd.saturated).sum())},
        "repeatability": rep, "warnings": warnings,
        "session": str(cs.root), "software": "lfcam calibrate",
    }


def calibrate(path: str | Path | Session, model: str = "auto", log: Log = print,
              kinds: tuple[str, ...] | None = None) -> tuple[Calibration, Summary]:
    """Calibrate a calibration session (dark, flat and point-source frames) into ψ.

    ``path``: the session folder, or an open :class:`lfio.session.Session` (its ``verify`` setting is
    kept). ``model``: ``per-pixel`` (ψ measured pixel by pixel), ``parametric`` (a mask and optics
    model fitted to the frames, rendered) or ``auto`` (the one with the lower held-out residual; needs
    ≥ 2 repeats). ``kinds``: the parametric optics models to try (default pinhole and interpolated).
    ``log``: one line per call. Returns the calibration (ψ [N, U, V, H, W, 3] per second of exposure at
    gain 1, dark, flat, bad pixels, meta) and a :class:`Summary` for the report. Raises
    :class:`lfio.calibration.CalibrationError` (or a session error) on a session it cannot use.
    """
    if model not in MODELS:
        raise CalibrationError(f"unknown model {model!r}; expected one of {', '.join(MODELS)}")
    from optics.cfa import describe, make

    t0, c0 = time.perf_counter(), time.process_time()
    tm = Timings()
    session = path if isinstance(path, Session) else Session.open(path)
    cs = CalibrationSession(session)
    H, W = cs.shape
    N, (U, V) = cs.n_shots, cs.views
    log(f"calibration session {cs.root}: N = {N} stage positions, {U}x{V} views, {H}x{W} sensor, "
        f"{cs.repeats} repeat(s), CFA {describe(cs.cfa)}")
    cfa = make(cs.cfa, (H, W)).numpy()
    warnings: list[str] = []
    with stage("dark_flat", tm, log):
        df = dark_and_flat(cs, cfa)
    with stage("points", tm, log):
        pts = point_frames(cs, df, cfa, warnings)
    kinds = kinds or ("pinhole", "interpolated")
    if model == "auto" and pts.pd.split is None:
        raise CalibrationError(f"{cs.root}: --model auto needs at least 2 repeats of every point frame to "
                               f"hold some out (this session has 1); choose --model per-pixel or parametric")
    with stage("crop_fit", tm, log):
        cf = crop_fit(pts, cfa, model, kinds, log)
    with stage("gains", tm, log):
        gn = led_gains(cs, pts, df.ff, cf, warnings)
    g = gn.g
    log(f"  LED gains ({g.method}): {np.nanmin(g.gain):.3f}..{np.nanmax(g.gain):.3f} "
        f"(flat residual {g.residual_rms:.3%})")
    selection = None
    model_used = model
    if model == "auto":
        with stage("select", tm, log):
            selection = select_model(cs, pts, cf, gn, cfa)
        model_used = selection["choice"]
        log(f"  held-out residual: per-pixel {selection['per_pixel']:.3%}, parametric ({cf.par.kind}) "
            f"{selection['parametric']:.3%}, noise floor {selection['noise_floor_B']:.3%} -> {model_used}")
    fm = full_model(cs, model_used, pts, df.ff, cf, gn, cfa, tm, log)
    with stage("checks", tm, log):
        rep, fres = consistency_checks(cs, pts, df.ff, fm)
    warnings += rep["messages"]
    meta = metadata(session, cs, model, model_used, df, pts, gn, fm, selection, rep, fres, warnings)
    dk = df.dark.at(1.0)
    dk = np.full((H, W), float(dk)) if np.isscalar(dk) else dk
    cal = Calibration(psi=fm.psi.astype(np.float32), dark=dk.astype(np.float32), flat=fm.flat_resp,
                      bad_pixels=pts.bad, meta=meta, psi_std=fm.psi_std.astype(np.float32))
    tm["total_s"] = time.perf_counter() - t0
    tm.cpu["total_s"] = time.process_time() - c0
    meta["timings"] = {k: round(v, 3) for k, v in tm.items()}
    meta["timings_cpu"] = {k: round(v, 3) for k, v in tm.cpu.items()}
    log(f"  total: {tm['total_s']:.1f} s")
    summary = Summary(model=model_used, selection=selection, gains=g, repeatability=rep, timings=tm,
                      warnings=warnings, psi_pp=gn.psi_pp, par=fm.par, flat_measured=df.ff.per_shot, dead=df.ff.dead,
                      hot=df.hot)
    return cal, summary
