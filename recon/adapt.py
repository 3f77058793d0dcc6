"""``lfcam adapt``: fine-tune a shipped model on one camera's calibrated ψ and noise model.

Training patches are light-field patches (the real training light fields and dead leaves,
:class:`recon.data.PatchSampler`) rendered through the *calibrated* ψ at random windows of the
sensor (even offsets, so the Bayer phase is kept; bad pixels zeroed as ``lfcam reconstruct``
zeroes them), at a random exposure, with the calibration's noise model; ψ and shots are then
scaled exactly as :func:`recon.pipeline.load_inputs` scales a session. Validation: fixed windows
of a held-out light field (Begonia) through the same ψ at a fixed exposure and noise draw,
PSNR before and after.

Output folder ``OUT/``: ``model.safetensors`` + ``model.json`` (the adapted model, its card under
``adapted``: calibration sha256 and path, ψ family, source model, minutes, steps, validation PSNR
before / after), ``checkpoint.safetensors`` (+ optimiser file, RNG states: ``--resume``
continues), ``log.csv`` (seconds, step, loss, val_psnr). Ctrl-C or SIGTERM saves a checkpoint
and the model so far.
"""
from __future__ import annotations

import base64
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from lfio import calibration as calib_io
from optics import noise as noise_mod
from optics.camera import photon_transfer
from optics.layout import lf_to_channels, psi_to_channels
from optics.sensing import SensingOperator
from recon import domain
from recon.data import DataConfig, PatchSampler
from recon.metrics import psnr

REPO = Path(__file__).resolve().parents[1]
DEFAULT_TRAIN = REPO.parent / "shared" / "data" / "lightfields" / "train"
DEFAULT_VAL = REPO.parent / "shared" / "data" / "lightfields" / "val" / "Begonia"


class AdaptError(ValueError):
    """A calibration, model or setting that adaptation cannot use."""


@dataclass
class AdaptConfig:
    minutes: float = 30.0          # wall-clock budget, counted over resumes
    steps: int | None = None       # stop after this many steps instead (tests)
    shots: int | None = None       # use the calibration's first N shots (default: all)
    patch: int = 48
    batch: int = 8
    lr: float = 1e-4
    synthetic_share: float = 0.3
    level: tuple[float, float] = (0.05, 0.6)   # mean shot level (normalised DN) drawn log-uniformly
    val_level: float = 0.25
    val_windows: int = 4
    val_size: int = 64
    seed: int = 0
    threads: int = 1
    train: str = str(DEFAULT_TRAIN)
    val: str = str(DEFAULT_VAL)


def noise_model(meta: dict):
    """The calibration's sensor noise as ``f(I, generator) -> noisy I`` (normalised DN) and a label:
    the photon-transfer fit of ``lfcam calibrate``, the Eq. 37 approximation of a simulated sensor,
    or of the bench's sensor model; the paper's low noise where the calibration records none."""
    ab = domain.photon_transfer_coefficients(meta)
    if ab is not None:
        a, b = ab
        return (lambda I, g: photon_transfer(I, a, b, g)), "photon transfer"
    if meta.get("noise"):
        sn = noise_mod.SensorNoise(**meta["noise"])
        return (lambda I, g: noise_mod.approx(I, sn, g)), f"Eq. 37, gain {sn.gain:g}"
    s = meta.get("sensor") or {}
    if {"full_well", "read_noise"} <= set(s):
        sn = noise_mod.SensorNoise(gain=1.0, bits=int(s.get("bits", 14)), full_well=float(s["full_well"]),
                                   read_noise=float(s["read_noise"]))
        return (lambda I, g: noise_mod.approx(I, sn, g)), "Eq. 37, the sensor model"
    if "noise" in meta:     # simulated without noise
        return (lambda I, g: I), "none"
    sn = noise_mod.PRESETS["low"]
    return (lambda I, g: noise_mod.approx(I, sn, g)), "Eq. 37 low (no noise model recorded)"


