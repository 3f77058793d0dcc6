"""Table 4 (Section VI-C): PSNR with fixed optics against learned optics, per noise gain g and N.

    .venv/bin/python benchmarks/optics_table.py --learned runs/learned-n3-g033/best.safetensors \\
        [--learned g=1.0,N=1:MODEL ...] [--fixed g=0.33,N=3:MODEL ...] [--gains 1.0 0.33] [--shots 1 3] \\
        [--ccm interpolated] [--begonia ../shared/data/lightfields/val/Begonia] [--crop HxW] \\
        [--dead-leaves 1 2] [--dead-leaves-size 192x256] [--seed 0] [--self-ensemble 1] \\
        [--out docs/results/optics_table]

For every cell (g, N) and scene, the same light field is reconstructed twice:

* **fixed optics**: shots through a Bayer RGGB CFA and a U(0, 1) mask seen through ``--ccm``
  (interpolated, Eq. 18, by default; ``independent`` as the option), reconstructed by the shipped
  model for N (``cf-hqs-nN``, or the ``--fixed`` model of that cell);
* **learned optics**: shots through the learned model's own CFA tile and a draw of its mask
  distribution 𝒟 seen through ``--ccm``, reconstructed by that model. A ``--learned MODEL``
  fills the cells its card names (its ``noise``, a single gain, × its ``n_shots``);
  ``g=G,N=K:MODEL`` names the cell.

Both renderings are :func:`recon.bench.simulate_shots` (the forward model of ``optics/``, the
view's aperture share and the **exact Eq. 36** noise, :func:`optics.noise.exact`, at gain g with
the paper's b = 14, c = 2·10⁴ e⁻, σ_rd = 40 e⁻; never the training approximation Eq. 37), with
the same ``--seed`` for every cell and scene; ψ and the shots then come at the reference scale,
which a learned-optics model takes on to its own (:func:`recon.pipeline.model_scale`).
Scenes: the validation light field Begonia (5×5 central views; whole, or its central ``--crop``)
and dead-leaves scenes (:mod:`scenes.dead_leaves`, seeded). A cell without a model is "—"
with a note. Writes ``OUT.txt`` (the table, its date, machine and the command) and ``OUT.csv``.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_BEGONIA = "../shared/data/lightfields/val/Begonia"
DASH = "—"


@dataclass(frozen=True)
class Cell:
    """One column group of the table: a noise gain g (Eq. 36) and a number of shots N."""

    gain: float
    n_shots: int

    @property
    def label(self) -> str:
        return f"g = {float(self.gain)}, N = {self.n_shots}"

    def noise_spec(self) -> str:
        return f"g={float(self.gain)}"


@dataclass
class Entry:
    """A model for one optics of a cell, or why there is none (``model`` None, ``note``)."""

    model: str | None
    note: str = ""


@dataclass(frozen=True)
class Row:
    """One scene of one cell: PSNR (dB) with each optics, None where there is no model."""

    cell: Cell
    scene: str
    fixed_model: str | None
    fixed_psnr: float | None
    learned_model: str | None
    learned_psnr: float | None

    @property
    def delta(self) -> float | None:
        if self.fixed_psnr is None or self.learned_psnr is None:
            return None
        return self.learned_psnr - self.fixed_psnr


# --- which model fills which cell -------------------------------------------------------------

def parse_model_arg(text: str) -> tuple[Cell | None, str]:
    """``MODEL`` → (None, MODEL); ``g=G,N=K:MODEL`` → (Cell(G, K), MODEL)."""
    if not text.startswith("g="):
        return None, text
    head, sep, model = text.partition(":")
    try:
        parts = dict(p.split("=", 1) for p in head.split(","))
        cell = Cell(float(parts["g"]), int(parts["N"]))
    except (ValueError, KeyError):
        raise ValueError(f"{text!r}: expected MODEL or g=G,N=K:MODEL") from None
    if not sep or not model:
        raise ValueError(f"{text!r}: no model after the cell")
    return cell, model


def card_cells(model: str) -> list[Cell]:
    """The cells a model's card says it was trained for: its noise (one gain) × its n_shots."""
    from optics import noise
    from recon.models import model_card

    card = model_card(model)
    spec, shots = card.get("noise"), card.get("n_shots") or []
    if isinstance(spec, list):
        spec = spec[0] if len(spec) == 1 else None
    try:
        sensor = noise.parse(spec) if isinstance(spec, str) else None
    except ValueError:
        sensor = None
    if sensor is None or not shots:
        raise ValueError(f"{model}: its card names no single noise gain and N (noise {card.get('noise')!r}, "
                         f"n_shots {shots!r}); name its cell as g=G,N=K:{model}")
    return [Cell(sensor.gain, int(n)) for n in shots]


