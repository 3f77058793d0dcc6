"""Perturbed measurements for stability sweeps: what the camera records, and what the
reconstructor is told, when one thing departs from the conditions a method was built for.

Each perturbation takes a :class:`Scene` (a light field with a margin around the crop that is
reconstructed), a level, and a :class:`ShotsConfig` (N, CCM model, CFA, seed), and returns a
:class:`Trial`: the truth, the shots and the ψ given to the reconstructor. All physics comes
from :mod:`optics` (ψ from :mod:`optics.modulation`, Eq. 5 from :mod:`optics.sensing`, Eq. 36
from :mod:`optics.noise`); this module only decides what is rendered and what is told.

Units follow the product: the sensor sees each view's share of the aperture
(:func:`optics.modulation.aperture_fraction`), so a normalised shot is 1 at the full well at
gain 1; the shots and ψ handed to the reconstructor are then brought to the training scale
exactly as ``lfcam reconstruct`` does (:func:`recon.pipeline.training_scale`), computed from
the ψ the reconstructor is given.

Perturbations (``level`` in brackets)
-------------------------------------
``noise`` [``"none"`` or ``"g=<gain>"``]
    Eq. 36 (Poisson shot noise, read noise, clip to the full well, 14-bit rounding) at gain g.
    Larger g collects more electrons per unit of signal: g = 4 is quieter than g = 1, but clips
    every pixel whose normalised signal exceeds 1/g.
``disparity`` [d, px per view]
    the scene sheared: view (u, v) is moved by ``d·(u − u_c, v − v_c)`` pixels (rows, columns),
    so d > 0 moves a point right / down from view to view, as a nearer dead leaf does
    (``scenes.dead_leaves``'s sign). Integer d is an exact crop per view; fractional d is
    resampled (``recon.data.shear``, Lanczos-4). The truth is the sheared light field.
``psi_model`` [``"independent"``, ``"pinhole"``, ``"interpolated"``]
    the same light field through each CCM family; the reconstructor gets the true ψ.
``psi_error`` [σ, a fraction]
    the reconstructor is given ``ψ·(1 + ε)``, ε i.i.d. N(0, σ²) per element of ψ; the shots are
    rendered with the true ψ.
``misregistration`` [δ, mask pixels]
    the shots are rendered with the mask's origin moved by δ mask pixels along both axes, so
    sensor pixel x sees the mask that pixel x + δ saw (the sensor pixel pitch is one mask pixel);
    the reconstructor is given the ψ of the unmoved mask.
    A mask model is needed: the config's CCM if it is ``pinhole`` or ``interpolated``, else
    ``pinhole``.
``dead_pixels`` / ``saturated_pixels`` [fraction]
    that share of sensor pixels (exactly ``round(fraction·H·W)``, the same pixels in every shot)
    reads 0, or the full well (normalised 1); the reconstructor is not told which.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from optics import cfa as cfa_mod, modulation, noise
from optics.layout import lf_to_channels, psi_to_channels
from optics.sensing import SensingOperator
from recon.data import shear, shear_margin
from recon.pipeline import training_scale

MAX_DISPARITY = 4.0   # px per view: the margin of a Scene covers shears up to this


@dataclass(frozen=True)
class ShotsConfig:
    """How the unperturbed shots are taken.

    ``optics``: learned optics (:class:`optics.learned.LearnedOptics`) whose CFA tile and mask
    distribution replace ``cfa`` and the U(0, 1) mask, seen through ``ccm``; None for fixed optics."""

    n_shots: int = 1
    ccm: str = "independent"
    cfa: str = "RGGB"
    seed: int = 0
    optics: Any = None


@dataclass
class Scene:
    """A light field ``lf [U, V, h + 2m, w + 2m, 3]``: an ``h × w`` crop and ``m`` pixels of
    context on every side (what a shear brings into view)."""

    lf: np.ndarray
    margin: int
    name: str = ""

    @property
    def views(self) -> tuple[int, int]:
        return tuple(self.lf.shape[:2])   # type: ignore[return-value]

    @property
    def shape(self) -> tuple[int, int]:
        """``(h, w)`` of the reconstructed crop."""
        m = self.margin
        return self.lf.shape[2] - 2 * m, self.lf.shape[3] - 2 * m

    @property
    def crop(self) -> np.ndarray:
        """The unperturbed truth ``[U, V, h, w, 3]``."""
        m = self.margin
        h, w = self.shape
        return np.ascontiguousarray(self.lf[:, :, m:m + h, m:m + w], np.float32)


def scene_margin(views: tuple[int, int] = (5, 5), max_disparity: float = MAX_DISPARITY) -> int:
    """Pixels of context a :class:`Scene` needs for shears up to ``max_disparity``."""
    return shear_margin(max_disparity, views)


def make_scene(lf: np.ndarray, size: tuple[int, int] | None = None, name: str = "",
               margin: int | None = None) -> Scene:
    """The central ``size = (h, w)`` crop of ``lf [U, V, H, W, 3]`` with its margin of context
    (``size`` None: as large as the margin allows)."""
    U, V, H, W, _ = lf.shape
    m = scene_margin((U, V)) if margin is None else margin
    h, w = size if size is not None else (H - 2 * m, W - 2 * m)
    if h <= 0 or w <= 0 or h + 2 * m > H or w + 2 * m > W:
        raise ValueError(f"{name or 'light field'}: {H}x{W} pixels cannot hold a {h}x{w} crop "
                         f"with {m} pixels of context on each side")
    y, x = (H - h) // 2 - m, (W - w) // 2 - m
    return Scene(np.ascontiguousarray(lf[:, :, y:y + h + 2 * m, x:x + w + 2 * m], np.float32), m, name)


@dataclass
class Trial:
    """One perturbed measurement.

    ``truth [U, V, h, w, 3]`` the light field the shots were taken of; ``shots [N, h, w]`` and
    ``psi [N, U, V, h, w, 3]`` as the reconstructor receives them (training scale);
    ``psi_true`` the ψ the shots were rendered with, in the same units; ``info`` what was done.
    """

    truth: np.ndarray
    shots: torch.Tensor
    psi: torch.Tensor
    psi_true: torch.Tensor
    info: dict = field(default_factory=dict)


def _generators(seed: int) -> dict[str, torch.Generator]:
    """Separate streams, so that ψ is the same at every level of a sweep and only the perturbed
    quantity changes between levels."""
    return {k: torch.Generator().manual_seed(seed * 1000 + i)
            for i, k in enumerate(("psi", "noise", "defects", "error"))}


def _cfa(cfg: ShotsConfig, shape: tuple[int, int]) -> torch.Tensor:
    if cfg.optics is not None:
        with torch.no_grad():
            return cfg.optics.cfa(shape).float()
    return cfa_mod.make(cfg.cfa, shape)


def _draw_psi(cfg: ShotsConfig, views, shape, ccm: str | None = None) -> torch.Tensor:
    g = _generators(cfg.seed)["psi"]
    if cfg.optics is not None:
        with torch.no_grad():
            psi: torch.Tensor = cfg.optics.seen_through(ccm or cfg.ccm).psi(cfg.n_shots, views, shape, g)
        return psi.float()
    psi, _ = modulation.sample(ccm or cfg.ccm, cfg.n_shots, views, _cfa(cfg, shape), g)
    return psi


def sensor_shots(truth: np.ndarray, psi: torch.Tensor) -> torch.Tensor:
    """Noiseless normalised shots ``[N, h, w]`` (Eq. 5) of ``truth [U, V, h, w, 3]`` through ψ
    ``[N, U, V, h, w, 3]``, with each view carrying its share of the aperture."""
    f = modulation.aperture_fraction(truth.shape[:2])
    op = SensingOperator(psi_to_channels(psi * f)[None])
    return op.A(lf_to_channels(torch.from_numpy(truth))[None])[0]


def finish(truth: np.ndarray, shots: torch.Tensor, psi_given: torch.Tensor, psi_true: torch.Tensor,
           info: dict) -> Trial:
    """Bring sensor shots and the ψ the reconstructor is told to the training scale, as
    :func:`recon.pipeline.load_inputs` does for a real session."""
    f = modulation.aperture_fraction(truth.shape[:2])
    s = training_scale((psi_given * f).numpy(), np.ones(psi_given.shape[0], np.float32))
    return Trial(truth=truth, shots=(shots * s).float(), psi=(psi_given * (f * s)).float(),
                 psi_true=(psi_true * (f * s)).float(), info=dict(info, training_scale=s))


def _trial(scene: Scene, cfg: ShotsConfig, info: dict, truth: np.ndarray | None = None) -> Trial:
    truth = scene.crop if truth is None else truth
    psi = _draw_psi(cfg, scene.views, truth.shape[2:4])
    return finish(truth, sensor_shots(truth, psi), psi, psi, info)


# ---------------------------------------------------------------------------------------------
# The perturbations
# ---------------------------------------------------------------------------------------------

def with_noise(scene: Scene, level: str, cfg: ShotsConfig) -> Trial:
    """Shots corrupted by Eq. 36 at ``level`` (``"none"``, ``"low"``, ``"high"`` or ``"g=<gain>"``)."""
    truth = scene.crop
    psi = _draw_psi(cfg, scene.views, truth.shape[2:4])
    shots = sensor_shots(truth, psi)
    sensor = noise.parse(level)
    if sensor is not None:
        shots = noise.exact(shots, sensor, _generators(cfg.seed)["noise"])
    return finish(truth, shots, psi, psi, {"noise": level})


def with_disparity(scene: Scene, d: float, cfg: ShotsConfig) -> Trial:
    """The scene sheared by ``d`` px per view (d > 0: a point moves right / down as v / u grow)."""
    U, V = scene.views
    need = shear_margin(abs(d), (U, V))
    if need > scene.margin:
        raise ValueError(f"a shear by {d} px per view needs {need} pixels of context, the scene has {scene.margin}")
    # recon.data.shear resamples view (u, v) at x + d'·(v − v_c): a point then moves by −d'
    truth = scene.crop if d == 0 else shear(scene.lf, -float(d), scene.margin)
    return _trial(scene, cfg, {"disparity": float(d)}, truth)


def with_psi_model(scene: Scene, model: str, cfg: ShotsConfig) -> Trial:
    """The shots taken through a ψ of another CCM family; the reconstructor is given that true ψ."""
    return _trial(scene, replace(cfg, ccm=model), {"psi_model": model})


def with_psi_error(scene: Scene, sigma: float, cfg: ShotsConfig) -> Trial:
    """The reconstructor is given ``ψ·(1 + ε)``, ε ~ N(0, σ²) i.i.d. per element of ψ."""
    truth = scene.crop
    psi = _draw_psi(cfg, scene.views, truth.shape[2:4])
    eps = torch.randn(psi.shape, generator=_generators(cfg.seed)["error"], dtype=psi.dtype) * float(sigma)
    return finish(truth, sensor_shots(truth, psi), psi * (1 + eps), psi, {"psi_error": float(sigma)})


def mask_psi(cfg: ShotsConfig, views: tuple[int, int], shape: tuple[int, int], shift: float,
             max_shift: float = 2.0) -> tuple[torch.Tensor, str]:
    """ψ ``[N, U, V, h, w, 3]`` of one random mask seen with its origin moved by ``shift`` mask
    pixels along both axes (|shift| ≤ ``max_shift``; the mask drawn is the same for every shift
    up to that). Returns (ψ, the mask model used)."""
    model = cfg.ccm if cfg.ccm in ("pinhole", "interpolated") else "pinhole"
    if abs(shift) > max_shift:
        raise ValueError(f"a misregistration of {shift} px exceeds the {max_shift} px the mask is drawn for")
    geometry = cfg.optics.geometry(cfg.n_shots) if cfg.optics is not None else \
        modulation.MaskGeometry(offsets=modulation.default_offsets(cfg.n_shots))
    pad = int(np.ceil(max_shift)) + 1
    o = tuple(c + pad for c in geometry.resolved_origin(views))
    hm, wm = geometry.mask_shape(views, shape)
    if cfg.optics is not None:                 # a sample of the learned mask distribution per mask pixel
        with torch.no_grad():
            mask = cfg.optics.draw_mask((hm + 2 * pad, wm + 2 * pad), _generators(cfg.seed)["psi"]).float()
    else:
        mask = modulation.random_mask((hm + 2 * pad, wm + 2 * pad), _generators(cfg.seed)["psi"])
    moved = replace(geometry, origin=(o[0] + shift, o[1] + shift))
    psi = modulation.separable(mask, views, _cfa(cfg, shape), moved, interpolated=(model == "interpolated"))
    return psi, model


def with_misregistration(scene: Scene, delta: float, cfg: ShotsConfig) -> Trial:
    """Shots rendered with the mask shifted by ``delta`` mask pixels (both axes); the reconstructor
    is given the ψ of the unshifted mask."""
    truth = scene.crop
    shape = truth.shape[2:4]
    psi_told, model = mask_psi(cfg, scene.views, shape, 0.0)
    psi_true = psi_told if delta == 0 else mask_psi(cfg, scene.views, shape, float(delta))[0]
    return finish(truth, sensor_shots(truth, psi_true), psi_told, psi_true,
                  {"misregistration": float(delta), "psi_model": model})


def defect_mask(shape: tuple[int, int], fraction: float, seed: int) -> torch.Tensor:
    """Bool ``[h, w]`` with exactly ``round(fraction·h·w)`` pixels set, drawn without replacement."""
    if not 0 <= fraction <= 1:
        raise ValueError(f"a defect fraction must lie in [0, 1], not {fraction}")
    h, w = shape
    k = int(round(fraction * h * w))
    order = torch.randperm(h * w, generator=_generators(seed)["defects"])
    bad = torch.zeros(h * w, dtype=torch.bool)
    bad[order[:k]] = True
    return bad.reshape(h, w)


def _with_defects(scene: Scene, fraction: float, cfg: ShotsConfig, value: float, kind: str) -> Trial:
    truth = scene.crop
    psi = _draw_psi(cfg, scene.views, truth.shape[2:4])
    shots = sensor_shots(truth, psi)
    bad = defect_mask(truth.shape[2:4], fraction, cfg.seed)
    shots = torch.where(bad, torch.as_tensor(value, dtype=shots.dtype), shots)
    return finish(truth, shots, psi, psi, {kind: float(fraction), "defects": int(bad.sum())})


def with_dead_pixels(scene: Scene, fraction: float, cfg: ShotsConfig) -> Trial:
    """A share ``fraction`` of sensor pixels reads 0 in every shot."""
    return _with_defects(scene, fraction, cfg, 0.0, "dead_pixels")


def with_saturated_pixels(scene: Scene, fraction: float, cfg: ShotsConfig) -> Trial:
    """A share ``fraction`` of sensor pixels reads the full well (normalised 1) in every shot."""
    return _with_defects(scene, fraction, cfg, 1.0, "saturated_pixels")


PERTURBATIONS = {
    "noise": with_noise,
    "disparity": with_disparity,
    "psi_model": with_psi_model,
    "psi_error": with_psi_error,
    "misregistration": with_misregistration,
    "dead_pixels": with_dead_pixels,
    "saturated_pixels": with_saturated_pixels,
}


def perturb(name: str, scene: Scene, level, cfg: ShotsConfig) -> Trial:
    """Apply perturbation ``name`` (a key of :data:`PERTURBATIONS`) at ``level``."""
    if name not in PERTURBATIONS:
        raise ValueError(f"unknown perturbation {name!r}; expected one of {', '.join(PERTURBATIONS)}")
    return PERTURBATIONS[name](scene, level, cfg)
