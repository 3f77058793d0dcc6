"""``lfcam simulate``: render shots of a known light field through the forward model and write
them as a session, as if the camera had captured them, with the truth beside it.

SESSION/session.json + frames/ (float32 TIFF when noiseless, uint16 DN with the Eq. 36 noise
otherwise), SESSION/truth/calibration.npz (the exact ψ) and SESSION/truth/lightfield.npz.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from lfio import calibration as calib_io
from lfio.lightfield import check_lf, save_npz
from lfio.session import FrameRecord, SensorInfo, Session
from optics import cfa as cfa_mod, modulation, noise
from optics.layout import lf_to_channels, psi_to_channels
from optics.sensing import SensingOperator

SIMULATE_STEPS = ("render shots", "write frames", "write truth/calibration.npz", "write truth/lightfield.npz")


def simulate(lf: np.ndarray, out: str | Path, n_shots: int, ccm: str = "independent", noise_spec: str = "none",
             seed: int = 0, cfa: str = "RGGB", source: dict | None = None, progress=None,
             optics=None) -> Session:
    """Write a simulated session for ``lf [U, V, H, W, 3]``; returns it.

    ``progress(step)``, if given, is called as each of ``SIMULATE_STEPS`` begins. ``optics``: learned
    optics (:class:`optics.learned.LearnedOptics`) to render through instead of ``ccm`` and ``cfa``;
    the session's sensor and the calibration name their CFA by its spec ``periodic:4x4:…``
    (:func:`optics.cfa.periodic_spec`), with the learned optics in the plan and the calibration's meta."""
    progress = progress or (lambda step: None)
    progress("render shots")
    check_lf(lf)
    out = Path(out)
    U, V, H, W, _ = lf.shape
    g = torch.Generator().manual_seed(seed)
    if optics is None:
        psi, params = modulation.sample(ccm, n_shots, (U, V), cfa_mod.make(cfa, (H, W)), g)
    else:
        with torch.no_grad():
            psi = optics.psi(n_shots, (U, V), (H, W), g).float()
        ccm, cfa = optics.ccm, cfa_mod.periodic_spec(optics.cfa.tile)
        params = {"model": ccm, "n_shots": n_shots, "learned_optics": optics.to_json(),
                  "learned_cfa_tile": optics.cfa.tile.detach().tolist(),
                  **({} if ccm == "independent" else {"geometry": optics.geometry(n_shots).to_json()})}
    # what the sensor sees: each view carries its share of the aperture (values within the full well)
    psi = psi * modulation.aperture_fraction((U, V))
    params["aperture_fraction"] = modulation.aperture_fraction((U, V))
    shots = SensingOperator(psi_to_channels(psi)[None]).A(lf_to_channels(torch.from_numpy(lf))[None])[0]
    sensor_noise = noise.parse(noise_spec)
    if sensor_noise is None:
        sensor = SensorInfo(shape=(H, W), black_level=0.0, white_level=1.0, bits=32, cfa=cfa)
        frames = [s.numpy().astype(np.float32) for s in shots]
    else:
        corrupted = noise.exact(shots, sensor_noise, g)
        white = sensor_noise.gain * sensor_noise.levels       # DN of I = 1 at this gain
        sensor = SensorInfo(shape=(H, W), black_level=0.0, white_level=white, bits=sensor_noise.bits, cfa=cfa)
        frames = [np.round(s.numpy() * white).astype(np.uint16) for s in corrupted.double()]
    progress("write frames")
    plan = {"kind": "shots", "n_shots": n_shots, "simulated": True, "ccm": ccm, "noise": noise_spec,
            **({} if optics is None else {"optics": "learned"})}
    session = Session.create(out, sensor, plan, devices={"camera": {"kind": "simulate"}},
                             mask_id=f"sim-{ccm}-{seed}", seed=seed)
    for n, f in enumerate(frames):
        session.add_frame(f, FrameRecord(file=f"frames/shot_{n}.tif", role="shot", shot=n, exposure=1.0))
    meta = {"model": params, "sensor": sensor.to_json(), "cfa": cfa, "mask_id": session.manifest["mask_id"],
            "stage_positions": (params.get("geometry") or {}).get("offsets"), "exposure": 1.0,
            "noise": None if sensor_noise is None else sensor_noise.to_json(), "truth": True, "seed": seed}
    cal = calib_io.Calibration(psi=psi.numpy(), dark=np.zeros((H, W), np.float32), flat=np.ones((H, W), np.float32),
                               bad_pixels=np.zeros((H, W), bool), meta=meta)
    progress("write truth/calibration.npz")
    calib_io.save(out / "truth" / "calibration.npz", cal)
    progress("write truth/lightfield.npz")
    save_npz(out / "truth" / "lightfield.npz", lf, dict(source or {}, seed=seed))
    session.mark_complete()
    return session
