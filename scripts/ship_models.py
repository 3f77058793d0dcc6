"""Ship trained runs as the package's models, each with a model card.

    .venv/bin/python scripts/ship_models.py [--val ../shared/data/lightfields/val/Begonia]
    .venv/bin/python scripts/ship_models.py --only draft-n3 --front      # a rung, with its front rows
    .venv/bin/python scripts/ship_models.py --redraw                     # the docs chart, from its table
    .venv/bin/python scripts/ship_models.py --adaptive                   # the adaptive rows of the front
    .venv/bin/python scripts/ship_models.py --only learned-n3-g033       # a learned-optics model and its optics

For each (shipped name, run folder, N, weights file): copies runs/RUN/FILE.{safetensors,json}
(FILE is ``model``, the run's latest weights, or ``best``, those of its highest validation) to
recon/weights/NAME.*, measures the validation PSNR on the whole light field (noiseless,
independent ψ, seed 0, Bayer RGGB — the quality-bar protocol) and writes docs/models/NAME.md.

A model trained with learned optics (:data:`LEARNED`, :func:`ship_learned`) is validated through
its own optics with the exact Eq. 36 noise at its gain g, and ships with its optics files
(recon/weights/NAME-optics/: cfa.csv, mask.png, mask.json, by ``lfcam export-optics``, sized for
the simulated bench); its card gives its CFA tile, its mask distribution and its throughput.

A model of a rung of the ladder (:data:`RUNGS`, docs/training.md) also has its time per 376×541
light field measured (:func:`seconds_per_lightfield`) and written to its card. ``--front`` measures a model's rows of the speed–accuracy front with ``lfcam bench``'s
settings (:func:`front_results`) and merges them into recon/weights/front.csv and its copy
docs/results/bench.csv (:func:`merge_front`), the table ``--quality`` and ``--budget`` choose from,
and draws docs/results/speed_accuracy.png again from it (``--redraw`` does only that).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import statistics
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

from recon.bench import ladder_models
from recon.metrics import psnr
from recon.models import WEIGHTS_DIR, load_model
from recon.train import Validator, read_lineage
from recon.unrolled import ModelConfig

SHIPS = [  # shipped name, run, N it is validated at, weights file of the run ("model": latest, or "best")
    # the robust N = 3 default warm-started at N = 1 with an anytime loss (configs/standard-n1.toml):
    # +1.2 dB over the noiseless-trained first cf-hqs-n1 on independent and pinhole ψ, equal on interpolated
    ("cf-hqs-n1", "standard-n1", 1, "best"),
    # the defaults for N = 2, 3 must hold up on the camera's ψ with noise: re-ship them from the
    # robust run only once benchmarks/robustness.py shows it at least as good as the shipped ones there
    ("cf-hqs-n2", "cf-hqs-n23-robust2-anneal", 2, "model"),
    # (an N = 2 specialist of it, cf-hqs-n2-robust-anneal, lost 0.6 dB on interpolated ψ: not shipped)
    ("cf-hqs-n3", "cf-hqs-n3-robust-anneal", 3, "best"),
    # best on the noiseless independent-ψ protocol, but not for noisy interpolated ψ (docs/training.md)
    # N-specialist forks of the (bf16) noiseless N = 2, 3 mainline, each at its best validation. For
    # N = 1 its prior, trained 4× longer, transfers (+2 dB over cf-hqs-n1, whose own run had stalled
    # at 25.2 dB), but not to interpolated ψ
    # The last leg of each -noiseless model is on real light fields alone (no dead leaves); the N = 1 and
    # N = 3 ones are grown from K = 8 to 12 iterations and then trained on refocused patches
    # (`data.shear_max` 1: +0.5 dB plain on Begonia at N = 1, +0.09 at N = 3)
    ("cf-hqs-n1-noiseless", "cf-hqs-n1-shear-p50", 1, "best"),
    ("cf-hqs-n2-noiseless", "cf-hqs-n2-real", 2, "best"),
    ("cf-hqs-n3-noiseless", "cf-hqs-n3-shear1", 3, "best"),
    ("ss-hqs-n1", "ss-hqs-n1", 1, "model"),
    # the draft rung for N = 3: K = 2, F = 24, 3 layers, a loss on every iterate, distilled from cf-hqs-n3
    ("draft-n3", "draft-n3", 3, "best"),
    # the draft rung for N = 1: the same recipe, distilled from cf-hqs-n1
    ("draft-n1", "draft-n1", 1, "best"),
    # the draft rung for N = 2: draft-n3 warm-started at N = 2, distilled from cf-hqs-n2
    ("draft-n2", "draft-n2", 2, "best"),
]
# the rung of the model ladder each shipped model stands for (recon.bench.ladder_models, docs/training.md):
# its card gets its time per 376×541 light field
RUNGS = {model: rung for n in (1, 2, 3) for rung, model in ladder_models(n).items()}
# models trained with learned optics (docs/learned-optics.md): shipped name, run, N it is validated at,
# the noise gain g of its exact Eq. 36 validation, weights file of the run; shipped with their optics files
LEARNED = [
    ("learned-n3-g033", "learned-n3-g033", 3, 0.33, "best"),
]
# inference settings a model ships with (ModelConfig fields without parameters):
# * self_ensemble 2: the output is averaged with that of the transposed problem (recon.symmetry),
#   at twice the time: +0.15 dB on Begonia at N = 3, +0.1 dB on interpolated ψ with noise.
#   (ss-hqs-n1 gains too little for the time: +0.01 dB on Begonia; cf-hqs-n1 +0.1–0.2 dB on the 128² crop).
# * self_ensemble 8 for the noiseless models: all flips and transposes, with only identity and
#   transpose within recon.symmetry.BORDER_BAND px of the border (where flipped members are worse):
#   +0.04 dB over 2 members on Begonia at N = 3 (benchmarks/border_band.py), +0.1 on bikes_4; 8× the time
# * consistency_steps 5, for noiseless shots only: projections onto the shots and [0, 1]
#   (+0.03 dB on Begonia and on training light fields at N = 2, 3; +0.012 at N = 1,
#   docs/results/border_band.txt)
INFERENCE = {name: {"self_ensemble": 2} for name in ("cf-hqs-n1", "cf-hqs-n2", "cf-hqs-n3")}
INFERENCE.update({f"cf-hqs-n{n}-noiseless": {"self_ensemble": 8, "consistency_steps": 5} for n in (1, 2, 3)})
INFERENCE_KEYS = ("self_ensemble", "consistency_steps")


# what each run trained on / with, as it reads in a lineage
# the refocus legs (`data.shear_max`), first and widened, by their shear bound in px per view step
_REFOCUS = "the same with each real patch refocused by a shear d ~ U(−{0:g}, {0:g}) px per view step (`data.shear_max`)"
_WIDER_REFOCUS = "the same with the shear widened to d ~ U(−{0:g}, {0:g}) px per view step"
RECIPES = {
    "cf-hqs-n23": "cf-hqs-n23 (noiseless, independent ψ, lr 1e-3)",
    "cf-hqs-n23-robust": "cf-hqs-n23-robust's CCM / noise mix",
    "cf-hqs-n23-robust2": ("cf-hqs-n23-robust2's heavier mix (interpolated + noisy on 1/6 of the samples, "
                           "μ projected onto its clamp from step 8470)"),
    "cf-hqs-n23-robust2-anneal": "lr 1e-4",
    "cf-hqs-n23-anneal": "lr 1e-4",
    "cf-hqs-n2-anneal": "N = 2 only at lr 1e-4",
    "cf-hqs-n2-anneal2": "N = 2 only at lr 1e-4",
    "cf-hqs-n3-anneal": "N = 3 only at lr 1e-4",
    "cf-hqs-n2-robust-anneal": "N = 2 only at lr 1e-4",
    "cf-hqs-n3-robust-anneal": "N = 3 only at lr 1e-4",
    "cf-hqs-n23-bf16": "the same in bf16 (`run.precision`)",
    "cf-hqs-n23-f128": "grown to F = 128 and trained in bf16 (N ∈ {2, 3}, lr 1e-3)",
    "cf-hqs-n3-anneal3": "N = 3 only at lr 1e-4 (bf16)",
    "cf-hqs-n2-anneal3": "N = 2 only at lr 1e-4 (bf16)",
    "cf-hqs-n3-f128-anneal": "N = 3 only at lr 1e-4 (bf16)",
    "cf-hqs-n1-from23": "N = 1 only at lr 1e-3, 1e-4 from step 17711 (bf16)",
    "cf-hqs-n1-anneal4": "N = 1 only at lr 1e-4 (bf16)",
    "cf-hqs-n3-f128": "N = 3 only at lr 1e-3, 1e-4 from step 4800 (bf16)",
    "cf-hqs-n3-anneal5": "N = 3 only at lr 1e-4 (bf16, weight averaging 0.999)",
    "cf-hqs-n1-ema": "N = 1 only at lr 1e-4 with weight averaging (`optim.ema` 0.999; bf16)",
    "cf-hqs-n3-ema": "N = 3 only at lr 1e-4 with weight averaging (`optim.ema` 0.999; bf16)",
    "cf-hqs-n1-robust": ("N = 1 only on the same mix at lr 1e-3, 1e-4 from step 14100, with weight averaging "
                         "(`optim.ema` 0.999; bf16)"),
    **{f"cf-hqs-n{n}-real": (f"N = {n} only on the real light fields alone (no dead leaves, `data.synthetic_share` 0) "
                             "at lr 1e-4 with weight averaging (fp32)") for n in (1, 2, 3)},
    "cf-hqs-n23-real": "the same on the real light fields alone (no dead leaves, `data.synthetic_share` 0; fp32)",
    "cf-hqs-n1-real-aw": ("the same with each real patch from a random 5×5 window of the grid less its outer ring "
                          "(`data.angular_windows`)"),
    "cf-hqs-n1-real2": ("N = 1 only at lr 1e-3, 1e-4 from step 24162, on the real light fields alone with weight "
                        "averaging (fp32)"),
    "cf-hqs-n3-real2": "N = 3 only at lr 1e-4, on the real light fields alone with weight averaging (fp32)",
    **{f"cf-hqs-n{n}-k{k}": (f"grown from K = 8 to K = {k} iterations (`lfcam train --init`, `recon.unrolled.copy_grown`: "
                             f"the {k - 8} new priors start as copies of the last with δ = 0) and trained at N = {n}, "
                             "lr 1e-4, with weight averaging 0.995, on the real light fields alone"
                             f"{' with angular windows' if n == 1 else ''} (fp32)")
       for n, k in ((1, 12), (1, 16), (3, 12))},
    "cf-hqs-n1-drop": "the same with pixel dropout 0.05 (`data.pixel_dropout`) and weight averaging 0.995",
    "cf-hqs-n1-shear": _REFOCUS.format(0.5),
    "cf-hqs-n1-shear1": _WIDER_REFOCUS.format(1),
    "cf-hqs-n1-shear15": _WIDER_REFOCUS.format(1.5),
    "cf-hqs-n1-shear1-lr3": "the same at lr 3e-4",
    "cf-hqs-n1-shear-p50": "the same with half the patches left unsheared (`data.shear_prob` 0.5)",
    "cf-hqs-n3-shear1": _REFOCUS.format(1),
    "cf-hqs-n1-zoom": "the same with each real patch rescaled by s ~ log-U(0.75, 1.33) (`data.zoom_range`)",
    "cf-hqs-n3-f128-dc": ("the same with the output projected 5 times onto the shots and [0, 1] in training "
                          "(`model.consistency_steps`)"),
}


def parent_text(parent: str) -> str:
    """How a card names what a run started from (its lineage's ``parent``): a shipped model file by
    its shipped name, another model file by its file name, a run by its recipe (:data:`RECIPES`)."""
    p = Path(parent)
    if p.suffix == ".safetensors":
        return f"the shipped {p.stem}" if p.parent.resolve() == WEIGHTS_DIR.resolve() else p.name
    return RECIPES.get(parent, parent)


def lineage(run: str, runs: Path = Path("runs")) -> str | None:
    """The card's history of a run that did not begin from scratch, from the runs' lineage.json
    (recon.train.record_lineage): ``"cf-hqs-n1 to step 1600 (0.58 h), then <recipe> to step <fork>,
    …, then <run's recipe>; steps and hours count from the start of <the latest warm-started run>"``."""
    legs, counted_from, hours_before, node = [], None, 0.0, run
    while (link := read_lineage(runs / node)) is not None:
        hours = f" ({link['hours']:.2f} h)" if link["restart"] else ""
        legs.append(f"{parent_text(link['parent'])} to step {link['step']}{hours}")
        if link["restart"]:
            counted_from = counted_from or node
            hours_before += link["hours"]
        node = link["parent"]
    if not legs:
        return None
    text = ", then ".join([*reversed(legs), RECIPES.get(run, run)])
    if counted_from:
        text += (f"; steps and hours count from the start of {counted_from}, "
                 f"which followed {hours_before:.2f} h of earlier training")
    return text


def _number(x: float) -> str:
    """1e-3 rather than 0.001, as the configs write learning rates."""
    if not 0 < x < 0.01:
        return f"{x:g}"
    mantissa, exponent = f"{x:e}".split("e")
    return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"


def data_text(card: dict, run: Path) -> str:
    """The card's words for the dead-leaves share: this run's, or, for a run without dead leaves,
    the share of the latest run before it in its lineage that had some (its last legs were on
    real light fields alone)."""
    share = card.get("synthetic_share")
    if share:
        return f" + dead leaves, share {share:g}"
    first_real, node = None, run
    while (link := read_lineage(node)) is not None:
        parent = node.parent / link["parent"]
        parent_cfg = parent / "config.json"
        if not parent_cfg.is_file():
            break
        parent_share = json.loads(parent_cfg.read_text())["data"].get("synthetic_share")
        if parent_share:
            legs = "this run (its last leg)" if first_real is None else f"its last legs (from {first_real} on)"
            return (f", no dead leaves in {legs}; the runs before it from {link['parent']} "
                    f"on added dead leaves, share {parent_share:g}")
        first_real, node = link["parent"], parent
    return ", no dead leaves"


def lightfields_text(card: dict) -> str:
    """The real light fields a model was trained on, as its card records them (``train_lightfields``:
    cards written before that key existed name only the folder)."""
    names = card.get("train_lightfields")
    if not names:
        return "the real light fields of that folder"
    return f"{len(names)} real light fields: {', '.join(names)}"


def views_text(card: dict) -> str:
    """The card's words for the views a run's patches come from (`data.angular_windows`) and how
    they are refocused (`data.shear_max`) or rescaled (`data.zoom_range`)."""
    text = "random 5×5 windows of each grid less its outer ring" if card.get("angular_windows") else "central 5×5 views"
    if card.get("shear_max"):
        share = card.get("shear_prob", 1.0)
        text += (f", {'each patch' if share >= 1 else f'{share:.0%} of the patches'} refocused by a shear of "
                 f"U(−{card['shear_max']:g}, {card['shear_max']:g}) px per view step")
    if card.get("zoom_range"):
        lo, hi = card["zoom_range"]
        text += f", rescaled by log-U({lo:g}, {hi:g})"
    return text


def inference_text(settings: dict) -> str:
    """The card's words for a model's inference settings (INFERENCE)."""
    parts = []
    if settings.get("self_ensemble", 1) > 1:
        k = settings["self_ensemble"]
        parts.append(f"averaged over {k} flips/transposes of the problem (`self_ensemble`, {k}× the time; "
                     "`lfcam reconstruct --self-ensemble` changes it)")
    if settings.get("consistency_steps"):
        parts.append(f"projected {settings['consistency_steps']} times onto the shots and [0, 1] "
                     "(`consistency_steps`, for noiseless shots)")
    return "; then ".join(parts)


# card rows for models with a known limit
_NOISELESS_ONLY = ("| limits | trained noiseless on independent ψ only: {}; use it for simulations and "
                   "low-noise captures, cf-hqs-nN otherwise |\n")
WARNINGS = {
    name: _NOISELESS_ONLY.format(
        "with interpolated-model ψ and sensor noise it collapses (12.2 dB against 28.6 for cf-hqs-n3 on a "
        "128×128 Begonia crop at N = 3, docs/results/robustness.txt)")
    for name in ("cf-hqs-n2-noiseless",)
}
WARNINGS["cf-hqs-n3-noiseless"] = _NOISELESS_ONLY.format(
    "with interpolated-model ψ and sensor noise it collapses (11.9 dB against 28.6 for cf-hqs-n3 on a "
    "128×128 Begonia crop at N = 3, docs/results/robustness.txt)")
WARNINGS["cf-hqs-n1-noiseless"] = _NOISELESS_ONLY.format(
    "with interpolated-model ψ it collapses even without noise (13.6 dB against 28.1 for cf-hqs-n1 on a "
    "128×128 Begonia crop, docs/results/robustness.txt)")


def recipe(run: str, card: dict, runs: Path = Path("runs")) -> dict:
    """The card's ``recipe``: the config, the run it descends from (a model file: its shipped name,
    or its file name; None: from scratch), the steps and the teacher it was distilled from (None:
    not distilled)."""
    link = read_lineage(runs / run)
    teacher = card.get("teacher") or {}
    parent = link["parent"] if link else None
    if parent is not None and Path(parent).suffix == ".safetensors":     # a model file: by its name
        parent = Path(parent).stem if Path(parent).parent.resolve() == WEIGHTS_DIR.resolve() else Path(parent).name
    return {"config": f"configs/{run}.toml", "parent": parent,
            "steps": card.get("steps"), "teacher": teacher.get("model"),
            "distill": teacher.get("distill")}


def seconds_per_lightfield(model, n_shots: int, val: str, repeats: int = 3, threads: int = 1) -> dict:
    """Seconds of one whole reconstruction of a 376×541 light field (the central 376×541 px of
    ``val``'s 5×5 views: Begonia is 434×625) through ``recon.pipeline.run``, the call ``lfcam
    reconstruct`` makes (ψ in the compact form a calibration is read in, the progress hooks of its
    bar; no file read or written, as benchmarks/draft_timing.py), from N = ``n_shots`` noiseless
    shots of independent ψ seed 0: one untimed run, then the medians of ``repeats`` of this
    process's CPU time and of the wall time at ``threads`` torch threads; with the load average
    before and after, and the PSNR on that crop."""
    from lfio.calibration import CompactPsi
    from recon import bench
    from recon.methods import LearnedMethod
    from recon.pipeline import Inputs, run

    _, lf = bench.load_scene(val, bench.REFERENCE_SHAPE)
    shots, psi = bench.simulate_shots(lf, n_shots)
    inputs = Inputs(shots=shots, psi=CompactPsi.from_dense(psi))
    method = LearnedMethod(model.eval(), "timed")
    progress = lambda done, total: None   # noqa: E731  (the hooks lfcam reconstruct's bar adds)
    torch.set_num_threads(threads)
    load_before = os.getloadavg()[0]
    rec = run(method, inputs, "cpu", 0, progress)
    cpu, wall = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        run(method, inputs, "cpu", 0, progress)
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    U, V, H, W, _ = lf.shape
    return {"cpu_s": round(statistics.median(cpu), 3), "wall_s": round(statistics.median(wall), 3),
            "threads": threads, "repeats": repeats, "shape": [U, V, H, W], "n_shots": n_shots,
            "psnr": round(psnr(rec, lf), 3), "load_average": [round(load_before, 1), round(os.getloadavg()[0], 1)],
            "machine": bench.machine(), "measured": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "how": "recon.pipeline.run on the central 376×541 px of the validation light field, noiseless, "
                   f"independent ψ seed 0, median of {repeats} after a warm-up (scripts/ship_models.py)"}


# --- the shipped front (lfcam bench's table) --------------------------------------------------

FRONT_FILES = (Path("recon/weights/front.csv"), Path("docs/results/bench.csv"))   # the table and its docs copy
CHART = Path("docs/results/speed_accuracy.png")   # the docs chart of that table
FRONT_SCENES = ("dead-leaves:1",)          # besides the validation light field, as in docs/benchmarks.md
FRONT_SIZE = (48, 64)


def front_results(name: str | None, n_shots: int, val: str, threads: int = 1, clock: str = "cpu",
                  keep=None):
    """``lfcam bench``'s results for the configurations of shipped model ``name`` at N = ``n_shots``
    (:func:`recon.bench.configurations`: self-ensemble 1, 2, 8 with and without consistency steps,
    its anytime iterates and adaptive points), measured as the shipped front was (docs/benchmarks.md:
    the central 48×64 px of ``val`` and of dead leaves seed 1, noiseless independent ψ seed 0, one
    warm-up, ``threads`` torch threads, ``clock`` time; a model trained with learned optics on the
    shots through its own optics, :class:`recon.bench.SceneShots`). ``keep``: instead of ``name``, a
    predicate on the configurations to measure."""
    from recon import bench

    keep = keep or (lambda cfg: cfg.model == name)

    results = []
    for spec in (val, *FRONT_SCENES):
        scene, lf = bench.load_scene(spec, FRONT_SIZE)
        shots_for = bench.SceneShots(lf, n_shots, seed=0)       # a learned-optics model: through its own optics
        bench.warm_up(*shots_for.base, threads)
        for cfg in bench.configurations(n_shots):
            if keep(cfg):
                results.append(bench.measure(cfg, *shots_for(cfg), lf, threads, scene=scene, clock=clock))
    return results


def merge_front(text: str, new, note: str) -> str:
    """The bench table ``text`` (``# date, machine…`` comment lines, then the csv) with the results
    ``new`` in place of the rows of the same scene, N and label (each new one after the last row
    of its scene and N, where ``lfcam bench`` lists a model's rows after those of the models
    before it), ``on_front`` recomputed (:func:`recon.bench.rows`), and the comment line ``note``
    added after the others; a comment line that begins as ``note`` does up to its first ``(``
    (the same model's earlier rows) is replaced."""
    import io

    from recon import bench

    lines = text.splitlines()
    comments = [ln for ln in lines if ln.startswith("#")]
    old = bench.results_from_rows(csv.DictReader(io.StringIO("\n".join(ln for ln in lines if not ln.startswith("#")))))
    key = lambda r: (r.scene, r.config.n_shots, r.config.label)   # noqa: E731
    replaced = {key(r) for r in new}
    merged = [r for r in old if key(r) not in replaced]
    for r in new:
        group = [i for i, m in enumerate(merged) if (m.scene, m.config.n_shots) == (r.scene, r.config.n_shots)]
        merged.insert(group[-1] + 1 if group else len(merged), r)
    stem = note.split("(")[0]
    comments = [c for c in comments if not c.startswith(stem)] + [note]
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=bench.CSV_COLUMNS)     # csv's \r\n, as recon.bench.write_csv writes
    w.writeheader()
    w.writerows(bench.rows(merged))
    return "\n".join(comments) + "\n" + out.getvalue()


