"""Reconstruct a light field from a session's shots and a calibration.

Writes the light field ([U, V, H, W, 3], linear values in [0, 1]) as OUT/lightfield.npz and
OUT/views/lf_R_C.png (16-bit), or in the --format chosen (tiff, h5 for other programs; see
docs/conventions.md), and OUT/preview.png (central view, one horizontal and one vertical EPI,
labelled, with the PSNR when a ground truth is known). Prints the time taken per stage, from
the start of the process to the last file written. The default method is CF-HQS; its model is
chosen from N, the calibration's ψ family and the predicted noise (recon.domain: a model adapted
to this calibration, the noiseless model only for noiseless shots of its family, else the robust
one; hqs-tv instead where the shots do not fit the calibration or are noisier than the learned
models survive), and stderr says which and why; min-norm and hqs-tv need no weights.

    lfcam reconstruct s1 --calibration cal.npz --out r1
    lfcam reconstruct s1 --calibration cal.npz --format h5 --out r1     (OUT/lightfield.h5, dataset LF)
    lfcam reconstruct s1 --calibration cal.npz --quality draft --out r1 (or --budget SECONDS: recon.budget
                                                                         picks from the speed-accuracy front)
"""
from __future__ import annotations

import argparse
import sys

from lfcam.errors import UserError
from lfio import schema as sc

NAME = "reconstruct"
HELP = "reconstruct a light field from a session and a calibration"


def configure(p: argparse.ArgumentParser) -> None:
    from recon.names import ENSEMBLE_SIZES, METHODS

    p.add_argument("session", help="session directory (from lfcam capture or lfcam simulate)")
    p.add_argument("--calibration", required=True, metavar="CAL", help="calibration file (.npz)")
    p.add_argument("--method", default="cf-hqs", choices=METHODS, help="reconstruction method (default cf-hqs)")
    p.add_argument("--model", metavar="NAME_OR_PATH",
                   help="weights for cf-hqs/ss-hqs: a shipped model name or a .safetensors path, used as "
                        "given (with a warning when the shots are outside its domain). Default: chosen "
                        "from N, the calibration's psi family and noise: a model adapted to this "
                        "calibration (lfcam adapt) if found, the noiseless model only for noiseless shots "
                        "of its psi family, else the robust model; hqs-tv instead where the shots do not fit "
                        "the calibration or are noisier than the learned models survive; stderr says which "
                        "and why")
    p.add_argument("--self-ensemble", type=int, choices=ENSEMBLE_SIZES,
                   metavar="{" + ",".join(map(str, ENSEMBLE_SIZES)) + "}",
                   help="average cf-hqs/ss-hqs over this many flips/transposes of the problem: better "
                        "quality for that many times the time (default: the model's own setting, "
                        "given in its card)")
    q = p.add_mutually_exclusive_group()
    q.add_argument("--quality", choices=("draft", "standard", "best"),
                   help="choose the method, model, self-ensemble and consistency steps from the measured "
                        "speed-accuracy front for N (among what the domain check allows): draft = the fastest "
                        "within 3 dB of the best, best = the most accurate, standard = the knee between; "
                        "prints the choice, its expected PSNR on validation and its expected time")
    q.add_argument("--budget", type=sc.positive_float("seconds > 0"),
                   metavar="SECONDS",
                   help="choose as --quality does: the most accurate configuration expected to take at most "
                        "SECONDS here (an error when none fits)")
    p.add_argument("--front", metavar="BENCH",
                   help="the speed-accuracy front for --quality/--budget: an lfcam bench output's bench.json or "
                        "bench.csv measured on this machine (default: $LFCAM_FRONT, else "
                        "~/.cache/lfcam/bench.json if present, else the shipped front, its times scaled by a "
                        "short timing probe here)")
    p.add_argument("--device", default="cpu", type=sc.device, help="cpu, cuda or cuda:N (default cpu)")
    p.add_argument("--tile", type=sc.count(0, sc.MAX_SIDE), default=0,
                   help="tile core size in pixels, even (memory vs speed); default 0 = the whole image up to "
                        "1 Mpixel, else 512")
    p.add_argument("--out", required=True, help="output folder (refused if it exists and is not empty, "
                                                 "unless --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out: the new output is written beside it and swapped in whole")
    p.add_argument("--no-verify", action="store_true",
                   help="use frames whose sha256 differs from the manifest's (with a warning) instead of refusing")
    p.add_argument("--format", default="npz,png16", metavar="LIST", type=_formats,
                   help="light field file(s) to write, comma-separated: npz (OUT/lightfield.npz), png16 "
                        "(OUT/views/lf_R_C.png, 16-bit), tiff (OUT/lightfield.tif, float32 pages), "
                        "h5 (OUT/lightfield.h5, dataset LF [U, V, H, W, 3] float32); values are linear, "
                        "see docs/conventions.md (default npz,png16)")
    p.add_argument("--truth", metavar="LIGHTFIELD",
                   help="ground truth to print the PSNR against and show it on preview.png (default: "
                        "SESSION/truth/lightfield.npz when the session was simulated)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _formats(text: str) -> tuple[str, ...]:
    from recon.names import OUTPUT_FORMATS as FORMATS

    fs = tuple(dict.fromkeys(f.strip().lower() for f in text.split(",") if f.strip()))
    bad = [f for f in fs if f not in FORMATS]
    if bad or not fs:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of {', '.join(FORMATS)}")
    return fs


def _plan(a: argparse.Namespace, inputs, stages):
    """--quality / --budget: the domain check's automatic model, then the front's choice among
    what it allows (recon.budget); prints the choice, its expected PSNR and time."""
    from lfcam.fmt import num
    from recon import budget, domain
    from recon.models import ModelError

    if a.model or a.self_ensemble is not None or a.method != "cf-hqs":
        raise UserError("--quality/--budget choose the method, model and self-ensemble: leave --method, "
                        "--model and --self-ensemble out")
    N = inputs.shots.shape[0]
    U, V = inputs.psi.shape[1:3]
    H, W = inputs.shots.shape[1:]
    with stages("domain check"):
        try:
            choice = domain.choose_for("cf-hqs", inputs, a.calibration, a.session, None, a.device)
        except ModelError as e:
            raise UserError(str(e)) from None
    with stages("choose configuration"):
        try:
            plan = budget.plan(N, U * V * H * W, a.quality, a.budget, a.front, choice.model, choice.reason,
                               method=choice.method)
        except budget.BudgetError as e:
            raise UserError(str(e)) from None
    p = plan.point
    how = f"--budget {a.budget:g} s" if a.budget is not None else f"--quality {a.quality}"
    print(f"{how}: {p.label} (method {p.method}); expected {num(p.psnr)} dB on validation ({p.scene}, N = {N}) "
          f"and {num(plan.expected_s)} s here; from {plan.source}", file=sys.stderr)
    for w in choice.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"domain check: {choice.reason}", file=sys.stderr)
    return plan


