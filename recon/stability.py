"""Stability sweeps: where each reconstruction method fails.

Each sweep moves one condition away from what the methods were built for (:data:`SWEEPS`,
perturbations from :mod:`recon.perturb`) while everything else stays at the base: the
``independent`` ψ the networks were trained on, noiseless shots, the scene as captured. At every
level each method reconstructs the same perturbed measurement; the output is scored against the
truth (PSNR, EPI-SSIM, :mod:`recon.metrics`) and checked: finite and inside [0, 1] (clipping is
the method's own job; an output that is not is a failure, recorded, never repaired here).

Failure points: walking from the base level outward (both ways for the signed disparity), each
level where a method falls below hqs-tv's PSNR at that level, or below :data:`FAIL_DB` (an
invalid output counts as below both), having been above at the level before it (or at the base
itself). Usually that is once per walk; the noise sweep can fall twice, since g = 4 is
overexposed (clipped) before g = 1 and g = 0.1 get noisy. ``stability.csv`` flags the points
(``falls_below_*``) and the charts mark them.

Methods: min-norm, hqs-tv at one iteration count, and each shipped ss-hqs / cf-hqs model that
serves N at its own settings (:func:`stability_configurations`, from :mod:`recon.bench`).

A model trained with learned optics (``Configuration.learned_optics``) is another camera: its
measurements are taken through its own optics (:func:`shots_config`: its CFA tile and mask
distribution, at its own CCM model where the others have ``independent`` ψ), each perturbation
applied to them alike; it is compared with hqs-tv on the fixed optics' shots at the same level.
Its rows say ``optics = learned`` and its curves are drawn with a star.
"""
from __future__ import annotations

import csv
import io
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
import torch

from recon import bench
from recon.perturb import MAX_DISPARITY, Scene, ShotsConfig, Trial, make_scene, perturb, scene_margin

FAIL_DB = 25.0

# sweep name -> levels, in chart order; BASE names the unperturbed level the walks start from (_paths)
SWEEPS: dict[str, list] = {
    "noise": ["none", "g=4", "g=1", "g=0.33", "g=0.1"],
    "disparity": [-4, -3, -2, -1, 0, 1, 2, 3, 4],
    "psi_model": ["independent", "pinhole", "interpolated"],
    "psi_error": [0.0, 0.01, 0.03, 0.10],
    "misregistration": [0.0, 0.5, 1.0, 2.0],
    "dead_pixels": [0.0, 0.01, 0.05],
    "saturated_pixels": [0.0, 0.01, 0.05],
}
QUICK_SWEEPS: dict[str, list] = {
    "noise": ["none", "g=0.1"],
    "disparity": [-2, 0, 2],
    "psi_model": ["independent", "interpolated"],
    "psi_error": [0.0, 0.10],
    "misregistration": [0.0, 1.0],
    "dead_pixels": [0.0, 0.05],
    "saturated_pixels": [0.0, 0.05],
}
BASE = {"noise": "none", "disparity": 0, "psi_model": "independent", "psi_error": 0.0,
        "misregistration": 0.0, "dead_pixels": 0.0, "saturated_pixels": 0.0}
TITLES = {
    "noise": "sensor noise, Eq. 36 at gain g (lower g: fewer electrons, more noise)",
    "disparity": "scene sheared by d px per view",
    "psi_model": "CCM model of ψ (reconstructor told the true ψ)",
    "psi_error": "ψ told with error: ψ·(1 + ε), ε ~ N(0, σ²)",
    "misregistration": "pinhole mask misregistered by δ px (both axes)",
    "dead_pixels": "share of dead pixels (read 0, not flagged)",
    "saturated_pixels": "share of saturated pixels (read full well, not flagged)",
}
UNITS = {"psi_error": lambda v: f"{100 * v:g} %", "dead_pixels": lambda v: f"{100 * v:g} %",
         "saturated_pixels": lambda v: f"{100 * v:g} %", "misregistration": lambda v: f"{v:g} px",
         "disparity": lambda v: f"{v:+g}" if v else "0"}
DEFAULT_SIZE = (48, 64)
QUICK_SIZE = (32, 48)

CSV_COLUMNS = ("scene", "n_shots", "sweep", "level", "label", "method", "model", "psnr", "epi_ssim",
               "seconds", "finite", "in_range", "valid", "below_hqs_tv", "below_fail_db",
               "falls_below_hqs_tv", "falls_below_fail_db", "height", "width", "threads", "optics")


def level_text(sweep: str, level) -> str:
    """A level as the csv and the charts show it (``0.03`` of psi_error → ``3 %``); text stays as is."""
    return level if isinstance(level, str) else UNITS.get(sweep, str)(level)


