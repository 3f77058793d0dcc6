"""``lfcam train CONFIG.toml``: training of unrolled HQS models, resumable and distributable.

Recipe (Section V-A): L1 loss, Adam (β = (0.9, 0.98), ε = 1e-5), gradient values clipped to
[−1, 1], μ clamped ≥ 1e-2 (in the model), a step learning-rate schedule. Every sample gets a
fresh ψ. Checkpoints (safetensors) hold the model, the optimiser state and every RNG state,
so ``--resume`` continues exactly. Under ``torchrun`` it runs data-parallel (gloo on CPU,
NCCL on GPU); rank 0 writes the files.

Output folder: ``checkpoint.safetensors``, ``log.csv`` (step, hours, loss, lr, val_psnr),
``curves.png``, ``model.safetensors`` + ``model.json`` (the latest weights, ready to ship), and
``best.safetensors`` + ``best.json`` (the weights of the highest validation PSNR so far, with that
PSNR and its step in the card: at a constant learning rate the validation PSNR wanders by
±0.15 dB from one validation to the next, and the latest weights are not always the best).
"""
from __future__ import annotations

import base64
import csv
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from lfio.atomic import atomic_path
from optics import cfa as cfa_mod, modulation
from optics.camera import CameraFamily, corrupt
from optics.layout import lf_to_channels, psi_to_channels
from optics.sensing import SensingOperator
from recon.data import OPTICS, PSI_SOURCES, DataConfig, PatchSampler, as_choices, simulate_batch, simulate_learned_batch
from recon.metrics import psnr
from recon.models import model_card, save_model
from recon.tiling import reconstruct_tiled
from recon.unrolled import ModelConfig, UnrolledHQS, copy_grown
from scenes.source import load


@dataclass
class OptimConfig:
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.98)
    eps: float = 1e-5
    grad_clip: float = 1.0            # gradient value clipping to [−c, c]
    decay_at: list[int] = field(default_factory=list)   # steps where lr is multiplied by decay
    decay: float = 0.1
    # weight averaging: after every step w̄ ← ema·w̄ + (1 − ema)·w (0: off). Validation, best and
    # the model file then hold w̄, which averages out the wander of the weights at a fixed lr
    ema: float = 0.0
    # a loss on every iterate ("anytime"): L1 of each finished V_k, k = 1..K, weighted by
    # anytime_weights (K numbers, normalised to sum 1; empty: equal weights), so that stopping after
    # k < K iterations (UnrolledHQS.stop_after) gives a usable light field. false: V_K alone
    anytime: bool = False
    anytime_weights: list[float] = field(default_factory=list)
    # distillation: a model (a shipped name or a .safetensors path) whose reconstruction of the
    # same shots, with its own inference settings (self-ensemble, consistency steps) and computed
    # without gradients, is the loss target; distill weights it against the ground truth:
    # (1 − distill)·L1(out, lf) + distill·L1(out, teacher's), for V_K or for every iterate (anytime)
    teacher: str = ""
    distill: float = 1.0


PRECISIONS = ("fp32", "bf16")


@dataclass
class RunConfig:
    steps: int = 1000
    val: str = ""                      # a light field (folder/.npz) for validation PSNR
    val_every: int = 200
    val_shots: int = 1
    val_seed: int = 0
    # the validation shots: ψ from this CCM model (the paper's default geometry) and the exact Eq. 36
    # noise at this level ("none", "low", "high", "g=<gain>"), both drawn from val_seed
    val_ccm: str = "independent"
    val_noise: str = "none"
    ckpt_every: int = 100
    seed: int = 0
    threads: int = 1
    device: str = "cpu"
    # "bf16": the training forward pass runs under autocast to bfloat16 (convolutions in bf16,
    # the data steps and the loss in fp32): 1.8x the steps per hour on a CPU with AMX, and in an
    # A/B the same loss and validation PSNR per step as fp32; validation always runs in fp32
    # (docs/training.md)
    precision: str = "fp32"
    out: str = "runs/default"
    # with --init: set every μ_k to 1 and keep the proximal operators' weights (the paper's warm start
    # of its noisy models from the noiseless ones)
    reset_mu: bool = False


@dataclass
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_json(self) -> dict:
        from dataclasses import asdict
        return {"model": self.model.to_json(), "data": asdict(self.data), "optim": asdict(self.optim),
                "run": asdict(self.run)}


class ConfigError(ValueError):
    pass