def ship_front(name: str, n_shots: int, val: str, keep=None) -> list:
    """Measure ``name``'s front rows (:func:`front_results`; ``keep``: the configurations a predicate
    picks, ``name`` then only names them in the table's note) and merge them into :data:`FRONT_FILES`."""
    from recon.bench import machine

    results = front_results(name, n_shots, val, keep=keep)
    date = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    note = f"# {name} rows (N = {n_shots}) added {date}, {machine()}, threads=1, clock=cpu, load {os.getloadavg()[0]:.1f}"
    text = merge_front(FRONT_FILES[0].read_text(), results, note)
    for path in FRONT_FILES:
        path.write_text(text)
    redraw_chart()
    return results


def redraw_chart(table: Path = FRONT_FILES[1], chart: Path = CHART) -> dict:
    """Draw :data:`CHART` again from the table (``recon.bench.plot_speed_accuracy``: the points,
    the fronts, the ladder and the anytime curves); returns what it drew."""
    from recon import bench

    return bench.plot_speed_accuracy(bench.results_from_rows(bench.read_csv(table)), chart)


# --- models trained with learned optics (LEARNED) ---------------------------------------------

# the optics files shipped with a learned-optics model are sized for the simulated bench: its sensor
# (lfcam capture --camera sim --size), its views, its stage travel (mask px) and mask seed 0, at the
# bench's mask pitch; lfcam capture --optics NAME --optics-seed 0 renders exactly that mask
OPTICS_SENSOR = (120, 160)
OPTICS_VIEWS = 5
OPTICS_TRAVEL_PX = 16.0
OPTICS_PITCH_UM = 10.0
OPTICS_SEED = 0


