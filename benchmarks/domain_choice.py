"""Benchmark: the automatic model choice (recon.domain) on the stability sweep's cases.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/domain_choice.py \\
        [--lightfields ../shared/data/lightfields/val/Begonia dead-leaves:1] [--shots 1 3] [--size 48x64] \\
        [--cameras 4] [--demo DEMO_OUT ...] [--json rows.json]

Builds measurements as `lfcam bench --stability` does (recon.perturb, seed 0, central crops with
their context) and, for each, asks the domain check for its automatic choice twice: as it is
(`safe`: with the misfit and noise-range rules) and without those rules (the choice before them),
then reconstructs with each and with hqs-tv (its tuned 30 iterations) and prints the PSNRs.

Cases: every case of docs/results/stability/nN/stability.csv (N = 1, 3) where a cf-hqs model fell
below hqs-tv; the other misregistrations (0.5, 1, 2 px); the noise levels around the limits
(g = 1 … 0.05, unless --no-extra); and the ordinary cases the rules must leave alone: each CCM
family with noise none and low (g = 1), cameras drawn from optics.camera.CameraFamily (its
defaults: gains 0.25–4, small calibration errors, exact Eq. 36 noise), and `lfcam demo` outputs
given with --demo (their own calibration and photon transfer; choice only, the PSNRs are the
demo's summary.json).

Prints markdown tables: the cases where a learned model fell below hqs-tv, the other
misregistrations, the noise levels and the ordinary cases; then the misfit ratio of the ordinary
and misregistered groups with the margin between them.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from optics import camera as camera_mod, cfa as cfa_mod, noise as noise_mod  # noqa: E402
from recon import bench, domain, metrics, perturb, stability  # noqa: E402
from recon.baselines import HQSTV  # noqa: E402
from recon.methods import make_method  # noqa: E402

EXTRA_NOISE = ["g=1", "g=0.33", "g=0.25", "g=0.2", "g=0.15", "g=0.1", "g=0.07", "g=0.05"]
FAMILIES = ["independent", "pinhole", "interpolated"]
MISREGISTRATION = [0.5, 1.0, 2.0]


def _level(sweep: str, text: str):
    """A level back from the stability csv's text (``0.5 px`` → 0.5, ``1 %`` → 0.01)."""
    t = text.strip()
    if sweep in ("noise", "psi_model"):
        return t
    if t.endswith("%"):
        return float(t[:-1]) / 100
    return float(t.replace("px", "").replace("+", ""))


def below_cases(n_shots: int, scenes: dict) -> list[tuple]:
    """(scene, sweep, level) where a cf-hqs model that the automatic choice can take (any but the
    draft rung of the model ladder, recon.bench.ladder_models) fell below hqs-tv in the shipped sweep."""
    path = ROOT / f"docs/results/stability/n{n_shots}/stability.csv"
    if not path.is_file():
        return []
    rows = stability.read_csv(path)
    draft = bench.ladder_models(n_shots)["draft"]
    out = []
    for r in rows:
        if (r["method"] == "cf-hqs" and r["model"] != draft and r["below_hqs_tv"] == "1"
                and r["scene"] in scenes):
            key = (r["scene"], r["sweep"], _level(r["sweep"], r["level"]))
            if key not in out:
                out.append(key)
    return out


class Runner:
    def __init__(self, n_shots: int, work: Path):
        self.N = n_shots
        self.cal = work / "calibration.npz"      # not read: no adapted model lies beside it
        self.methods: dict = {}

    def method(self, name: str, model: str | None):
        key = (name, model)
        if key not in self.methods:
            self.methods[key] = HQSTV() if name == domain.HQS_TV else make_method(name, self.N, model)
        return self.methods[key]

    def psnr(self, name: str, model: str | None, trial) -> float:
        rec = bench.reconstruct(self.method(name, model), trial.shots.numpy(), trial.psi.numpy())
        return metrics.psnr(rec, trial.truth)

    def case(self, group: str, scene: str, label: str, trial, meta: dict) -> dict:
        s = float(trial.info["training_scale"])
        shots, psi = trial.shots.numpy(), trial.psi.numpy()
        now = domain.choose("cf-hqs", self.N, shots, psi, meta, self.cal, None, s)
        before = domain.choose("cf-hqs", self.N, shots, psi, meta, self.cal, None, s, safe=False)
        name_now = now.method or "cf-hqs"
        row = {"group": group, "scene": scene, "N": self.N, "case": label,
               "before": before.model, "now": now.model or now.method, "reason": now.reason,
               "warnings": now.warnings, "noise": now.facts.get("predicted_noise"),
               "g_eq": now.facts.get("equivalent_gain"), "residual": now.facts.get("robust_residual"),
               "ratio": now.facts.get("misfit_ratio")}
        if row["g_eq"] is None and row["noise"]:
            row["g_eq"] = domain.equivalent_gain(row["noise"], shots, tuple(psi.shape[1:3]))
        row["psnr_before"] = self.psnr("cf-hqs", before.model, trial)
        row["psnr_hqs_tv"] = self.psnr(domain.HQS_TV, None, trial)
        row["psnr_now"] = (row["psnr_hqs_tv"] if name_now == domain.HQS_TV else row["psnr_before"]
                           if now.model == before.model else self.psnr(name_now, now.model, trial))
        return row