def stability_configurations(n_shots: int, quick: bool = False) -> list[bench.Configuration]:
    """A representative subset of :func:`recon.bench.configurations`: min-norm, hqs-tv at its
    tuned iteration count (the quick count with ``quick``), and each shipped learned model that
    serves N at its own self-ensemble and consistency steps, all K iterations."""
    tv_it = bench.HQS_TV_ITERATIONS_QUICK[0] if quick else bench.HQS_TV_ITERATIONS[-1]
    out = []
    for c in bench.configurations(n_shots, quick=quick):
        if c.method == "min-norm" or c.method == "hqs-tv" and c.iterations == tv_it:
            out.append(c)
        elif c.learned and not c.anytime and not c.adaptive:
            own = bench._model_json(c.model)["config"]
            if (c.self_ensemble, c.consistency_steps) == (int(own.get("self_ensemble", 1)),
                                                          int(own.get("consistency_steps", 0))):
                out.append(c)
    return out


@dataclass
class Point:
    """One method at one level of one sweep."""

    scene: str
    n_shots: int
    sweep: str
    level: object
    config: bench.Configuration
    psnr: float
    epi_ssim: float
    seconds: float
    finite: bool
    in_range: bool
    shape: tuple[int, int]
    threads: int
    below_hqs_tv: bool = False
    falls_below_hqs_tv: bool = False
    falls_below_fail_db: bool = False

    @property
    def valid(self) -> bool:
        return self.finite and self.in_range

    @property
    def below_fail_db(self) -> bool:
        return not self.valid or not self.psnr >= FAIL_DB

    def row(self) -> dict:
        c = self.config
        r = lambda v, k: "nan" if not math.isfinite(v) else round(v, k)   # noqa: E731
        return {"scene": self.scene, "n_shots": self.n_shots, "sweep": self.sweep,
                "level": level_text(self.sweep, self.level), "label": c.label, "method": c.method,
                "model": c.model or "", "psnr": r(self.psnr, 3), "epi_ssim": r(self.epi_ssim, 4),
                "seconds": round(self.seconds, 3), "finite": int(self.finite), "in_range": int(self.in_range),
                "valid": int(self.valid), "below_hqs_tv": int(self.below_hqs_tv),
                "below_fail_db": int(self.below_fail_db), "falls_below_hqs_tv": int(self.falls_below_hqs_tv),
                "falls_below_fail_db": int(self.falls_below_fail_db), "height": self.shape[0],
                "width": self.shape[1], "threads": self.threads, "optics": c.optics}


def score(cfg: bench.Configuration, method, trial, threads: int, scene: str, n_shots: int, sweep: str,
          level) -> Point:
    """Reconstruct one perturbed measurement (as ``lfcam reconstruct`` does, recon.bench.reconstruct),
    check the output and score it. An invalid output gets PSNR and EPI-SSIM NaN."""
    from recon import metrics

    torch.set_num_threads(threads)
    t = time.perf_counter()
    rec = bench.reconstruct(method, trial.shots.numpy(), trial.psi.numpy())
    seconds = time.perf_counter() - t
    finite = bool(np.isfinite(rec).all())
    in_range = finite and float(rec.min()) >= 0.0 and float(rec.max()) <= 1.0
    if finite and in_range:
        p, e = metrics.psnr(rec, trial.truth), metrics.epi_ssim(rec, trial.truth)
    else:
        p = e = float("nan")
    return Point(scene, n_shots, sweep, level, cfg, p, e, seconds, finite, in_range,
                 tuple(trial.truth.shape[2:4]), threads)


def _paths(levels: Sequence, base) -> list[list[int]]:
    """Level indices walked outward from the base (two walks when the base is inside the list)."""
    b = list(levels).index(base) if base in levels else 0
    paths = [list(range(b, len(levels)))]
    if b > 0:
        paths.append(list(range(b, -1, -1)))
    return paths


