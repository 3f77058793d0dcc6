"""The domain check: which learned model a capture is fit for, decided before reconstructing.

A model is trained on a domain: the CCM families ψ was drawn from, the noise its shots had, and
for an adapted model one camera's calibration. A model whose recipe assumes noiseless shots (the
consistency projection, or training without noise) is excellent inside that domain and collapses
outside it (cf-hqs-n3-noiseless: 35.3 dB on independent noiseless ψ, 11.9 dB on interpolated ψ
with low noise). So, with no model named, :func:`choose` takes

1. a model adapted to this very calibration (its card's ``calibration_sha256``), if one is found;
2. the noiseless model for N, only where the noise that the calibration's noise model predicts
   for these shots is tiny and the data residual ‖I − ΨV̂‖ of a quick pass of that model on a
   central crop supports that; where the calibration records no noise model, only for ψ of the
   family it was trained on, and the residual alone decides, at a tighter bar. (On noiseless shots
   the noiseless models beat the robust ones on every mask family at N = 3: Begonia 128²,
   interpolated 33.25 against 28.88 dB, pinhole 35.34 against 33.45; the collapse is noise. At
   N = 1 not on interpolated ψ, where cf-hqs-n1-noiseless collapses without noise: :data:`MASK_FAMILIES`.)
3. otherwise the robust default for N,

and, before any of these, two rules that make the automatic choice never a collapse, where the
stability sweeps (docs/stability.md) show every learned model below hqs-tv:

* **misfit**: where the robust model's data residual on the central crop is far above what the
  predicted noise explains (:func:`misfit_ratio` ≥ :data:`MISFIT_RATIO`), the shots are not
  explained by the calibrated ψ (a moved mask, a wrong calibration): hqs-tv, with a warning;
* **noise range**: where the predicted noise is that of training shots at an Eq. 36 gain
  (:func:`equivalent_gain`) below the model's limit (:func:`noise_limit`: measured for the shipped
  robust models, else from the lowest gain its card trained on), hqs-tv.

A forced model (``--model``) is used as asked, with a warning when the shots are outside its domain.

Noise is compared relative to the signal: σ_rel = √(mean var I) / mean I over the sensor, from

* ``meta["noise_model"]`` (lfcam calibrate's photon transfer: var(P) = a + b·P for a point frame
  at ``exposure_s``, P per second), so var(I) = a·t_p² + b·t_p·I for a shot I in normalised DN;
* ``meta["noise"]`` (lfcam simulate: the Eq. 36 sensor, None when noiseless);
* ``meta["sensor"]`` with a full well and read noise (the simulated bench's true calibration),
  at each shot's camera gain g: var(I) = g²·var_Eq.36(I/g);

and divided by the number of frames averaged per shot.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from optics import modulation, noise as noise_mod
from optics.layout import psi_to_channels
from optics.modulation import CCM_MODELS
from optics.sensing import SensingOperator

# relative noise σ/I below which shots count as noiseless: a 14-bit ADC alone gives ~2e-5 at half
# scale, the paper's low noise ~1e-2 (shot noise at half the full well)
NOISELESS_NOISE = 1e-3
# The data residual ‖I − ΨV̂‖/‖I‖ of the noiseless model's quick pass (its consistency projection
# fits noiseless in-family shots): on 128² crops of Begonia and dead leaves at N = 3 (docs/camera.md)
# 7e-6 … 8e-4 noiseless, 1.3e-3 … 2.4e-3 at the paper's low noise, 0.12 on interpolated ψ with low
# noise (a collapse). The robust model's own residual does not separate them (dead leaves noiseless
# 1.2e-2, Begonia at low noise 4.7e-3). With no noise model recorded the residual alone must show
# noiseless shots (below NOISELESS_RESIDUAL); with tiny predicted noise it need only show no misfit.
NOISELESS_RESIDUAL = 1e-3
MISFIT_RESIDUAL = 1e-2
RESIDUAL_CROP = 64

# The safer method where the learned models are outside what they survive.
HQS_TV = "hqs-tv"
# Noise range: the Eq. 36 gain of training shots as noisy as these below which the shipped robust
# model falls below hqs-tv. Measured on 48×64 crops of Begonia and dead leaves 1 (seed 0, the
# stability sweep's, benchmarks/domain_choice.py): the gain where switching to hqs-tv stops losing
# more on one scene than it saves on the other. N = 3, cf-hqs-n3 − hqs-tv in dB, Begonia / dead
# leaves: g = 0.25 −0.6 / +3.9, 0.2 −2.0 / +3.2, 0.15 −3.4 / +2.6, 0.1 −5.5 / +1.0, so the limit lies
# between 0.2 and 0.15. N = 2, cf-hqs-n2: g = 0.2 −0.3 / +3.6, 0.15 −1.6 / +3.1, 0.1 −3.9 / +1.8.
# N = 1, cf-hqs-n1: g = 0.1 +0.0 / +3.1, 0.07 −1.3 / +2.5, 0.05 −2.8 / +1.6 (the net of the two
# scenes changes sign at g ≈ 0.06).
NOISE_LIMIT_GAIN = {"cf-hqs-n1": 0.06, "cf-hqs-n2": 0.12, "cf-hqs-n3": 0.17}
# Other models (adapted or camera-trained ones): their card's lowest training gain
# times this factor, cf-hqs-n3's (trained with "none" and "low", g = 1, it holds to g ≈ 0.17).
NOISE_RANGE = 0.17
# Misfit: the robust model's residual on noiseless in-family shots (its own misfit, the largest of
# the ordinary cases: dead leaves 1 at N = 1, 8e-3 … 1.3e-2) and the share of the relative noise σ
# that its residual keeps (N = 3: 0.42 … 0.48 on Begonia at g = 0.1 … 0.07, 0.24 … 0.28 on dead
# leaves; N = 1: 0.15 or less). The residual these explain is √(floor² + (share·σ)²), and
# MISFIT_RATIO times that is a misfit. The ratio on 48×64 crops (docs/camera.md): ordinary cases
# (ψ families × none/low noise, camera-family draws, lfcam demo benches) 0.25 … 1.18;
# misregistration 0.5 … 2 px 1.37 … 11.8 (1.37: dead leaves at N = 1 and 0.5 px, where cf-hqs-n1
# still beats hqs-tv, so it is left below the threshold). At N = 2: ordinary 0.26 … 0.96,
# misregistration 2.47 … 8.32.
ROBUST_RESIDUAL_FLOOR = 1.2e-2
NOISE_RESIDUAL_SHARE = 0.45
MISFIT_RATIO = 2.0
# families a noiseless model serves beyond its own when the shots are known to be noiseless, per N,
# where measured: at N = 3 it beats the robust model on each (Begonia 128², docs/camera.md); at N = 1
# and 2 on pinhole ψ (30.6 against 29.8 dB, 34.6 against 32.6; Begonia 48×64) but not on interpolated
# ψ, where cf-hqs-n1-noiseless collapses even without noise (14.1 against 29.4 dB; docs/stability.md)
# and cf-hqs-n2-noiseless loses 5.9 dB (23.6 against 29.4).
MASK_FAMILIES = {1: ("independent", "pinhole"), 2: ("independent", "pinhole"),
                 3: ("independent", "interpolated", "pinhole")}


@dataclass
class ModelDomain:
    """What a model was trained on: ``families`` (CCM models of ψ), ``noiseless`` (its recipe
    assumes noiseless shots), ``calibration_sha256`` (adapted to one calibration, else None)."""

    name: str
    families: tuple[str, ...]
    noiseless: bool
    calibration_sha256: str | None = None


@dataclass
class Choice:
    """The model to use (None: there is none to choose, or ``method`` needs none), the one-line
    reason, warnings (a forced model outside its domain, shots that do not fit the calibration)
    and ``method``: another method to use instead (hqs-tv), else None."""

    model: str | None
    reason: str
    warnings: list[str] = field(default_factory=list)
    facts: dict = field(default_factory=dict)
    # the method to use instead of the one asked for (hqs-tv where no learned model is safe), else None
    method: str | None = None


def _config_and_card(name_or_path: str | Path) -> tuple[dict, dict]:
    from recon.models import resolve

    d = json.loads(resolve(name_or_path).with_suffix(".json").read_text())
    return d.get("config", {}), d.get("card", {})


def model_domain(name_or_path: str | Path) -> ModelDomain:
    """A model's domain, read from its card and config."""
    from recon.data import as_choices

    config, card = _config_and_card(name_or_path)
    adapted = card.get("adapted") or {}
    if adapted:
        return ModelDomain(str(name_or_path), tuple(adapted.get("families") or ("unknown",)), False,
                           adapted.get("calibration_sha256"))
    if card.get("psi") == "camera":
        kinds = (card.get("camera") or {}).get("kinds") or {"interpolated": 1, "pinhole": 1, "independent": 1}
        families = tuple(k for k, p in kinds.items() if p > 0)
        noisy = True
    else:
        families = tuple(dict.fromkeys(as_choices(card.get("ccm", "independent"))))
        # a card that does not say what noise it trained on is not taken to assume noiseless shots
        noisy = any(n != "none" for n in as_choices(card["noise"])) if "noise" in card else True
    noiseless = int(config.get("consistency_steps", 0) or 0) > 0 or not noisy
    return ModelDomain(str(name_or_path), families, noiseless)