def _truth_path(a: argparse.Namespace):
    from pathlib import Path

    if a.truth:
        return Path(a.truth)
    auto = Path(a.session) / "truth" / "lightfield.npz"
    return auto if auto.is_file() else None


def run(a: argparse.Namespace) -> int:
    from lfcam.fmt import num
    from lfcam.stages import Stages

    stages = Stages()            # start-up: interpreter, imports and argument parsing so far
    with stages("import torch"):
        import torch
        from tqdm import tqdm

        from recon import domain, pipeline
        from recon.methods import make_method
        from recon.models import ModelError
        from recon.names import LEARNED

    from lfio.atomic import check_output, output_dir

    check_output(a.out, a.overwrite, inputs=(a.session, a.calibration, a.truth))   # before the work
    if a.tile < 0 or a.tile % 2:
        raise UserError(f"--tile {a.tile}: must be an even number of pixels (or 0 for automatic)")
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available here")
    with stages("read session + calibration"):
        inputs = pipeline.load_inputs(a.session, a.calibration, verify=not a.no_verify)
    N = inputs.shots.shape[0]
    views = tuple(inputs.psi.shape[1:3])
    model = a.model
    method_name, self_ensemble = a.method, a.self_ensemble
    plan = None
    if a.quality or a.budget is not None:
        plan = _plan(a, inputs, stages)
    elif a.method in LEARNED:
        # which model these shots are fit for (recon.domain): one line on stderr says which and why
        with stages("domain check"):
            try:
                choice = domain.choose_for(a.method, inputs, a.calibration, a.session, a.model, a.device)
            except ModelError as e:
                raise UserError(str(e)) from None
        for w in choice.warnings:
            print(f"warning: {w}", file=sys.stderr)
        print(f"model: {choice.reason}", file=sys.stderr)
        model = choice.model
        if choice.method is not None:     # no learned model is safe for these shots (recon.domain)
            method_name, self_ensemble = choice.method, None
    with stages("load method"):
        try:
            if plan is not None:
                from recon.budget import build
                method = build(plan.point, N, a.device, views)
            else:
                method = make_method(method_name, N, model, a.device, views, self_ensemble)
        except ModelError as e:
            raise UserError(str(e)) from None
    bar = tqdm(desc=f"{method.name}", unit="step" if hasattr(method, "model") else "tile", leave=False,
               disable=True if a.no_progress else None)

    def progress(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    import time
    t0 = time.perf_counter()
    with stages("reconstruct"):
        lf = pipeline.run(method, inputs, a.device, a.tile, progress)
        bar.close()
    if plan is not None:
        from recon.budget import verdict
        took = time.perf_counter() - t0
        print(f"measured {num(took)} s for {plan.point.label} (expected {num(plan.expected_s)} s)")
        if verdict(took, plan.expected_s):
            print(f"warning: {verdict(took, plan.expected_s)}", file=sys.stderr)
    psnr = None
    truth = _truth_path(a)
    if truth is not None:
        with stages("read truth + PSNR"):
            from recon.metrics import psnr as psnr_of
            from scenes.source import load

            ref, _ = load(truth, views)
            if ref.shape != lf.shape:
                raise UserError(f"{truth}: ground truth {list(ref.shape)} does not match the reconstruction "
                                f"{list(lf.shape)}")
            psnr = psnr_of(lf, ref)
    meta = dict(inputs.meta, method=method.name, model=getattr(method, "name", a.method), encoding="linear")
    if hasattr(method, "model"):
        meta["self_ensemble"] = method.model.config.self_ensemble
    H, W = lf.shape[2:4]
    title = f"{method.name}, N = {N}: {views[0]}x{views[1]} views of {W}x{H}"
    with output_dir(a.out, a.overwrite) as out:
        written = pipeline.write_outputs(out, lf, meta, a.format, psnr, title)
    for k, v in written.items():
        stages.add(k, v)
    stages.add_gap()
    print(f"reconstructed {views[0]}x{views[1]} views of {W}x{H} from N = {N} shot(s) with {method.name}")
    if psnr is not None:
        print(f"PSNR {num(psnr)} dB against {truth}")
    print("time per stage:")
    for line in stages.report():
        print(line)
    print("wrote " + ", ".join(f"{a.out}/{n}" for n in pipeline.output_names(a.format)))
    return 0