def _coerce(cls, key: str, value):
    ftypes = {f.name: f for f in fields(cls)}
    if key not in ftypes:
        raise ConfigError(f"unknown setting {cls.__name__}.{key}; known: {', '.join(ftypes)}")
    default = getattr(cls(), key)
    if isinstance(default, tuple):
        return tuple(value)
    if isinstance(default, bool):
        return bool(value)
    if isinstance(default, float) and isinstance(value, int):
        return float(value)
    return value


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def load_config(path: str | Path | None, overrides: list[str] = ()) -> TrainConfig:
    """Read a TOML file with sections [model] [data] [optim] [run]; ``overrides`` are
    ``section.key=value`` strings (TOML values) applied on top."""
    raw: dict = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: no such config file")
        try:
            raw = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: invalid TOML ({e})") from None
    for o in overrides:
        if "=" not in o or "." not in o.split("=", 1)[0]:
            raise ConfigError(f"bad override {o!r}: expected section.key=value")
        k, v = o.split("=", 1)
        sec, key = k.strip().split(".", 1)
        raw.setdefault(sec, {})[key] = _parse_value(v.strip())
    sections = {"model": ModelConfig, "data": DataConfig, "optim": OptimConfig, "run": RunConfig}
    unknown = set(raw) - set(sections)
    if unknown:
        raise ConfigError(f"unknown config section(s) {sorted(unknown)}; expected {list(sections)}")
    built = {}
    for sec, cls in sections.items():
        vals = {k: _coerce(cls, k, v) for k, v in raw.get(sec, {}).items()}
        built[sec] = cls(**vals)
    cfg = TrainConfig(**built)
    validate(cfg)
    return cfg


def validate(cfg: TrainConfig) -> None:
    """Refuse settings that would only fail later, inside the training loop."""
    from optics import noise
    from optics.cfa import make as make_cfa
    from optics.learned import LEARNED_CCM_MODELS
    from optics.modulation import CCM_MODELS
    from recon.priors import PRIORS
    from recon.unrolled import DATA_STEPS

    m, d = cfg.model, cfg.data
    checks = [
        (m.prior in PRIORS, f"unknown prior {m.prior!r}; expected one of {', '.join(PRIORS)}"),
        (m.data_step in DATA_STEPS, f"unknown data step {m.data_step!r}; expected one of {', '.join(DATA_STEPS)}"),
        (m.iterations >= 1 and m.features >= 1, "model.iterations and model.features must be >= 1"),
        (bool(as_choices(d.ccm)) and all(m in CCM_MODELS for m in as_choices(d.ccm)),
         f"unknown CCM model in {d.ccm!r}; expected one or a list of {', '.join(CCM_MODELS)}"),
        (bool(d.n_shots) and all(n >= 1 for n in d.n_shots), "data.n_shots must list shot counts >= 1"),
        (0.0 <= d.synthetic_share <= 1.0, "data.synthetic_share must be in [0, 1]"),
        (d.synthetic_textures in ("none", "natural"),
         f"data.synthetic_textures must be 'none' or 'natural', not {d.synthetic_textures!r}"),
        (d.patch >= 8 and d.batch >= 1, "data.patch must be >= 8 and data.batch >= 1"),
        (0.0 <= d.shear_max <= 4.0, "data.shear_max must be in [0, 4] pixels per view step"),
        (0.0 <= d.shear_prob <= 1.0, "data.shear_prob must be in [0, 1]"),
        (len(d.zoom_range) == 2 and 0.0 < d.zoom_range[0] <= d.zoom_range[1] <= 4.0,
         f"data.zoom_range must be [low, high] with 0 < low <= high <= 4, not {list(d.zoom_range)}"),
        (cfg.run.steps >= 1, "run.steps must be >= 1"),
        (0.0 <= cfg.optim.ema < 1.0, f"optim.ema must be in [0, 1) (0: no weight averaging), not {cfg.optim.ema}"),
        (d.psi in PSI_SOURCES, f"data.psi must be one of {', '.join(PSI_SOURCES)}, not {d.psi!r}"),
        (isinstance(d.camera, dict), "data.camera must be a table of camera family settings"),
        (d.psi == "camera" or not d.camera, "data.camera is set but data.psi is not \"camera\""),
        (cfg.run.val_ccm in CCM_MODELS, f"run.val_ccm must be one of {', '.join(CCM_MODELS)}, not {cfg.run.val_ccm!r}"),
        (cfg.run.precision in PRECISIONS, f"run.precision must be one of {', '.join(PRECISIONS)}, not {cfg.run.precision!r}"),
        (d.optics in OPTICS, f"data.optics must be one of {', '.join(OPTICS)}, not {d.optics!r}"),
        (d.optics == "fixed" or (isinstance(d.ccm, str) and d.ccm in LEARNED_CCM_MODELS),
         f"data.optics = \"learned\" needs data.ccm to be one of {', '.join(LEARNED_CCM_MODELS)}, not {d.ccm!r}"),
        (d.optics == "fixed" or d.psi == "model", "data.optics = \"learned\" needs data.psi = \"model\""),
        (d.entropy_weight >= 0 and d.entropy_samples >= 2, "data.entropy_weight must be >= 0 and data.entropy_samples >= 2"),
        (d.mask_init_steps >= 0, "data.mask_init_steps must be >= 0"),
        (d.optics == "learned" or not d.entropy_weight, "data.entropy_weight is set but data.optics is not \"learned\""),
        (not cfg.optim.anytime_weights or (len(cfg.optim.anytime_weights) == m.iterations
                                           and all(w >= 0 for w in cfg.optim.anytime_weights)
                                           and sum(cfg.optim.anytime_weights) > 0),
         f"optim.anytime_weights must list model.iterations = {m.iterations} weights >= 0 with a positive sum"),
        (not cfg.optim.anytime or m.self_ensemble == 1, "optim.anytime needs model.self_ensemble = 1"),
        (0.0 <= cfg.optim.distill <= 1.0, f"optim.distill must be in [0, 1], not {cfg.optim.distill}"),
        (bool(cfg.optim.teacher) or cfg.optim.distill == 1.0, "optim.distill is set but optim.teacher is not"),
        (not cfg.optim.teacher or d.optics == "fixed", "optim.teacher needs data.optics = \"fixed\""),
    ]
    for ok, msg in checks:
        if not ok:
            raise ConfigError(msg)
    try:
        for spec in as_choices(d.noise):
            noise.parse(spec)
        make_cfa(d.cfa, (2, 2))
        noise.parse(cfg.run.val_noise)
        if isinstance(d.camera, dict):
            CameraFamily.from_json(d.camera)
    except ValueError as e:
        raise ConfigError(str(e)) from None


