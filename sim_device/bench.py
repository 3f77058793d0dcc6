"""The simulated optical bench: one shared optical state for the simulated devices.

Light path: scene light field (or the calibration light) → colour-coded mask on the stage →
CFA (Bayer, or with ``optics`` a learned periodic one) → sensor (vignetting × PRNU, Eq. 36 noise from :func:`optics.noise.exact`, hot pixels
with dark current, dead pixels, black level, 16-bit container).

Everything physical comes from :mod:`optics`: ψ is :func:`optics.modulation.interpolated` (or
``pinhole``) of the bench's mask with a :class:`optics.modulation.MaskGeometry` whose single
offset is the stage's *true* carriage position converted to mask pixels:

    offset_px[a] = (true_steps[a] · resolution_um − mask_zero_um[a]) / mask_pitch_um

(rows = stage axis 1, columns = stage axis 2). The read-back position the driver records differs
from the carriage by the hidden backlash (see :mod:`sim_device.zaber_emulator`).

Learned optics (``optics``, a :class:`optics.learned.LearnedOptics`): the sensor's CFA is the learned
tile (its spec ``periodic:4x4:…``, rounded as ``lfcam export-optics`` writes ``cfa.csv``, is the
sensor's ``cfa``), and the mask is the instance of 𝒟 drawn from ``optics_seed``
(:meth:`~optics.learned.LearnedOptics.mask_instance`, the 16-bit values of export-optics' ``mask.png``
for this mask's shape: ``lfcam export-optics MODEL --sensor HxW --views U --travel-px 16 --seed S``),
instead of a U(0, 1) mask; the view shift is the optics' own.

Sensor model and units (DN = digital numbers of the raw mosaic):

* expected normalised signal ``I(x) = t · Σ_{u,v,c} ψ_eff(x,u,v,c) · L(x,u,v,c) + t · dark_rate(x)``
  with t the exposure (s) and ``ψ_eff = ψ · vignetting · PRNU`` (0 at dead pixels);
* one frame: ``DN = min(white, black + round(exact(I, SensorNoise(gain=g)) · g · B))`` with ``B = 2^bits − 1``,
  so the expected ``(DN − black) / (white − black) ≈ g · I`` and ``white = round(black) + B`` (a 14-bit ADC
  range above the black pedestal, stored in a 16-bit container). Eq. 36 clips electrons at 0, so a dark
  frame sits ≈ 0.4·σ_rd e⁻ (≈ 13 DN) above black: subtract dark frames, not the black level;
* dead pixels read ``black``; hot pixels have a large dark current (removed by dark frames).

Light state: with the calibration light off the sensor sees the scene ``lf`` (radiance in
[0, 1] × ``scene_radiance``). Point LED k (view (u, v)) lit at drive (r, g, b) sends radiance
``led_radiance · led_gain[u, v, c] · drive_c/255`` into view (u, v) only; the flat panel sends
``drive_c/255`` (radiance 1 at full drive) into every view. ``led_gain`` ~ U(1 − spread, 1 + spread),
unknown to the calibration. When anything is lit, or ``covered`` is set (lens cap, or the calibration
light mounted in front of the lens), the scene does not reach the sensor.
"""
from __future__ import annotations

import json
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from optics import cfa as cfa_mod, modulation, noise


@dataclass
class SensorModel:
    """Sensor parameters. ``black_level``: DN, scalar or 4 values for the 2×2 CFA tile (row-major);
    ``bits``: ADC bits (``white = black + 2^bits − 1``); ``full_well`` e⁻ and ``read_noise`` e⁻ as in
    Eq. 36; ``prnu`` σ of the per-pixel gain; ``vignetting`` relative fall-off at the corners;
    ``n_hot``/``n_dead`` defect counts; ``hot_rate``: dark current of a hot pixel (normalised units per s);
    ``dark_rate``: of a normal pixel."""

    bits: int = 14
    full_well: float = 2e4
    read_noise: float = 40.0
    black_level: float | tuple[float, float, float, float] = 512.0
    prnu: float = 0.01
    vignetting: float = 0.25
    n_hot: int = 4
    n_dead: int = 3
    hot_rate: float = 2.0
    dark_rate: float = 0.0

    @property
    def levels(self) -> int:
        return 2 ** self.bits - 1

    def to_json(self) -> dict:
        d = asdict(self)
        if isinstance(self.black_level, tuple):
            d["black_level"] = list(self.black_level)
        return d


