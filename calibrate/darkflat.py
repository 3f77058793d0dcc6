"""Dark and flat-field arithmetic, and bad pixels.

* Master dark: the per-pixel mean of the dark frames (DN, black level included), per exposure
  time. A frame at an exposure with no dark of its own gets the dark interpolated linearly in
  exposure (offset + dark current · t) from the darks there are; with darks at one exposure only,
  that dark serves every exposure; with no dark frame at all, the black level.
* Hot pixels: dark level far above the sensor's typical dark level (``> median + k·σ`` with σ the
  robust spread of the dark frame, and at least ``min_dn`` DN), or a temporal noise in the darks far
  above the typical one (noisy / telegraph pixels).
* Flat field: for each stage position n the mean flat, dark-subtracted, normalised and divided by
  exposure · gain · panel level: ``F_n(x) = Σ_{u,λ} ψ_n(x, u, λ)`` (the panel is radiance 1 in every
  view and colour at full level).
* Dead pixels: a flat response below ``dead_fraction`` of the median of same-colour neighbours
  (5×5 window in the colour's own sub-lattice) at every stage position.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lfio.session import SessionError

from calibrate.frames import CalibrationSession, light_of, saturation_fraction


@dataclass
class DarkModel:
    """Master darks (DN) keyed by exposure, with the linear dark-current model between them."""

    black: float
    by_exposure: dict[float, np.ndarray] = field(default_factory=dict)
    temporal_std: np.ndarray | None = None

    def at(self, exposure: float) -> np.ndarray | float:
        if not self.by_exposure:
            return self.black
        ts = sorted(self.by_exposure)
        for t in ts:
            if abs(t - exposure) <= 1e-9 * max(1.0, t):
                return self.by_exposure[t]
        if len(ts) == 1:
            return self.by_exposure[ts[0]]
        t = np.array(ts)
        stack = np.stack([self.by_exposure[k] for k in ts])
        tm = t.mean()
        slope = ((t - tm)[:, None, None] * (stack - stack.mean(0))).sum(0) / ((t - tm) ** 2).sum()
        return stack.mean(0) + slope * (exposure - tm)

    def master(self) -> np.ndarray:
        """The dark written to the calibration file: the one at the shortest exposure (DN)."""
        if not self.by_exposure:
            return None  # type: ignore[return-value]
        return self.by_exposure[min(self.by_exposure)]


def _robust_sigma(a: np.ndarray) -> float:
    med = np.median(a)
    return float(1.4826 * np.median(np.abs(a - med))) or float(a.std()) or 1.0


def master_dark(cs: CalibrationSession) -> DarkModel:
    s = cs.session
    groups: dict[float, list] = {}
    for r in cs.darks:
        state, *_ = light_of(r)
        if state not in ("off", None):
            raise SessionError(f"{cs.root}/{r.file}: dark frame taken with the light source '{state}'")
        groups.setdefault(round(float(r.exposure), 12), []).append(r)
    model = DarkModel(black=cs.black)
    stds = []
    for t, recs in groups.items():
        frames = np.stack([s.read_frame(r) for r in recs])
        model.by_exposure[t] = frames.mean(0)
        if len(recs) > 1:
            stds.append(frames.std(0, ddof=1))
    if stds:
        model.temporal_std = np.sqrt(np.mean(np.square(stds), axis=0))
    return model


def hot_pixels(dark: DarkModel, k: float = 8.0, min_dn: float = 20.0) -> np.ndarray:
    """Pixels whose dark level or dark noise is far above the sensor's typical one."""
    if not dark.by_exposure:
        return None  # type: ignore[return-value]
    hot = None
    for d in dark.by_exposure.values():
        med = np.median(d)
        h = d > med + max(k * _robust_sigma(d), min_dn)
        hot = h if hot is None else (hot | h)
    if dark.temporal_std is not None:
        ts = dark.temporal_std
        hot |= ts > np.median(ts) + max(k * _robust_sigma(ts), 3 * np.median(ts))
    return hot


def normalise(cs: CalibrationSession, dn: np.ndarray, rec, dark: DarkModel, level: float = 1.0) -> np.ndarray:
    """Normalised response per unit exposure and gain (see :mod:`calibrate.frames`)."""
    t = float(rec.exposure)
    g = float(rec.gain or 1.0)
    if not t > 0:
        raise SessionError(f"{cs.root}/{rec.file}: exposure {t} s is not positive")
    return (dn - dark.at(t)) / (cs.white - cs.black) / (t * g * level)


def _colour_index(cfa: str, shape: tuple[int, int]) -> np.ndarray:
    from optics.cfa import make

    c = make(cfa, shape).numpy()
    return c


def sublattice_median(img: np.ndarray, cfa: np.ndarray, size: int = 5) -> np.ndarray:
    """Median of each pixel's same-colour neighbours (the CFA's 2×2 sub-lattices, ``size``×``size`` there)."""
    from scipy.ndimage import median_filter

    out = np.empty_like(img)
    H, W = img.shape
    period = 2 if not (cfa == 1).all() else 1
    for py in range(period):
        for px in range(period):
            out[py::period, px::period] = median_filter(img[py::period, px::period], size=size, mode="reflect")
    return out


@dataclass
class FlatField:
    per_shot: np.ndarray           # [N, H, W] Σ_{u,λ} ψ_n per unit exposure (panel radiance 1)
    std: np.ndarray                # [N, H, W] standard error of the mean
    dead: np.ndarray               # bool [H, W]
    saturated: np.ndarray          # bool [H, W]


def flat_field(cs: CalibrationSession, dark: DarkModel, bad: np.ndarray, dead_fraction: float = 0.3) -> FlatField:
    s = cs.session
    N = cs.n_shots
    H, W = cs.shape
    cfa = _colour_index(cs.cfa, cs.shape)
    per, std = np.zeros((N, H, W)), np.zeros((N, H, W))
    sat_any = np.zeros((H, W), bool)
    excess = []
    noise_dn = float(np.median(dark.temporal_std)) if dark.temporal_std is not None else 1.0
    for n in range(N):
        frames = []
        for r in cs.flat_by_shot[n]:
            state, _, _, level = light_of(r)
            if state != "flat":
                raise SessionError(f"{cs.root}/{r.file}: flat frame recorded with the light source '{state}'")
            dn = s.read_frame(r)
            sat = dn >= cs.white - 0.5
            frac = saturation_fraction(dn, cs.white, ~bad)
            if frac > 0.01:
                raise SessionError(f"{cs.root}/{r.file}: {100 * frac:.1f}% of the pixels are saturated in this flat "
                                   f"field (DN >= white level {cs.white:g}); lower the flat exposure or panel level")
            sat_any |= sat
            excess.append(float(np.median((dn - dark.at(float(r.exposure)))[~bad])))
            frames.append(normalise(cs, dn, r, dark, level))
        f = np.stack(frames)
        per[n] = f.mean(0)
        std[n] = f.std(0, ddof=1) / np.sqrt(len(f)) if len(f) > 1 else np.nan
    if max(excess) < 5 * max(noise_dn, 1.0):
        raise SessionError(f"{cs.root}: the flat-field frames show no light ({max(excess):.3g} DN above the dark): "
                           f"the flat panel never switched on")
    dead = np.ones((H, W), bool)
    for n in range(N):
        ref = sublattice_median(per[n], cfa)
        dead &= per[n] < dead_fraction * ref
    return FlatField(per_shot=per, std=std, dead=dead, saturated=sat_any)
