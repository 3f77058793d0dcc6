"""Choosing a configuration by quality or time budget, from the measured speed–accuracy front.

``lfcam bench`` measures every configuration a user can pick (:mod:`recon.bench`: a method, a
model, its self-ensemble, its consistency steps, an iteration count) for time and PSNR. Its
table is the *front source*: this machine's own table when one was saved (``lfcam reconstruct
--front BENCH.json``, or :func:`default_front_path`, written by ``lfcam bench --save-front``),
else the table shipped with the code (:data:`SHIPPED_FRONT`, a ``lfcam bench`` run at 48×64 px
on the development machine), whose times are rescaled to this machine by a short timing probe
(:func:`probe_factor`).

From the points for the session's N on the validation scene (Begonia where the table has it),
restricted to what the domain check allows (:mod:`recon.domain`: no noiseless model or
consistency steps unless it would pick the noiseless model itself), the Pareto front is taken
(:func:`recon.bench.pareto_front`), and

* ``draft``: a preview at the bench: the most accurate learned front point expected to take at
  most :data:`DRAFT_SECONDS` per 376×541 light field on this machine (a draft rung such as
  ``draft-n3``); where no learned point is that fast, the fastest front point within
  :data:`DRAFT_DB` of the most accurate;
* ``best``: the most accurate;
* ``standard``: the knee of the front between the fastest point within :data:`DRAFT_DB` of the
  most accurate and the most accurate (the point farthest from the chord joining them in
  (log time, PSNR), each axis normalised to that span);
* ``--budget S``: the most accurate point whose expected time is ≤ S seconds.

Expected times are the table's ``seconds_per_lf`` (per 376×541×5×5 unknowns) scaled to the
session's unknowns U·V·H·W and by the probe factor.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

QUALITIES = ("draft", "standard", "best")
DRAFT_DB = 3.0                                   # the fast end of the standard span: within this many dB of the best
DRAFT_SECONDS = 1.0                              # draft: at most this per 376×541 light field on this machine
LEARNED_METHODS = ("cf-hqs", "ss-hqs")
SHIPPED_FRONT = Path(__file__).parent / "weights" / "front.csv"
VALIDATION_SCENE = "begonia"                     # the scene whose PSNR is "expected on validation"
MEASURED_RATIO = 2.0                             # warn when measured/expected leaves [1/2, 2]


class BudgetError(ValueError):
    """Nothing on the front fits the request (a user's error: the CLI prints one line)."""


@dataclass(frozen=True)
class Point:
    """One measured configuration: what to build and what it is expected to give."""

    label: str
    method: str
    model: str | None
    self_ensemble: int | None
    consistency_steps: int | None
    iterations: int | None
    anytime: bool
    psnr: float                                  # dB on the table's scene
    seconds_per_lf: float                        # per REFERENCE_PIXELS unknowns, on the table's machine
    scene: str = ""


def default_front_path() -> Path:
    """Where this machine's own front is looked for (and ``lfcam bench --save-front`` writes it):
    ``$LFCAM_FRONT``, else ``$XDG_CACHE_HOME/lfcam/bench.json`` (``~/.cache/lfcam/bench.json``)."""
    if os.environ.get("LFCAM_FRONT"):
        return Path(os.environ["LFCAM_FRONT"])
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "lfcam" / "bench.json"


def _opt_int(v) -> int | None:
    return None if v in ("", None) else int(v)


def read_front(path: str | Path) -> list[dict]:
    """The rows of an ``lfcam bench`` table: bench.json (its ``results``) or bench.csv."""
    from recon.bench import read_csv

    p = Path(path)
    if not p.is_file():
        raise BudgetError(f"{p}: no such front table (an lfcam bench output's bench.json or bench.csv)")
    try:
        rows = json.loads(p.read_text())["results"] if p.suffix == ".json" else read_csv(p)
        return [r for r in rows if r["label"]]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise BudgetError(f"{p}: not an lfcam bench table ({e})") from None


def points(rows: Sequence[dict], n_shots: int, scene: str | None = None) -> list[Point]:
    """The points of ``rows`` for N = ``n_shots`` on one scene: ``scene`` (a case-insensitive
    part of its name), else the validation scene where present, else the first scene listed.
    Adaptive rows (a ``threshold``) are left out: reconstruct does not offer adaptive stopping; so
    are the rows of models with learned optics (``optics`` learned), measured on another camera's shots."""
    try:
        mine = [r for r in rows if int(r["n_shots"]) == n_shots]
        scenes = list(dict.fromkeys(str(r["scene"]) for r in mine))
        want = scene or VALIDATION_SCENE
        pick = next((s for s in scenes if want.lower() in s.lower()), scenes[0] if scenes and not scene else None)
        return [Point(r["label"], r["method"], r["model"] or None, _opt_int(r["self_ensemble"]),
                      _opt_int(r["consistency_steps"]), _opt_int(r["iterations"]), bool(int(r["anytime"])),
                      float(r["psnr"]), float(r["seconds_per_lf"]), str(r["scene"]))
                for r in mine if r["scene"] == pick and not r.get("threshold")   # adaptive: not offered
                and r.get("optics", "fixed") != "learned"]                       # another camera's shots
    except (KeyError, ValueError) as e:
        raise BudgetError(f"not an lfcam bench table: {e}") from None


def front(pts: Sequence[Point], allowed: Callable[[Point], bool] = lambda p: True) -> list[Point]:
    """The allowed points no other allowed point beats in both time and PSNR, fastest first
    (:func:`recon.bench.pareto_front` on them)."""
    from recon.bench import Configuration, Result, pareto_front

    pool = [p for p in pts if allowed(p)]
    res = [Result(Configuration(p.label, p.method, p.model, p.self_ensemble, p.consistency_steps,
                                p.iterations), p.psnr, 0.0, 0.0, p.seconds_per_lf) for p in pool]
    by_id = {id(r): p for r, p in zip(res, pool)}
    return [by_id[id(r)] for r in pareto_front(res, eligible=lambda r: True)]


def choose_quality(fr: Sequence[Point], quality: str, draft_db: float = DRAFT_DB, factor: float = 1.0,
                   draft_seconds: float = DRAFT_SECONDS) -> Point:
    """The point of front ``fr`` (fastest first, PSNR rising) for ``quality`` (see the module);
    ``factor`` scales the front's times to this machine (as :func:`expected_seconds`)."""
    if quality not in QUALITIES:
        raise BudgetError(f"unknown quality {quality!r}; expected one of {', '.join(QUALITIES)}")
    if not fr:
        raise BudgetError("no configuration on the front for these shots")
    best = max(fr, key=lambda p: p.psnr)
    draft = min((p for p in fr if p.psnr >= best.psnr - draft_db), key=lambda p: p.seconds_per_lf)
    if quality == "best":
        return best
    if quality == "draft":
        quick = [p for p in fr if p.method in LEARNED_METHODS and p.seconds_per_lf * factor <= draft_seconds]
        return max(quick, key=lambda p: (p.psnr, -p.seconds_per_lf)) if quick else draft
    span = [p for p in fr if draft.seconds_per_lf <= p.seconds_per_lf <= best.seconds_per_lf]
    if len(span) < 3:
        return span[-1] if len(span) == 2 else draft
    x = [math.log(max(p.seconds_per_lf, 1e-9)) for p in span]
    y = [p.psnr for p in span]
    dx, dy = (x[-1] - x[0]) or 1.0, (y[-1] - y[0]) or 1.0
    # distance above the chord in normalised coordinates (the chord runs from (0, 0) to (1, 1))
    dist = [((yi - y[0]) / dy) - ((xi - x[0]) / dx) for xi, yi in zip(x, y)]
    return span[max(range(1, len(span) - 1), key=lambda i: dist[i])]


def expected_seconds(p: Point, unknowns: int, factor: float = 1.0) -> float:
    """Seconds expected for ``p`` on a light field of ``unknowns`` = U·V·H·W pixels per colour."""
    from recon.bench import REFERENCE_PIXELS

    return p.seconds_per_lf * unknowns / REFERENCE_PIXELS * factor


def choose_budget(fr: Sequence[Point], seconds: float, unknowns: int, factor: float = 1.0) -> Point:
    """The most accurate point of ``fr`` expected to take ≤ ``seconds``; :class:`BudgetError`
    naming the fastest one's time when none fits."""
    if not fr:
        raise BudgetError("no configuration on the front for these shots")
    fits = [p for p in fr if expected_seconds(p, unknowns, factor) <= seconds]
    if not fits:
        fastest = min(fr, key=lambda p: p.seconds_per_lf)
        raise BudgetError(f"--budget {seconds:g} s: nothing fits; the fastest configuration, {fastest.label}, "
                          f"is expected to take {expected_seconds(fastest, unknowns, factor):.3g} s here")
    return max(fits, key=lambda p: (p.psnr, -p.seconds_per_lf))


def model_allowed(name: str, chosen: str | None, n_shots: int, noiseless: Callable[[str], bool]) -> bool:
    """Whether the domain check would let model ``name`` reconstruct these shots: the model it
    chose (``chosen``, from :func:`recon.domain.choose_for` with no model forced); a model named
    ``…-noiseless`` only when chosen; each method's robust default for N (``METHOD-nN``, its
    fallback); any other model whose recipe does not assume noiseless shots (``noiseless(name)``:
    :func:`recon.domain.model_domain`)."""
    if name == chosen:
        return True
    if name.endswith("-noiseless"):
        return False
    if any(name == f"{m}-n{n_shots}" for m in ("cf-hqs", "ss-hqs")):
        return True
    return not noiseless(name)


def domain_filter(chosen: str | None, n_shots: int, noiseless: Callable[[str], bool]) -> Callable[[Point], bool]:
    """The points the domain check allows (:func:`model_allowed`); consistency steps (a
    projection onto the shots, for noiseless shots only) only when the domain check chose a
    noiseless model; anytime iterates only of models trained with a loss on each (their card's
    ``anytime_loss``)."""
    from recon.bench import anytime_valid

    noiseless_ok = chosen is not None and chosen.endswith("-noiseless")

    def ok(p: Point) -> bool:
        if p.anytime and not (p.model and anytime_valid(p.model)):
            return False
        if p.consistency_steps and not noiseless_ok:
            return False
        return p.model is None or model_allowed(p.model, chosen, n_shots, noiseless)
    return ok


def substitute(pts: Sequence[Point], robust: str, adapted: str) -> list[Point]:
    """``pts`` with the points of model ``robust`` run with ``adapted`` instead (a model adapted
    to this calibration, fine-tuned from it: the robust model's figures are its expectation)."""
    from dataclasses import replace

    return [replace(p, model=adapted, label=p.label.replace(robust, f"{Path(adapted).parent.name} (adapted)"))
            if p.model == robust else p for p in pts]


def probe_factor(table: Sequence[Point], n_shots: int, repeats: int = 3) -> tuple[float, str]:
    """How much slower this machine is than the table's: a short timing probe (a 48×64 dead-leaves
    light field through the table's fastest learned ×1 configuration, or min-norm; the median of
    ``repeats`` after a warm-up) against the table's time for the same configuration (``table``:
    its points for N = ``n_shots``), timed on the wall clock with torch's current thread count.
    Returns (factor, what was probed)."""
    from recon import bench

    learned = [p for p in table if p.model and p.self_ensemble == 1 and not p.consistency_steps and not p.anytime]
    ref = min(learned, key=lambda p: p.seconds_per_lf) if learned else \
        next((p for p in table if p.method == "min-norm"), None)
    if ref is None:
        return 1.0, "no probe (the table has neither a learned x1 point nor min-norm)"
    _, lf = bench.load_scene("dead-leaves:0:48x64")
    shots, psi = bench.simulate_shots(lf, n_shots)
    cfg = bench.Configuration(ref.label, ref.method, ref.model, ref.self_ensemble, ref.consistency_steps,
                              ref.iterations, n_shots=shots.shape[0])
    method = bench.make_configured_method(cfg)
    bench.reconstruct(method, shots, psi)         # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        bench.reconstruct(method, shots, psi)
        times.append(time.perf_counter() - t)
    # the median, not the best: the reconstruction that follows meets the machine's usual load
    here = bench.scale_to_reference(sorted(times)[len(times) // 2], lf.shape)
    return here / max(ref.seconds_per_lf, 1e-9), f"probe: {ref.label} on 48x64 dead leaves"


@dataclass
class Plan:
    """The configuration chosen for a session, and what it is expected to give."""

    point: Point
    expected_s: float
    source: str                                  # where the front came from (and the probe)
    domain_reason: str


def plan(n_shots: int, unknowns: int, quality: str | None, budget: float | None, front_path: str | Path | None,
         chosen: str | None, domain_reason: str, probe: bool = True, method: str | None = None) -> Plan:
    """Choose for N = ``n_shots`` shots and ``unknowns`` = U·V·H·W: by ``quality`` or by ``budget``
    seconds, from ``front_path`` (else :func:`default_front_path` if it exists, else
    :data:`SHIPPED_FRONT` scaled by :func:`probe_factor`), among what the domain check allows
    (``chosen``: its automatic model; a path not shipped is an adapted model, standing in for
    the robust one; ``method``: the only method it allows, as hqs-tv where no learned model is safe)."""
    from recon.domain import model_domain
    from recon.names import shipped_models

    own = Path(front_path) if front_path else default_front_path()
    pts, source, scaled = [], "", False
    if front_path or own.is_file():
        pts, source = points(read_front(own), n_shots), f"the front measured on this machine ({own})"
        if not pts and front_path:
            raise BudgetError(f"{own}: no configurations measured for N = {n_shots}")
    if not pts:       # no saved front, or one without this N
        pts, scaled = points(read_front(SHIPPED_FRONT), n_shots), True
        source = "the shipped front" + (f" ({own} has no N = {n_shots})" if source else "")
    if not pts:
        raise BudgetError(f"no measured configurations for N = {n_shots} shots (the front covers N = 1-3); "
                          f"use --method and --model instead, or lfcam bench --shots {n_shots} --save-front")
    if chosen is not None and chosen not in shipped_models():
        pts = substitute(pts, f"cf-hqs-n{n_shots}", chosen)
    allowed = domain_filter(chosen, n_shots, lambda m: model_domain(m).noiseless)
    fr = front(pts, allowed if method is None else lambda p: p.method == method)
    if not fr:
        raise BudgetError(f"the front has no {method} configuration for N = {n_shots}")
    factor = 1.0
    if scaled and probe:
        factor, what = probe_factor(pts, n_shots)
        source += f", times x{factor:.2f} ({what})"
    p = choose_budget(fr, budget, unknowns, factor) if budget is not None else choose_quality(fr, quality or "standard", factor=factor)
    return Plan(p, expected_seconds(p, unknowns, factor), source, domain_reason)


def build(p: Point, n_shots: int, device: str = "cpu", views: tuple[int, int] = (5, 5)):
    """The method (:mod:`recon.methods` interface) that point ``p`` names."""
    from recon.baselines import HQSTV, HQSTVParams
    from recon.methods import make_method

    if p.method == "hqs-tv":
        return HQSTV(HQSTVParams(iterations=p.iterations) if p.iterations else None, views=views)
    if p.method == "min-norm":
        return make_method("min-norm", n_shots)
    m = make_method(p.method, n_shots, p.model, device, views, p.self_ensemble)
    if p.consistency_steps is not None:
        m.model.config.consistency_steps = p.consistency_steps
    m.model.stop_after = p.iterations
    return m


def verdict(measured_s: float, expected_s: float, ratio: float = MEASURED_RATIO) -> str | None:
    """A warning when the measured time is not within ``ratio``× of the expected one, else None."""
    if expected_s > 0 and 1 / ratio <= measured_s / expected_s <= ratio:
        return None
    return (f"the reconstruction took {measured_s:.3g} s, expected {expected_s:.3g} s (outside {ratio:g}x): "
            f"the front does not describe this machine's load or this size well; lfcam bench measures it")