class Bench:
    """The shared optical state (see the module docstring).

    ``scene``: a light field ``[U, V, H, W, 3]`` array or a :func:`scenes.source.load` spec
    (default ``dead-leaves:SEED:HxW``); ``shape`` (H, W) of the sensor; ``views`` (U, V);
    ``model``: ``interpolated`` or ``pinhole``; ``mask_pitch_um``: mask pixel size at the stage (µm);
    ``mask_zero_um``: stage position (µm, per axis) where the mask offset is 0; ``max_offset_px``:
    how far the mask extends around that; ``stage_resolution_um``: µm per microstep of the stage.
    ``stage_steps``/``stage_moving`` are callables bound by the rig to the stage emulator
    (defaults: a fixed position at ``mask_zero_um``, never moving).
    """

    def __init__(self, scene: str | np.ndarray | None = None, shape: tuple[int, int] = (120, 160),
                 views: tuple[int, int] = (5, 5), cfa: str = "RGGB", model: str = "interpolated", seed: int = 0,
                 sensor: SensorModel | None = None, mask_pitch_um: float = 10.0,
                 mask_zero_um: tuple[float, float] = (500.0, 500.0), max_offset_px: float = 16.0,
                 view_shift_px: tuple[float, float] = (8.0, 8.0), stage_resolution_um: float = 0.047625,
                 led_radiance: float = 1.0, led_gain_spread: float = 0.2, scene_radiance: float = 1.0,
                 optics=None, optics_seed: int = 0, optics_source: dict | None = None):
        if model not in ("interpolated", "pinhole"):
            raise ValueError(f"sim bench model must be interpolated or pinhole, got {model!r}")
        self.shape = tuple(shape)
        self.views = tuple(views)
        if optics is not None:
            cfa = cfa_mod.periodic_spec(optics.cfa.tile)
            view_shift_px = optics.view_shift
        self.cfa_name = cfa
        self.model = model
        self.seed = seed
        self.sensor = sensor or SensorModel()
        self.mask_pitch_um = float(mask_pitch_um)
        self.mask_zero_um = tuple(float(z) for z in mask_zero_um)
        self.max_offset_px = float(max_offset_px)
        self.stage_resolution_um = float(stage_resolution_um)
        self.led_radiance = float(led_radiance)
        self.scene_radiance = float(scene_radiance)
        H, W = self.shape
        U, V = self.views
        rng = np.random.default_rng(seed)
        g = torch.Generator().manual_seed(seed)
        # scene
        if scene is None:
            scene = f"dead-leaves:{seed}:{H}x{W}"
        if isinstance(scene, str):
            from scenes.source import load
            lf, self.scene_meta = load(scene, views=self.views)
        else:
            lf, self.scene_meta = np.asarray(scene, np.float32), {"source": "array"}
        if lf.shape != (U, V, H, W, 3):
            raise ValueError(f"scene is {list(lf.shape)}, expected [{U}, {V}, {H}, {W}, 3]")
        self.lf = lf.astype(np.float32)
        # mask and geometry: the mask covers offsets within ±max_offset_px
        m = self.max_offset_px
        cover = modulation.MaskGeometry(view_shift=tuple(view_shift_px), offsets=[(-m, -m), (m, m)])
        self.origin = cover.resolved_origin(self.views)
        self.mask_shape = cover.mask_shape(self.views, self.shape)
        self.view_shift = tuple(float(s) for s in view_shift_px)
        self.optics_info: dict | None = None
        if optics is None:
            self.mask = modulation.random_mask(self.mask_shape, g)      # [Hm, Wm, 3] in [0, 1)
            self.mask_id = f"sim-mask-{seed}"
        else:
            self.mask = optics.mask_instance(self.mask_shape, optics_seed)
            src = dict(optics_source or {})
            digest = str(src.get("sha256", ""))[:12]
            self.mask_id = f"learned-{digest + '-' if digest else ''}mask-{optics_seed}"
            self.optics_info = {**src, "mask_seed": optics_seed, "mask_shape": list(self.mask_shape),
                                "ccm_trained": optics.ccm, "cfa_period": optics.cfa.period}
        self.cfa = cfa_mod.make(cfa, self.shape)                          # [H, W, 3]
        # sensor response and defects
        yy, xx = np.meshgrid(np.linspace(-1, 1, H), np.linspace(-1, 1, W), indexing="ij")
        r2 = (yy ** 2 + xx ** 2) / 2.0
        self.vignetting = (1.0 - self.sensor.vignetting * r2).astype(np.float32)
        self.prnu = (1.0 + self.sensor.prnu * rng.standard_normal((H, W))).astype(np.float32)
        flat_idx = rng.choice(H * W, self.sensor.n_hot + self.sensor.n_dead, replace=False)
        self.hot = np.zeros((H, W), bool)
        self.dead = np.zeros((H, W), bool)
        self.hot.flat[flat_idx[: self.sensor.n_hot]] = True
        self.dead.flat[flat_idx[self.sensor.n_hot:]] = True
        self.dark_rate = np.full((H, W), self.sensor.dark_rate, np.float32)
        self.dark_rate[self.hot] = self.sensor.hot_rate
        self.response = self.vignetting * self.prnu * (~self.dead)       # ψ_eff = ψ · response
        bl = self.sensor.black_level
        tile = np.array(bl, np.float64).reshape(2, 2) if isinstance(bl, (tuple, list)) else np.full((2, 2), float(bl))
        self.black_tile = tile
        self.black_map = np.tile(tile, (-(-H // 2), -(-W // 2)))[:H, :W]
        self.black_level = float(tile.mean())
        self.white_level = float(round(self.black_level) + self.sensor.levels)   # integer DN (saturation)
        # calibration light: per-LED, per-colour gains (unknown to calibration) and drive state
        self.led_gain = rng.uniform(1 - led_gain_spread, 1 + led_gain_spread, (U, V, 3)).astype(np.float32)
        self.led_drive = np.zeros((U, V, 3), np.float32)     # 0..255 per LED and colour
        self.panel_drive = np.zeros(3, np.float32)           # 0..255 per colour
        # stage binding
        zero_steps = [z / self.stage_resolution_um for z in self.mask_zero_um]
        self.stage_steps: Callable[[], list[float]] = lambda: list(zero_steps)
        self.stage_moving: Callable[[], bool] = lambda: False
        self.off_mask_frames = 0     # frames rendered with the mask pattern off the sensor (opaque holder)
        self.covered = False          # lens cap on / calibration light mounted: no scene light
        self._psi_cache: dict = {}
        self._psi_lock = threading.Lock()     # psi_mask may run in the rig's prefetch thread too
        self._lf_t: torch.Tensor | None = None
        self._noise_gen = torch.Generator().manual_seed(seed + 1)
        self.frames_exposed = 0
        self.exposed_while_moving = 0
        self.last_exposure: dict = {}

    def reseed_noise(self, k: int) -> None:
        """Draw a fresh noise stream (a resumed session must not repeat the first run's noise)."""
        self._noise_gen = torch.Generator().manual_seed(self.seed + 1 + 1000 * k)

    # -- geometry ------------------------------------------------------------------------
    def steps_to_px(self, steps) -> tuple[float, float]:
        """Stage microsteps (rows, cols) → mask offset in mask pixels."""
        return tuple((s * self.stage_resolution_um - z) / self.mask_pitch_um
                     for s, z in zip(steps[:2], self.mask_zero_um))  # type: ignore[return-value]

    def um_to_px(self, um) -> tuple[float, float]:
        return tuple((p - z) / self.mask_pitch_um for p, z in zip(um[:2], self.mask_zero_um))  # type: ignore

    def px_to_um(self, px) -> tuple[float, float]:
        return tuple(z + p * self.mask_pitch_um for p, z in zip(px[:2], self.mask_zero_um))  # type: ignore

    def true_offset_px(self) -> tuple[float, float]:
        """The mask offset (mask pixels) at the stage's true carriage position now."""
        return self.steps_to_px(self.stage_steps())

    def geometry(self, offsets_px: list[tuple[float, float]]) -> modulation.MaskGeometry:
        return modulation.MaskGeometry(view_shift=self.view_shift, offsets=[tuple(o) for o in offsets_px],
                                       origin=self.origin)

    # -- ψ ------------------------------------------------------------------------------
    def psi_mask(self, offset_px) -> torch.Tensor:
        """ψ of mask × CFA only, ``[U, V, H, W, 3]`` float32 torch, at one mask offset (cached)."""
        key = tuple(round(float(o), 6) for o in offset_px)
        with self._psi_lock:
            return self._psi_mask(key)

    def prefetch_psi(self, steps) -> None:
        """Compute (and cache) ψ at the stage position ``steps`` (true microsteps), if the mask covers it:
        the rig calls this with where a move will end, so the first frame there does not pay for it."""
        key = tuple(round(float(o), 6) for o in self.steps_to_px(steps))
        if all(abs(o) <= self.max_offset_px + 1e-9 for o in key):
            self.psi_mask(key)

    def _psi_mask(self, key) -> torch.Tensor:
        if key in self._psi_cache:
            return self._psi_cache[key]
        if any(abs(o) > self.max_offset_px + 1e-9 for o in key):
            # the patterned area has left the sensor: its opaque holder blocks the light
            self.off_mask_frames += 1
            U, V = self.views
            return torch.zeros(U, V, *self.shape, 3)
        fn = modulation.interpolated if self.model == "interpolated" else modulation.pinhole
        psi = fn(self.mask, self.views, self.cfa, self.geometry([key]))[0]
        if len(self._psi_cache) > 64:
            self._psi_cache.clear()
        self._psi_cache[key] = psi
        return psi

    def psi_at(self, offset_px) -> np.ndarray:
        """True ψ ``[U, V, H, W, 3]`` float32 per unit exposure (1 s) at camera gain 1, including the
        sensor response (vignetting × PRNU, 0 at dead pixels) — the calibration file's ψ."""
        if any(abs(o) > self.max_offset_px + 1e-9 for o in offset_px):
            raise ValueError(f"mask offset {list(offset_px)} px is beyond the ±{self.max_offset_px:g} px the bench's "
                             f"mask covers (stage positions near {list(self.mask_zero_um)} µm)")
        return (self.psi_mask(offset_px).numpy() * self.response[None, None, :, :, None]).astype(np.float32)

    # -- light ---------------------------------------------------------------------------
    def light_is_on(self) -> bool:
        return bool(self.led_drive.any() or self.panel_drive.any())

    def radiance(self) -> np.ndarray:
        """What enters the aperture now, ``[U, V, H, W, 3]`` (scene when the light is off)."""
        if not self.light_is_on():
            if self.covered:
                return np.zeros_like(self.lf)
            return self.lf * self.scene_radiance
        U, V = self.views
        H, W = self.shape
        per_view = self.led_radiance * self.led_gain * self.led_drive / 255.0 + self.panel_drive / 255.0
        return np.broadcast_to(per_view[:, :, None, None, :], (U, V, H, W, 3))

    def set_led(self, ledn: int, rgb) -> None:
        """Decoded blink(1) addressing: 0 all point LEDs, 1..U·V one LED, U·V+1 the flat panel."""
        U, V = self.views
        rgb = np.asarray(rgb, np.float32)
        if ledn == 0:
            self.led_drive[:] = rgb
        elif 1 <= ledn <= U * V:
            k = ledn - 1
            self.led_drive[k // V, k % V] = rgb
        elif ledn == U * V + 1:
            self.panel_drive[:] = rgb

    # -- sensor --------------------------------------------------------------------------
    def expected_signal(self, exposure: float, offset_px=None) -> np.ndarray:
        """Noiseless normalised signal ``I`` [H, W] float64 at camera gain 1 (before clipping)."""
        if self.covered and not self.light_is_on():
            return exposure * np.broadcast_to(self.dark_rate, self.shape).astype(np.float64)
        off = self.true_offset_px() if offset_px is None else offset_px
        psi = self.psi_mask(off)
        if self.light_is_on():     # the light is uniform over x: Σ ψ(x,u,v,c)·L(u,v,c) without building L
            per_view = self.led_radiance * self.led_gain * self.led_drive / 255.0 + self.panel_drive / 255.0
            s = torch.einsum("uvhwc,uvc->hw", psi, torch.from_numpy(per_view.astype(np.float32))).double().numpy()
        else:
            if self._lf_t is None:
                self._lf_t = torch.from_numpy(np.ascontiguousarray(self.lf * self.scene_radiance, dtype=np.float32))
            s = torch.einsum("uvhwc,uvhwc->hw", psi, self._lf_t).double().numpy()
        return exposure * (s * self.response + self.dark_rate)

    def expected_frame(self, exposure: float, gain: float = 1.0, offset_px=None) -> np.ndarray:
        """The noiseless mean frame in DN ``[H, W]`` float64 (away from clipping)."""
        I = self.expected_signal(exposure, offset_px)
        I = np.where(self.dead, 0.0, I)
        return self.black_map + gain * self.sensor.levels * np.clip(I, 0, 1 / gain)

    def expose(self, exposure: float, gain: float = 1.0) -> np.ndarray:
        """One noisy raw frame: uint16 DN ``[H, W]`` (Eq. 36 noise, defects, black level)."""
        self.frames_exposed += 1
        if self.stage_moving():
            self.exposed_while_moving += 1
        off = self.true_offset_px()
        self.last_exposure = {"offset_px": list(off), "true_um": list(self.px_to_um(off)),
                              "light_on": self.light_is_on(), "exposure": exposure, "gain": gain}
        I = torch.from_numpy(self.expected_signal(exposure, off))
        sn = noise.SensorNoise(gain=gain, bits=self.sensor.bits, full_well=self.sensor.full_well,
                               read_noise=self.sensor.read_noise)
        out = noise.exact(I, sn, self._noise_gen)                       # dn / (g·B), float64
        dn = torch.round(out * gain * sn.levels).numpy()
        dn[self.dead] = 0
        return np.clip(self.black_map + dn, 0, self.white_level).astype(np.uint16)

    # -- truth ---------------------------------------------------------------------------
    def truth_calibration(self, offsets_px: list[tuple[float, float]], stage_positions: list | None = None):
        """The exact calibration (``lfio.calibration.Calibration``) at these mask offsets (one per shot):
        ψ per unit exposure (1 s) at gain 1; dark = the mean dark frame at 1 s (DN); flat = the sensor's
        relative response (mean 1); bad_pixels = hot | dead."""
        from lfio.calibration import Calibration

        psi = np.stack([self.psi_at(o) for o in offsets_px])
        resp = self.vignetting * self.prnu
        flat = np.where(self.dead, 0.0, resp / resp[~self.dead].mean()).astype(np.float32)
        dark = (self.black_map + self.dark_rate * 1.0 * self.sensor.levels).astype(np.float32)
        meta = {"model": {"kind": "sim-truth", "ccm": self.model,
                          "geometry": self.geometry(offsets_px).to_json(), "mask_shape": list(self.mask_shape),
                          "includes": "mask x CFA x vignetting x PRNU; zero at dead pixels"},
                "sensor": self.sensor_info().to_json(), "cfa": self.cfa_name, "mask_id": self.mask_id,
                "stage_positions": stage_positions if stage_positions is not None else
                [{"mask_px": list(o), "true_um": list(self.px_to_um(o))} for o in offsets_px],
                "exposure": 1.0, "gain": 1.0, "residuals": None, "truth": True, "seed": self.seed}
        return Calibration(psi=psi, dark=dark, flat=flat, bad_pixels=self.hot | self.dead, meta=meta)

    def sensor_info(self):
        from lfio.session import SensorInfo
        return SensorInfo(shape=self.shape, black_level=self.black_level, white_level=self.white_level,
                          bits=self.sensor.bits, cfa=self.cfa_name)

    def export_truth(self, folder: str | Path, offsets_px: list[tuple[float, float]],
                     stage_positions: list | None = None) -> Path:
        """Write ``calibration.npz``, ``lightfield.npz``, ``sensor_defects.npz``, ``mask.npz`` and
        ``light.json`` (LED gains) into ``folder``; returns the folder."""
        from lfio import calibration as calib_io
        from lfio.atomic import atomic_path
        from lfio.lightfield import save_npz

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        calib_io.save(folder / "calibration.npz", self.truth_calibration(offsets_px, stage_positions))
        save_npz(folder / "lightfield.npz", np.clip(self.lf * self.scene_radiance, 0, 1),
                 dict(self.scene_meta, seed=self.seed, scene_radiance=self.scene_radiance))
        with atomic_path(folder / "sensor_defects.npz", suffix=".npz") as tmp:
            np.savez_compressed(tmp, hot=self.hot, dead=self.dead, prnu=self.prnu, vignetting=self.vignetting,
                                dark_rate=self.dark_rate, black_map=self.black_map.astype(np.float32),
                                meta=np.array(json.dumps(self.sensor.to_json())))
        with atomic_path(folder / "mask.npz", suffix=".npz") as tmp:
            np.savez_compressed(tmp, mask=self.mask.numpy(), meta=np.array(json.dumps({
                "mask_id": self.mask_id, "model": self.model, "geometry": self.geometry(offsets_px).to_json(),
                "mask_pitch_um": self.mask_pitch_um, "mask_zero_um": list(self.mask_zero_um)})))
        light = {"led_radiance_nominal": self.led_radiance, "panel_radiance": 1.0,
                 "led_gains": self.led_gain.tolist(), "layout": "[U][V][R,G,B]; LED k = u*V + v + 1"}
        with atomic_path(folder / "light.json") as tmp:
            tmp.write_text(json.dumps(light, indent=1))
        return folder

    def info(self) -> dict:
        return {"kind": "sim-bench", "seed": self.seed, "model": self.model, "views": list(self.views),
                "shape": list(self.shape), "cfa": self.cfa_name, "mask_id": self.mask_id,
                "mask_pitch_um": self.mask_pitch_um, "mask_zero_um": list(self.mask_zero_um),
                "view_shift_px": list(self.view_shift), "sensor": self.sensor.to_json(),
                **({} if self.optics_info is None else {"optics": self.optics_info}),
                "scene": {k: v for k, v in self.scene_meta.items() if isinstance(v, (str, int, float, list))}}
