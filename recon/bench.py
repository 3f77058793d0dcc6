"""Speed against accuracy: every configuration a user can pick, timed and scored on one scene.

A :class:`Configuration` is one choice a user can make for N shots (a method, a shipped model,
its self-ensemble size, its consistency steps, an iteration count). :func:`measure` reconstructs
a simulated measurement with it (shots from the forward model in ``optics/``, through
:func:`simulate_shots`), scores the output against the truth with :mod:`recon.metrics` and times
it; the time is also given per light field of the paper's size, 376×541 pixels × 5×5 views
(:data:`REFERENCE_PIXELS`), scaled by the number of unknowns: every method's cost is linear in
the pixel count (per-pixel data steps, convolutions, TV sweeps).

:func:`pareto_front` keeps the configurations no other one beats in both speed and PSNR;
:func:`write_csv` and :func:`plot_speed_accuracy` write the table and the chart, which also draws
the model ladder of each N (:func:`ladder`: draft, standard and best, each model at its shipped
settings) and each model's anytime curve (:func:`anytime_curves`).

A shipped model trained with learned optics (its card's ``optics``) is another camera: its
configurations (``Configuration.optics`` ``learned``) are measured on the shots through its own
CFA and mask distribution (:class:`SceneShots`), drawn as stars and kept off the front.

Anytime points: an unrolled model stopped after k < K iterations (``UnrolledHQS.stop_after``)
gives an output V_k. Such an output is only a method to use if the model was trained with a loss
on every iterate (its card then says ``anytime_loss``); otherwise the points are measured and
recorded but kept off the front (:func:`front_eligible`).
"""
from __future__ import annotations

import csv
import json
import math
import os
import platform
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
import torch

REFERENCE_SHAPE = (376, 541)          # H, W of a Lytro light field (the paper's test size)
REFERENCE_VIEWS = (5, 5)
REFERENCE_PIXELS = REFERENCE_SHAPE[0] * REFERENCE_SHAPE[1] * REFERENCE_VIEWS[0] * REFERENCE_VIEWS[1]

METHOD_ORDER = ("min-norm", "hqs-tv", "ss-hqs", "cf-hqs")
HQS_TV_ITERATIONS = (10, 20, 30)      # 30 is the tuned default (docs/baselines.md)
HQS_TV_ITERATIONS_QUICK = (10,)
SELF_ENSEMBLES = (1, 2, 8)
CONSISTENCY_STEPS = 5                 # when a model's own setting is 0
ADAPTIVE_THRESHOLDS = (0.01, 0.02)    # relative update that stops a model (docs/benchmarks.md)
ADAPTIVE_MIN_ITERATIONS = 4           # iterations before the rule applies: the first updates are small


@dataclass(frozen=True)
class Configuration:
    """One configuration a user can pick.

    ``iterations``: the HQS-TV iteration count, or for a learned model the anytime iterate k
    (stop after k of its K iterations); None for a model's full K.
    ``self_ensemble`` / ``consistency_steps``: None for the classical methods.
    ``threshold``: adaptive stopping (:class:`recon.adaptive.AdaptiveMethod`): the model stops once
    its relative update ‖V_k − V_{k−1}‖ / ‖V_k‖ falls below it; None for all K iterations.
    ``optics``: ``fixed`` (the bench's shots) or ``learned``, a model trained with learned optics,
    measured on shots through its own CFA and mask distribution (:class:`SceneShots`).
    """

    label: str                        # e.g. "cf-hqs-n3 ×2 +cons"
    method: str                       # min-norm | hqs-tv | ss-hqs | cf-hqs
    model: str | None = None          # shipped model name (learned methods)
    self_ensemble: int | None = None
    consistency_steps: int | None = None
    iterations: int | None = None
    n_shots: int = 1
    threshold: float | None = None
    optics: str = "fixed"

    @property
    def learned(self) -> bool:
        return self.method in ("cf-hqs", "ss-hqs")

    @property
    def anytime(self) -> bool:
        """An intermediate iterate V_k of an unrolled model (k < K)."""
        return self.learned and self.iterations is not None

    @property
    def adaptive(self) -> bool:
        """A learned model stopped by its own update (``threshold``), not after a fixed k."""
        return self.learned and self.threshold is not None

    @property
    def learned_optics(self) -> bool:
        """A model trained with learned optics: another camera, measured through its own optics."""
        return self.optics == "learned"


@dataclass(frozen=True)
class Result:
    """A configuration measured on one scene. Seconds are wall-clock for the whole reconstruction
    (ψ to light field, excluding loading weights); ``seconds_per_lf`` is that time scaled to
    :data:`REFERENCE_PIXELS` unknowns per colour."""

    config: Configuration
    psnr: float                       # dB, global MSE over views and RGB (recon.metrics.psnr)
    epi_ssim: float
    seconds: float
    seconds_per_lf: float
    scene: str = ""
    shape: tuple[int, int, int, int] = (5, 5, 0, 0)   # U, V, H, W of the scene measured
    threads: int = 1
    clock: str = "wall"               # "wall" (perf_counter) or "cpu" (this process's CPU time)


# --- which models serve N -------------------------------------------------------------------

def _model_json(name: str) -> dict:
    from recon.models import resolve

    return json.loads(resolve(name).with_suffix(".json").read_text())