# ---------------------------------------------------------------------------------------------
# checkpoint
# ---------------------------------------------------------------------------------------------

def _b64(t: torch.Tensor) -> str:
    return base64.b64encode(t.numpy().tobytes()).decode()


def _unb64(s: str) -> torch.Tensor:
    return torch.from_numpy(np.frombuffer(base64.b64decode(s), dtype=np.uint8).copy())


def save_checkpoint(path: Path, model: torch.nn.Module, opt: torch.optim.Optimizer, state: dict,
                    average: torch.nn.Module | None = None) -> None:
    """Model weights (and the averaged weights, if any) + run state in ``path``; the optimiser state beside it in
    ``optimizer.<step>.safetensors`` (two files stay under 20 MB each for a repository, and Adam's
    moments are twice the weights). The optimiser file is written first and named by ``path``'s
    metadata, so an interrupted save leaves the previous pair intact; older ones are then removed."""
    osd = opt.state_dict()
    opt_tensors = {f"optim.{pid}.{k}": v.detach().contiguous().cpu().reshape(v.shape)
                   for pid, st in osd["state"].items() for k, v in st.items()}
    opt_name = f"optimizer.{state['step']}.safetensors"
    with atomic_path(path.parent / opt_name) as tmp:
        save_file(opt_tensors, str(tmp))
    tensors = {f"model.{k}": v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    if average is not None:
        tensors.update({f"average.{k}": v.detach().contiguous().cpu() for k, v in average.state_dict().items()})
    meta = {"state": json.dumps(state), "param_groups": json.dumps(osd["param_groups"]), "optimizer_file": opt_name}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)
    for old in path.parent.glob("optimizer.*.safetensors"):
        if old.name != opt_name:
            old.unlink()


def load_checkpoint(path: Path, model: torch.nn.Module, opt: torch.optim.Optimizer,
                    average: torch.nn.Module | None = None) -> dict:
    """Restore ``model``, ``opt`` (and ``average``: from a checkpoint without averaged weights it
    starts at the model's); returns the run state."""
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        meta = f.metadata()
    tensors = load_file(str(path))
    if "optimizer_file" in meta:   # checkpoints before 2026-12-16 hold the optimiser state themselves
        opt_path = path.parent / meta["optimizer_file"]
        if not opt_path.is_file():
            raise ConfigError(f"{path}: its optimiser state {opt_path.name} is missing beside it")
        tensors.update(load_file(str(opt_path)))
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    if average is not None:
        averaged = {k[8:]: v for k, v in tensors.items() if k.startswith("average.")}
        average.load_state_dict(averaged or model.state_dict())
    osd = opt.state_dict()
    state: dict = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    osd["state"] = state
    osd["param_groups"] = json.loads(meta["param_groups"])
    opt.load_state_dict(osd)
    return json.loads(meta["state"])


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------