def mark_failures(points: Sequence[Point]) -> None:
    """Set ``below_hqs_tv`` and the ``falls_below_*`` flags on every point, per (scene, N, sweep, method)."""
    groups: dict[tuple, list[Point]] = {}
    for p in points:
        groups.setdefault((p.scene, p.n_shots, p.sweep), []).append(p)
    for (_scene, _N, sweep), g in groups.items():
        levels = list(dict.fromkeys(p.level for p in g))
        tv = {p.level: p for p in g if p.config.method == "hqs-tv"}
        by_label: dict[str, dict] = {}
        for p in g:
            by_label.setdefault(p.config.label, {})[p.level] = p
            ref = tv.get(p.level)
            p.below_hqs_tv = (p.config.method != "hqs-tv" and ref is not None
                              and (not p.valid or ref.valid and p.psnr < ref.psnr))
        for curve in by_label.values():
            for path in _paths(levels, BASE.get(sweep, levels[0])):
                walk = [curve[levels[i]] for i in path if levels[i] in curve]
                for prev, p in zip([None, *walk[:-1]], walk):
                    if p.below_hqs_tv and (prev is None or not prev.below_hqs_tv):
                        p.falls_below_hqs_tv = True
                    if p.below_fail_db and (prev is None or not prev.below_fail_db):
                        p.falls_below_fail_db = True


def shots_config(cfg: bench.Configuration, n_shots: int, seed: int = 0) -> ShotsConfig:
    """How the unperturbed shots are taken for ``cfg``: Bayer RGGB × U(0, 1) through independent ψ,
    or for a model trained with learned optics its own optics (its CFA tile and mask distribution,
    :func:`recon.models.load_optics`) through its own CCM model."""
    if not cfg.learned_optics or cfg.model is None:
        return ShotsConfig(n_shots=n_shots, seed=seed)
    from recon.models import load_optics

    optics = load_optics(cfg.model)
    return ShotsConfig(n_shots=n_shots, ccm=optics.ccm, seed=seed, optics=optics)


def sweep_points(scene: Scene, n_shots: int, methods: Sequence[tuple[bench.Configuration, Callable]],
                 sweeps: dict[str, list], threads: int = 1, seed: int = 0,
                 progress: Callable[[str], None] | None = None) -> list[Point]:
    """Every method at every level of every sweep on one scene, for N shots (failures not yet marked);
    the methods of one optics (:func:`shots_config`) reconstruct the same perturbed measurement."""
    def optics_key(cfg: bench.Configuration) -> str | None:
        return cfg.model if cfg.learned_optics else None

    shots: dict[str | None, ShotsConfig] = {}
    for cfg, _ in methods:
        if optics_key(cfg) not in shots:
            shots[optics_key(cfg)] = shots_config(cfg, n_shots, seed)
    out = []
    for sweep, levels in sweeps.items():
        for level in levels:
            trials: dict[str | None, Trial] = {}
            for cfg, method in methods:
                key = optics_key(cfg)
                if key not in trials:
                    trials[key] = perturb(sweep, scene, level, shots[key])
                out.append(score(cfg, method, trials[key], threads, scene.name, n_shots, sweep, level))
                if progress:
                    progress(f"{scene.name} N={n_shots} {sweep} {level_text(sweep, level)} {cfg.label}")
    return out


def _as_scene(item, size: tuple[int, int] | None) -> Scene:
    """A (name, light field) pair → its central crop of ``size`` (shrunk to what the light field
    holds with the margin a shear of :data:`MAX_DISPARITY` needs)."""
    name, lf = item
    m = scene_margin(lf.shape[:2], MAX_DISPARITY)
    H, W = lf.shape[2] - 2 * m, lf.shape[3] - 2 * m
    h, w = size if size is not None else (H, W)
    return make_scene(lf, (min(h, H), min(w, W)), name, m)


def load_scenes(specs: Iterable[str], size: tuple[int, int] | None = None, quick: bool = False
                ) -> list[tuple[str, np.ndarray]]:
    """``(name, lf)`` for each scene spec (as ``lfcam bench`` reads them, recon.bench.load_scene),
    each the central crop of ``size`` (default :data:`DEFAULT_SIZE` / :data:`QUICK_SIZE`) plus
    the context a shear needs."""
    h, w = size or (QUICK_SIZE if quick else DEFAULT_SIZE)
    m = scene_margin((5, 5), MAX_DISPARITY)
    return [bench.load_scene(s, (h + 2 * m, w + 2 * m)) for s in specs]