def psi_family(meta: dict) -> str:
    """The CCM family of a calibration's ψ from its meta (``unknown`` when it does not say)."""
    m = meta.get("model") or {}
    for key in ("ccm", "model"):
        if m.get(key) in CCM_MODELS:
            return m[key]
    kind = (m.get("parametric_fit") or {}).get("kind")
    return kind if kind in CCM_MODELS else "unknown"


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# noise: predicted by the calibration, and measured by the data residual
# ---------------------------------------------------------------------------------------------

def _shot_records(session_dir: str | Path):
    from lfio.session import Session

    s = Session.open(session_dir, verify=False)
    recs = s.by_role("shot")
    n = sorted({r.shot for r in recs})
    return [[r for r in recs if r.shot == k] for k in n]


def photon_transfer_coefficients(meta: dict) -> tuple[float, float] | None:
    """``(a, b)`` of the calibration's photon-transfer fit, var(I) = a + b·I for a shot I in normalised
    DN at the exposure ψ refers to (a = read_var·t_p², b = shot_slope·t_p); None where none is recorded."""
    nm = meta.get("noise_model") or {}
    if "read_var" in nm and "shot_slope" in nm and nm.get("exposure_s"):
        tp = float(nm["exposure_s"])
        return float(nm["read_var"]) * tp ** 2, float(nm["shot_slope"]) * tp
    return None