def learned_validation(model, val: str, n_shots: int, gain: float, seed: int = 0) -> dict:
    """The validation PSNR (dB) of a learned-optics ``model`` on the whole light field ``val``: N =
    ``n_shots`` shots through its own optics (its CFA tile and a draw of 𝒟 through its CCM model,
    seed ``seed``) with the exact Eq. 36 noise at gain ``gain`` (:class:`recon.train.Validator`, the
    protocol of its run's validation); with the PSNR without the 1-px frame and the seconds taken."""
    optics = model.optics
    validator = Validator(val, n_shots, seed, tuple(model.config.views), "RGGB", ccm=optics.ccm,
                          noise_spec=f"g={gain:g}", optics=optics)
    t = time.time()
    rec = validator.reconstruct(model, "cpu")
    model.eval()
    return {"psnr": psnr(rec, validator.truth), "psnr_frame_excluded": psnr(rec, validator.truth, crop=1),
            "seconds": time.time() - t, "noise": f"g={gain:g}", "ccm": optics.ccm, "seed": seed,
            "n_shots": n_shots}


def optics_statistics(optics, views: tuple[int, int] = (5, 5), samples: int = 1 << 16,
                      entropy_samples: int = 2000) -> dict:
    """What a card says of learned optics (:class:`optics.learned.LearnedOptics`): the CFA ``tile``
    ``[period][period][3]`` and its mean per colour; 𝒟's per-colour mean, standard deviation and
    1st / 50th / 99th percentiles on ``samples`` draws (seed 0) and its Kozachenko–Leonenko entropy
    (nats, ``entropy_samples`` draws, seed 0; U(0, 1)³ has 0); the mean transmittance of CFA × 𝒟 per
    pixel and colour (Bayer × U(0, 1): 1/6) and the mean Σψ per pixel and shot over ``views``
    (:meth:`~optics.learned.LearnedOptics.psi_sum`; Bayer × U(0, 1): U·V/2), and their ratio to the
    fixed optics', the throughput."""
    from optics.learned import kozachenko_leonenko_entropy

    with torch.no_grad():
        tile = optics.cfa.tile.detach().double().clamp(0, 1)
        draws = optics.mask((samples,), torch.Generator().manual_seed(0)).double()
        entropy = kozachenko_leonenko_entropy(draws[:entropy_samples])
        q = torch.quantile(draws, torch.tensor([0.01, 0.5, 0.99], dtype=draws.dtype), dim=0)    # [3, 3]
    device = float((tile.mean(dim=(0, 1)) * draws.mean(0)).mean())
    psi_sum, reference = optics.psi_sum(views), views[0] * views[1] / 2
    r = lambda t: [round(float(v), 4) for v in t]    # noqa: E731
    return {"cfa_tile": [[r(px) for px in row] for row in tile], "cfa_mean": r(tile.mean(dim=(0, 1))),
            "mask_mean": r(draws.mean(0)), "mask_std": r(draws.std(0)), "mask_p01": r(q[0]),
            "mask_p50": r(q[1]), "mask_p99": r(q[2]), "mask_samples": samples,
            "mask_entropy_nats": round(float(entropy), 4), "entropy_samples": entropy_samples,
            "device_transmittance": round(device, 4), "psi_sum": round(psi_sum, 4), "psi_sum_bayer_uniform": reference,
            "throughput_vs_bayer_uniform": round(psi_sum / reference, 4)}