def _meta(noise_level: str | None, family: str) -> dict:
    sn = noise_mod.parse(noise_level) if noise_level else None
    return {"noise": sn.to_json() if sn else None, "model": {"ccm": family}}


def camera_trial(scene, n_shots: int, seed: int):
    """A camera drawn from the default CameraFamily: its true ψ makes the shots (exact Eq. 36 at
    its gain), the reconstructor is told ψ_seen (its calibration errors)."""
    truth = scene.crop
    cfa = cfa_mod.make("RGGB", truth.shape[2:4])
    g = torch.Generator().manual_seed(1000 + seed)
    cam = camera_mod.CameraFamily().draw(n_shots, scene.views, cfa, g)
    shots = perturb.sensor_shots(truth, cam.psi)
    if cam.sensor is not None:
        shots = noise_mod.exact(shots, cam.sensor, g)
    trial = perturb.finish(truth, shots, cam.psi_seen, cam.psi, {"camera": cam.params})
    kind = cam.params["kind"]
    gain = cam.params.get("noise_gain")
    label = f"camera {seed}: {kind}, " + (f"g = {gain:.2g}" if gain else "noiseless")
    if "misregistration" in cam.params:
        label += f", misreg. {max(abs(x) for o in cam.params['misregistration'] for x in o):.2f} px"
    meta = {"noise": cam.sensor.to_json() if cam.sensor else None, "model": {"ccm": kind}}
    return trial, meta, label


def demo_row(path: Path) -> dict:
    from recon import pipeline

    session, cal = path / "shots_session", path / "calibration.npz"
    inputs = pipeline.load_inputs(session, cal)
    N = inputs.shots.shape[0]
    now = domain.choose_for("cf-hqs", inputs, cal, session)
    before = domain.choose_for("cf-hqs", inputs, cal, session, safe=False)
    summary = json.loads((path / "summary.json").read_text())
    ps = {(r["method"], r["psi"]): r["psnr"] for r in summary.get("results", [])}
    noise = now.facts.get("predicted_noise")
    return {"group": "ordinary", "scene": f"demo {path.name}", "N": N, "case": "lfcam demo (calibrated ψ)",
            "before": before.model, "now": now.model or now.method, "reason": now.reason,
            "warnings": now.warnings, "noise": noise,
            "g_eq": domain.equivalent_gain(noise, inputs.shots, tuple(inputs.psi.shape[1:3])) if noise else None,
            "residual": now.facts.get("robust_residual"), "ratio": now.facts.get("misfit_ratio"),
            "psnr_before": ps.get(("cf-hqs", "calibrated"), math.nan), "psnr_hqs_tv": ps.get(("hqs-tv", "calibrated"),
                                                                                            math.nan),
            "psnr_now": ps.get(("cf-hqs", "calibrated"), math.nan) if now.model else math.nan}


def _f(x, k=2) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{k}f}"


def _g(x) -> str:
    return "–" if x is None else "∞" if x == math.inf else f"{x:.2g}"


def print_tables(rows: list[dict]) -> None:
    short = lambda m: "hqs-tv" if m == domain.HQS_TV else (m or "–").replace("cf-hqs-", "")  # noqa: E731
    below = [r for r in rows if r["group"] == "below"]
    if below:
        print_below(below, short)
    _print_rest(rows, short)