def predicted_noise(shots: np.ndarray, meta: dict, session_dir: str | Path | None) -> tuple[float | None, str]:
    """The relative noise σ/I that the calibration's noise model predicts for ``shots [N, H, W]``
    (normalised DN, before any scaling), and where that figure comes from; (None, why) when the
    calibration records no noise model. ``session_dir`` None: one frame per shot at gain 1 (shots
    built in memory, as the stability sweeps build them)."""
    per_shot = _shot_records(session_dir) if session_dir is not None else None
    good = shots > 0
    if not good.any():
        return None, "the shots are dark"
    var = np.zeros_like(shots, dtype=np.float64)
    ab = photon_transfer_coefficients(meta)
    if ab is not None:
        var[:] = ab[0] + ab[1] * np.clip(shots, 0, None)
        source = "the calibration's photon transfer"
    elif "noise" in meta:
        if meta["noise"] is None:
            return 0.0, "simulated without noise"
        sn = noise_mod.SensorNoise(**meta["noise"])
        var[:] = noise_mod.variance(torch.from_numpy(shots.astype(np.float64)), sn).numpy()
        source = "the simulation's sensor"
    elif isinstance(meta.get("sensor"), dict) and {"full_well", "read_noise"} <= set(meta["sensor"]):
        s = meta["sensor"]
        for n in range(len(shots)):
            g = float(per_shot[n][0].gain or 1.0) if per_shot else 1.0
            sn = noise_mod.SensorNoise(gain=g, bits=int(s.get("bits", 14)), full_well=float(s["full_well"]),
                                       read_noise=float(s["read_noise"]))
            var[n] = g ** 2 * noise_mod.variance(torch.from_numpy(shots[n].astype(np.float64) / g), sn).numpy()
        source = "the sensor model"
    else:
        return None, "the calibration records no noise model"
    if per_shot:
        frames = np.array([sum(max(1, int(r.frames_averaged)) for r in recs) for recs in per_shot], np.float64)
        var /= frames.reshape(-1, 1, 1)[: len(var)]
    return float(math.sqrt(var[good].mean()) / shots[good].mean()), source