def run_stability(lightfields: Iterable[tuple[str, np.ndarray]], n_shots_list: Sequence[int], out_dir: str | Path,
                  configurations: Sequence[bench.Configuration] | None = None, quick: bool = False,
                  threads: int = 1, size: tuple[int, int] | None = None, sweeps: dict[str, list] | None = None,
                  seed: int = 0, progress: bool = True) -> list[dict]:
    """Run the sweeps on each ``(name, lf [U, V, H, W, 3])`` for each N; write ``stability.csv``
    and ``stability_SWEEP_nN.png`` (one panel per light field) to ``out_dir``; return the csv rows.

    ``configurations``: the methods (default :func:`stability_configurations`; those whose N is
    not in ``n_shots_list`` are skipped). ``size``: the central crop reconstructed (default
    :data:`DEFAULT_SIZE`, :data:`QUICK_SIZE` with ``quick``). ``sweeps``: default :data:`SWEEPS`
    (:data:`QUICK_SWEEPS` with ``quick``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    size = size or (QUICK_SIZE if quick else DEFAULT_SIZE)
    sweeps = sweeps or (QUICK_SWEEPS if quick else SWEEPS)
    scenes = [_as_scene(item, size) for item in lightfields]
    torch.set_num_threads(threads)
    plan = []
    for N in n_shots_list:
        cfgs = [c for c in configurations if c.n_shots == N] if configurations is not None \
            else stability_configurations(N, quick)
        plan.append((N, [(c, bench.make_configured_method(c)) for c in cfgs]))
    total = sum(len(m) for _, m in plan) * len(scenes) * sum(len(v) for v in sweeps.values())
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, desc="stability", unit="recon", dynamic_ncols=True)
    points: list[Point] = []
    try:
        for scene in scenes:
            for N, methods in plan:
                step = (lambda desc: (bar.set_postfix_str(desc[-40:], refresh=False), bar.update())) if bar else None
                points += sweep_points(scene, N, methods, sweeps, threads, seed, step)
    finally:
        if bar:
            bar.close()
    mark_failures(points)
    rows = [p.row() for p in points]
    write_csv(rows, out_dir / "stability.csv", threads)
    plot_all(points, out_dir)
    return rows


def write_csv(rows: Sequence[dict], path: Path, threads: int) -> None:
    """A ``# date, machine, threads`` line (recon.bench.header), then :data:`CSV_COLUMNS`."""
    from lfio.atomic import atomic_path

    with atomic_path(Path(path), suffix=".csv") as tmp:
        with open(tmp, "w", newline="") as f:
            f.write(f"# {bench.header(threads)}\n")
            w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
            w.writeheader()
            w.writerows(rows)


