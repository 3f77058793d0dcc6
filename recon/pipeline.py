"""From a session and a calibration to a light field on disk.

``load_inputs`` reads and cross-checks the session and the calibration, ``run`` reconstructs
with tiling, ``write_outputs`` writes the light field in the chosen formats (``lightfield.npz``,
``views/lf_R_C.png`` 16-bit, ``lightfield.tif``, ``lightfield.h5``; lfio.interchange) and
``preview.png`` (central view with one horizontal and one vertical EPI, labelled).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from lfio import calibration as calib_io
from lfio.atomic import atomic_path
from lfio.lightfield import save_npz, write_views
from lfio.session import Session, SessionError
from recon.names import OUTPUT_FORMATS
from recon.tiling import _starts, auto_tile, reconstruct_tiled


@dataclass
class Inputs:
    shots: np.ndarray          # [N, H, W] normalised
    psi: np.ndarray | calib_io.CompactPsi   # [N, U, V, H, W, 3], scaled to the session's exposure
    meta: dict = field(default_factory=dict)


def reference_psi_sum(views: tuple[int, int]) -> float:
    """U·V/2: the mean over pixels of Σ_{u,v,c} ψ per shot of U(0, 1) × Bayer CFA, the reference
    scale at which :func:`load_inputs` hands ψ and the shots on (the fixed optics' training scale)."""
    return views[0] * views[1] / 2


def model_scale(model) -> float:
    """The factor from the reference scale (:func:`reference_psi_sum`) to the ψ scale ``model``
    (an :class:`~recon.unrolled.UnrolledHQS`) was trained at.

    1 for fixed optics. A model trained with learned optics (``model.optics``,
    :mod:`optics.learned`) saw ψ drawn at its optics' own scale, whose Σψ is
    :meth:`~optics.learned.LearnedOptics.psi_sum` (a learned CFA passes another share of the light
    than Bayer's 1/3): the factor is that over U·V/2. The network is not invariant to the scale of
    ψ and the shots together (its data steps weigh ‖ΨV − I‖² against μ_k‖V − Z‖²)."""
    optics = getattr(model, "optics", None)
    if optics is None:
        return 1.0
    views = tuple(model.config.views)
    return optics.psi_sum(views) / reference_psi_sum(views)


def training_scale(psi: np.ndarray, exposure_scale: np.ndarray) -> float:
    """The factor that gives ψ the mean light throughput of the reference scale.

    Fixed-optics training draws ψ = U(0, 1) × Bayer CFA: per pixel and shot Σ_{u,v,c} ψ has mean
    U·V/2 (:func:`reference_psi_sum`); a model trained with learned optics takes ψ from there to its
    own scale (:func:`model_scale`, applied by :class:`recon.methods.LearnedMethod`).
    ``psi [N, U, V, H, W, 3]``; ``exposure_scale [N]`` multiplies each shot's ψ.
    """
    U, V = psi.shape[1:3]
    # per shot, the mean over pixels of Σ_{u,v,c} ψ (a CompactPsi holds only the non-zero colour)
    per_shot = psi.values.mean(axis=(3, 4)).sum(axis=(1, 2)) if isinstance(psi, calib_io.CompactPsi) \
        else psi.mean(axis=(3, 4)).sum(axis=(1, 2, 3))
    mean_sum = float(np.mean(per_shot * exposure_scale))
    if not mean_sum > 0:
        raise calib_io.CalibrationError("the calibration's psi is zero everywhere")
    return reference_psi_sum((U, V)) / mean_sum


def load_inputs(session_dir: str | Path, calibration_path: str | Path, verify: bool = True) -> Inputs:
    """Read shots and ψ; refuse a calibration whose N, sensor geometry or CFA differs.

    ``verify``: refuse a frame whose sha256 differs from the manifest's (False: warn and use it)."""
    session = Session.open(session_dir, verify=verify)
    cal = calib_io.load(calibration_path, compact=True)
    sensor = session.sensor
    n_shots = session.n_shots
    if n_shots == 0:
        raise SessionError(f"{session_dir}: the session has no shot frames")
    calib_io.check_matches(cal, n_shots, tuple(sensor.shape), sensor.cfa, where=str(calibration_path))
    recs = session.by_role("shot")
    offsets = [next(((r.stage or {}).get("mask_px") for r in recs if r.shot == n), None) for n in range(n_shots)]
    calib_io.check_session_geometry(cal, session.manifest.get("mask_id", ""), offsets, where=str(calibration_path))
    if not session.by_role("dark") and np.any(cal.dark):
        # no dark frame in the session: use the calibration's master dark
        shots_dn = []
        recs = session.by_role("shot")
        for n in range(n_shots):
            shots_dn.append(session.mean_frame([r for r in recs if r.shot == n]))
        shots = ((np.stack(shots_dn) - cal.dark) / (sensor.white_level - sensor.black_level)).astype(np.float32)
        firsts = [next(r for r in recs if r.shot == n) for n in range(n_shots)]
    else:
        shots, firsts = session.shots()
    # ψ refers to the calibration's exposure and gain; a shot at exposure t and gain g records
    # (t·g) / (t_cal·g_cal) times the signal
    cal_gain = float(cal.meta.get("gain", 1.0))
    scale = np.array([f.exposure * f.gain / (cal.exposure * cal_gain) for f in firsts], np.float32)
    # I = ΨL is unchanged by scaling I and Ψ together; the networks were trained on ψ of a given
    # scale (U(0, 1) × Bayer; learned optics: their own, which LearnedMethod takes it on to), so
    # bring the camera's ψ to that scale.
    s = training_scale(cal.psi, scale)
    psi = cal.psi   # scaled in place: for a 2000×3000 sensor ψ is N × 0.6 GB compact (1.8 GB dense)
    values = psi.values if isinstance(psi, calib_io.CompactPsi) else psi
    values *= (scale * s).reshape(-1, *([1] * (values.ndim - 1)))
    shots = shots * s
    bad = cal.bad_pixels
    if bad.any():
        values[:, :, :, bad] = 0.0
        shots[:, bad] = 0.0
    meta = {"session": str(session_dir), "calibration": str(calibration_path), "n_shots": n_shots,
            "exposure_scale": scale.tolist(), "training_scale": s, "bad_pixels": int(bad.sum())}
    return Inputs(shots=shots, psi=psi, meta=meta)


def run(method, inputs: Inputs, device: str = "cpu", tile: int = 0, progress=None) -> np.ndarray:
    """Reconstruct ``[U, V, H, W, 3]`` with ``method`` over tiles of ``tile`` pixels (0: automatic).

    ``progress(done, total)`` counts tiles, or, for an unrolled network, its prior steps (one per
    iteration and self-ensemble member, over all tiles), so that a single tile still moves the bar.
    """
    tile = tile or auto_tile(inputs.shots.shape[1:])
    psi = inputs.psi if isinstance(inputs.psi, calib_io.CompactPsi) else torch.from_numpy(inputs.psi)
    hooks, tile_progress = [], progress
    model = getattr(method, "model", None)
    if progress is not None and model is not None and hasattr(model, "prox"):
        H, W = inputs.shots.shape[1:]
        tiles = len(_starts(H, tile)) * len(_starts(W, tile))
        per_tile = (getattr(model, "stop_after", None) or model.config.iterations) * model.config.self_ensemble
        state = {"tiles": 0, "steps": 0}

        def tile_progress(done, total):
            state.update(tiles=done, steps=0)
            progress(done * per_tile, total * per_tile)

        def on_prior(module, args, output):
            state["steps"] = min(state["steps"] + 1, per_tile)
            progress(state["tiles"] * per_tile + state["steps"], tiles * per_tile)

        hooks = [p.register_forward_hook(on_prior) for p in model.prox]
        progress(0, tiles * per_tile)
    try:
        return reconstruct_tiled(method, torch.from_numpy(inputs.shots), psi,
                                 margin=method.margin, tile=tile, device=device, progress=tile_progress)
    finally:
        for h in hooks:
            h.remove()


FORMATS = OUTPUT_FORMATS
DEFAULT_FORMATS = ("npz", "png16")


def output_names(formats) -> list[str]:
    """The files or folders ``write_outputs`` writes for ``formats`` (relative to OUT)."""
    names = {"npz": "lightfield.npz", "png16": "views/", "tiff": "lightfield.tif", "h5": "lightfield.h5"}
    return [names[f] for f in formats] + ["preview.png"]


def _zoom(img: np.ndarray, z: int) -> np.ndarray:
    return np.repeat(np.repeat(img, z, axis=0), z, axis=1) if z > 1 else img


def preview(lf: np.ndarray, scale: int = 6) -> np.ndarray:
    """Central view, a horizontal EPI below it (row H/2, views v) and a vertical EPI to the right.

    Returns an 8-bit RGB image; the EPIs are stretched ``scale``× along the view axis and
    the sampled row / column is marked on the central view.
    """
    U, V, H, W, _ = lf.shape
    uc, vc = U // 2, V // 2
    y, x = H // 2, W // 2
    centre = np.clip(lf[uc, vc], 0, 1).copy()
    hor = np.repeat(lf[uc, :, y], scale, axis=0)                  # [V·s, W, 3]
    ver = np.repeat(lf[:, vc, :, x].transpose(1, 0, 2), scale, axis=1)   # [H, U·s, 3]
    centre[y, :] = centre[y, :] * 0.5 + np.array([1.0, 0.2, 0.2]) * 0.5
    centre[:, x] = centre[:, x] * 0.5 + np.array([0.2, 0.4, 1.0]) * 0.5
    gap = 4
    out = np.ones((H + gap + V * scale, W + gap + U * scale, 3))
    out[:H, :W] = centre
    out[H + gap:, :W] = hor
    out[:H, W + gap:] = ver
    return (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)


def labelled_preview(lf: np.ndarray, psnr: float | None = None, title: str = "") -> np.ndarray:
    """``preview`` for a person: the same panels, enlarged, with labels, a scale bar and the PSNR.

    Small light fields are enlarged by an integer factor (nearest neighbour) so that the central
    view is at least 480 px wide; the EPIs are stretched along the view axis so that each view is
    12 px or more. The sampled row and column are marked on the central view (red: the row of the
    horizontal EPI, blue: the column of the vertical one), a scale bar gives light field pixels,
    and ``psnr`` (dB against a known truth) is printed when given. Values are shown as stored
    (linear, clipped to [0, 1]). Returns an 8-bit RGB image.
    """
    import cv2

    U, V, H, W, _ = lf.shape
    uc, vc = U // 2, V // 2
    y, x = H // 2, W // 2
    z = max(1, -(-480 // W))
    s = max(12, 3 * z)                       # EPI pixels per view
    centre = np.clip(lf[uc, vc], 0, 1).copy()
    centre[y, :] = centre[y, :] * 0.5 + np.array([1.0, 0.2, 0.2]) * 0.5
    centre[:, x] = centre[:, x] * 0.5 + np.array([0.2, 0.4, 1.0]) * 0.5
    centre = _zoom(centre, z)
    hor = np.repeat(np.repeat(np.clip(lf[uc, :, y], 0, 1), s, axis=0), z, axis=1)     # [V·s, W·z, 3]
    ver = np.repeat(np.repeat(np.clip(lf[:, vc, :, x], 0, 1).transpose(1, 0, 2), s, axis=1), z, axis=0)   # [H·z, U·s, 3]
    Hz, Wz = centre.shape[:2]
    gap, head, cap, foot = 6, 26, 20, 30
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    out = np.ones((head + Hz + cap + V * s + gap + foot, 4 + Wz + gap + max(U * s, 70) + 4, 3))
    x0 = 4
    out[head:head + Hz, x0:x0 + Wz] = centre
    out[head + Hz + cap:head + Hz + cap + V * s, x0:x0 + Wz] = hor
    out[head:head + Hz, x0 + Wz + gap:x0 + Wz + gap + U * s] = ver
    img = (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)
    ink = (0, 0, 0)

    def text(t, org, scale=fs, color=ink):
        cv2.putText(img, t, org, font, scale, color, 1, cv2.LINE_AA)

    text(title or f"{U}x{V} views of {W}x{H}", (x0, 18), 0.5)
    text(f"central view (u={uc + 1}, v={vc + 1})", (x0 + 2, head + Hz + 14))
    text(f"horizontal EPI at row y={y}: views v=1..{V} (down), x (across)",
         (x0 + 2, head + Hz + cap + V * s + 14), 0.4, (200, 40, 40))
    vx = x0 + Wz + gap
    text("vertical", (vx, head + Hz + 14), 0.4, (40, 80, 220))
    text(f"EPI x={x}", (vx, head + Hz + 28 if Hz > 60 else head + Hz + 14), 0.4, (40, 80, 220))
    # scale bar: a round number of light field pixels, about a fifth of the view
    bar_px = max(1, int(10 ** np.floor(np.log10(max(W / 5, 1)))))
    for m in (5, 2):
        if m * bar_px <= W / 4:
            bar_px *= m
            break
    by = img.shape[0] - 10
    cv2.line(img, (x0, by), (x0 + bar_px * z, by), ink, 3)
    text(f"{bar_px} px", (x0 + bar_px * z + 6, by + 4))
    if psnr is not None:
        text(f"PSNR {psnr:.2f} dB against the truth", (x0 + bar_px * z + 70, by + 4), 0.5, (0, 110, 0))
    return img


def write_preview(path: Path, lf: np.ndarray, psnr: float | None = None, title: str = "") -> None:
    import cv2

    img = labelled_preview(lf, psnr, title)
    with atomic_path(path, suffix=".png") as tmp:
        cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def write_outputs(out: str | Path, lf: np.ndarray, meta: dict, formats=DEFAULT_FORMATS,
                  psnr: float | None = None, title: str = "") -> dict[str, float]:
    """Write the light field in each of ``formats`` (``FORMATS``) and ``preview.png``.

    Returns the seconds spent on each file. ``psnr`` (against a known truth) goes on the preview.
    """
    from lfio import interchange

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    writers = {
        "npz": ("lightfield.npz", lambda p: save_npz(p, lf, meta)),
        "png16": ("views/", lambda p: write_views(p, lf)),
        "tiff": ("lightfield.tif", lambda p: interchange.write_tiff(p, lf, meta)),
        "h5": ("lightfield.h5", lambda p: interchange.write_h5(p, lf, meta)),
    }
    times = {}
    for f in formats:
        name, write = writers[f]
        t = time.perf_counter()
        write(out / name.rstrip("/"))
        times[f"write {name}"] = time.perf_counter() - t
    t = time.perf_counter()
    write_preview(out / "preview.png", lf, psnr, title)
    times["write preview.png"] = time.perf_counter() - t
    return times