def _same(a: Cell, b: Cell) -> bool:
    return a.n_shots == b.n_shots and math.isclose(a.gain, b.gain, rel_tol=1e-6)


def assign(cells: list[Cell], learned: list[str], fixed: list[str]) -> tuple[dict[Cell, dict[str, Entry]], list[str]]:
    """For each cell the model of each optics: ``fixed`` (default ``cf-hqs-nN``) and ``learned``
    (from ``--learned``; none by default), and notes on the models left out. Arguments as
    :func:`parse_model_arg` reads them; a bad one raises ValueError."""
    from recon.models import ModelError, resolve

    table = {c: {"fixed": Entry(f"cf-hqs-n{c.n_shots}"),
                 "learned": Entry(None, f"no learned-optics model for {c.label} (--learned)")} for c in cells}
    notes = []
    for kind, args in (("fixed", fixed), ("learned", learned)):
        for text in args:
            cell, model = parse_model_arg(text)
            if cell is None:
                try:
                    resolve(model)
                except ModelError as e:
                    notes.append(f"--{kind} {model}: left out ({e})")
                    continue
            targets = [cell] if cell is not None else card_cells(model)
            hit = False
            for c in cells:
                if any(_same(c, t) for t in targets):
                    table[c][kind] = Entry(model)
                    hit = True
            if not hit:
                notes.append(f"--{kind} {model}: left out, it is for {', '.join(t.label for t in targets)}, "
                             f"not a cell of this table")
    return table, notes


def learned_optics(model: str, ccm: str):
    """The learned optics of ``model``, seen through ``ccm`` (their CFA and 𝒟 unchanged)."""
    from recon.models import load_optics

    return load_optics(model).seen_through(ccm).eval()


# --- rendering and reconstructing -------------------------------------------------------------

def render(lf: np.ndarray, cell: Cell, seed: int, ccm: str, optics=None) -> tuple[np.ndarray, np.ndarray]:
    """Shots ``[N, H, W]`` and ψ ``[N, U, V, H, W, 3]`` (reference scale) of ``lf`` for ``cell``:
    Bayer RGGB × U(0, 1) through ``ccm``, or ``optics`` (learned), with the exact Eq. 36 noise."""
    from recon.bench import simulate_shots

    return simulate_shots(lf, cell.n_shots, seed=seed, ccm=ccm, noise_spec=cell.noise_spec(), cfa="RGGB",
                          optics=optics)


def reconstruct_psnr(model: str, lf: np.ndarray, shots: np.ndarray, psi: np.ndarray,
                     self_ensemble: int | None) -> float:
    from recon import metrics
    from recon.bench import reconstruct
    from recon.methods import make_method
    from recon.models import load_model

    method = make_method(load_model(model).config.method, shots.shape[0], model=model,
                         views=tuple(lf.shape[:2]), self_ensemble=self_ensemble)
    return metrics.psnr(reconstruct(method, shots, psi), lf)


def model_label(model: str) -> str:
    """How the table names a model: a shipped name as is, a file by its path, with its step."""
    from recon.models import model_card

    card = model_card(model)
    facts = [f"step {card['steps']}"] if card.get("steps") is not None else []
    facts += [f"trained at noise {card['noise']}"] if card.get("noise") is not None else []
    facts += ["untrained optics"] if card.get("untrained_optics") else []
    return f"{model}" + (f" ({', '.join(facts)})" if facts else "")


def check_entry(entry: Entry, cell: Cell, kind: str, ccm: str) -> tuple[Entry, object | None]:
    """Load what an entry needs; a model that cannot serve becomes a note. Returns (entry, optics)."""
    from recon.models import ModelError, model_card, resolve

    if entry.model is None:
        return entry, None
    try:
        resolve(entry.model)
        optics = learned_optics(entry.model, ccm) if kind == "learned" else None
        if kind == "fixed" and "optics" in model_card(entry.model):
            return Entry(None, f"{entry.model} was trained with learned optics, not fixed ones"), None
    except ModelError as e:
        return Entry(None, str(e)), None
    return entry, optics


def prepare(table: dict[Cell, dict[str, Entry]], ccm: str) -> dict[Cell, dict[str, tuple[Entry, object | None]]]:
    """Each entry checked (:func:`check_entry`), with the learned optics it renders through."""
    return {c: {k: check_entry(e, c, k, ccm) for k, e in entries.items()} for c, entries in table.items()}


