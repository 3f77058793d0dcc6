"""Dark and flat-field arithmetic, and bad pixels.

* Zero clipping (Eq. 36 clips the electrons at 0, before the read-out offset): where about half of
  a dark frame's samples sit exactly at the sub-lattice's minimum DN, the sensor clips at that level.
  A clipped sample then stands for "read noise below the clip", and is replaced by the conditional
  mean of a zero-mean Gaussian below zero, ``clip − σ·√(2/π)`` (σ from the unclipped half of the
  darks: ``E[y²] = σ²/2``), in *every* frame before it is averaged or subtracted (:meth:`DarkModel.declip`).
  Without this the dark mean is ``clip + σ/√(2π)`` (≈ 0.4 σ_rd above the black level) while a
  well-lit pixel is not clipped at all, so plain dark subtraction takes ≈ 0.4 σ_rd too much from
  every lit pixel (measured on the sim bench: −0.004 per second of exposure in ψ units at 0.2 s, 0.4–5 %
  of ψ, the largest systematic error of the calibration). With the substitution the bias is
  ≤ 0.045 σ at any signal level (exact at 0 and for signals ≫ σ).
* Master dark: the per-pixel mean of the (declipped) dark frames (DN, black level included), per exposure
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

from calibrate.frames import CalibrationSession, light_of, saturation_fraction
from lfio.session import SessionError


@dataclass
class DarkModel:
    """Master darks (DN) keyed by exposure, with the linear dark-current model between them."""

    black: float
    by_exposure: dict[float, np.ndarray] = field(default_factory=dict)
    temporal_std: np.ndarray | None = None
    clip_level: np.ndarray | None = None      # [H, W] DN where the sensor clips (None: no clipping found)
    clip_fill: np.ndarray | None = None       # [H, W] DN substituted for a clipped sample
    read_sigma_dn: float | None = None

    def declip(self, dn: np.ndarray) -> np.ndarray:
        """A frame (DN) with its zero-clipped samples replaced by the conditional mean below the clip."""
        if self.clip_level is None:
            return dn
        if getattr(self, "_clip32", None) is None:
            self._clip32 = ((self.clip_level + 0.5).astype(np.float32), self.clip_fill.astype(np.float32))
        dn = np.asarray(dn, np.float32)
        return np.where(dn <= self._clip32[0], self._clip32[1], dn)

    def at32(self, exposure: float):
        """:meth:`at` in float32 (cached per exposure): the per-frame arithmetic does not need float64."""
        cache = self.__dict__.setdefault("_at32", {})
        key = round(float(exposure), 12)
        if key not in cache:
            d = self.at(exposure)
            cache[key] = np.asarray(d, np.float32) if isinstance(d, np.ndarray) else np.float32(d)
        return cache[key]

    def to_json(self) -> dict:
        return {"zero_clip": self.clip_level is not None,
                "read_sigma_dn": None if self.read_sigma_dn is None else round(self.read_sigma_dn, 3)}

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
    raw = {t: np.stack([s.read_frame(r) for r in recs]).astype(np.float64) for t, recs in groups.items()}
    if raw:
        _find_clip(model, raw[min(raw)])
    for t, recs in groups.items():
        frames = model.declip(raw[t])
        model.by_exposure[t] = frames.mean(0)
        if len(recs) > 1:
            stds.append(frames.std(0, ddof=1))
    if stds:
        model.temporal_std = np.sqrt(np.mean(np.square(stds), axis=0))
    return model


def _find_clip(model: DarkModel, frames: np.ndarray, min_fraction: float = 0.2) -> None:
    """Detect zero clipping in dark frames ``[R, H, W]`` per CFA sub-lattice (see the module docstring)."""
    R, H, W = frames.shape
    level = np.zeros((H, W))
    fill = np.zeros((H, W))
    sig = []
    for py in range(2):
        for px in range(2):
            sub = frames[:, py::2, px::2]
            if sub.size == 0:
                continue
            pix = np.median(sub, 0)
            typical = pix <= np.median(pix) + 5 * max(_robust_sigma(pix), 1.0)      # not hot
            v = sub[:, typical]
            lo = float(v.min())
            if float((v <= lo + 0.5).mean()) < min_fraction:
                return                                        # no clipping: plain dark subtraction
            y = v - lo
            s = float(np.sqrt(2.0 * (y ** 2).mean()))
            sig.append(s)
            level[py::2, px::2] = lo
            fill[py::2, px::2] = lo - s * np.sqrt(2.0 / np.pi)
    model.clip_level, model.clip_fill = level, fill
    model.read_sigma_dn = float(np.mean(sig)) if sig else None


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
    return (dark.declip(dn) - dark.at32(t)) * np.float32(1.0 / ((cs.white - cs.black) * t * g * level))


def _colour_index(cfa: str, shape: tuple[int, int]) -> np.ndarray:
    from optics.cfa import make

    c = make(cfa, shape).numpy()
    return c


def sublattice_median(img: np.ndarray, cfa: np.ndarray, size: int = 5) -> np.ndarray:
    """Median of each pixel's same-filter neighbours (the CFA's k×k sub-lattices: 2×2 Bayer, 4×4 a learned
    tile; ``size``×``size`` there)."""
    from scipy.ndimage import median_filter

    from optics.cfa import period_of

    out = np.empty_like(img)
    H, W = img.shape
    period = period_of(cfa)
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