class Validator:
    """PSNR on one whole light field: ψ of a CCM model drawn with a fixed seed (default independent),
    shots noiseless or with the exact Eq. 36 noise at ``noise_spec``."""

    def __init__(self, source: str, n_shots: int, seed: int, views: tuple[int, int], cfa: str,
                 ccm: str = "independent", noise_spec: str = "none", optics: torch.nn.Module | None = None):
        from optics import noise

        self.truth, _ = load(source, views)
        U, V, H, W, _ = self.truth.shape
        g = torch.Generator().manual_seed(seed)
        self.psi = modulation.sample(ccm, n_shots, views, cfa_mod.make(cfa, (H, W)), g)[0]
        lf = lf_to_channels(torch.from_numpy(self.truth))[None]
        self.shots = SensingOperator(psi_to_channels(self.psi)[None]).A(lf)[0]
        self.shots = corrupt(self.shots, noise.parse(noise_spec), views, g, exact=True)
        self.name = Path(source).name
        # learned optics change as they train: their ψ and shots are drawn again (same seed) each time
        self.optics, self._draw = optics, (seed, views, noise.parse(noise_spec))

    @torch.no_grad()
    def _render_learned(self) -> None:
        seed, views, sensor = self._draw
        g = torch.Generator().manual_seed(seed)
        H, W = self.truth.shape[2:4]
        self.psi = self.optics.psi(self.psi.shape[0], views, (H, W), g).detach().float().cpu()
        lf = lf_to_channels(torch.from_numpy(self.truth))[None]
        shots = SensingOperator(psi_to_channels(self.psi)[None]).A(lf)[0]
        self.shots = corrupt(shots, sensor, views, g, exact=True)

    def reconstruct(self, model: UnrolledHQS, device: str) -> np.ndarray:
        """The model's light field ``[U, V, H, W, 3]`` from the validation shots."""
        if self.optics is not None:
            self._render_learned()
        model.eval()
        rec = reconstruct_tiled(model, self.shots, self.psi, margin=model.receptive_radius, tile=160,
                                device=device)
        model.train()
        return rec

    def __call__(self, model: UnrolledHQS, device: str, crop: int = 0) -> float:
        """Validation PSNR (dB); ``crop`` pixels are left out on every side of every view."""
        return psnr(self.reconstruct(model, device), self.truth, crop)


# ---------------------------------------------------------------------------------------------
# training loop
# ---------------------------------------------------------------------------------------------

class WeightAverage:
    """An exponential moving average of a model's weights (Polyak averaging): ``model`` is a
    copy whose parameters follow ``w̄ ← decay·w̄ + (1 − decay)·w`` at every :meth:`update`."""

    def __init__(self, source: torch.nn.Module, decay: float):
        import copy
        self.model = copy.deepcopy(source).requires_grad_(False)
        self.decay = decay

    @torch.no_grad()
    def update(self, source: torch.nn.Module) -> None:
        for a, w in zip(self.model.parameters(), source.parameters()):
            a.lerp_(w, 1.0 - self.decay)


def train_step(net: torch.nn.Module, model: UnrolledHQS, opt: torch.optim.Optimizer, sampler: PatchSampler,
               gen: torch.Generator, cfg: TrainConfig, n_shots: int, device: str,
               teacher: UnrolledHQS | None = None) -> torch.Tensor:
    """One optimisation step on a fresh batch at ``n_shots`` shots; returns the L1 loss.

    ``net`` is what the forward pass runs (``model`` itself, or its DDP wrapper); clipping and
    the μ projection act on ``model``'s parameters. With a ``teacher`` (:func:`load_teacher`),
    the loss targets its reconstruction of the batch's shots (:func:`teach`), weighted by
    ``optim.distill`` against the ground truth."""
    lf = torch.from_numpy(np.stack([sampler.patch() for _ in range(cfg.data.batch)]))
    camera = CameraFamily.from_json(cfg.data.camera) if cfg.data.psi == "camera" else None
    optics = getattr(model, "optics", None)   # learned optics (optics.learned), trained with the network
    if optics is not None:
        b = simulate_learned_batch(lf, n_shots, optics, cfg.data.noise, gen, cfg.data.pixel_dropout)
    else:
        b = simulate_batch(lf, n_shots, cfg.data.ccm, cfg.data.cfa, cfg.data.noise, gen, cfg.data.pixel_dropout,
                           camera=camera)
    taught = teach(teacher, b["shots"].to(device), b["psi"].to(device)) if teacher is not None else None
    with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=cfg.run.precision == "bf16"):
        if cfg.optim.anytime:
            loss = anytime_loss(model, b["shots"].to(device), b["psi"].to(device), b["lf"].to(device),
                                cfg.optim.anytime_weights, taught, cfg.optim.distill)
        else:
            pred = net(b["shots"].to(device), b["psi"].to(device))
    if not cfg.optim.anytime:
        loss = target_l1(pred.float(), b["lf"].to(device), taught, cfg.optim.distill)
    objective = loss
    if optics is not None and cfg.data.entropy_weight:
        objective = loss - cfg.data.entropy_weight * optics.entropy(cfg.data.entropy_samples, gen)
    opt.zero_grad(set_to_none=True)
    objective.backward()
    torch.nn.utils.clip_grad_value_(model.parameters(), cfg.optim.grad_clip)
    opt.step()
    model.project_()
    if optics is not None:
        optics.project_()
    return loss