def export_optics(weights: Path, out: Path, n_shots: int) -> dict:
    """The optics files of the model ``weights`` (a file or a shipped name) written to ``out`` by ``lfcam export-optics`` (cfa.csv,
    mask.png, mask.json; replaced as a whole), sized for the simulated bench (:data:`OPTICS_SENSOR`,
    :data:`OPTICS_VIEWS`, ±:data:`OPTICS_TRAVEL_PX` mask px, seed :data:`OPTICS_SEED`); returns mask.json."""
    from lfcam import cmd_export_optics

    p = argparse.ArgumentParser()
    cmd_export_optics.configure(p)
    H, W = OPTICS_SENSOR
    a = p.parse_args([str(weights), "--out", str(out), "--sensor", f"{H}x{W}", "--views", str(OPTICS_VIEWS),
                      "--shots", str(n_shots), "--travel-px", f"{OPTICS_TRAVEL_PX:g}", "--pitch-um",
                      f"{OPTICS_PITCH_UM:g}", "--seed", str(OPTICS_SEED), "--overwrite"])
    if cmd_export_optics.run(a) != 0:
        raise RuntimeError(f"lfcam export-optics {weights} failed")
    side: dict = json.loads((out / "mask.json").read_text())
    return side


def export_command(name: str, n_shots: int) -> str:
    """The ``lfcam export-optics`` command line that :func:`export_optics` runs for shipped ``name``."""
    H, W = OPTICS_SENSOR
    return (f"lfcam export-optics {name} --out {name}-optics --sensor {H}x{W} --views {OPTICS_VIEWS} "
            f"--shots {n_shots} --travel-px {OPTICS_TRAVEL_PX:g} --pitch-um {OPTICS_PITCH_UM:g} --seed {OPTICS_SEED}")


