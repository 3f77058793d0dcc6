"""Capture a session: drive the camera, the mask stage and the calibration light through a plan.

Plans:
  shots        dark frames (lens covered), then N mask positions x --frames-per-shot scene shots
  calibration  dark frames, then per mask position: flat fields (the panel) and point-source shots
               for every view x colour, each --repeats times

Devices (the simulated bench needs all three simulated; its camera can be read through the real
OpenCV or tethered-RAW drivers with sim:opencv / sim:tethered):
  --camera sim | sim:opencv | sim:tethered | opencv:INDEX | tethered:FOLDER
  --stage  sim | serial:PORT | serial:auto   (Zaber ASCII, 115200 8N1; auto: first port that answers)
  --light  sim | hid | hid:VID:PID | none   (blink(1)-style HID, default 27b8:01ed)

Stage positions are micrometres "ROW,COL" (--positions 500,500 530,530); the mask offset is
(position - --mask-zero-um) / --mask-pitch-um mask pixels, recorded in the manifest.

Examples:
  lfcam capture --camera sim --stage sim --light sim --plan shots --shots 3 --out s1
  lfcam capture --camera sim --stage sim --light sim --plan calibration --shots 3 --out cal1 --truth cal1/truth
  lfcam capture --camera tethered:/data/tether --stage serial:/dev/ttyUSB0 --light none --plan shots --out s2
  lfcam capture ... --out s1 --resume     (continue an interrupted session)
  lfcam capture --camera sim --stage sim --light sim --plan calibration --shots 3 --optics MODEL --out cal2
                                          (the bench with a model's learned CFA and mask, docs/learned-optics.md)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lfcam.errors import UserError
from lfio import schema as sc

NAME = "capture"
HELP = "capture a session (shots or calibration plan) from real or simulated devices"


def _pair(text, what: str, sep: str = ",") -> tuple[float, float]:
    if isinstance(text, tuple):      # already parsed and range-checked by argparse
        return text
    try:
        a, b = text.split(sep)
        return float(a), float(b)
    except ValueError:
        raise UserError(f"bad {what} {text!r}: expected two numbers like 500{sep}500") from None


def _size(text) -> tuple[int, int]:
    if isinstance(text, tuple):
        return text
    try:
        h, w = text.lower().split("x")
        return int(h), int(w)
    except ValueError:
        raise UserError(f"bad size {text!r}: expected HxW, e.g. 120x160") from None


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", default="sim", help="sim | sim:opencv | sim:tethered | opencv:INDEX | tethered:FOLDER")
    p.add_argument("--stage", default="sim", help="sim | serial:PORT | serial:auto")
    p.add_argument("--light", default="sim", help="sim | hid | hid:VID:PID | none")
    p.add_argument("--plan", choices=("shots", "calibration"), default="shots")
    seconds = sc.positive_float(f"seconds > 0 and <= {sc.MAX_EXPOSURE_S:g}", sc.MAX_EXPOSURE_S)
    p.add_argument("--shots", type=sc.count(1, sc.MAX_SHOTS), default=None,
                   help="number of mask positions N (default 1, or len(--positions))")
    p.add_argument("--positions", nargs="+", metavar="ROW,COL", type=sc.point(),
                   help="stage positions in µm, one per shot")
    p.add_argument("--frames-per-shot", type=sc.count(1, sc.MAX_REPEATS), default=None, metavar="K",
                   help="frames taken at each position (shots plan; default 1)")
    p.add_argument("--repeats", type=sc.count(1, sc.MAX_REPEATS), default=None,
                   help="repeats of each flat / point frame (calibration plan; default 2)")
    p.add_argument("--darks", type=sc.count(0, sc.MAX_REPEATS), default=None,
                   help="dark frames per exposure (default 2 shots, 4 calibration)")
    p.add_argument("--exposure", type=seconds, default=None,
                   help="exposure in s (shots: default 0.05; calibration: of the point shots, default 0.5)")
    p.add_argument("--flat-exposure", type=seconds, default=None, help="flat-field exposure in s (default exposure*2/(U*V))")
    p.add_argument("--gain", type=sc.positive_float(hi=sc.MAX_GAIN), default=1.0, help="camera gain")
    p.add_argument("--views", type=sc.grid(), default="5x5", help="UxV views of the calibration light (default 5x5)")
    p.add_argument("--out", required=True, help="session directory to write")
    p.add_argument("--resume", action="store_true", help="continue an interrupted session (keeps good frames)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing non-empty --out: the new session is captured beside it and swapped in "
                        "when complete (the old one stays until then)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("stage geometry")
    g.add_argument("--mask-pitch-um", type=sc.positive_float("a pitch in µm > 0"), default=10.0,
                   help="stage travel per mask pixel (µm)")
    g.add_argument("--mask-zero-um", type=sc.point(), default="500,500", help="stage position ROW,COL (µm) of mask offset 0")
    g.add_argument("--stage-resolution-um", type=sc.positive_float("a resolution in µm > 0"), default=0.047625,
                   help="µm per microstep (real stage)")
    g.add_argument("--settle", type=sc.nonneg_float("seconds >= 0 and <= 60", 60.0), default=None,
                   help="settle time after each move, s (default 0.05)")
    g = p.add_argument_group("real cameras")
    g.add_argument("--cfa", default="RGGB", help="CFA phase of an OpenCV camera's mosaic")
    g.add_argument("--black", type=sc.nonneg_float("a level in DN >= 0"), default=0.0,
                   help="black level (DN) of an OpenCV camera")
    g.add_argument("--white", type=sc.positive_float("a level in DN > 0"), default=None,
                   help="white level (DN) of an OpenCV camera")
    g.add_argument("--trigger", default=None,
                   help="tethered: shell command that fires the camera; {shutter} (gphoto2's '1/20'), {exposure} "
                        "(s), {iso} (100 x gain) and {gain} are substituted. gphoto2: \"gphoto2 --set-config "
                        "shutterspeed={shutter} --capture-image-and-download --filename FOLDER/lfcam-%%n.%%C\" "
                        "(docs/real-rig.md)")
    g.add_argument("--tether-timeout", type=sc.positive_float("seconds > 0"), default=30.0, metavar="S",
                   help="tethered: seconds to wait for the trigger and for a complete new RAW file (default 30)")
    g = p.add_argument_group("simulated bench")
    g.add_argument("--truth", metavar="DIR", help="write the truth: calibration.npz (true psi), lightfield.npz, "
                                                  "sensor_defects.npz, mask.npz, light.json (LED gains)")
    g.add_argument("--seed", type=sc.seed(), default=0)
    g.add_argument("--scene", default=None, help="scene light field (default dead-leaves:SEED:HxW)")
    g.add_argument("--size", type=sc.hw_size(), default="120x160", help="sensor HxW of the simulated camera")
    g.add_argument("--model", choices=("interpolated", "pinhole"), default="interpolated", help="mask model of the bench")
    g.add_argument("--optics", metavar="MODEL", default=None,
                   help="learned optics: the bench's CFA is MODEL's learned tile and its mask the instance of MODEL's "
                        "mask distribution that lfcam export-optics MODEL --sensor HxW --views U --travel-px 16 "
                        "--seed S writes (S = --optics-seed); the session's sensor records the CFA tile, its "
                        "mask id the model's sha256 and S. MODEL: a model file or shipped name trained with "
                        "learned optics. --camera sim only")
    g.add_argument("--optics-seed", type=sc.seed(), default=0, metavar="S",
                   help="seed of the learned mask instance (default 0, export-optics' default)")
    g.add_argument("--realtime", action="store_true", help="physical timings (moves, settle, exposures take their time)")
    g.add_argument("--fault-rate", default=None, metavar="KIND=RATE,...",
                   help="inject seeded faults into the simulated devices, each KIND with probability RATE per chance: "
                        "serial-timeout, garbled, truncated (stage replies); stage-flag, stall, lost-home (moves); "
                        "camera-drop, camera-timeout, float-frame, negative-frame, raw-partial (sim:tethered), "
                        "disk-full (exposures); all=RATE sets every kind. Retried faults are reported on stderr")
    g.add_argument("--fault-seed", type=int, default=None, metavar="N",
                   help="seed of the injected faults (default: --seed); mixed with the resume count, so a "
                        "resumed run draws new faults")


def _sim_config(a, manifest: dict | None) -> dict:
    if manifest is not None and "sim" in manifest.get("devices", {}):
        return manifest["devices"]["sim"]
    U, V = (int(x) for x in _size(a.views))
    H, W = _size(a.size)
    cfg = {"seed": a.seed, "shape": [H, W], "views": [U, V], "scene": a.scene, "model": a.model, "cfa": a.cfa,
           "mask_pitch_um": a.mask_pitch_um, "mask_zero_um": list(_pair(a.mask_zero_um, "--mask-zero-um"))}
    if a.optics:
        from lfio.session import sha256_file
        from recon.models import ModelError, resolve
        try:
            path = resolve(a.optics)
        except ModelError as e:
            raise UserError(str(e)) from None
        cfg["optics"] = {"model": str(a.optics), "file": path.name, "sha256": sha256_file(path),
                         "mask_seed": a.optics_seed}
    return cfg


def _load_optics(spec: dict):
    """The learned optics a simulated session was captured with; refused if the model file changed since."""
    from lfio.session import sha256_file
    from recon.models import ModelError, load_optics, resolve
    try:
        path = resolve(spec["model"])
        if sha256_file(path) != spec["sha256"]:
            raise UserError(f"{spec['model']}: this model file is not the one the session was captured with "
                            f"(sha256 {spec['sha256'][:12]}...)")
        return load_optics(path)
    except ModelError as e:
        raise UserError(str(e)) from None


def _check_plan_size(a, n_positions: int, views) -> tuple[int, int]:
    """Refuse a plan of more than lfio.schema.MAX_FRAMES frames from its counts alone (before any device
    is opened or any list built); returns (darks, frames per position)."""
    darks = (2 if a.plan == "shots" else 4) if a.darks is None else a.darks
    per = (a.frames_per_shot or 1) if a.plan == "shots" else (2 if a.repeats is None else a.repeats)
    sc.check_plan_size(sc.plan_frame_count(a.plan, n_positions, views=tuple(views), per_position=per, darks=darks,
                                           exposures=1 if a.plan == "shots" else 2), f"--plan {a.plan}")
    return darks, per


def _build_plan(a, mapping, views, manifest):
    from capture.plans import CALIBRATION_EXPOSURE, calibration_plan, default_positions_um, plan_from_json, shots_plan

    if manifest is not None:
        return plan_from_json(manifest["plan"])
    if a.positions:
        positions = [_pair(p, "--positions value") for p in a.positions]
        if a.shots is not None and a.shots != len(positions):
            raise UserError(f"--shots {a.shots} but {len(positions)} --positions given")
    else:
        n = 1 if a.shots is None else a.shots
        if n < 1:
            raise UserError(f"--shots must be >= 1, got {n}")
        positions = default_positions_um(n, mapping)
    if a.plan == "shots" and a.repeats is not None:
        raise UserError("--repeats is for the calibration plan; the shots plan takes --frames-per-shot K frames per position")
    if a.plan == "calibration" and a.frames_per_shot is not None:
        raise UserError("--frames-per-shot is for the shots plan; the calibration plan takes each frame --repeats times")
    darks, per = _check_plan_size(a, len(positions), views)
    try:
        if a.plan == "shots":
            return shots_plan(positions, 0.05 if a.exposure is None else a.exposure, per, darks)
        return calibration_plan(positions, views, CALIBRATION_EXPOSURE if a.exposure is None else a.exposure,
                                a.flat_exposure, per, darks)
    except ValueError as e:
        raise UserError(str(e)) from None


def run(a: argparse.Namespace) -> int:
    from capture.acquire import AcquireStats, acquire, verify_session
    from capture.plans import StageMapping
    from lfio import atomic
    from lfio.session import FRAMES, Session, is_unstarted

    final = out = Path(a.out)
    manifest = None
    if a.resume:
        if a.overwrite:
            raise UserError("--resume continues the session in --out; --overwrite would replace it: give one")
        if not (out / "session.json").is_file():
            raise UserError(f"{out}: nothing to resume (no session.json); drop --resume to start a new session")
        manifest = Session.open(out).manifest
    elif (out / "session.json").exists() and not a.overwrite:
        raise UserError(f"{out}: a session already exists here (use --resume to continue it, another --out, "
                        f"or --overwrite to replace it)")
    elif is_unstarted(out):             # killed before its first manifest: nothing there to lose
        print(f"lfcam capture: {out} holds no session (only an empty {FRAMES}/ or unfinished temporary "
              f"files of a capture stopped before it began): starting a new session in it", file=sys.stderr)
    else:
        atomic.check_output(out, a.overwrite)
        if atomic.is_nonempty(out):      # --overwrite: capture beside the old output, swap in when complete
            out = atomic.sibling_dir(final, "capture")
            out.rmdir()
    if manifest is None:
        _check_plan_size(a, len(a.positions) if a.positions else (a.shots or 1), _size(a.views))
    truth = a.truth
    if truth and out != final and Path(truth).resolve().is_relative_to(final.resolve()):
        truth = str(out / Path(truth).resolve().relative_to(final.resolve()))
    sims = [a.camera.startswith("sim"), a.stage == "sim", a.light == "sim"]
    if any(sims) and not all(s or (i == 2 and a.light == "none") for i, s in enumerate(sims)):
        raise UserError("the simulated bench needs --camera sim*, --stage sim and --light sim (or none) together")
    if a.fault_rate and not sims[0]:
        raise UserError("--fault-rate is only available on the simulated bench (--camera sim*)")
    if a.truth and not sims[0]:
        raise UserError("--truth is only available on the simulated bench (--camera sim)")
    if a.optics and a.camera != "sim":
        raise UserError("--optics renders learned optics on the simulated bench with --camera sim (a learned CFA "
                        "is not a Bayer pattern that the OpenCV or DNG raw paths can carry)")
    U, V = _size(a.views)
    stats = AcquireStats()
    rig = None
    try:
        if sims[0]:
            from sim_device.bench import Bench
            from sim_device.rig import SimRig

            cfg = _sim_config(a, manifest)
            learned = {}
            if cfg.get("optics"):
                learned = {"optics": _load_optics(cfg["optics"]), "optics_seed": int(cfg["optics"]["mask_seed"]),
                           "optics_source": {k: cfg["optics"][k] for k in ("model", "file", "sha256")}}
            try:
                bench = Bench(scene=cfg.get("scene"), shape=tuple(cfg["shape"]), views=tuple(cfg["views"]),
                              cfa=cfg.get("cfa", "RGGB"), model=cfg.get("model", "interpolated"), seed=cfg["seed"],
                              mask_pitch_um=cfg["mask_pitch_um"], mask_zero_um=tuple(cfg["mask_zero_um"]), **learned)
            except ValueError as e:
                raise UserError(f"simulated bench: {e}") from None
            if manifest is not None:
                bench.reseed_noise(len(manifest.get("resumed", [])) + 1)
            faults = None
            if a.fault_rate:
                from sim_device.faults import FaultInjector, parse_fault_rates
                try:
                    rates = parse_fault_rates(a.fault_rate)
                except ValueError as e:
                    raise UserError(f"--fault-rate: {e}") from None
                n_run = len(manifest.get("resumed", [])) + 1 if manifest is not None else 0
                fseed = int(cfg["seed"]) if a.fault_seed is None else a.fault_seed
                if fseed < 0:
                    raise UserError(f"--fault-seed must be >= 0, got {fseed}")
                faults = FaultInjector(rates, seed=[fseed, n_run, 0xFA17])
            rig = SimRig(bench, camera=a.camera, realtime=a.realtime, settle_s=a.settle, faults=faults)
            camera, stage, mapping, cover = rig.camera, rig.stage, rig.mapping, rig.cover
            if a.light == "none":
                from capture.devices import NoLight
                light = NoLight(bench.views)
            else:
                light = rig.light
            views = bench.views
            extra = {"sim": cfg}
            mask_id, seed = bench.mask_id, bench.seed
            on_frame = rig.on_frame
        else:
            from capture.acquire import Cover
            from capture.open import open_camera, open_light, open_stage

            camera = open_camera(a.camera, cfa=a.cfa, black_level=a.black, white_level=a.white,
                                 exposure=0.05 if a.exposure is None else a.exposure, gain=a.gain, trigger=a.trigger,
                                 timeout_s=a.tether_timeout)
            stage = open_stage(a.stage, resolution_um=a.stage_resolution_um,
                               settle_s=0.05 if a.settle is None else a.settle)
            light = open_light(a.light, (U, V))
            res = stage.resolution_um
            mapping = StageMapping(resolution_um=(res[0], res[1]), mask_pitch_um=a.mask_pitch_um,
                                   zero_um=_pair(a.mask_zero_um, "--mask-zero-um"))
            cover = Cover()
            views, extra, mask_id, seed, on_frame = (U, V), {}, "", None, None
        if manifest is not None:
            from capture.plans import StageMapping as SM
            mapping = SM.from_json(manifest.get("stage_to_mask", mapping.to_json()))
        if rig is not None and rig.bench.optics_info is not None and manifest is None and a.plan == "calibration" \
                and a.flat_exposure is None:
            # the flat panel lights every colour at once: a learned CFA passes up to Σ_c t_c (Bayer: 1) of it
            from capture.plans import CALIBRATION_EXPOSURE
            brightest = float(rig.bench.cfa.sum(-1).max())
            base = (CALIBRATION_EXPOSURE if a.exposure is None else a.exposure) * 2.0 / (views[0] * views[1])
            a.flat_exposure = round(base / max(brightest, 1.0), 6)
        plan = _build_plan(a, mapping, views, manifest)
        if a.plan == "calibration" and manifest is None and a.light == "none":
            raise UserError("the calibration plan needs a light source (--light sim or hid)")
        camera.set_gain(a.gain)
        session = acquire(out, plan, camera, stage, light, mapping, resume=a.resume, progress=not a.no_progress,
                          cover=cover, meta={"mask_id": mask_id, "seed": seed, "devices": extra}, on_frame=on_frame,
                          stats=stats)
        if rig is not None and a.truth:
            rig.export_truth(truth, session)
        if out != final:
            atomic.swap_in(out, final)
            out = final
    except BaseException:
        if out != final and out.exists():
            print(f"lfcam capture: the new session is incomplete in {out} (resume it there with --resume); "
                  f"{final} is untouched", file=sys.stderr)
        raise
    finally:
        if rig is not None:
            rig.close()
    problems = verify_session(out)
    kept = f", {stats.frames_kept} kept from before" if stats.frames_kept else ""
    print(f"session {out}: {plan.kind} plan, {plan.n_frames} frames ({stats.frames_taken} taken{kept}), "
          f"N = {len(plan.positions_um)} positions; {'verified OK' if not problems else 'PROBLEMS:'}")
    for p in problems:
        print(f"  {p}", file=sys.stderr)
    if a.truth:
        print(f"truth written to {a.truth}/ (calibration.npz, lightfield.npz, sensor_defects.npz, mask.npz, light.json)")
    return 0 if not problems else 1