def _central(shape: tuple[int, int], size: int) -> tuple[slice, slice]:
    H, W = shape
    h, w = min(H, size), min(W, size)
    y, x = (H - h) // 2 // 2 * 2, (W - w) // 2 // 2 * 2    # even: keep the Bayer phase
    return slice(y, y + h), slice(x, x + w)


def residual_level(shots: np.ndarray, psi, method, crop: int = RESIDUAL_CROP) -> float:
    """The relative data residual ‖I − ΨV̂‖ / ‖I‖ of ``method`` on a central crop of the sensor
    (away from the crop's own border, where the reconstruction lacks context)."""
    from lfio.calibration import CompactPsi

    rows, cols = _central(shots.shape[1:], crop)
    p = psi.dense(rows, cols) if isinstance(psi, CompactPsi) else np.asarray(psi)[:, :, :, rows, cols]
    I = torch.from_numpy(np.ascontiguousarray(shots[:, rows, cols]))[None]
    P = psi_to_channels(torch.from_numpy(np.ascontiguousarray(p)))[None]
    with torch.no_grad():
        V = method(I, P)
        r = I - SensingOperator(P).A(V)
    b = min(4, I.shape[-1] // 4, I.shape[-2] // 4)
    inner = (slice(None), slice(None), slice(b, I.shape[-2] - b), slice(b, I.shape[-1] - b))
    return float(r[inner].norm() / I[inner].norm().clamp_min(1e-12))


def equivalent_gain(noise_rel: float, shots: np.ndarray, views: tuple[int, int]) -> float:
    """The Eq. 36 gain g at which training shots of the signal level of ``shots [N, H, W]``
    (training scale, as the network sees them) have the relative noise ``noise_rel`` (σ/I as
    :func:`predicted_noise` gives it); inf for noiseless shots.

    Training shots reach the sensor at ``aperture_fraction · Σ ψL`` (1 = full well at gain 1), and
    the network is handed them at the training scale, so a shot at the training scale stands for a
    sensor signal of ``aperture_fraction`` times it. The mean of Eq. 36's variance is linear in I,
    so the mean signal alone fixes σ/I at each g; σ/I falls as g grows, and g is found by bisection
    in log g."""
    if not noise_rel > 0:
        return math.inf
    good = shots > 0
    mean = float(shots[good].mean()) * modulation.aperture_fraction(views) if good.any() else 0.0
    if not mean > 0:
        return math.inf

    def rel(g: float) -> float:
        v = noise_mod.variance(torch.tensor(mean, dtype=torch.float64), noise_mod.SensorNoise(gain=g))
        return float(v.sqrt()) / mean

    lo, hi = math.log(1e-4), math.log(1e4)
    if noise_rel >= rel(math.exp(lo)):
        return math.exp(lo)
    if noise_rel <= rel(math.exp(hi)):
        return math.inf
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if rel(math.exp(mid)) > noise_rel else (lo, mid)
    return math.exp((lo + hi) / 2)


def trained_gain(card: dict) -> float | None:
    """The lowest Eq. 36 / 37 gain a model's card says it was trained at (``low`` 1, ``high`` 0.33,
    ``g=X`` X, a camera family's lowest gain); None where it trained without noise only, or the
    card does not say."""
    from recon.data import as_choices

    gains = []
    if card.get("psi") == "camera":
        gains.append(float(((card.get("camera") or {}).get("gain") or [0.25])[0]))
    for n in as_choices(card.get("noise", "none")):
        try:
            sn = noise_mod.parse(n)
        except ValueError:
            continue
        if sn is not None:
            gains.append(sn.gain)
    return min(gains) if gains else None


def noise_limit(name: str | Path) -> tuple[float | None, str]:
    """The gain (as :func:`equivalent_gain`) below which model ``name`` is taken to fall below
    hqs-tv, and where that figure comes from; (None, why) where nothing says."""
    key = Path(str(name)).stem if str(name).endswith(".safetensors") else str(name)
    if key in NOISE_LIMIT_GAIN:
        return NOISE_LIMIT_GAIN[key], "measured"
    try:
        _, card = _config_and_card(name)
    except (OSError, ValueError):
        return None, "no card"
    g = trained_gain(card)
    if g is None:
        return None, "its card records no noisy training"
    return g * NOISE_RANGE, f"trained down to g = {g:.2g}"


def expected_residual(noise_rel: float | None) -> float:
    """The robust model's data residual that its own misfit and noise σ/I explain."""
    return math.hypot(ROBUST_RESIDUAL_FLOOR, NOISE_RESIDUAL_SHARE * (noise_rel or 0.0))


def misfit_ratio(residual: float, noise_rel: float | None) -> float:
    """The robust model's data residual over what its own misfit and the predicted noise explain
    (:func:`expected_residual`); ≥ :data:`MISFIT_RATIO` is a misfit."""
    return residual / expected_residual(noise_rel)


def _quick(name: str, device: str):
    """A model for the residual pass: the named one without its self-ensemble (speed)."""
    from recon.methods import LearnedMethod
    from recon.models import load_model

    net = load_model(name, device)
    net.config.self_ensemble = 1
    return LearnedMethod(net, name)


# ---------------------------------------------------------------------------------------------
# adapted models
# ---------------------------------------------------------------------------------------------

def adapted_model_dirs(calibration: str | Path) -> list[Path]:
    """Where adapted models are looked for: the calibration's folder, ``./models`` and the folders
    in ``$LFCAM_MODELS`` (os.pathsep-separated), each with its immediate subfolders."""
    roots = [Path(calibration).resolve().parent, Path.cwd() / "models"]
    roots += [Path(p) for p in os.environ.get("LFCAM_MODELS", "").split(os.pathsep) if p]
    out: list[Path] = []
    for r in roots:
        if not r.is_dir():
            continue
        for d in [r, *sorted(q for q in r.iterdir() if q.is_dir())]:
            if (d / "model.json").is_file() and d not in out:
                out.append(d)
    return out


def find_adapted(calibration: str | Path, n_shots: int, sha=None) -> tuple[Path | None, list[Path]]:
    """The adapted model (its ``model.safetensors``) whose card names this calibration's sha256
    and N, and the adapted models found for other calibrations. ``sha``: a callable giving the
    calibration's sha256 (called only when an adapted model is found)."""
    match, others = None, []
    for d in adapted_model_dirs(calibration):
        try:
            card = json.loads((d / "model.json").read_text()).get("card", {})
        except (OSError, json.JSONDecodeError):
            continue
        ad = card.get("adapted")
        if not ad or not (d / "model.safetensors").is_file():
            continue
        digest = sha() if sha else file_sha256(calibration)
        if ad.get("calibration_sha256") == digest and n_shots in (card.get("n_shots") or [n_shots]):
            match = match or d / "model.safetensors"
        else:
            others.append(d / "model.safetensors")
    return match, others


# ---------------------------------------------------------------------------------------------
# the choice
# ---------------------------------------------------------------------------------------------

def _fmt(x: float | None) -> str:
    return "unknown" if x is None else "none" if x == 0 else f"{x:.2%}" if x >= 1e-3 else f"{x:.1e}"


def choose(method: str, n_shots: int, shots: np.ndarray, psi, meta: dict, calibration: str | Path,
           session_dir: str | Path | None, training_scale: float, forced: str | None = None,
           device: str = "cpu", safe: bool = True) -> Choice:
    """Pick (or check) the learned model for a capture, or hqs-tv where no learned model is safe.

    ``shots [N, H, W]`` and ``psi`` as :func:`recon.pipeline.load_inputs` returns them (scaled by
    ``training_scale``); ``meta`` the calibration's meta; ``session_dir`` None for shots built in
    memory (one frame per shot). ``forced``: the model the user named. ``safe`` False leaves out
    the misfit and noise-range rules (the choice as it was without them, for comparison)."""
    from recon.methods import shipped_models  # as the method factory sees them
    from recon.models import ModelError

    robust = f"{method}-n{n_shots}"
    noiseless = f"{robust}-noiseless"
    probe = f"cf-hqs-n{n_shots}"      # the misfit rule's thresholds are this model's residuals
    views = tuple(int(v) for v in psi.shape[1:3])
    family = psi_family(meta)
    raw = shots / training_scale
    noise, noise_source = predicted_noise(raw, meta, session_dir)
    facts = {"psi_family": family, "predicted_noise": noise, "noise_source": noise_source}

    def sha() -> str:   # hashed only when an adapted model is in play (a calibration may be gigabytes)
        if "calibration_sha256" not in facts:
            facts["calibration_sha256"] = file_sha256(calibration)
        return facts["calibration_sha256"]

    def residual(name: str) -> float:
        """The residual of ``name``'s quick pass (the noiseless model's, for its domain)."""
        if "residual" not in facts:
            facts["residual"] = residual_level(shots, psi, _quick(name, device))
            facts["residual_model"] = name
        return facts["residual"]

    def misfit() -> str | None:
        """The warning for shots that the calibrated ψ does not explain, else None."""
        if not safe or probe not in shipped_models():
            return None
        if "misfit_ratio" not in facts:
            facts["robust_residual"] = residual_level(shots, psi, _quick(probe, device))
            facts["misfit_ratio"] = misfit_ratio(facts["robust_residual"], noise)
        r = facts["misfit_ratio"]
        if r < MISFIT_RATIO:
            return None
        explains = (f"its own misfit and the predicted noise ({_fmt(noise)}) explain" if noise
                    else "its own misfit explains" + (" (no noise model recorded)" if noise is None else ""))
        return (f"the shots do not fit the calibration: {probe}'s data residual is {_fmt(facts['robust_residual'])}, "
                f"{r:.1f}x what {explains} (a misfit from {MISFIT_RATIO:g}x); recalibrate, check the "
                f"mask registration (docs/calibration.md), or flag defective pixels (bad_pixels)")

    def beyond_range(name: str) -> str | None:
        """Why the predicted noise is beyond what model ``name`` survives, else None."""
        if not safe or not noise:
            return None
        limit, source = noise_limit(name)
        if limit is None:
            return None
        if "equivalent_gain" not in facts:
            facts["equivalent_gain"] = equivalent_gain(noise, shots, views)
        g = facts["equivalent_gain"]
        if g >= limit:
            return None
        return (f"{noise_source} predicts {_fmt(noise)} noise, that of training shots at gain {g:.2g}, below "
                f"{Path(name).name}'s limit g = {limit:.2g} ({source})")

    if forced is not None:
        try:
            dom = model_domain(forced)
        except ModelError:
            raise
        warns = []
        if dom.calibration_sha256 and dom.calibration_sha256 != sha():
            warns.append(f"model {forced} was adapted to another calibration "
                         f"(sha256 {dom.calibration_sha256[:12]}…, this one {sha()[:12]}…); expect lower quality")
        tiny = (noise is not None and noise < NOISELESS_NOISE and dom.noiseless
                and family in MASK_FAMILIES.get(n_shots, ()))
        if family != "unknown" and "unknown" not in dom.families and family not in dom.families and not tiny:
            warns.append(f"model {forced} was trained on {'/'.join(dom.families)} ψ, the calibration's ψ is "
                         f"{family}; expect lower quality")
        if dom.noiseless:
            bar = NOISELESS_RESIDUAL if noise is None else MISFIT_RESIDUAL
            if (noise is not None and noise >= NOISELESS_NOISE) or residual(forced) >= bar:
                warns.append(f"model {forced} assumes noiseless shots, but these are outside that domain (predicted "
                             f"noise {_fmt(noise)}, data residual {_fmt(residual(forced))}); it may collapse: "
                             f"leave --model out for the automatic choice")
        else:
            why = beyond_range(forced)
            if why:
                warns.append(f"model {forced} is outside its noise range: {why}; hqs-tv is safer here: leave "
                             f"--model out for the automatic choice")
        w = misfit()
        if w:
            warns.append(w)
        return Choice(forced, f"model {forced} as asked (--model)", warns, facts)

    w = misfit()
    if w:
        return Choice(None, f"{HQS_TV}: the shots do not fit the calibration ({probe}'s data residual "
                            f"{facts['misfit_ratio']:.1f}x what noise explains); learned models fall below hqs-tv "
                            f"on such shots", [w], facts, HQS_TV)
    match, others = find_adapted(calibration, n_shots, sha)
    facts["other_adapted"] = [str(p) for p in others]
    if match is not None:
        return Choice(str(match), f"model {match.parent.name} adapted to this calibration "
                                  f"(sha256 {sha()[:12]}…)", [], facts)
    if robust not in shipped_models():
        return Choice(None, f"no shipped {method} model for N = {n_shots}", [], facts)

    def robust_or_safer(reason: str) -> Choice:
        why = beyond_range(robust)
        if why:
            return Choice(None, f"{HQS_TV}: not {robust} because {why}; hqs-tv holds at such noise",
                          [], facts, HQS_TV)
        return Choice(robust, reason, [], facts)

    if noiseless in shipped_models():
        dom = model_domain(noiseless)
        why_not = []
        if noise is not None and noise >= NOISELESS_NOISE:
            why_not.append(f"{noise_source} predicts {_fmt(noise)} noise")
        elif family not in dom.families and (noise is None or family not in MASK_FAMILIES.get(n_shots, ())):
            why_not.append(f"ψ is {family}, it was trained on {'/'.join(dom.families)}"
                           + (" (and no noise model is recorded)" if noise is None else ""))
        bar = NOISELESS_RESIDUAL if noise is None else MISFIT_RESIDUAL
        if not why_not and residual(noiseless) >= bar:
            why_not.append(f"its data residual is {_fmt(residual(noiseless))} (needs < {_fmt(bar)}"
                           + (", no noise model recorded)" if noise is None else ")"))
        if not why_not:
            return Choice(noiseless, f"{noiseless}: {family} ψ, predicted noise {_fmt(noise)} ({noise_source}), "
                                     f"data residual {_fmt(residual(noiseless))}", [], facts)
        return robust_or_safer(f"{robust} (robust): not {noiseless} because " + "; ".join(why_not))
    return robust_or_safer(f"{robust}: the shipped model for N = {n_shots}")


def read_meta(calibration: str | Path) -> dict:
    """A calibration file's meta alone (the ψ array is not read)."""
    with np.load(calibration, allow_pickle=False) as z:
        return json.loads(str(z["meta"]))


def choose_for(method: str, inputs, calibration: str | Path, session_dir: str | Path,
               forced: str | None = None, device: str = "cpu", safe: bool = True) -> Choice:
    """:func:`choose` for the :class:`recon.pipeline.Inputs` of a session and its calibration."""
    return choose(method, inputs.shots.shape[0], inputs.shots, inputs.psi, read_meta(calibration), calibration,
                  session_dir, float(inputs.meta["training_scale"]), forced, device, safe)