class CalibratedCamera:
    """Renders training and validation shots through a calibration's ψ (see the module docstring)."""

    def __init__(self, path: str | Path, shots: int | None = None):
        from recon.pipeline import training_scale

        self.path = Path(path)
        cal = calib_io.load(path, compact=True)
        self.meta = cal.meta
        self.psi = cal.psi
        N = cal.n_shots
        if shots is not None and not 1 <= shots <= N:
            raise AdaptError(f"--shots {shots}: the calibration has {N} shot position(s)")
        self.n = shots or N
        self.views = tuple(cal.psi.shape[1:3])
        self.shape = tuple(cal.psi.shape[3:5])
        self.bad = cal.bad_pixels
        # the scale lfcam reconstruct gives ψ at unit exposure (it scales as 1/t with the exposure t)
        self.scale1 = training_scale(cal.psi, np.ones(N, np.float32))
        vals = cal.psi.values if isinstance(cal.psi, calib_io.CompactPsi) else cal.psi.sum(-1)
        self.mean_sum = float(vals[: self.n].mean(axis=(3, 4)).sum(axis=(1, 2)).mean())   # mean Σψ per unit exposure
        self.noise, self.noise_label = noise_model(self.meta)
        self.family = domain.psi_family(self.meta)

    def window(self, y: int, x: int, size: int) -> torch.Tensor:
        """Dense ψ ``[N, U, V, size, size, 3]`` at the sensor window (y, x), bad pixels zeroed."""
        rows, cols = slice(y, y + size), slice(x, x + size)
        p = self.psi.dense(rows, cols) if isinstance(self.psi, calib_io.CompactPsi) else self.psi[:, :, :, rows, cols]
        p = np.array(p[: self.n], np.float32)
        p[:, :, :, self.bad[rows, cols]] = 0
        return torch.from_numpy(p)

    def random_corner(self, size: int, rng: np.random.Generator) -> tuple[int, int]:
        H, W = self.shape
        return 2 * int(rng.integers((H - size) // 2 + 1)), 2 * int(rng.integers((W - size) // 2 + 1))

    def render(self, lf: np.ndarray, corner: tuple[int, int], level: float, g: torch.Generator) -> tuple:
        """Shots and ψ as lfcam reconstruct hands them to the network, for ``lf [U, V, p, p, 3]``
        through the window at ``corner``, at the exposure that gives a mean shot level ``level``."""
        p = lf.shape[2]
        psi = self.window(*corner, p)
        P = psi_to_channels(psi)[None]
        L = lf_to_channels(torch.from_numpy(np.ascontiguousarray(lf)))[None]
        t = level / (self.mean_sum * max(float(L.mean()), 1e-3))   # exposure: Σψ·L ≈ mean Σψ · mean L
        I = self.noise(t * SensingOperator(P).A(L)[0], g).clamp_min(0)
        bad = torch.from_numpy(self.bad[corner[0]:corner[0] + p, corner[1]:corner[1] + p])
        I[:, bad] = 0
        return I * (self.scale1 / t), P[0] * self.scale1, L[0]


def _b64(t: torch.Tensor) -> str:
    return base64.b64encode(t.numpy().tobytes()).decode()


def _unb64(s: str) -> torch.Tensor:
    return torch.from_numpy(np.frombuffer(base64.b64decode(s), dtype=np.uint8).copy())


def validation_set(cam: CalibratedCamera, cfg: AdaptConfig) -> list[tuple]:
    """Fixed validation patches: windows of the held-out light field through fixed sensor windows."""
    from scenes.source import load

    src = cfg.val if (cfg.val.startswith("dead-leaves") or Path(cfg.val).exists()) else "dead-leaves:7:128x128"
    lf, _ = load(src, cam.views)
    size = min(cfg.val_size, cam.shape[0] // 2 * 2, cam.shape[1] // 2 * 2, lf.shape[2], lf.shape[3])
    rng = np.random.default_rng(12345)
    g = torch.Generator().manual_seed(12345)
    out = []
    for _ in range(cfg.val_windows):
        y = int(rng.integers(lf.shape[2] - size + 1))
        x = int(rng.integers(lf.shape[3] - size + 1))
        out.append(cam.render(lf[:, :, y:y + size, x:x + size], cam.random_corner(size, rng), cfg.val_level, g))
    return out


@torch.no_grad()
def validate(model, vset, ensemble: int = 1) -> float:
    """PSNR over the validation patches, with the model's self-ensemble as it will run."""
    train_ens, model.config.self_ensemble = model.config.self_ensemble, ensemble
    model.eval()
    recs, truths = [], []
    for I, P, L in vset:
        recs.append(model(I[None], P[None])[0].clamp(0, 1).numpy())
        truths.append(L.numpy())
    model.train()
    model.config.self_ensemble = train_ens
    return psnr(np.stack(recs), np.stack(truths))


def adapt(calibration: str | Path, out: str | Path, source: str | None = None, cfg: AdaptConfig | None = None,
          resume: bool = False, progress: bool = True, log=print) -> dict:
    """Fine-tune ``source`` (default: the robust shipped model for N) on ``calibration``; returns the card."""
    from recon.models import load_model, model_card, save_model
    from recon.train import _stop_signals_interrupt, load_checkpoint, save_checkpoint

    cfg = cfg or AdaptConfig()
    _stop_signals_interrupt()
    torch.set_num_threads(cfg.threads)
    cam = CalibratedCamera(calibration, cfg.shots)
    if cfg.patch > min(cam.shape):
        cfg.patch = min(cam.shape) // 2 * 2
    out = Path(out)
    ckpt = out / "checkpoint.safetensors"
    if ckpt.exists() and not resume:
        raise AdaptError(f"{ckpt} exists: pass --resume to continue it, or choose another --out")
    if resume and not ckpt.exists():
        raise AdaptError(f"--resume: no checkpoint at {ckpt}")
    source = source or f"cf-hqs-n{cam.n}"
    model = load_model(source)
    trained = model_card(source).get("n_shots")
    if trained and cam.n not in trained:
        log(f"warning: {source} was trained for N in {trained}, adapting it to N = {cam.n}")
    if tuple(model.config.views) != cam.views:
        raise AdaptError(f"model {source} reconstructs {model.config.views} views, the calibration has {cam.views}")
    ensemble = model.config.self_ensemble      # inference setting, kept for validation and the saved model
    model.config.self_ensemble = 1             # training steps without it, as lfcam train does
    out.mkdir(parents=True, exist_ok=True)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=(0.9, 0.98), eps=1e-5)
    train_dirs = [cfg.train] if cfg.train and Path(cfg.train).exists() else []
    dcfg = DataConfig(train=train_dirs, synthetic_share=cfg.synthetic_share if train_dirs else 1.0,
                      patch=cfg.patch, batch=cfg.batch, views=cam.views)
    sampler = PatchSampler(dcfg, seed=cfg.seed)
    rng = np.random.default_rng(cfg.seed + 1)
    gen = torch.Generator().manual_seed(cfg.seed + 2)
    vset = validation_set(cam, cfg)
    sha = domain.file_sha256(calibration)
    state = {"step": 0, "seconds": 0.0}
    if resume:
        state = load_checkpoint(ckpt, model, opt)
        sampler.set_state(state["rng"]["sampler"])
        rng.bit_generator.state = state["rng"]["windows"]
        gen.set_state(_unb64(state["rng"]["gen"]))
        if state.get("calibration_sha256") != sha:
            raise AdaptError(f"--resume: {ckpt} adapts another calibration (sha256 {state.get('calibration_sha256', '?')[:12]}…)")
    else:
        state["val_before"] = round(validate(model, vset, ensemble), 3)
        state["calibration_sha256"] = sha
        (out / "log.csv").write_text("seconds,step,loss,val_psnr\n")
        log(f"validation before: {state['val_before']:.2f} dB ({len(vset)} windows of the held-out light field)")
    model.project_()
    budget = cfg.minutes * 60

    def done() -> bool:
        return state["step"] >= cfg.steps if cfg.steps is not None else state["seconds"] >= budget

    def save(final: bool) -> dict:
        state["rng"] = {"sampler": sampler.state(), "windows": rng.bit_generator.state, "gen": _b64(gen.get_state())}
        save_checkpoint(ckpt, model, opt, state)
        card = {"n_shots": [cam.n], "steps": state["step"], "adapted": {
            "calibration_sha256": sha, "calibration": str(Path(calibration).resolve()), "families": [cam.family],
            "source_model": str(source), "source_card": {k: model_card(source).get(k) for k in ("steps", "ccm", "psi")},
            "minutes": round(state["seconds"] / 60, 3), "steps": state["step"], "noise": cam.noise_label,
            "val_psnr_before": state["val_before"], "val_psnr_after": state.get("val_after"),
            "val": Path(cfg.val).name, "final": final}}
        model.config.self_ensemble = ensemble
        save_model(out / "model", model, card)
        model.config.self_ensemble = 1
        return card

    bar = None
    if progress:
        from tqdm import tqdm
        total = cfg.steps if cfg.steps is not None else budget
        bar = tqdm(total=round(total), initial=min(round(state["step"] if cfg.steps is not None else state["seconds"]), round(total)),
                   desc="adapt", unit="step" if cfg.steps is not None else "s", dynamic_ncols=True)
    running: list[float] = []
    t_last = time.time()
    last_ckpt = state["seconds"]
    try:
        while not done():
            items = []
            for _ in range(cfg.batch):
                lf = sampler.patch()
                level = float(math.exp(rng.uniform(math.log(cfg.level[0]), math.log(cfg.level[1]))))
                items.append(cam.render(lf, cam.random_corner(cfg.patch, rng), level, gen))
            I, P, L = (torch.stack(x) for x in zip(*items))
            loss = F.l1_loss(model(I, P), L)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_value_(model.parameters(), 1.0)
            opt.step()
            model.project_()
            now = time.time()
            state["seconds"] += now - t_last
            t_last = now
            state["step"] += 1
            running.append(loss.item())
            if bar:
                bar.n = min(round(state["step"] if cfg.steps is not None else state["seconds"]), bar.total)
                bar.set_postfix(step=state["step"], loss=f"{np.mean(running[-20:]):.4f}")
                bar.refresh()
            if state["step"] % 10 == 0:
                with (out / "log.csv").open("a") as f:
                    f.write(f"{state['seconds']:.1f},{state['step']},{np.mean(running):.6f},\n")
                running = []
            if state["seconds"] - last_ckpt > 120:
                save(final=False)
                last_ckpt = state["seconds"]
                t_last = time.time()
    except KeyboardInterrupt:
        if bar:
            bar.write("interrupted: saving a checkpoint and the model so far")
            bar.close()
        save(final=False)
        raise
    if bar:
        bar.close()
    state["val_after"] = round(validate(model, vset, ensemble), 3)
    with (out / "log.csv").open("a") as f:
        f.write(f"{state['seconds']:.1f},{state['step']},,{state['val_after']}\n")
    card = save(final=True)
    log(f"validation after: {state['val_after']:.2f} dB (before {state['val_before']:.2f} dB), "
        f"{state['step']} steps in {state['seconds'] / 60:.1f} min")
    return card