def anytime_loss(model: UnrolledHQS, I: torch.Tensor, psi: torch.Tensor, lf: torch.Tensor,
                 weights: list[float] | None = None, taught: torch.Tensor | None = None,
                 distill: float = 1.0) -> torch.Tensor:
    """Σ_k w_k · L1(finish(V_k), lf) over the iterates V_1 … V_K of ``model`` (self-ensemble 1).

    ``I [B, N, H, W]``, ``psi [B, N, C, H, W]``, ``lf [B, C, H, W]``; ``weights``: K numbers
    (normalised to sum 1), default equal. Each V_k is finished as an anytime output is at
    inference (clip, or the model's consistency steps), so the loss scores what a user gets.
    With a teacher's reconstruction ``taught [B, C, H, W]``, each term is :func:`target_l1`'s mix.
    """
    from recon.adaptive import iterates

    K = model.config.iterations
    w = torch.tensor(weights if weights else [1.0] * K, dtype=torch.float32)
    w = w / w.sum()
    op = SensingOperator(psi)
    total = lf.new_zeros(())
    for k, V in enumerate(iterates(model, op, I)):
        if w[k] > 0:
            total = total + w[k] * target_l1(model.finish(op, V, I).float(), lf, taught, distill)
    return total


def target_l1(pred: torch.Tensor, lf: torch.Tensor, taught: torch.Tensor | None = None,
              distill: float = 1.0) -> torch.Tensor:
    """L1 of ``pred`` against the ground truth ``lf``, or, given a teacher's reconstruction
    ``taught`` of the same shots, ``(1 − distill)·L1(pred, lf) + distill·L1(pred, taught)``."""
    if taught is None:
        return F.l1_loss(pred, lf)
    if distill >= 1.0:
        return F.l1_loss(pred, taught)
    return (1.0 - distill) * F.l1_loss(pred, lf) + distill * F.l1_loss(pred, taught)


def load_teacher(cfg: TrainConfig, device: str) -> UnrolledHQS:
    """The model ``optim.teacher`` names, frozen and in eval mode, with its own inference settings;
    a ConfigError when it is missing, reconstructs other views or colours, or was not trained for
    every N in ``data.n_shots``."""
    from recon.models import ModelError, load_model, model_card

    name = cfg.optim.teacher
    try:
        teacher = load_model(name, device)
    except ModelError as e:
        raise ConfigError(f"optim.teacher: {e}") from None
    t, m = teacher.config, cfg.model
    if tuple(t.views) != tuple(m.views) or t.colours != m.colours:
        raise ConfigError(f"optim.teacher {name} reconstructs {tuple(t.views)} views of {t.colours} colours, "
                          f"the model {tuple(m.views)} of {m.colours}")
    trained = model_card(name).get("n_shots")
    if trained and not set(cfg.data.n_shots) <= set(trained):
        raise ConfigError(f"optim.teacher {name} was trained for N in {trained}, data.n_shots is {cfg.data.n_shots}")
    return teacher.requires_grad_(False)