def read_csv(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def points_from_rows(rows: Iterable[dict]) -> list[Point]:
    """Points back from :func:`read_csv` (levels as their text, failure flags as recorded), to
    re-plot a saved table."""
    out = []
    for r in rows:
        cfg = bench.Configuration(r["label"], r["method"], r.get("model") or None, n_shots=int(r["n_shots"]),
                                  optics=r.get("optics") or "fixed")
        out.append(Point(r["scene"], int(r["n_shots"]), r["sweep"], r["level"], cfg, float(r["psnr"]),
                         float(r["epi_ssim"]), float(r["seconds"]), bool(int(r["finite"])),
                         bool(int(r["in_range"])), (int(r["height"]), int(r["width"])), int(r["threads"]),
                         bool(int(r["below_hqs_tv"])), bool(int(r["falls_below_hqs_tv"])),
                         bool(int(r["falls_below_fail_db"]))))
    return out


def plot_all(points: Sequence[Point], out_dir: str | Path) -> list[Path]:
    """``stability_SWEEP_nN.png`` for every sweep and N among ``points``; returns the paths."""
    paths = []
    for N in dict.fromkeys(p.n_shots for p in points):
        for sweep in dict.fromkeys(p.sweep for p in points):
            sub = [p for p in points if p.n_shots == N and p.sweep == sweep]
            if sub:
                paths.append(Path(out_dir) / f"stability_{sweep}_n{N}.png")
                plot_sweep(sub, paths[-1])
    return paths


def summary(rows: Sequence[dict]) -> list[str]:
    """One line per (scene, N, sweep, method) that fails somewhere: the levels where it falls below
    hqs-tv and below :data:`FAIL_DB` (walking out from the base level), and any invalid output."""
    lines = []
    key = lambda r: (r["scene"], r["n_shots"], r["sweep"], r["label"])   # noqa: E731
    seen: dict[tuple, dict[str, list[str]]] = {}
    for r in rows:
        d = seen.setdefault(key(r), {"tv": [], "db": [], "invalid": []})
        if int(r["falls_below_hqs_tv"]):
            d["tv"].append(r["level"])
        if int(r["falls_below_fail_db"]):
            d["db"].append(r["level"])
        if not int(r["valid"]):
            d["invalid"].append(r["level"])
    for (scene, N, sweep, label), d in seen.items():
        parts = []
        if d["tv"]:
            parts.append("below hqs-tv at " + " / ".join(d["tv"]))
        if d["db"]:
            parts.append(f"below {FAIL_DB:g} dB at " + " / ".join(d["db"]))
        if d["invalid"]:
            parts.append("INVALID OUTPUT at " + ", ".join(d["invalid"]))
        if parts:
            lines.append(f"{scene} N={N} {sweep:<16} {label:<28} " + "; ".join(parts))
    return lines


def plot_sweep(points: Sequence[Point], path: Path) -> None:
    """PSNR against the sweep's level, one panel per scene, one curve per method; the points where
    a method falls below hqs-tv and below :data:`FAIL_DB` marked, invalid outputs drawn as red crosses on the
    axis floor."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from lfio.atomic import atomic_path

    sweep, N = points[0].sweep, points[0].n_shots
    scenes = list(dict.fromkeys(p.scene for p in points))
    labels = list(dict.fromkeys(p.config.label for p in points))
    colours = {lab: plt.get_cmap("tab10")(i % 10) for i, lab in enumerate(labels)}
    colours.update({p.config.label: bench.METHOD_COLOURS[p.config.method] for p in points
                    if p.config.method in ("min-norm", "hqs-tv")})
    colours.update({p.config.label: bench.LEARNED_OPTICS_COLOUR for p in points if p.config.learned_optics})
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.6 * len(scenes) + 2.6, 4.0), squeeze=False, sharey=True)
    finite = [p.psnr for p in points if math.isfinite(p.psnr)]
    lo = min([FAIL_DB - 3, *finite]) - 1
    hi = max([FAIL_DB + 3, *finite]) + 1
    for ax, scene in zip(axes[0], scenes):
        sub = [p for p in points if p.scene == scene]
        levels = list(dict.fromkeys(p.level for p in sub))
        x_of = {lv: i for i, lv in enumerate(levels)}
        for lab in labels:
            curve = [p for p in sub if p.config.label == lab]
            if not curve:
                continue
            c = colours[lab]
            xs = [x_of[p.level] for p in curve]
            ys = [p.psnr if p.valid else np.nan for p in curve]
            star = curve[0].config.learned_optics
            ax.plot(xs, ys, "-", marker=bench.LEARNED_OPTICS_MARKER if star else "o", color=c,
                    ms=8 if star else 3.5, lw=1.4, label=lab)
            for p in curve:
                x = x_of[p.level]
                if not p.valid:
                    ax.plot(x, lo + 0.4, "x", color="red", ms=9, mew=2.2, clip_on=False, zorder=5)
                    continue
                if p.falls_below_hqs_tv:
                    ax.plot(x, p.psnr, "o", ms=11, mfc="none", mec=c, mew=1.6, zorder=4)
                if p.falls_below_fail_db:
                    ax.plot(x, p.psnr, "v", ms=8, color=c, mec="black", mew=0.6, zorder=4)
        ax.axhline(FAIL_DB, color="black", ls="--", lw=0.8, alpha=0.6)
        ax.set_xticks(range(len(levels)), [level_text(sweep, lv) for lv in levels], fontsize=8)
        ax.set_xlim(-0.3, len(levels) - 0.7)
        ax.set_ylim(lo, hi)
        h, w = sub[0].shape
        ax.set_title(f"{scene} ({h}×{w} px crop)", fontsize=9)
        ax.grid(True, alpha=0.25)
    axes[0][0].set_ylabel("PSNR (dB)")
    learned = {p.config.label for p in points if p.config.learned_optics}
    handles = [Line2D([], [], color=colours[lab], marker=bench.LEARNED_OPTICS_MARKER if lab in learned else "o",
                      ms=8 if lab in learned else 3.5,
                      label=f"{lab} ({bench.LEARNED_OPTICS_LABEL})" if lab in learned else lab) for lab in labels]
    handles += [Line2D([], [], ls="", marker="o", ms=9, mfc="none", mec="black", label="falls below hqs-tv"),
                Line2D([], [], ls="", marker="v", ms=7, color="grey", mec="black", label=f"falls below {FAIL_DB:g} dB"),
                Line2D([], [], ls="", marker="x", ms=7, color="red", mew=2, label="output not finite / not in [0, 1]")]
    fig.suptitle(f"N = {N}: {TITLES.get(sweep, sweep)}", fontsize=10)
    right = 1 - 2.5 / fig.get_figwidth()
    fig.tight_layout(rect=(0, 0, right, 0.96))
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(right, 0.5), fontsize=7, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=90)
    plt.close(fig)
    # a chart has a few flat colours: a 64-colour palette keeps it sharp at a third of the bytes
    from PIL import Image
    buf.seek(0)
    img = Image.open(buf).convert("RGB").quantize(colors=64, method=Image.Quantize.MEDIANCUT)
    with atomic_path(Path(path), suffix=".png") as tmp:
        img.save(tmp, format="PNG", optimize=True)