def models_for(method: str, n_shots: int) -> list[str]:
    """Shipped models of ``method`` whose card lists N = ``n_shots`` among the N they were trained for."""
    from recon.models import shipped_models

    names = []
    for name in shipped_models():
        d = _model_json(name)
        kind = "cf-hqs" if d["config"].get("data_step", "closed-form") == "closed-form" else "ss-hqs"
        if kind == method and n_shots in (d.get("card", {}).get("n_shots") or []):
            names.append(name)
    return names


def has_learned_optics(model: str) -> bool:
    """Whether the model was trained with learned optics (its card has an ``optics`` entry)."""
    return "optics" in _model_json(model).get("card", {})


def anytime_valid(model: str) -> bool:
    """Whether the model's intermediate iterates are outputs to use: trained with a loss on each."""
    return bool(_model_json(model).get("card", {}).get("anytime_loss"))


def _learned_label(model: str, se: int, cons: int) -> str:
    return f"{model} ×{se}" + (" +cons" if cons else "")


def configurations(n_shots: int, quick: bool = False) -> list[Configuration]:
    """Every configuration a user can pick for N = ``n_shots``, in :data:`METHOD_ORDER`.

    min-norm; hqs-tv at :data:`HQS_TV_ITERATIONS`; ss-hqs with each shipped model that serves N;
    cf-hqs with each shipped model that serves N at self-ensemble 1, 2 and 8, each without and
    with consistency steps; each cf-hqs model's anytime iterates k = 1..K−1 (self-ensemble 1,
    no consistency steps); and each cf-hqs model of K > :data:`ADAPTIVE_MIN_ITERATIONS` stopped
    adaptively at each of :data:`ADAPTIVE_THRESHOLDS` (self-ensemble 1, its own consistency steps).
    ``quick``: hqs-tv at 10 iterations only, each cf-hqs model at its own setting and at
    self-ensemble 1 without consistency steps, no anytime or adaptive points.
    A model trained with learned optics (:func:`has_learned_optics`) is another camera, not a
    setting of this one: it is measured at its own setting and at self-ensemble 1 without
    consistency steps only, marked ``optics = "learned"``.
    """
    N = n_shots
    out = [Configuration("min-norm", "min-norm", n_shots=N)]
    for it in (HQS_TV_ITERATIONS_QUICK if quick else HQS_TV_ITERATIONS):
        out.append(Configuration(f"hqs-tv {it} it", "hqs-tv", iterations=it, n_shots=N))
    for model in models_for("ss-hqs", N):
        cfg = _model_json(model)["config"]
        se, cons = int(cfg.get("self_ensemble", 1)), int(cfg.get("consistency_steps", 0))
        out.append(Configuration(_learned_label(model, se, cons), "ss-hqs", model, se, cons, n_shots=N,
                                 optics="learned" if has_learned_optics(model) else "fixed"))
    for model in models_for("cf-hqs", N):
        cfg = _model_json(model)["config"]
        own_se, own_cons = int(cfg.get("self_ensemble", 1)), int(cfg.get("consistency_steps", 0))
        if has_learned_optics(model):
            for se, cons in sorted({(1, 0), (own_se, own_cons)}):
                out.append(Configuration(_learned_label(model, se, cons), "cf-hqs", model, se, cons, n_shots=N,
                                         optics="learned"))
            continue
        steps = own_cons or CONSISTENCY_STEPS
        if quick:
            pairs = sorted({(1, 0), (own_se, own_cons)})
        else:
            pairs = [(se, cons) for se in SELF_ENSEMBLES for cons in (0, steps)]
        for se, cons in pairs:
            out.append(Configuration(_learned_label(model, se, cons), "cf-hqs", model, se, cons, n_shots=N))
        if not quick:
            for k in range(1, int(cfg["iterations"])):
                out.append(Configuration(f"{model} k={k}", "cf-hqs", model, 1, 0, iterations=k, n_shots=N))
            if int(cfg["iterations"]) > ADAPTIVE_MIN_ITERATIONS:
                for t in ADAPTIVE_THRESHOLDS:
                    out.append(Configuration(f"{_learned_label(model, 1, own_cons)} adaptive<{t:g}", "cf-hqs",
                                             model, 1, own_cons, n_shots=N, threshold=t))
    return out


# --- building and measuring -------------------------------------------------------------------

def make_configured_method(cfg: Configuration):
    """The method (``recon.methods`` interface) that ``cfg`` names."""
    from recon.baselines import HQSTV, HQSTVParams
    from recon.methods import make_method

    if cfg.method == "hqs-tv":
        return HQSTV(HQSTVParams(iterations=cfg.iterations) if cfg.iterations else None)
    if cfg.method == "min-norm":
        return make_method("min-norm", cfg.n_shots)
    m = make_method(cfg.method, cfg.n_shots, model=cfg.model, self_ensemble=cfg.self_ensemble)
    if cfg.consistency_steps is not None:
        m.model.config.consistency_steps = cfg.consistency_steps
    m.model.stop_after = cfg.iterations
    if cfg.threshold is not None:
        from recon.adaptive import AdaptiveMethod
        return AdaptiveMethod(m, cfg.threshold, ADAPTIVE_MIN_ITERATIONS)
    return m