@torch.no_grad()
def teach(teacher: UnrolledHQS, I: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
    """The teacher's reconstruction ``[B, C, H, W]`` of shots ``I [B, N, H, W]`` through ``psi
    [B, N, C, H, W]`` (its self-ensemble and consistency steps included), in fp32 and without
    gradients: the distillation target."""
    with torch.autocast(I.device.type, enabled=False):
        return teacher(I.float(), psi.float())


def _teacher_card(cfg: TrainConfig) -> dict:
    """The card's record of a distillation teacher: its name, the weight of its term and the
    settings and validation PSNR it taught with (read from its own card)."""
    if not cfg.optim.teacher:
        return {}
    from recon.models import resolve

    path = resolve(cfg.optim.teacher)
    tc = json.loads(path.with_suffix(".json").read_text())
    tcfg, tcard = tc.get("config", {}), tc.get("card", {})
    keys = ("iterations", "features", "layers", "self_ensemble", "consistency_steps")
    record = {"model": cfg.optim.teacher, "distill": cfg.optim.distill, **{k: tcfg.get(k) for k in keys}}
    for k in ("val_psnr_begonia", "val_psnr"):
        if k in tcard:
            record[k] = tcard[k]
    return {"teacher": record}


def param_groups(model: torch.nn.Module) -> list[dict] | object:
    """What the optimiser trains: the model's parameters, with learned optics (``model.optics``)
    in a group of their own, named "optics" (the same learning rate and schedule as the network)."""
    optics = getattr(model, "optics", None)
    if optics is None:
        return model.parameters()
    ids = {id(p) for p in optics.parameters()}
    return [{"params": [p for p in model.parameters() if id(p) not in ids]},
            {"params": list(optics.parameters()), "name": "optics"}]


def _optics_card(cfg: TrainConfig) -> dict:
    """The card's record of learned optics: what :func:`recon.models.load_model` rebuilds them from."""
    if cfg.data.optics != "learned":
        return {}
    from optics.learned import LearnedOptics
    return {"optics": LearnedOptics(cfg.data.ccm, seed=cfg.run.seed).to_json(),
            "entropy_weight": cfg.data.entropy_weight}


def _lr_at(cfg: OptimConfig, step: int) -> float:
    return cfg.lr * cfg.decay ** sum(step >= s for s in cfg.decay_at)


def _dist_info() -> tuple[int, int]:
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ:
        return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    return 0, 1


def plot_curves(log_path: Path, png_path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(log_path.open()))
    if not rows:
        return
    steps = [int(r["step"]) for r in rows]
    loss = [float(r["loss"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(steps, loss, lw=0.8)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("L1 loss (train)")
    vs = [(int(r["step"]), float(r["hours"]), float(r["val_psnr"])) for r in rows if r["val_psnr"]]
    if vs:
        ax[1].plot([v[1] for v in vs], [v[2] for v in vs], "o-")
    ax[1].set_xlabel("training hours")
    ax[1].set_ylabel("validation PSNR (dB)")
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(png_path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def _stop_signals_interrupt() -> None:
    """Make SIGTERM (and SIGINT, which shells ignore in background jobs) raise KeyboardInterrupt,
    so that ``kill``, ``timeout`` or a scheduler stopping the run still leaves a checkpoint."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def stop(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


def cpu_has_native_bf16(cpuinfo: str | None = None) -> bool | None:
    """Whether this CPU computes bf16 in hardware (AMX or AVX512-BF16), from ``/proc/cpuinfo``'s
    flags (or the text ``cpuinfo``); None where that cannot be read."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return None
    flags = {f for line in cpuinfo.splitlines() if line.startswith("flags") for f in line.split(":", 1)[1].split()}
    if not flags:
        return None
    return bool(flags & {"amx_bf16", "avx512_bf16"})


def precision_warning(cfg: TrainConfig, cpuinfo: str | None = None) -> str | None:
    """A warning when ``run.precision = "bf16"`` would run emulated on this CPU: on a 2-core AMD
    EPYC with AVX2 only, a step of the F = 48 model took ~30 s in bf16 against ~1.6 s in fp32."""
    if cfg.run.precision != "bf16" or not cfg.run.device.startswith("cpu"):
        return None
    if cpu_has_native_bf16(cpuinfo) is not False:
        return None
    return ("run.precision = \"bf16\" on a CPU without AMX or AVX512-BF16: bf16 is emulated here, "
            "~20x slower than fp32; pass --set 'run.precision=\"fp32\"'")


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True, init: str | None = None) -> Path:
    """Train per ``cfg``; returns the output folder. ``init`` warm-starts from a model file."""
    _stop_signals_interrupt()
    rank, world = _dist_info()
    torch.set_num_threads(cfg.run.threads)
    device = cfg.run.device
    if rank == 0 and (warning := precision_warning(cfg)):
        print(f"lfcam train: warning: {warning}", file=sys.stderr)
    if world > 1:
        import torch.distributed as dist
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
        if device.startswith("cuda"):
            device = f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}"
            torch.cuda.set_device(device)
    teacher = load_teacher(cfg, device) if cfg.optim.teacher else None   # refused before anything is written
    out = Path(cfg.run.out)
    ckpt = out / "checkpoint.safetensors"
    log_path = out / "log.csv"
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        if ckpt.exists() and not resume:
            raise ConfigError(f"{ckpt} exists: pass --resume to continue it, or choose another --out")
    torch.manual_seed(cfg.run.seed)
    model = UnrolledHQS(cfg.model)
    if cfg.data.optics == "learned":
        from optics.learned import LearnedOptics
        model.optics = LearnedOptics(cfg.data.ccm, seed=cfg.run.seed)   # saved with the network as optics.*
        if not resume and cfg.data.mask_init_steps:
            model.optics.mask.fit_uniform_(cfg.data.mask_init_steps, seed=cfg.run.seed)
    model = model.to(device)
    if init and resume:
        raise ConfigError("--init with --resume: a resumed run continues its checkpoint's weights; drop one")
    if init:
        from recon.models import load_model, model_card, resolve
        try:
            source = load_model(init)
            copy_grown(source, model)   # the same size: a plain copy; smaller: grown
            if hasattr(source, "optics") and hasattr(model, "optics"):
                model.optics.load_state_dict(source.optics.state_dict())
        except ValueError as e:
            raise ConfigError(f"--init {init}: {e}") from None
        if cfg.run.reset_mu:
            with torch.no_grad():
                model.mu.fill_(1.0)
        if rank == 0:
            src, card = resolve(init), model_card(init)
            parent = src.parent.name if src.parent.parent.name == "runs" else str(src)
            record_lineage(out, parent, card.get("steps", 0), card.get("hours", 0.0), restart=True,
                           teacher=cfg.optim.teacher or None)
    opt = torch.optim.Adam(param_groups(model), lr=cfg.optim.lr, betas=cfg.optim.betas, eps=cfg.optim.eps)
    sampler = PatchSampler(cfg.data, seed=cfg.run.seed * 1000 + rank)
    gen = torch.Generator().manual_seed(cfg.run.seed * 1000 + rank + 1)
    average = WeightAverage(model, cfg.optim.ema) if cfg.optim.ema else None
    state = {"step": 0, "hours": 0.0}
    if resume:
        if not ckpt.exists():
            raise ConfigError(f"--resume: no checkpoint at {ckpt}")
        state = load_checkpoint(ckpt, model, opt, average.model if average else None)
        if rank == 0:
            _truncate_log(log_path, state["step"])
        rngs = state["rng"][rank] if rank < len(state["rng"]) else state["rng"][0]
        sampler.set_state(rngs["sampler"])
        gen.set_state(_unb64(rngs["gen"]))
        torch.set_rng_state(_unb64(rngs["torch"]))
    model.project_()   # weights from before projection (checkpoints, --init) may hold μ beyond the clamp
    if average:
        average.model.project_()
    # what is validated and written as best / model: the averaged weights if the run averages
    shipped = average.model if average else model
    ddp = model
    if world > 1:
        if cfg.optim.anytime:   # anytime_loss runs the model's iterations itself, past DDP's forward
            raise ConfigError("optim.anytime trains in one process only")
        ddp = torch.nn.parallel.DistributedDataParallel(model)
    validator = Validator(cfg.run.val, cfg.run.val_shots, cfg.run.val_seed, cfg.model.views, cfg.data.cfa,
                          cfg.run.val_ccm, cfg.run.val_noise, getattr(shipped, "optics", None)) \
        if (cfg.run.val and rank == 0) else None
    if rank == 0 and not log_path.exists():
        with log_path.open("w") as f:
            f.write("step,hours,loss,lr,val_psnr\n")
    if rank == 0:
        _record_config(out, cfg, state["step"])

    bar = None
    if progress and rank == 0:
        from tqdm import tqdm
        bar = tqdm(total=cfg.run.steps, initial=state["step"], desc="train", unit="step", dynamic_ncols=True)
    shots_choices = cfg.data.n_shots
    t_last = time.time()
    running = []
    model.train()
    try:
        while state["step"] < cfg.run.steps:
            step = state["step"]
            lr = _lr_at(cfg.optim, step)
            for g_ in opt.param_groups:
                g_["lr"] = lr
            n = shots_choices[int(torch.randint(len(shots_choices), (1,), generator=gen))]
            loss = train_step(ddp, model, opt, sampler, gen, cfg, n, device, teacher)
            if average:
                average.update(model)
            state["step"] = step + 1
            now = time.time()
            state["hours"] += (now - t_last) / 3600
            t_last = now
            running.append(loss.item())
            if bar:
                bar.update(1)
                bar.set_postfix(loss=f"{np.mean(running[-50:]):.4f}", n=n)
            if not math.isfinite(running[-1]):
                raise FloatingPointError(f"loss became {running[-1]} at step {state['step']}")
            val = ""
            s = state["step"]
            val_due = bool(cfg.run.val) and (s % cfg.run.val_every == 0 or s == cfg.run.steps)
            if validator and val_due:
                v = validator(shipped, device)
                val = f"{v:.3f}"
                if bar:
                    bar.write(f"step {s}: validation PSNR {val} dB on {validator.name}")
                if v > _best_val(out):
                    save_model(out / "best", shipped, dict(_card(cfg, state), val_psnr=round(v, 3),
                                                         val_shots=cfg.run.val_shots, val=validator.name))
                t_last = time.time()   # validation time is not training time
            if rank == 0 and (s % 10 == 0 or val):
                with log_path.open("a") as f:
                    f.write(f"{s},{state['hours']:.5f},{np.mean(running):.6f},{lr:g},{val}\n")
                running = []
            if s % cfg.run.ckpt_every == 0 or s == cfg.run.steps or val_due:   # same on every rank
                _checkpoint(cfg, out, model, opt, state, sampler, gen, rank, world, average)
    except KeyboardInterrupt:
        if bar:
            bar.write("interrupted: saving a checkpoint")
        _checkpoint(cfg, out, model, opt, state, sampler, gen, rank, world, average)
        raise
    finally:
        if bar:
            bar.close()
    if world > 1:
        import torch.distributed as dist
        if rank != 0:   # replicas' final weights, so that a run can be checked to be in sync
            save_model(out / f"model_rank{rank}", model, {"steps": state["step"], "rank": rank})
        dist.barrier()
        dist.destroy_process_group()
    return out


LINEAGE_FILE = "lineage.json"


def record_lineage(out: Path, parent: str, step: int, hours: float, restart: bool,
                   teacher: str | None = None) -> None:
    """Write ``OUT/lineage.json``: what this run started from, for its model card's history.

    ``parent`` is the run (its folder name under runs/) or the model file it started from; ``step``
    and ``hours`` say how far that had trained. ``restart`` is true for a warm start (``--init``:
    this run counts its steps from 0) and false for a fork (scripts/fork_run.py: it counts on).
    ``teacher``: the model this run was distilled from (``optim.teacher``), if any."""
    (out / LINEAGE_FILE).write_text(json.dumps(
        {"parent": parent, "step": int(step), "hours": round(float(hours), 6), "restart": restart,
         **({"teacher": teacher} if teacher else {})}, indent=2))


def read_lineage(out: Path) -> dict | None:
    """``OUT/lineage.json`` as written by :func:`record_lineage`, or None for a run begun from scratch."""
    path = out / LINEAGE_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _record_config(out: Path, cfg: TrainConfig, step: int) -> None:
    """Write ``OUT/config.json``. A run resumed with another config keeps the one it ran under
    so far as ``config.until-<step>.json``, so that every step's recipe stays on record."""
    path = out / "config.json"
    now = json.dumps(cfg.to_json(), indent=2)
    if path.exists():
        before = path.read_text()
        if _with_defaults(json.loads(before)) != json.loads(now):
            (out / f"config.until-{step}.json").write_text(before)
    path.write_text(now)


def _with_defaults(recorded: dict) -> dict:
    """A recorded config with the settings added to the code since then at their defaults, which
    leave the recipe as it was: such a config is not a change of recipe."""
    defaults = TrainConfig().to_json()
    return {sec: {**defaults.get(sec, {}), **vals} if isinstance(vals, dict) else vals
            for sec, vals in recorded.items()}


def _truncate_log(log_path: Path, step: int) -> None:
    """Drop log rows written after the checkpoint (a run killed between checkpoints), so that a
    resumed run's log stays in step order."""
    if not log_path.exists():
        return
    lines = log_path.read_text().splitlines()
    keep = [lines[0]] + [ln for ln in lines[1:] if ln and int(ln.split(",", 1)[0]) <= step]
    if len(keep) != len(lines):
        with atomic_path(log_path, suffix=".csv") as tmp:
            tmp.write_text("\n".join(keep) + "\n")


def _checkpoint(cfg, out, model, opt, state, sampler, gen, rank, world, average=None):
    rng = {"sampler": sampler.state(), "gen": _b64(gen.get_state()), "torch": _b64(torch.get_rng_state())}
    if world > 1:
        import torch.distributed as dist
        gathered = [None] * world
        dist.all_gather_object(gathered, rng)
        rngs = gathered
    else:
        rngs = [rng]
    if rank != 0:
        return
    state = dict(state, rng=rngs)
    save_checkpoint(out / "checkpoint.safetensors", model, opt, state, average.model if average else None)
    save_model(out / "model", average.model if average else model, _card(cfg, state))
    plot_curves(out / "log.csv", out / "curves.png")


def _card(cfg: TrainConfig, state: dict) -> dict:
    """What a model file says of its training: steps, hours and the data recipe."""
    d = cfg.data
    from recon.data import find_light_fields

    return {"steps": state["step"], "hours": round(state["hours"], 4), "train": d.train,
            "train_lightfields": [p.stem for p in find_light_fields(d.train)] if d.train else [],
            "synthetic_share": d.synthetic_share, "synthetic_textures": d.synthetic_textures,
            "angular_windows": d.angular_windows, "shear_max": d.shear_max, "n_shots": d.n_shots,
            **({"pixel_dropout": d.pixel_dropout} if d.pixel_dropout else {}),
            **({"zoom_range": list(d.zoom_range)} if tuple(d.zoom_range) != (1.0, 1.0) else {}),
            **({"shear_prob": d.shear_prob} if d.shear_prob < 1 else {}),
            **({"psi": "camera", "camera": CameraFamily.from_json(d.camera).to_json()} if d.psi == "camera" else {}),
            **({"val_ccm": cfg.run.val_ccm} if cfg.run.val_ccm != "independent" else {}),
            **({"val_noise": cfg.run.val_noise} if cfg.run.val_noise != "none" else {}),
            "ccm": d.ccm, "cfa": d.cfa, "noise": d.noise, **_optics_card(cfg), **({"ema": cfg.optim.ema} if cfg.optim.ema else {}),
            **({"anytime_loss": {"weights": cfg.optim.anytime_weights or "equal"}} if cfg.optim.anytime else {}),
            **_teacher_card(cfg)}


def _best_val(out: Path) -> float:
    """The validation PSNR of ``OUT/best.safetensors`` (−inf when there is none yet). Read from its
    card rather than the checkpoint, so a run killed between the two never replaces a better best."""
    best = out / "best.safetensors"
    return float(model_card(best).get("val_psnr", -math.inf)) if best.is_file() else -math.inf