def _triple(v) -> str:
    return " / ".join(f"{x:.3f}" for x in v)


def optics_text(name: str, n_shots: int, stats: dict, side: dict, link: str) -> str:
    """The card's "Optics" section: the shipped files (``link``: their folder relative to the card), the command
    that wrote them, the CFA tile, 𝒟's statistics and the throughput against Bayer × U(0, 1)."""
    tile = stats["cfa_tile"]
    period = len(tile)
    hm, wm = side["shape_px"]
    mm = side["size_mm"]
    rows = "\n".join(f"| {i} | " + " | ".join(_triple(px) for px in row) + " |" for i, row in enumerate(tile))
    H, W = OPTICS_SENSOR
    return f"""## Optics

The files a lab sends to a photolithography shop, shipped in `recon/weights/{name}-optics/`:
[cfa.csv]({link}/cfa.csv) (the {period}×{period} CFA tile: `row,col,R,G,B` transmittances),
[mask.png]({link}/mask.png) (one sample of 𝒟 per mask pixel, 16-bit RGB, transmittance =
value / 65535; {hm}×{wm} px at {side['pitch_um']:g} µm, {mm[0]:.2f} × {mm[1]:.2f} mm) and
[mask.json]({link}/mask.json) (its physical size, seed and geometry). They are sized for the
simulated bench (a {H}×{W} sensor, {OPTICS_VIEWS}×{OPTICS_VIEWS} views, a stage travelling
±{OPTICS_TRAVEL_PX:g} mask px, mask seed {OPTICS_SEED}), whose mask `lfcam capture --camera sim
--optics {name} --optics-seed {OPTICS_SEED}` renders; written by

    {export_command(name, n_shots)}

(another sensor: the same command with its `--sensor`, `--views` and `--pitch-um`).

**CFA tile**, transmittance R / G / B of each filter (the tile repeats over the sensor):

| row \\ col | {' | '.join(str(j) for j in range(period))} |
|---|{'---|' * period}
{rows}

**Transmittances** (𝒟 on {stats['mask_samples']:,} samples, seed 0; U(0, 1): mean 0.5, standard
deviation 0.289, percentiles 0.01 / 0.5 / 0.99):

| | R | G | B |
|---|---|---|---|
| CFA, mean over the tile (Bayer: 0.25 / 0.5 / 0.25) | {' | '.join(f'{v:.3f}' for v in stats['cfa_mean'])} |
| 𝒟 mean | {' | '.join(f'{v:.3f}' for v in stats['mask_mean'])} |
| 𝒟 standard deviation | {' | '.join(f'{v:.3f}' for v in stats['mask_std'])} |
| 𝒟 1 % / 50 % / 99 % | {' | '.join(f"{a:.3f} / {b:.3f} / {c:.3f}" for a, b, c in zip(stats['mask_p01'], stats['mask_p50'], stats['mask_p99']))} |

𝒟's entropy (Kozachenko–Leonenko, {stats['entropy_samples']:,} samples): {stats['mask_entropy_nats']:.3f} nats
(U(0, 1)³: 0, estimated ≈ 0.15 by the bias near the cube's faces).

**Throughput:** CFA × 𝒟 passes {stats['device_transmittance']:.3f} of the light per pixel and colour
(Bayer × U(0, 1): 1/6 = 0.167): **{stats['throughput_vs_bayer_uniform']:.2f}×** the fixed optics'. Its mean Σψ per
pixel and shot over 5×5 views is {stats['psi_sum']:.2f} (Bayer × U(0, 1): {stats['psi_sum_bayer_uniform']:g};
`LearnedOptics.psi_sum`), the scale `lfcam reconstruct` feeds this model at (`recon.pipeline.model_scale`).
"""