def simulate_shots(lf: np.ndarray, n_shots: int, seed: int = 0, ccm: str = "independent",
                   noise_spec: str = "none", cfa: str = "RGGB", optics=None) -> tuple[np.ndarray, np.ndarray]:
    """Shots ``[N, H, W]`` and ψ ``[N, U, V, H, W, 3]`` of ``lf [U, V, H, W, 3]``, as a session
    simulated with ``lfcam simulate`` and read by ``lfcam reconstruct`` would give them.
    ``optics``: learned optics (:class:`optics.learned.LearnedOptics`) whose ψ, a draw of their CFA
    and mask distribution through their own CCM model (as ``lfcam simulate --optics``), replaces
    ``ccm`` × ``cfa``.

    The forward model of :mod:`optics` (ψ of the CCM model × the view's aperture share, the
    sensing operator, Eq. 36 noise), then ψ and the shots brought to the training scale of ψ
    exactly as :func:`recon.pipeline.load_inputs` does.
    """
    from optics import cfa as cfa_mod, modulation, noise
    from optics.layout import lf_to_channels, psi_to_channels
    from optics.sensing import SensingOperator
    from recon.pipeline import training_scale

    U, V, H, W, _ = lf.shape
    g = torch.Generator().manual_seed(seed)
    if optics is None:
        psi, _ = modulation.sample(ccm, n_shots, (U, V), cfa_mod.make(cfa, (H, W)), g)
    else:
        with torch.no_grad():
            psi = optics.psi(n_shots, (U, V), (H, W), g).float()
    psi = psi * modulation.aperture_fraction((U, V))
    shots = SensingOperator(psi_to_channels(psi)[None]).A(lf_to_channels(torch.from_numpy(lf))[None])[0]
    sensor = noise.parse(noise_spec)
    if sensor is not None:
        shots = noise.exact(shots, sensor, g).float()
    psi = psi.numpy()
    s = training_scale(psi, np.ones(n_shots, np.float32))
    return (shots.numpy() * s).astype(np.float32), (psi * s).astype(np.float32)


class SceneShots:
    """The measurements of one scene ``lf [U, V, H, W, 3]`` for N = ``n_shots`` that each
    configuration is measured on (:func:`simulate_shots`, seed ``seed``, noiseless).

    ``base``: the bench's shots and ψ (Bayer RGGB × U(0, 1) through ``ccm``, or ``optics``, learned
    optics for ``lfcam bench --optics``). A configuration of a model trained with learned optics
    (``Configuration.learned_optics``) gets the shots through that model's own optics instead: its
    CFA tile and a draw of its mask distribution through its own CCM model, the same seed, as
    ``lfcam bench --optics MODEL`` takes them; drawn once per model."""

    def __init__(self, lf: np.ndarray, n_shots: int, seed: int = 0, optics=None, ccm: str = "independent"):
        self.lf, self.n_shots, self.seed = lf, n_shots, seed
        self.base = simulate_shots(lf, n_shots, seed=seed, ccm=ccm, optics=optics)
        self._own: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def __call__(self, cfg: Configuration) -> tuple[np.ndarray, np.ndarray]:
        """Shots ``[N, H, W]`` and ψ ``[N, U, V, H, W, 3]`` for ``cfg``."""
        if not cfg.learned_optics or cfg.model is None:
            return self.base
        if cfg.model not in self._own:
            from recon.models import load_optics
            self._own[cfg.model] = simulate_shots(self.lf, self.n_shots, seed=self.seed, optics=load_optics(cfg.model))
        return self._own[cfg.model]