def run_table(scenes: list[tuple[str, np.ndarray]], prepared: dict[Cell, dict[str, tuple[Entry, object | None]]],
              ccm: str, seed: int, self_ensemble: int | None = 1, progress=None) -> tuple[list[Row], list[str]]:
    """Every scene of every cell with each optics (``prepared`` by :func:`prepare`); returns the rows
    and the notes for each "—"."""
    rows, notes = [], []
    for cell, entries in prepared.items():
        for kind in ("fixed", "learned"):
            e = entries[kind][0]
            if e.model is None:
                notes.append(f"{cell.label}, {kind} optics: {DASH} ({e.note})")
        for name, lf in scenes:
            psnr = {}
            for kind in ("fixed", "learned"):
                e, optics = entries[kind]
                if e.model is None:
                    psnr[kind] = None
                    continue
                shots, psi = render(lf, cell, seed, ccm, optics)
                psnr[kind] = reconstruct_psnr(e.model, lf, shots, psi, self_ensemble)
                if progress:
                    progress(f"{cell.label}, {name}, {kind}")
            rows.append(Row(cell, name, entries["fixed"][0].model, psnr["fixed"], entries["learned"][0].model,
                            psnr["learned"]))
    return rows, notes


def with_averages(rows: list[Row]) -> list[Row]:
    """The rows and, per cell, an "Average" row over its scenes (None where a scene has none)."""
    out = []
    for cell in dict.fromkeys(r.cell for r in rows):
        mine = [r for r in rows if r.cell == cell]
        out += mine

        def mean(vals):
            return None if any(v is None for v in vals) else float(np.mean(vals))
        out.append(Row(cell, "Average", mine[0].fixed_model, mean([r.fixed_psnr for r in mine]),
                       mine[0].learned_model, mean([r.learned_psnr for r in mine])))
    return out


# --- writing ------------------------------------------------------------------------------------

def _f(v: float | None, signed: bool = False) -> str:
    return DASH if v is None else (f"{v:+.2f}" if signed else f"{v:.2f}")


def format_table(rows: list[Row]) -> list[str]:
    """The table as the paper lays it out: scenes down, per cell fixed / learned / Δ across."""
    rows = with_averages(rows)
    cells = list(dict.fromkeys(r.cell for r in rows))
    scenes = list(dict.fromkeys(r.scene for r in rows))
    by = {(r.cell, r.scene): r for r in rows}
    w = max(len(s) for s in scenes + ["scene"]) + 2
    col = 24
    lines = [" " * w + "".join(f"{c.label:^{col}}" for c in cells),
             f"{'scene':<{w}}" + "".join(f"{'fixed':>8}{'learned':>8}{'Δ':>8}" for _ in cells)]
    for s in scenes:
        lines.append(f"{s:<{w}}" + "".join(
            f"{_f(by[c, s].fixed_psnr):>8}{_f(by[c, s].learned_psnr):>8}{_f(by[c, s].delta, True):>8}"
            if (c, s) in by else f"{DASH:>8}" * 3 for c in cells))
    return lines


def write_csv(path: Path, rows: list[Row], header: list[str]) -> None:
    with path.open("w", newline="") as f:
        for h in header:
            f.write(f"# {h}\n")
        w = csv.writer(f)
        w.writerow(["g", "n_shots", "scene", "fixed_model", "fixed_psnr_db", "learned_model", "learned_psnr_db",
                    "delta_db"])
        for r in with_averages(rows):
            w.writerow([f"{r.cell.gain:g}", r.cell.n_shots, r.scene, r.fixed_model or "",
                        "" if r.fixed_psnr is None else f"{r.fixed_psnr:.3f}", r.learned_model or "",
                        "" if r.learned_psnr is None else f"{r.learned_psnr:.3f}",
                        "" if r.delta is None else f"{r.delta:.3f}"])


def machine() -> str:
    import torch
    return (f"{platform.node()}, {platform.machine()}, {os.cpu_count()} CPU cores, torch threads "
            f"{torch.get_num_threads()}, load {os.getloadavg()[0]:.1f}")


def command(argv: list[str]) -> str:
    return " ".join(shlex.quote(a) for a in [".venv/bin/python", "benchmarks/optics_table.py", *argv])


# --- the command line ---------------------------------------------------------------------------