def print_below(below: list[dict], short) -> None:
    print("\n### Cases where a learned model fell below hqs-tv in the sweep\n")
    print("| scene | N | case | before: model, dB | now: choice, dB | hqs-tv dB | now − before | misfit ratio | g_eq |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in below:
        print(f"| {r['scene']} | {r['N']} | {r['case']} | {short(r['before'])} {_f(r['psnr_before'])} | "
              f"**{short(r['now'])}** {_f(r['psnr_now'])} | {_f(r['psnr_hqs_tv'])} | "
              f"{r['psnr_now'] - r['psnr_before']:+.2f} | {_f(r['ratio'])} | {_g(r['g_eq'])} |")
    gained = [r["psnr_now"] - r["psnr_before"] for r in below]
    print(f"\n{len(below)} cases; switched {sum(r['now'] != r['before'] for r in below)}; "
          f"total {sum(gained):+.1f} dB, worst {min(gained):+.2f}, best {max(gained):+.2f}")


def _print_rest(rows: list[dict], short) -> None:
    for title, grp in (("Misregistration where the learned models stayed above hqs-tv", "misregistration"),
                       ("Extra noise levels (the noise-range rule)", "noise"), ("Ordinary cases", "ordinary")):
        sel = [r for r in rows if r["group"] == grp]
        if not sel:
            continue
        print(f"\n### {title}\n")
        print("| scene | N | case | before | now | unchanged | before dB | now dB | hqs-tv dB | misfit ratio | g_eq |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in sel:
            print(f"| {r['scene']} | {r['N']} | {r['case']} | {short(r['before'])} | {short(r['now'])} | "
                  f"{'yes' if r['now'] == r['before'] else '**no**'} | {_f(r['psnr_before'])} | {_f(r['psnr_now'])} | "
                  f"{_f(r['psnr_hqs_tv'])} | {_f(r['ratio'])} | {_g(r['g_eq'])} |")
    ordinary = [r["ratio"] for r in rows if r["group"] == "ordinary" and r["ratio"] is not None]
    misreg = [r["ratio"] for r in rows if r["case"].startswith("misregistration")]
    if ordinary and misreg:
        print(f"\nmisfit ratio: ordinary ({len(ordinary)}) {min(ordinary):.2f} … median {np.median(ordinary):.2f} … "
              f"{max(ordinary):.2f}; misregistration ({len(misreg)}) {min(misreg):.2f} … {max(misreg):.2f}; "
              f"threshold {domain.MISFIT_RATIO:g}; margin {min(misreg) / max(ordinary):.2f}x "
              f"({'overlap' if min(misreg) <= max(ordinary) else 'no overlap'})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lightfields", nargs="+",
                    default=[str(ROOT.parent / "shared/data/lightfields/val/Begonia"), "dead-leaves:1"])
    ap.add_argument("--shots", nargs="+", type=int, default=[1, 3])
    ap.add_argument("--size", default="48x64", help="central crop HxW (default the sweep's 48x64)")
    ap.add_argument("--cameras", type=int, default=4, help="cameras drawn per light field and N (default 4)")
    ap.add_argument("--demo", nargs="*", default=[], help="lfcam demo output folders (their choice only)")
    ap.add_argument("--no-extra", action="store_true", help="leave out the extra noise levels")
    ap.add_argument("--json", help="also write the rows here")
    a = ap.parse_args()
    torch.set_num_threads(1)
    h, w = (int(x) for x in a.size.split("x"))
    scenes = {}
    for item in stability.load_scenes(a.lightfields, (h, w)):
        sc = stability._as_scene(item, (h, w))
        scenes[sc.name] = sc
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for N in a.shots:
            run = Runner(N, Path(tmp))
            todo = [("below", sc, sw, lv) for sc, sw, lv in below_cases(N, scenes)]
            for name in scenes:
                todo += [("misregistration", name, "misregistration", d) for d in MISREGISTRATION
                         if ("below", name, "misregistration", d) not in todo]
                todo += [] if a.no_extra else [("noise", name, "noise", g) for g in EXTRA_NOISE
                                               if ("below", name, "noise", g) not in todo]
                todo += [("ordinary", name, "noise", (fam, lvl)) for fam in FAMILIES for lvl in ("none", "low")]
            for group, name, sweep, level in todo:
                sc = scenes[name]
                if group == "ordinary":
                    fam, lvl = level
                    trial = perturb.with_noise(sc, lvl, perturb.ShotsConfig(n_shots=N, ccm=fam))
                    meta, label = _meta(lvl, fam), f"{fam} ψ, noise {lvl}"
                else:
                    trial = perturb.perturb(sweep, sc, level, perturb.ShotsConfig(n_shots=N))
                    fam = trial.info.get("psi_model", "independent")
                    meta = _meta(level if sweep == "noise" else None, fam)
                    label = f"{sweep} {stability.level_text(sweep, level)}"
                rows.append(run.case(group, name, label, trial, meta))
                print(json.dumps({k: rows[-1][k] for k in ("scene", "N", "case", "now", "ratio", "g_eq",
                                                             "psnr_now", "psnr_before", "psnr_hqs_tv")}),
                      file=sys.stderr, flush=True)
            for name, sc in scenes.items():
                for k in range(a.cameras):
                    trial, meta, label = camera_trial(sc, N, k)
                    rows.append(run.case("ordinary", name, label, trial, meta))
                    print(json.dumps({k2: rows[-1][k2] for k2 in ("scene", "N", "case", "now", "ratio")}),
                          file=sys.stderr, flush=True)
    for d in a.demo:
        rows.append(demo_row(Path(d)))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=str))
    print_tables(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
