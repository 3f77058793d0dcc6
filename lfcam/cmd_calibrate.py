"""Estimate ψ of this camera from a calibration session, or check a calibration against a shots session.

    lfcam calibrate SESSION [--model per-pixel|parametric|auto] --out CAL.npz [--report PNG]
    lfcam calibrate --check CAL.npz SESSION

The session comes from 'lfcam capture --plan calibration' (darks, flat fields and point-source
shots at every stage position). The calibration file holds ψ [N, U, V, H, W, 3] per second of
exposure at gain 1 with its uncertainty, the dark, the sensor response, bad pixels and, in meta, the
model, geometry, LED gains and residuals; CAL_report.png (beside CAL.npz, under its name, unless
--report) shows whether it can be trusted. The time of each stage (wall and CPU) is printed at the end.
--check exits 1 when the mask seems to have moved.
See docs/calibration.md.
"""
from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

from lfcam.errors import UserError
from lfio import schema as sc

NAME = "calibrate"
HELP = "estimate psi from a calibration session (or --check a calibration against a shots session)"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", nargs="?", help="calibration session directory (or, with --check, a shots session)")
    p.add_argument("--model", choices=["per-pixel", "parametric", "auto"], default="auto",
                   help="model of psi: measured per pixel, fitted mask + geometry, or chosen by held-out residual "
                        "(default auto)")
    p.add_argument("--out", help="calibration file to write (CAL.npz)")
    p.add_argument("--report", help="report image (default: beside --out under its stem: CAL.npz -> CAL_report.png)")
    p.add_argument("--check", metavar="CAL", help="check CAL against the shots SESSION (stage positions, mask moved)")
    p.add_argument("--ccm", choices=["pinhole", "interpolated", "both"], default="both",
                   help="parametric CCM model(s) to try (default both; the better fit wins)")
    p.add_argument("--quiet", action="store_true", help="no progress messages (the result and warnings still print)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out (it is replaced only once the new file is complete)")
    p.add_argument("--threads", type=sc.count(1, 256), default=1,
                   help="CPU threads for the fits (default 1: on a busy machine more threads than free cores make "
                        "the many small sparse products wait on each other, up to 10x slower; 2 pays off on an idle "
                        "2-core machine at full sensor size)")
    p.add_argument("--no-verify", action="store_true",
                   help="use frames whose sha256 differs from the manifest's (with a warning) instead of refusing")


# stage names calibrate.pipeline logs ("  dark flat: 1.2 s"), for the progress bar
_STAGE_LINE = re.compile(r"^  (dark flat|points|crop fit|gains|select|parametric|render|checks): [\d.]+ s$")


def _stage_count(model: str) -> int:
    # dark_flat, points, crop_fit, gains, render, checks; + select (auto); + parametric (parametric, or auto
    # when it chooses parametric: counted, the bar closes full either way)
    return 6 + (model == "auto") + (model in ("parametric", "auto"))


def run(a: argparse.Namespace) -> int:
    from lfcam.fmt import num
    from lfcam.stages import Stages

    stages = Stages(cpu=True)
    with stages("imports"):
        from lfio.calibration import load, save
        from lfio.session import Session

    log = (lambda *x: None) if a.quiet else print
    if a.check:
        if not a.session:
            raise UserError("--check CAL needs the shots SESSION to compare with")
        from calibrate.checks import check_session

        cal = load(a.check)
        rep = check_session(cal, Session.open(a.session, verify=not a.no_verify), cal_path=a.check)
        for p in rep["positions"]:
            d = f"{p['diff_px']:.3f} mask px" if p["diff_px"] is not None else f"{p['diff_um']:.3f} µm"
            log(f"shot {p['shot']}: stage {d} from the calibrated position")
        for t in rep["texture"]:
            if "chi2_dof" in t:
                log(f"all shots: best mask shift {num(t['shift_px'])} px (chi2/dof {t['chi2_dof']:.3f} at 0 -> "
                    f"{t['chi2_dof_at_shift']:.3f}, {t['dof']} dof)")
            else:
                log(f"shot {t['shot']}: mask texture offset {num(t['shift_px'])} px "
                    f"(roughness {t['roughness']:.3g} -> {t['roughness_at_shift']:.3g})")
        for m in rep["messages"]:
            log(m)
        if rep["mask_moved"]:
            print(f"{a.check}: the mask moved since calibration: recalibrate")
            return 1
        print(f"{a.check}: consistent with {a.session}")
        return 0
    if not a.session:
        raise UserError("give the calibration SESSION directory")
    if not a.out:
        raise UserError("--out CAL.npz is required")
    out = Path(a.out)
    if out.suffix != ".npz":
        raise UserError(f"{out}: the calibration file must end in .npz")
    from lfio.atomic import check_output

    check_output(out, a.overwrite, inputs=(a.session,))          # before the work, not after it
    if out.is_dir():
        raise UserError(f"{out}: is a folder, not a calibration file")
    report = Path(a.report) if a.report else None
    with stages("imports"):
        import torch
        from tqdm import tqdm

        from calibrate.pipeline import calibrate
        from calibrate.report import report_path, write_report
    report = report or report_path(out)
    check_output(report, a.overwrite, what="the report")

    kinds = ("pinhole", "interpolated") if a.ccm == "both" else (a.ccm,)
    bar = tqdm(total=_stage_count(a.model), desc="calibrate", unit="stage", leave=False,
               disable=True if a.no_progress else None)

    def log_and_advance(msg: str) -> None:
        if _STAGE_LINE.match(msg):
            bar.set_postfix_str(msg.strip().split(":")[0], refresh=False)
            bar.update(1)
        if a.quiet:
            return
        if bar.disable:
            print(msg)
        else:
            bar.write(msg)             # above the bar, not through it

    with stages("open session"):
        session = Session.open(a.session, verify=not a.no_verify)
    threads = torch.get_num_threads()
    torch.set_num_threads(a.threads)
    t, c = time.perf_counter(), time.process_time()
    try:
        cal, summary = calibrate(session, model=a.model, log=log_and_advance, kinds=kinds)
    finally:
        bar.close()
        torch.set_num_threads(threads)          # a caller in this process (lfcam demo) keeps its own
    inner = {k: v for k, v in summary.timings.items() if k.endswith("_s") and k != "total_s"}
    cpu = getattr(summary.timings, "cpu", {})
    for k, v in inner.items():
        stages.add(f"calibrate: {k[:-2].replace('_', ' ')}", v, cpu.get(k))
    stages.add("calibrate: other", max(0.0, time.perf_counter() - t - sum(inner.values())),
               max(0.0, time.process_time() - c - sum(cpu.get(k, 0.0) for k in inner)))
    with stages("write calibration"):
        save(out, cal)
    with stages("write report"):
        write_report(report, cal, summary)
    sel = summary.selection
    print(f"calibration written to {out} (model {summary.model}"
          + (f"; held-out residual per-pixel {sel['per_pixel']:.2%}, parametric {sel['parametric']:.2%}" if sel else "")
          + f"), report {report}")
    for w in summary.warnings:
        print(f"warning: {w}")
    print("time per stage:")
    for line in stages.report():
        print(line)
    return 0