def parse_args(argv: list[str] | None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n".join(__doc__.splitlines()[1:]))
    p.add_argument("--learned", action="append", default=[], metavar="[g=G,N=K:]MODEL",
                   help="a model trained with learned optics (a model file; its card's noise and n_shots "
                        "name its cell unless g=G,N=K: does); repeatable")
    p.add_argument("--fixed", action="append", default=[], metavar="[g=G,N=K:]MODEL",
                   help="the fixed-optics model of a cell (default for every cell: the shipped cf-hqs-nN)")
    p.add_argument("--gains", type=float, nargs="+", default=[1.0, 0.33], help="noise gains g (default 1.0 0.33)")
    p.add_argument("--shots", type=int, nargs="+", default=[1, 3], help="numbers of shots N (default 1 3)")
    p.add_argument("--ccm", choices=("interpolated", "independent", "pinhole"), default="interpolated",
                   help="the CCM model both optics are seen through (default interpolated, Eq. 18)")
    p.add_argument("--begonia", default=DEFAULT_BEGONIA,
                   help=f"the validation light field (default {DEFAULT_BEGONIA}); 'none' leaves it out")
    p.add_argument("--crop", default=None, metavar="HxW", help="a central crop of it (default: whole)")
    p.add_argument("--dead-leaves", type=int, nargs="*", default=[1, 2], metavar="SEED",
                   help="dead-leaves scenes by seed (default 1 2)")
    p.add_argument("--dead-leaves-size", default="192x256", metavar="HxW", help="their size (default 192x256)")
    p.add_argument("--seed", type=int, default=0, help="seed of every ψ draw and noise draw (default 0)")
    p.add_argument("--self-ensemble", type=int, default=1,
                   help="self-ensemble size for every model (default 1; 0: each model's own)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--out", default="bench_out/optics_table", help="writes OUT.txt and OUT.csv")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parse_args(argv)
    import torch
    from tqdm import tqdm

    from lfio.lightfield import LightFieldError
    from recon.bench import load_scene, parse_size

    torch.set_num_threads(a.threads)
    cells = [Cell(g, n) for g in a.gains for n in a.shots]
    try:
        table, left_out = assign(cells, a.learned, a.fixed)
        scenes = []
        if a.begonia != "none":
            name, lf = load_scene(a.begonia, parse_size(a.crop) if a.crop else None)
            scenes.append((name if a.crop is None else f"{name} {a.crop}", lf))
        size = parse_size(a.dead_leaves_size)
        scenes += [load_scene(f"dead-leaves:{s}:{size[0]}x{size[1]}") for s in a.dead_leaves]
    except (ValueError, LightFieldError) as e:
        print(f"optics_table: {e}", file=sys.stderr)
        return 2
    if not scenes:
        print("optics_table: no scene (--begonia none and no --dead-leaves)", file=sys.stderr)
        return 2
    prepared = prepare(table, a.ccm)
    n_runs = sum(len(scenes) for c in cells for k in ("fixed", "learned") if prepared[c][k][0].model is not None)
    bar = tqdm(total=n_runs, desc="reconstruct", disable=a.quiet or None, file=sys.stderr)

    def progress(what: str) -> None:
        bar.set_postfix_str(what)
        bar.update(1)

    t0 = time.perf_counter()
    rows, notes = run_table(scenes, prepared, a.ccm, a.seed, a.self_ensemble or None, progress)
    notes += left_out
    bar.close()
    took = time.perf_counter() - t0

    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    shapes = ", ".join(f"{n} ({lf.shape[2]}x{lf.shape[3]})" for n, lf in scenes)
    header = [f"fixed against learned optics (paper Table 4), {stamp}, {machine()}",
              f"command: {command(argv)}",
              f"PSNR dB (recon.metrics.psnr, 5x5 views, RGB); shots with the exact Eq. 36 noise (optics.noise.exact, "
              f"b = 14, c = 2e4, sigma_rd = 40) at gain g; psi model {a.ccm}; seed {a.seed} for every draw; "
              f"self-ensemble {a.self_ensemble or 'each model own'}; {took:.0f} s",
              f"scenes: {shapes}"]
    models = []
    for c in cells:
        for kind in ("fixed", "learned"):
            e = prepared[c][kind][0]
            if e.model is not None:
                models.append(f"  {c.label}, {kind}: {model_label(e.model)}")
    text = header + ["models:"] + models + [""] + format_table(rows)
    if notes:
        text += ["", "notes:"] + [f"  {n}" for n in notes]
    text += ["", "fixed: Bayer RGGB + U(0, 1) mask; learned: the model's own 4x4 CFA tile and mask distribution; "
                 "delta = learned - fixed"]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".txt").write_text("\n".join(text) + "\n")
    write_csv(out.with_suffix(".csv"), rows, header)
    print("\n".join(text))
    print(f"wrote {out.with_suffix('.txt')} and {out.with_suffix('.csv')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