def reconstruct(method, shots: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """``[U, V, H, W, 3]`` by :func:`recon.pipeline.run` (tiled as ``lfcam reconstruct`` tiles)."""
    from recon.pipeline import Inputs, run

    return run(method, Inputs(shots=shots, psi=psi))


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def measure(cfg: Configuration, shots: np.ndarray, psi: np.ndarray, truth: np.ndarray, threads: int = 1,
            method=None, scene: str = "", repeats: int = 1, clock: str = "wall") -> Result:
    """Reconstruct ``shots [N, H, W]`` with ψ ``[N, U, V, H, W, 3]`` by ``cfg``, score against
    ``truth [U, V, H, W, 3]`` and time it (best of ``repeats``) with ``threads`` torch threads.

    ``clock``: ``wall`` (elapsed time) or ``cpu`` (this process's CPU time: with one thread, the
    time on an idle core, whatever else shares the machine; with T threads it sums them).
    ``method`` overrides :func:`make_configured_method` (tests; a caller's own method).
    """
    from recon import metrics

    if clock not in CLOCKS:
        raise ValueError(f"unknown clock {clock!r}; expected one of {', '.join(CLOCKS)}")
    now = CLOCKS[clock]
    torch.set_num_threads(threads)
    method = make_configured_method(cfg) if method is None else method
    best = math.inf
    for _ in range(max(1, repeats)):
        t = now()
        rec = reconstruct(method, shots, psi)
        best = min(best, now() - t)
    U, V, H, W, _ = truth.shape
    return Result(config=cfg, psnr=metrics.psnr(rec, truth), epi_ssim=metrics.epi_ssim(rec, truth),
                  seconds=best, seconds_per_lf=scale_to_reference(best, truth.shape), scene=scene,
                  shape=(U, V, H, W), threads=threads, clock=clock)


def scale_to_reference(seconds: float, shape: Sequence[int]) -> float:
    """Seconds on a light field of ``shape [U, V, H, W, ...]`` → seconds on :data:`REFERENCE_PIXELS`."""
    U, V, H, W = shape[:4]
    return seconds * REFERENCE_PIXELS / (U * V * H * W)


def warm_up(shots: np.ndarray, psi: np.ndarray, threads: int) -> None:
    """One untimed reconstruction, so the first timed configuration pays no one-off start-up cost."""
    torch.set_num_threads(threads)
    for cfg in configurations(shots.shape[0], quick=True)[:1] + [
            c for c in configurations(shots.shape[0], quick=True) if c.learned][:1]:
        reconstruct(make_configured_method(cfg), shots, psi)


def run_bench(scenes: Iterable[tuple[str, np.ndarray]], shots: Sequence[int], quick: bool = False,
              threads: int = 1, seed: int = 0, progress: Callable[[Configuration, str], None] | None = None,
              clock: str = "wall", optics=None) -> list[Result]:
    """Measure every configuration for each N in ``shots`` on each ``(name, lf)`` scene (shots through
    ``optics``, learned optics, if given, and a learned-optics model's through its own: :class:`SceneShots`)."""
    results = []
    for name, lf in scenes:
        for N in shots:
            shots_for = SceneShots(lf, N, seed, optics)
            warm_up(*shots_for.base, threads)
            for cfg in configurations(N, quick=quick):
                if progress:
                    progress(cfg, name)
                results.append(measure(cfg, *shots_for(cfg), lf, threads, scene=name, clock=clock))
    return results


# --- scenes ---------------------------------------------------------------------------------

SAMPLE_SPEC = "sample"
DEFAULT_SCENES = ("dead-leaves:1", SAMPLE_SPEC)


def parse_size(text: str) -> tuple[int, int]:
    """``"48x64"`` → (48, 64); raises ValueError on anything else."""
    try:
        h, w = (int(t) for t in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"bad size {text!r}: expected HxW, e.g. 48x64") from None
    if h < 8 or w < 8:
        raise ValueError(f"bad size {text!r}: at least 8x8 pixels")
    return h, w


def load_scene(spec: str, size: tuple[int, int] | None = None) -> tuple[str, np.ndarray]:
    """``(name, lf [5, 5, H, W, 3])`` for a scene spec, cropped (centre) to ``size`` (H, W).

    ``spec``: ``sample`` (the shipped Begonia crop, :mod:`scenes.sample`), ``dead-leaves[:SEED[:HxW]]``
    (rendered at ``size`` when the spec gives no HxW), a folder of views or a light field ``.npz``.
    Raises :class:`lfio.lightfield.LightFieldError` for a scene that cannot be read or is smaller
    than ``size``.
    """
    from scenes.source import LightFieldError, load

    if spec == SAMPLE_SPEC:
        from scenes.sample import SAMPLE_PATH
        lf, _ = load(SAMPLE_PATH, REFERENCE_VIEWS)
        name = "Begonia sample"
    elif spec.startswith("dead-leaves"):
        parts = spec.split(":")
        if len(parts) < 3 and size is not None:
            spec = f"{parts[0]}:{parts[1] if len(parts) > 1 and parts[1] else 0}:{size[0]}x{size[1]}"
        lf, meta = load(spec, REFERENCE_VIEWS)
        name = f"dead leaves {meta['seed']}"
    else:
        lf, _ = load(spec, REFERENCE_VIEWS)
        name = Path(spec.rstrip("/")).stem
    if size is not None:
        H, W = lf.shape[2:4]
        h, w = size
        if h > H or w > W:
            raise LightFieldError(f"{spec}: is {H}x{W} pixels, smaller than the size {h}x{w} asked for")
        y, x = (H - h) // 2, (W - w) // 2
        lf = np.ascontiguousarray(lf[:, :, y:y + h, x:x + w])
    return name, lf


# --- the front, the table, the chart ----------------------------------------------------------

def front_eligible(r: Result) -> bool:
    """Anytime iterates are on the front only when the model was trained to make them outputs;
    adaptive stopping never is (``lfcam reconstruct`` does not offer it: it saves too little), nor
    a model with learned optics (another camera's shots: not a choice for this one's)."""
    if r.config.adaptive or r.config.learned_optics:
        return False
    return not r.config.anytime or anytime_valid(r.config.model)


def pareto_front(results: Sequence[Result], eligible: Callable[[Result], bool] = front_eligible) -> list[Result]:
    """The eligible results that no other eligible result beats in both ``seconds_per_lf`` (lower)
    and ``psnr`` (higher), ordered by time. Group by scene and N before calling to get the front
    a user with that scene and N chooses from."""
    pool = sorted((r for r in results if eligible(r)), key=lambda r: (r.seconds_per_lf, -r.psnr))
    front: list[Result] = []
    for r in pool:
        if not front or r.psnr > front[-1].psnr:
            if front and r.seconds_per_lf == front[-1].seconds_per_lf:
                continue          # same time, lower or equal PSNR: dominated by (or tied with) front[-1]
            front.append(r)
    return front


def groups(results: Iterable[Result]) -> dict[tuple[str, int], list[Result]]:
    """Results by (scene, N), in first-seen order."""
    out: dict[tuple[str, int], list[Result]] = {}
    for r in results:
        out.setdefault((r.scene, r.config.n_shots), []).append(r)
    return out


# --- the model ladder and the anytime curves (what the chart draws besides the points) --------

LADDER = ("draft", "standard", "best")


def ladder_models(n_shots: int) -> dict[str, str]:
    """The shipped model of each rung of the model ladder for N (docs/training.md), draft to best:
    the draft rung ``draft-nN`` (a preview within ``recon.budget.DRAFT_SECONDS``), the robust
    default ``cf-hqs-nN`` (standard) and the noiseless specialist ``cf-hqs-nN-noiseless`` (best)."""
    N = n_shots
    return {"draft": f"draft-n{N}", "standard": f"cf-hqs-n{N}", "best": f"cf-hqs-n{N}-noiseless"}


def shipped_setting(model: str) -> tuple[int, int] | None:
    """(self-ensemble, consistency steps) that shipped ``model`` runs with unless told otherwise
    (its config beside the weights); None for a model that is not shipped."""
    from recon.models import ModelError

    try:
        cfg = _model_json(model)["config"]
    except (ModelError, OSError, KeyError, ValueError):
        return None
    return int(cfg.get("self_ensemble", 1)), int(cfg.get("consistency_steps", 0))


def ladder(g: Sequence[Result]) -> list[tuple[str, Result]]:
    """The rungs of the model ladder measured in ``g`` (the results of one scene and N), draft
    first: for each rung of :func:`ladder_models` whose model is shipped and measured, its row at
    the model's shipped settings (:func:`shipped_setting`: its own self-ensemble and consistency
    steps, all K iterations), the configuration ``lfcam reconstruct --model`` runs."""
    if not g:
        return []
    out = []
    for rung, model in ladder_models(g[0].config.n_shots).items():
        setting = shipped_setting(model)
        row = next((r for r in g if r.config.model == model and r.config.iterations is None and not r.config.adaptive
                    and (r.config.self_ensemble, r.config.consistency_steps) == setting), None)
        if setting is not None and row is not None:
            out.append((rung, row))
    return out


def anytime_curves(g: Sequence[Result]) -> dict[str, list[Result]]:
    """Per model with anytime iterates in ``g`` (one scene and N): the results V_1 … V_{K−1} by k,
    then V_K, the model's output at self-ensemble 1 without consistency steps where ``g`` has it:
    what stopping the model after k iterations gives, ending at its full output."""
    out: dict[str, list[Result]] = {}
    for r in g:
        if r.config.anytime:
            out.setdefault(r.config.model, []).append(r)
    for model, chain in out.items():
        chain.sort(key=lambda r: r.config.iterations)
        full = next((r for r in g if r.config.model == model and r.config.iterations is None and not r.config.adaptive
                     and r.config.self_ensemble == 1 and not r.config.consistency_steps), None)
        if full is not None:
            chain.append(full)
    return out


def adaptive_points(g: Sequence[Result]) -> dict[str, list[Result]]:
    """Per model with adaptive results in ``g`` (one scene and N): the adaptive results from the
    loosest threshold (fewest iterations) to the tightest, then its output with all K iterations
    at the same settings (self-ensemble 1, the same consistency steps) where ``g`` has it."""
    out: dict[str, list[Result]] = {}
    for r in g:
        if r.config.adaptive:
            out.setdefault(r.config.model, []).append(r)
    for model, chain in out.items():
        chain.sort(key=lambda r: -r.config.threshold)
        cons = chain[0].config.consistency_steps
        full = next((r for r in g if r.config.model == model and r.config.iterations is None and not r.config.adaptive
                     and r.config.self_ensemble == 1 and r.config.consistency_steps == cons), None)
        if full is not None:
            chain.append(full)
    return out


def machine() -> str:
    """The CPU model (from /proc/cpuinfo) and its core count, e.g. ``AMD EPYC, 2 cores``."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


CSV_COLUMNS = ("scene", "n_shots", "label", "method", "model", "self_ensemble", "consistency_steps",
               "iterations", "anytime", "on_front", "psnr", "epi_ssim", "seconds", "seconds_per_lf",
               "height", "width", "threads", "clock", "threshold", "optics")


def _front_set(results: Sequence[Result]) -> set[int]:
    return {id(r) for g in groups(results).values() for r in pareto_front(g)}


def rows(results: Sequence[Result]) -> list[dict]:
    """One dict per result with :data:`CSV_COLUMNS` (``on_front`` within its scene and N)."""
    front = _front_set(results)
    out = []
    for r in results:
        c = r.config
        out.append({"scene": r.scene, "n_shots": c.n_shots, "label": c.label, "method": c.method,
                    "model": c.model or "", "self_ensemble": "" if c.self_ensemble is None else c.self_ensemble,
                    "consistency_steps": "" if c.consistency_steps is None else c.consistency_steps,
                    "iterations": "" if c.iterations is None else c.iterations, "anytime": int(c.anytime),
                    "on_front": int(id(r) in front), "psnr": round(r.psnr, 3), "epi_ssim": round(r.epi_ssim, 4),
                    "seconds": round(r.seconds, 4), "seconds_per_lf": round(r.seconds_per_lf, 3),
                    "height": r.shape[2], "width": r.shape[3], "threads": r.threads, "clock": r.clock,
                    "threshold": "" if c.threshold is None else c.threshold, "optics": c.optics})
    return out


def header(threads: int, clock: str | None = None) -> str:
    """``date, machine, threads=T`` (and ``clock=…`` when given): the first line of a results csv."""
    date = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"{date}, {machine()}, threads={threads}" + (f", clock={clock}" if clock else "")


def write_csv(results: Sequence[Result], path: str | Path, threads: int | None = None) -> None:
    """``path``: a ``# date, machine, threads`` comment line, then :data:`CSV_COLUMNS`."""
    from lfio.atomic import atomic_path

    threads = threads if threads is not None else (results[0].threads if results else torch.get_num_threads())
    with atomic_path(Path(path), suffix=".csv") as tmp:
        with open(tmp, "w", newline="") as f:
            f.write(f"# {header(threads, results[0].clock if results else None)}\n")
            w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
            w.writeheader()
            w.writerows(rows(results))


def read_csv(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def to_json(results: Sequence[Result], threads: int | None = None) -> dict:
    threads = threads if threads is not None else (results[0].threads if results else 1)
    return {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
            "threads": threads, "clock": results[0].clock if results else "wall",
            "reference_shape": [*REFERENCE_VIEWS, *REFERENCE_SHAPE], "results": rows(results)}


def claim(results: Sequence[Result], margin_db: float = 2.0) -> list[dict]:
    """For each learned configuration on a front: its gain in dB over the best hqs-tv of the same
    scene and N, its speed-up over the fastest hqs-tv (and over that most accurate one), and whether
    it beats hqs-tv by ≥ ``margin_db`` while being faster than every hqs-tv configuration."""
    out = []
    for (scene, N), g in groups(results).items():
        tv = [r for r in g if r.config.method == "hqs-tv"]
        if not tv:
            continue
        best_tv = max(tv, key=lambda r: r.psnr)
        fastest_tv = min(r.seconds_per_lf for r in tv)
        for r in pareto_front(g):
            if r.config.learned:
                gain, speed = r.psnr - best_tv.psnr, fastest_tv / r.seconds_per_lf
                out.append({"scene": scene, "n_shots": N, "label": r.config.label, "gain_db": gain,
                            "speedup": speed, "speedup_vs_best": best_tv.seconds_per_lf / r.seconds_per_lf,
                            "holds": gain >= margin_db and speed > 1})
    return out


# one colour per method, one marker per N
METHOD_COLOURS = {"min-norm": "#7f7f7f", "hqs-tv": "#1f77b4", "ss-hqs": "#2ca02c", "cf-hqs": "#d62728"}
N_MARKERS = {1: "o", 2: "s", 3: "^", 4: "D", 5: "v", 6: "P"}
# a model with learned optics: its own colour and a star, whatever its method and N
LEARNED_OPTICS_COLOUR, LEARNED_OPTICS_MARKER = "#9467bd", "*"
LEARNED_OPTICS_LABEL = "learned optics"


def _short(r: Result) -> str:
    """A point's label on the chart: the configuration without the (shared) method prefix noise,
    and ``· learned optics`` for a model trained with learned optics."""
    text = r.config.label.replace("cf-hqs-", "").replace("ss-hqs-", "ss-")
    return f"{text} · {LEARNED_OPTICS_LABEL}" if r.config.learned_optics else text


def _colour(r: Result) -> str:
    return LEARNED_OPTICS_COLOUR if r.config.learned_optics else METHOD_COLOURS.get(r.config.method, "black")


def plot_speed_accuracy(results: Sequence[Result], path: str | Path, title: str | None = None) -> dict:
    """PSNR against seconds per light field (log x): one panel per scene (rows) and N (columns);
    colour = method, marker = N, a label per point, the Pareto front as a step line (points on it
    outlined). Drawn over the points:

    * the model ladder (:func:`ladder`): draft → standard → best of that N, each model at its
      shipped settings, ringed, joined by a thick grey line and named by its rung;
    * the anytime curves (:func:`anytime_curves`): each model's iterates V_1 … V_{K−1} as a thin
      line into its full output V_K. Iterates of a model trained with a loss on each (its card's
      ``anytime_loss``) are filled and may be on the front; the others are hollow, labelled once
      (k = 1…K−1) and kept off it.

    * the adaptive points (:func:`adaptive_points`): a model stopped by its own update, a cross
      per threshold, dotted from its all-K output at the same settings; off the front.

    * the points of models trained with learned optics (``Configuration.learned_optics``, measured
      through their own optics): a purple star each, labelled "· learned optics"; off the front.

    Returns what each panel drew, by (scene, N): ``ladder`` [(rung, result)], ``curves``
    {model: [results]}, ``adaptive`` {model: [results]}, ``front`` [results], ``lines``
    {``ladder`` / ``anytime:MODEL`` / ``adaptive:MODEL``: (xs, ys) as plotted},
    ``learned_optics`` [results]."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    scenes = list(dict.fromkeys(r.scene for r in results))
    shots = sorted({r.config.n_shots for r in results})
    by = groups(results)
    legend_h = 0.95
    fig, axes = plt.subplots(len(scenes), len(shots), figsize=(6.4 * len(shots), 5.0 * len(scenes) + legend_h),
                             squeeze=False)
    drawn: dict[tuple[str, int], dict] = {}
    for row, scene in enumerate(scenes):
        for col, N in enumerate(shots):
            ax = axes[row][col]
            g = by.get((scene, N), [])
            if not g:
                ax.axis("off")
                continue
            drawn[(scene, N)] = _panel(ax, g, N)
            H, W = g[0].shape[2:4]
            ax.set_title(f"{scene}, N = {N} ({H}×{W} px crop)", fontsize=10)
    handles = [Line2D([], [], ls="", marker="o", color=c, label=m) for m, c in METHOD_COLOURS.items()
               if any(r.config.method == m for r in results)]
    handles += [Line2D([], [], ls="", marker=N_MARKERS.get(N, "x"), color="black", mfc="none", label=f"N = {N}")
                for N in shots]
    handles.append(Line2D([], [], color="black", alpha=0.5, marker="o", mfc="white", mec="black",
                          label="Pareto front"))
    if any(d["ladder"] for d in drawn.values()):
        handles.append(Line2D([], [], color="black", alpha=0.3, lw=2.4, marker="o", ms=10, mfc="none", mec="black",
                              label="model ladder draft → standard → best (each model at its shipped settings)"))
    if any(r.config.anytime for r in results):
        handles.append(Line2D([], [], color="black", lw=0.6, marker="o", ms=4, mfc="none", alpha=0.7,
                              label="anytime curve V_1 … V_K into the model's output (hollow: not trained as outputs, "
                                    "off the front)"))
        if any(r.config.anytime and front_eligible(r) for r in results):
            handles.append(Line2D([], [], color="black", lw=0.6, marker="o", ms=5, alpha=0.7,
                                  label="iterate trained as an output (anytime loss): on the front when not beaten"))
    if any(r.config.learned_optics for r in results):
        handles.append(Line2D([], [], ls="", marker=LEARNED_OPTICS_MARKER, ms=11, color=LEARNED_OPTICS_COLOUR,
                              label=f"{LEARNED_OPTICS_LABEL}: through the model's own CFA and mask (off the front)"))
    if any(r.config.adaptive for r in results):
        handles.append(Line2D([], [], color="black", lw=0.8, ls=":", marker="X", ms=6, mec="black", mew=0.4,
                              label="adaptive stop: the model stops once its update falls below <t (off the front)"))
    fig.legend(handles=handles, loc="lower center", ncol=math.ceil(len(handles) / 2), fontsize=8, frameon=False)
    r0 = results[0] if results else None
    clock = "CPU time" if r0 is not None and r0.clock == "cpu" else "wall-clock time"
    fig.suptitle(title or f"Speed against accuracy — {machine()}, {r0.threads if r0 else 1} thread(s), {clock}",
                 fontsize=11)
    fig.tight_layout(rect=(0, legend_h / fig.get_figheight(), 1, 1 - 0.35 / fig.get_figheight()))
    _save_png(fig, path)
    plt.close(fig)
    return drawn


def _save_png(fig, path: str | Path, dpi: int = 110) -> None:
    """``fig`` as a PNG of 256 colours (a chart of flat colours and text: about 0.4 of the RGBA size)."""
    import io

    from PIL import Image

    from lfio.atomic import atomic_path

    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    buf.seek(0)
    img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    with atomic_path(Path(path), suffix=".png") as tmp:
        img.save(tmp, format="PNG", optimize=True)


def _panel(ax, g: Sequence[Result], N: int) -> dict:
    """One scene and N: the points, the anytime curves, the ladder, the front, the labels, the axes.
    Returns what it drew (see :func:`plot_speed_accuracy`)."""
    mk = N_MARKERS.get(N, "x")
    shown = [r for r in g if front_eligible(r) or r.config.learned_optics]
    floor = _axis_floor(shown)

    def y(r):
        return r.psnr if floor is None else max(r.psnr, floor)

    front = pareto_front(g)
    on = {id(r) for r in front}
    lines: dict[str, tuple[list[float], list[float]]] = {}
    if front:
        ax.step([r.seconds_per_lf for r in front], [y(r) for r in front], where="post",
                color="black", lw=1.0, alpha=0.5, zorder=1)
    for r in shown:
        star = r.config.learned_optics
        ax.scatter(r.seconds_per_lf, y(r), marker=LEARNED_OPTICS_MARKER if star else mk,
                   s=130 if star else 60 if id(r) in on else 34, color=_colour(r),
                   edgecolor="black" if id(r) in on or star else "none", linewidth=0.6 if star else 1.0, zorder=3)
    curves = anytime_curves(g)
    for model, chain in curves.items():
        c = METHOD_COLOURS.get(chain[0].config.method, "black")
        xs, ys = [r.seconds_per_lf for r in chain], [y(r) for r in chain]
        ax.plot(xs, ys, ls="-", lw=0.6, color=c, alpha=0.55, zorder=2)
        lines[f"anytime:{model}"] = (xs, ys)
        hollow = [r for r in chain if r.config.anytime and not front_eligible(r)]
        if hollow:
            ax.plot([r.seconds_per_lf for r in hollow], [y(r) for r in hollow], ls="", marker=mk, ms=3.5,
                    mfc="none", color=c, alpha=0.6, zorder=2)
    adaptive = adaptive_points(g)
    for model, chain in adaptive.items():
        c = METHOD_COLOURS.get(chain[-1].config.method, "black")
        xs, ys = [r.seconds_per_lf for r in chain], [y(r) for r in chain]
        ax.plot(xs, ys, ls=":", lw=0.8, color=c, alpha=0.7, zorder=2)
        stops = [r for r in chain if r.config.adaptive]
        ax.scatter([r.seconds_per_lf for r in stops], [y(r) for r in stops], marker="X", s=42, color=c,
                   edgecolor="black", linewidth=0.4, zorder=3.5)
        for r in stops:
            ax.annotate(f"<{r.config.threshold:g}", (r.seconds_per_lf, y(r)), xytext=(0, -8), textcoords="offset points",
                        ha="center", va="top", fontsize=5, color=c, alpha=0.8)
        lines[f"adaptive:{model}"] = (xs, ys)
    rungs = ladder(g)
    if rungs:
        xs, ys = [r.seconds_per_lf for _, r in rungs], [y(r) for _, r in rungs]
        ax.plot(xs, ys, color="black", lw=2.4, alpha=0.3, zorder=2.5, solid_capstyle="round")
        ax.scatter(xs, ys, s=170, facecolor="none", edgecolor="black", linewidth=1.3, zorder=4)
        lines["ladder"] = (xs, ys)
    if floor is not None:
        ax.set_ylim(bottom=floor - 0.6)
        ax.axhline(floor, color="grey", lw=0.6, ls="--", zorder=0)
    ax.set_xscale("log")
    lo, hi = ax.get_xlim()
    ax.set_xlim(lo, hi * 2.5)          # room for the labels of the slowest points
    _label_points(ax, shown, floor, rungs={id(r): rung for rung, r in rungs})
    for chain in curves.values():
        its = [r for r in chain if r.config.anytime]
        if front_eligible(its[-1]):
            continue                   # labelled as points
        last = its[-1]
        ax.annotate(f"{_short(last).split(' k=')[0]} k=1…{last.config.iterations}", (last.seconds_per_lf, y(last)),
                    xytext=(-4, -3), textcoords="offset points", ha="right", va="top", fontsize=5.5,
                    color=METHOD_COLOURS.get(last.config.method, "black"), alpha=0.7)
    ax.set_xlabel("seconds per light field (376×541 px × 5×5 views), log scale")
    ax.set_ylabel("PSNR (dB)")
    ax.grid(True, which="both", alpha=0.25)
    return {"ladder": rungs, "curves": curves, "adaptive": adaptive, "front": front, "lines": lines,
            "learned_optics": [r for r in shown if r.config.learned_optics]}


def _axis_floor(results: Sequence[Result], gap_db: float = 6.0) -> float | None:
    """A PSNR below which points are drawn on a dashed floor line instead of at their value: set
    when the lowest points (min-norm, early anytime iterates) lie more than ``gap_db`` below all
    others, so they do not squash the axis; None when no such gap exists."""
    ys = sorted(r.psnr for r in results if np.isfinite(r.psnr))
    for lo, hi in zip(ys, ys[1:]):
        if hi - lo > gap_db and lo < ys[len(ys) // 4]:
            return hi - 2.0
    return None


def _label_points(ax, results: Sequence[Result], floor: float | None = None, fontsize: float = 6.5,
                  rungs: dict[int, str] | None = None) -> None:
    """Label every point, choosing for each label the first of a few positions around its point
    whose box overlaps no label placed before and no other point (boxes estimated in display px).
    ``rungs``: the ladder's rung by ``id`` of a result, whose label leads with it, in bold, placed first."""
    rungs = rungs or {}
    ax.figure.canvas.draw()    # so that transData knows the final limits
    px = ax.figure.dpi / 72.0
    def y(r):
        return r.psnr if floor is None else max(r.psnr, floor)

    pts = [ax.transData.transform((r.seconds_per_lf, y(r))) for r in results]
    boxes: list[tuple[float, float, float, float]] = []
    h = fontsize * 1.25 * px

    def overlap(b, c):
        return max(0.0, min(b[2], c[2]) - max(b[0], c[0])) * max(0.0, min(b[3], c[3]) - max(b[1], c[1]))

    order = sorted(range(len(results)), key=lambda i: (id(results[i]) not in rungs, -results[i].psnr,
                                                       results[i].seconds_per_lf))
    for i in order:
        r, (x0_pt, y0_pt) = results[i], pts[i]
        text = _short(r) if floor is None or r.psnr >= floor else f"{_short(r)} {r.psnr:.1f} dB ↓"
        rung = rungs.get(id(r))
        if rung:
            text = f"{rung}: {text}"
        w = len(text) * fontsize * (0.64 if rung else 0.56) * px
        best = None
        for dx, dy, ha in ((5, 2, "left"), (5, -9, "left"), (-5, 2, "right"), (-5, -9, "right"),
                           (5, 9, "left"), (-5, 9, "right"), (5, -16, "left"), (-5, -16, "right"),
                           (5, 16, "left"), (5, -23, "left")):
            x0 = x0_pt + dx * px - (w if ha == "right" else 0)
            y0 = y0_pt + dy * px
            b = (x0, y0, x0 + w, y0 + h)
            cost = sum(overlap(b, c) for c in boxes)
            cost += sum(overlap(b, (qx - 4 * px, qy - 4 * px, qx + 4 * px, qy + 4 * px))
                        for k, (qx, qy) in enumerate(pts) if k != i)
            if best is None or cost < best[0] - 1e-9:
                best = (cost, dx, dy, ha, b)
            if cost == 0:
                break
        _, dx, dy, ha, b = best
        boxes.append(b)
        ax.annotate(text, (r.seconds_per_lf, y(r)), xytext=(dx, dy), textcoords="offset points", ha=ha,
                    fontsize=fontsize, color=_colour(r), annotation_clip=False,
                    fontweight="bold" if rung else "normal")


def results_from_rows(rows_: Iterable[dict]) -> list[Result]:
    """Rebuild results from :func:`rows` / :func:`read_csv` output (to re-plot a saved table)."""
    out = []
    for d in rows_:
        def opt(k):
            return int(d[k]) if str(d.get(k, "")) not in ("", "None") else None
        threshold = float(d["threshold"]) if str(d.get("threshold", "")) not in ("", "None") else None
        cfg = Configuration(d["label"], d["method"], d.get("model") or None, opt("self_ensemble"),
                            opt("consistency_steps"), opt("iterations"), int(d["n_shots"]), threshold,
                            optics=d.get("optics") or "fixed")
        out.append(Result(cfg, float(d["psnr"]), float(d["epi_ssim"]), float(d["seconds"]),
                          float(d["seconds_per_lf"]), d["scene"], (5, 5, int(d["height"]), int(d["width"])),
                          int(d.get("threads") or 1), d.get("clock") or "wall"))
    return out