def ship_learned(name: str, run: str, n_shots: int, gain: float, file: str, val: str,
                 runs: Path = Path("runs"), weights_dir: Path = WEIGHTS_DIR, cards: Path = Path("docs/models"),
                 from_shipped: bool = False) -> dict | None:
    """Ship one learned-optics model of :data:`LEARNED`: copy ``runs/RUN/FILE.safetensors`` (with
    its card) to ``weights_dir/NAME.*`` (``from_shipped``: keep those and measure them again),
    measure its validation PSNR (:func:`learned_validation`: exact Eq. 36 at ``gain``, its own
    optics), export its optics to ``weights_dir/NAME-optics/`` (:func:`export_optics`) and write
    ``cards/NAME.md`` (the card, :func:`optics_text`). Returns the card (None: no weights to ship)."""
    src = runs / run
    weights = weights_dir / f"{name}.safetensors" if from_shipped else src / f"{file}.safetensors"
    if not weights.is_file():
        print(f"{name}: no {weights}, skipped")
        return None
    model = load_model(weights)
    if getattr(model, "optics", None) is None:
        raise ValueError(f"{weights}: not a model trained with learned optics")
    meta = json.loads(weights.with_suffix(".json").read_text())
    card = meta["card"]
    v = learned_validation(model, val, n_shots, gain)
    stats = optics_statistics(model.optics, tuple(model.config.views))
    weights_dir.mkdir(parents=True, exist_ok=True)
    shipped = weights_dir / f"{name}.safetensors"
    if not from_shipped:
        shutil.copy(weights, shipped)
    folder = weights_dir / f"{name}-optics"
    link = Path(os.path.relpath(folder.resolve(), cards.resolve()))     # the optics folder, seen from the card
    meta["card"] = dict(card, shipped_as=name, validated_n_shots=n_shots, val_psnr_begonia=round(v["psnr"], 3),
                        val_psnr_begonia_frame_excluded=round(v["psnr_frame_excluded"], 3),
                        val_protocol={"noise": v["noise"], "exact": True, "ccm": v["ccm"], "seed": v["seed"],
                                      "optics": "own"},
                        recipe=recipe(run, card, runs), optics_statistics=stats)
    (weights_dir / f"{name}.json").write_text(json.dumps(meta, indent=2))
    # the package's model by its shipped name (what mask.json records), another folder's by its path
    side = export_optics(Path(name) if weights_dir.resolve() == WEIGHTS_DIR.resolve() else shipped, folder, n_shots)
    meta["card"]["optics_files"] = {"folder": f"{name}-optics", "files": ["cfa.csv", "mask.png", "mask.json"],
                                    "command": export_command(name, n_shots)}
    (weights_dir / f"{name}.json").write_text(json.dumps(meta, indent=2))

    cfg = model.config
    optics_params = sum(p.numel() for p in model.optics.parameters())
    params = sum(p.numel() for p in model.parameters()) - optics_params
    run_cfg = json.loads((src / "config.json").read_text()) if (src / "config.json").is_file() else {}
    optim, data = run_cfg.get("optim", {}), run_cfg.get("data", {})
    lr = (f", lr {_number(optim['lr'])}" + "".join(f", × {optim['decay']:g} from step {k}" for k in optim["decay_at"])
          if optim else "")
    history = lineage(run, runs)
    log = src / "log.csv"
    vals = [r for r in csv.DictReader(log.open()) if r["val_psnr"] and int(r["step"]) <= card.get("steps", 1e12)] \
        if log.is_file() else []
    curve = "\n".join(f"| {r['step']} | {float(r['hours']):.2f} | {float(r['val_psnr']):.2f} |" for r in vals)
    gamma = data.get("gamma_range")
    noise_text = f"{card.get('noise')} (Eq. 37 in training" + (f", γ ~ U({gamma[0]:g}, {gamma[1]:g})" if gamma else "") + ")"
    entropy = f"; loss L1 − {card['entropy_weight']:g}·Ĥ(𝒟)" if card.get("entropy_weight") is not None else ""
    optics_json = card["optics"]
    (cards / f"{name}.md").parent.mkdir(parents=True, exist_ok=True)
    (cards / f"{name}.md").write_text(f"""# Model card: {name}

| | |
|---|---|
| method | {cfg.method.upper()} ({cfg.data_step} data step), K = {cfg.iterations} iterations, prior `{cfg.prior}` F = {cfg.features}, {cfg.layers} layers |
| parameters | {params:,} in the network, {optics_params:,} in the optics (a {optics_json['period']}×{optics_json['period']} CFA tile and 𝒟's MLP) |
| inference cost | {model.gflop_per_lightfield():.0f} GFLOP per 376×541 light field (convolutions) |
| trained for | N = {card.get('n_shots')} shot(s), **learned optics**: a CFA tile and a mask distribution 𝒟 trained with the network, seen through `{optics_json['ccm']}` ψ; noise {noise_text} |
| data | {', '.join(card.get('train', []))} ({lightfields_text(card)}, {views_text(card)}){data_text(card, src)} |
| steps | {card.get('steps')}{f" (batch {data['batch']}, {data['patch']}×{data['patch']} patches)" if data else ''}{'; ' + history if history else '; from scratch'} |
| wall time | {card.get('hours', 0):.2f} h of training |
| hardware | one CPU thread ({platform.processor() or platform.machine()}), sharing a 2-core machine |
| recipe | configs/{run}.toml (L1, Adam{lr}{entropy}) |
| **validation PSNR** | **{v['psnr']:.2f} dB** on {Path(val).name} (whole 5×5 light field, no crop, N = {n_shots}): shots through its own optics (its CFA tile and a draw of 𝒟 through `{v['ccm']}` ψ, seed 0) with the **exact Eq. 36 noise at g = {gain:g}** |
| without {Path(val).name}'s 1-px frame | {v['psnr_frame_excluded']:.2f} dB |
| optics files | [cfa.csv]({link}/cfa.csv), [mask.png]({link}/mask.png), [mask.json]({link}/mask.json) (below) |
| throughput | **{stats['throughput_vs_bayer_uniform']:.2f}×** Bayer × U(0, 1) (CFA × 𝒟 passes {stats['device_transmittance']:.3f} per pixel and colour, against 1/6) |

Measured by `scripts/ship_models.py --only {name}` ({v['seconds']:.0f} s). `lfcam simulate --optics {name}`,
`lfcam bench --optics {name}`, `lfcam capture --camera sim --optics {name}` and `lfcam demo --optics {name}`
take its optics; `benchmarks/optics_table.py --learned {name}` puts it in the table of fixed against
learned optics (docs/learned-optics.md).

{optics_text(name, n_shots, stats, side, str(link))}
Validation during training (its run's protocol: exact Eq. 36 at `run.val_noise`, ψ drawn from the optics of that step):

| step | hours | val PSNR (dB) |
|---|---|---|
{curve}
""")
    print(f"{name}: {v['psnr']:.2f} dB at N = {n_shots}, g = {gain:g} (exact Eq. 36, own optics; {card.get('steps')} steps) "
          f"-> {shipped}, optics files in {folder}; throughput {stats['throughput_vs_bayer_uniform']:.2f}x Bayer x U(0, 1)")
    return meta["card"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--val", default="../shared/data/lightfields/val/Begonia")
    ap.add_argument("--only", nargs="*", help="shipped names to (re)ship")
    ap.add_argument("--from-shipped", action="store_true",
                    help="keep the shipped weights (recon/weights/NAME.*) and re-measure them with the current "
                         "inference settings, instead of copying them from the run (whose files may have moved on)")
    ap.add_argument("--front", action="store_true",
                    help="also measure each model's rows of the shipped speed-accuracy front (lfcam bench's settings) "
                         f"and merge them into {' and '.join(map(str, FRONT_FILES))}")
    ap.add_argument("--adaptive", action="store_true",
                    help="only measure the adaptive rows (recon.bench.ADAPTIVE_THRESHOLDS) of every shipped model "
                         f"for N = 1, 2, 3, merge them into {' and '.join(map(str, FRONT_FILES))} and redraw {CHART}")
    ap.add_argument("--redraw", action="store_true",
                    help=f"only draw {CHART} again from {FRONT_FILES[1]} (--front does it after merging)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    if a.redraw:
        redraw_chart()
        print(f"wrote {CHART}")
        return
    if a.adaptive:
        for n in (1, 2, 3):
            for r in ship_front(f"adaptive-n{n}", n, a.val, keep=lambda cfg: cfg.adaptive):
                print(f"front: {r.scene}, N = {n}, {r.config.label}: {r.psnr:.3f} dB, {r.seconds_per_lf:.3f} s per light field")
        return
    WEIGHTS_DIR.mkdir(exist_ok=True)
    Path("docs/models").mkdir(parents=True, exist_ok=True)
    for name, run, n, file in SHIPS:
        if a.only and name not in a.only:
            continue
        src = Path("runs") / run
        weights = WEIGHTS_DIR / f"{name}.safetensors" if a.from_shipped else src / f"{file}.safetensors"
        if not weights.is_file():
            print(f"{name}: no {weights}, skipped")
            continue
        model = load_model(weights)
        meta = json.loads(weights.with_suffix(".json").read_text())
        card = meta["card"]
        validator = Validator(a.val, n, 0, tuple(model.config.views), card.get("cfa", "RGGB"))
        for key in INFERENCE_KEYS:     # measured first without them: a shipped file may hold them already
            setattr(model.config, key, getattr(ModelConfig(), key))
            meta["config"][key] = getattr(ModelConfig(), key)
        settings = INFERENCE.get(name, {})
        if settings:
            val_plain = psnr(validator.reconstruct(model, "cpu"), validator.truth)
            for key, value in settings.items():
                setattr(model.config, key, value)
                meta["config"][key] = value
        t = time.time()
        rec = validator.reconstruct(model, "cpu")
        val_s = time.time() - t
        val, val_inner = psnr(rec, validator.truth), psnr(rec, validator.truth, crop=1)
        if not a.from_shipped:
            shutil.copy(weights, WEIGHTS_DIR / f"{name}.safetensors")
        meta["card"] = dict(card, shipped_as=name, validated_n_shots=n, val_psnr_begonia=round(val, 3),
                            val_psnr_begonia_frame_excluded=round(val_inner, 3), recipe=recipe(run, card))
        timing = None
        if name in RUNGS:
            timing = seconds_per_lightfield(model, n, a.val)
            meta["card"].update(rung=RUNGS[name], seconds_per_lf=timing)
        (WEIGHTS_DIR / f"{name}.json").write_text(json.dumps(meta, indent=2))
        cfg = model.config
        params = sum(p.numel() for p in model.parameters())
        gflop = model.gflop_per_lightfield()
        vals = [r for r in csv.DictReader((src / "log.csv").open())   # the curve up to the shipped step
                if r["val_psnr"] and int(r["step"]) <= card.get("steps", 1e12)]
        run_cfg = json.loads((src / "config.json").read_text())
        optim, data = run_cfg["optim"], run_cfg["data"]
        bf16_note = ("; this run's training forward passes in bf16 on the CPU's AMX (`run.precision`)"
                     if run_cfg["run"].get("precision", "fp32") == "bf16" else "")
        lr = f"lr {_number(optim['lr'])}" + "".join(f", × {optim['decay']:g} from step {k}" for k in optim["decay_at"])
        if optim.get("ema"):
            lr += f", weights averaged with `optim.ema` = {optim['ema']:g}"
        inference_row = (f"| inference | {inference_text(settings)}: {val_plain:.2f} dB on Begonia without |\n"
                         if settings else "")
        ladder_rows = ""
        if timing:
            ladder_rows = (f"| rung | **{RUNGS[name]}** of the model ladder (docs/training.md) |\n"
                           f"| **time per light field** | **{timing['cpu_s']:.2f} s CPU** at one thread, {timing['wall_s']:.2f} s "
                           f"wall ({timing['shape'][2]}×{timing['shape'][3]}, 5×5 views, N = {n}; {timing['how']}; "
                           f"load average {timing['load_average'][0]:g}–{timing['load_average'][1]:g} on "
                           f"{timing['machine']}, {timing['measured']}) |\n")
        if card.get("teacher"):
            t = card["teacher"]
            ladder_rows += (f"| teacher | distilled from {t['model']} (its {t.get('self_ensemble', 1)}-member "
                            f"self-ensemble): loss (1 − d)·L1(out, truth) + d·L1(out, teacher's), d = {t['distill']:g} "
                            "(`optim.teacher`, `optim.distill`) |\n")
        if card.get("anytime_loss"):
            w = card["anytime_loss"].get("weights", "equal") if isinstance(card["anytime_loss"], dict) else "equal"
            weighting = "equally weighted" if w == "equal" else "weighted " + ", ".join(f"{x:g}" for x in w)
            ladder_rows += (f"| anytime loss | the loss on every iterate, {weighting} (`optim.anytime`): each "
                            "V_k, k < K, is an output to use (`lfcam bench`'s anytime points) |\n")
        curve = "\n".join(f"| {r['step']} | {float(r['hours']):.2f} | {float(r['val_psnr']):.2f} |" for r in vals)
        (Path("docs/models") / f"{name}.md").write_text(f"""# Model card: {name}

| | |
|---|---|
| method | {cfg.method.upper()} ({cfg.data_step} data step), K = {cfg.iterations} iterations, prior `{cfg.prior}` F = {cfg.features}, {cfg.layers} layers |
| parameters | {params:,} |
| inference cost | {gflop:.0f} GFLOP per 376×541 light field (convolutions) |
| trained for | N = {card.get('n_shots')} shot(s), `{card.get('ccm')}` ψ, CFA {card.get('cfa')}, noise {card.get('noise')} |
| data | {', '.join(card.get('train', []))} ({lightfields_text(card)}, {views_text(card)}){data_text(card, src)} |
| steps | {card.get('steps')} (batch {data['batch']}, {data['patch']}×{data['patch']} patches){'; ' + lineage(run) if lineage(run) else '; from scratch'} |
| wall time | {card.get('hours'):.2f} h of training |
| hardware | one CPU thread ({platform.processor() or platform.machine()}), sharing a 2-core machine{bf16_note} |
| recipe | configs/{run}.toml (L1, Adam β = (0.9, 0.98), ε = 1e-5, gradient values clipped to ±1, {lr}) |
{WARNINGS.get(name, '')}{inference_row}{ladder_rows}| **validation PSNR** | **{val:.2f} dB** on Begonia (whole 5×5 light field, no crop, noiseless, independent ψ seed 0, N = {n}) |
| without Begonia's 1-px frame | {val_inner:.2f} dB (a decoding artefact: first and last columns dark or dark on every other row; see docs/training.md) |

Measured by `scripts/ship_models.py` ({val_s:.0f} s); rerun with `lfcam train configs/{run}.toml --resume`
to train further. Validation during training (N = {card.get('n_shots')}{' drawn per batch; logged at the run''s val_shots' if len(card.get('n_shots') or []) > 1 else ''}):

| step | hours | val PSNR (dB) |
|---|---|---|
{curve}
""")
        print(f"{name}: {val:.2f} dB at N = {n} ({card.get('steps')} steps, {card.get('hours'):.2f} h) -> recon/weights/{name}.safetensors")
        if timing:
            print(f"{name}: {timing['cpu_s']:.3f} s CPU, {timing['wall_s']:.3f} s wall per {timing['shape'][2]}x"
                  f"{timing['shape'][3]} light field (1 thread, load {timing['load_average']})")
        if a.front:
            for r in ship_front(name, n, a.val):
                print(f"front: {r.scene}, N = {n}, {r.config.label}: {r.psnr:.3f} dB, {r.seconds_per_lf:.3f} s per light field")
    for name, run, n, gain, file in LEARNED:
        if a.only and name not in a.only:
            continue
        card = ship_learned(name, run, n, gain, file, a.val, from_shipped=a.from_shipped)
        if card is not None and a.front:      # its points on the chart: through its own optics, off the front
            for r in ship_front(name, n, a.val):
                print(f"front: {r.scene}, N = {n}, {r.config.label} (learned optics): {r.psnr:.3f} dB, "
                      f"{r.seconds_per_lf:.3f} s per light field")


if __name__ == "__main__":
    main()
