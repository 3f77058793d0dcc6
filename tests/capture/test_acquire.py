"""Sessions from plans on the simulated rig: verified, resumable, checksummed, never exposing while BUSY."""
import json
import time

import numpy as np
import pytest

from capture.acquire import AcquireStats, CaptureCancelled, CaptureRunner, acquire, verify_session
from capture.devices import StageError
from capture.engine import CaptureEngine
from capture.plans import calibration_plan, default_positions_um, shots_plan
from lfcam.cli import main
from lfio.session import Session, SessionError
from sim_device.rig import open_sim_rig


@pytest.fixture
def rig():
    r = open_sim_rig(shape=(24, 32), views=(3, 3), seed=4)
    yield r
    r.close()


def _run(rig, out, plan, **kw):
    return acquire(out, plan, rig.camera, rig.stage, rig.light, rig.mapping, cover=rig.cover, progress=False,
                   on_frame=rig.on_frame, meta={"mask_id": rig.bench.mask_id, "seed": rig.bench.seed}, **kw)


def _stop_after(rig, out, plan, n):
    """Run ``plan`` and cancel it after ``n`` frames (as Ctrl-C would)."""
    runner = CaptureRunner(CaptureEngine(rig.camera, rig.stage, rig.light, rig.mapping), cover=rig.cover,
                           progress=False)
    runner.on_frame = lambda step, rec: runner.cancel() if runner.stats.frames_taken + 1 >= n else None
    runner.run(out, plan)


def test_shots_session_is_complete_and_readable(rig, tmp_path):
    plan = shots_plan(default_positions_um(3, rig.mapping), exposure=0.05, frames_per_shot=2)
    s = _run(rig, tmp_path / "s", plan)
    assert verify_session(tmp_path / "s") == []
    assert s.n_shots == 3 and len(s.by_role("shot")) == 6 and len(s.by_role("dark")) == 2
    shots, firsts = Session.open(tmp_path / "s").shots()
    assert shots.shape == (3, 24, 32) and 0.05 < float(np.median(shots)) < 0.9
    m = json.loads((tmp_path / "s" / "session.json").read_text())
    assert m["stage_to_mask"]["mask_pitch_um"] == rig.mapping.mask_pitch_um
    assert {"camera", "stage", "light"} <= set(m["devices"]) and m["devices"]["stage"]["kind"] == "zaber-ascii"
    for n, rec in enumerate(firsts):
        st = rec.stage
        assert st["commanded"] == pytest.approx(list(plan.positions_um[n]))
        assert st["measured"] != st["commanded"]                     # read back, not copied (noise)
        assert st["measured"] == pytest.approx(st["commanded"], abs=0.3)
        assert st["mask_px"] == pytest.approx([3.0 * n, 3.0 * n], abs=0.03)
        assert len(rec.sha256) == 64 and rec.time.endswith("Z")
    assert rig.bench.exposed_while_moving == 0 and rig.emulator.moves_started >= 3
    times = [r.time for r in s.frames]                               # exposure starts, µs resolution
    assert times == sorted(times) and len(set(times)) == len(times)


def test_never_exposes_while_busy(rig, tmp_path):
    class Hasty:
        """A stage wrapper whose moves and waits return at once (a buggy driver)."""
        def __init__(self, s):
            self.s = s

        def __getattr__(self, k):
            return getattr(self.s, k)

        def move_abs(self, pos, wait=True):
            self.s.move_abs(pos, wait=False)

        def wait_idle(self, timeout=None, settle=True):
            pass

    rig.emulator.time_scale = 1.0                                   # slow moves: still BUSY at the shot
    plan = shots_plan([(500.0, 500.0), (900.0, 900.0)], darks=0)
    with pytest.raises(StageError, match="BUSY"):
        acquire(tmp_path / "s", plan, rig.camera, Hasty(rig.stage), rig.light, rig.mapping, cover=rig.cover,
                progress=False)
    assert rig.bench.exposed_while_moving == 0


def test_interrupted_session_resumes_to_a_verified_one(rig, tmp_path):
    out = tmp_path / "c"
    plan = calibration_plan(default_positions_um(2, rig.mapping), (3, 3), exposure=0.1, repeats=1, darks=2)
    with pytest.raises(CaptureCancelled):
        _stop_after(rig, out, plan, 20)
    problems = verify_session(out)
    assert any("incomplete" in p for p in problems) and any("not taken" in p for p in problems)
    before = {r.file: r.sha256 for r in Session.open(out).frames}
    assert len(before) == 20
    (out / "frames" / ".half-written.tif.tmp").write_bytes(b"xx")   # a crash mid-write leaves this
    stats = AcquireStats()
    _run(rig, out, plan, resume=True, stats=stats)
    assert verify_session(out) == []
    after = {r.file: r.sha256 for r in Session.open(out).frames}
    assert len(after) == plan.n_frames and stats.frames_kept == 20
    assert stats.frames_taken == plan.n_frames - 20
    assert all(after[f] == h for f, h in before.items())            # good frames were not retaken
    assert not (out / "frames" / ".half-written.tif.tmp").exists()


def test_bad_checksum_is_detected_and_retaken(rig, tmp_path, capsys):
    out = tmp_path / "s"
    plan = shots_plan(default_positions_um(2, rig.mapping))
    _run(rig, out, plan)
    victim = out / "frames" / "shot_n1_r0.tif"
    data = bytearray(victim.read_bytes())
    data[-1] ^= 0xFF
    victim.write_bytes(bytes(data))
    assert verify_session(out) == ["frames/shot_n1_r0.tif: checksum mismatch"]
    assert main(["verify", str(out)]) == 1
    assert "checksum mismatch" in capsys.readouterr().err
    stats = AcquireStats()
    _run(rig, out, plan, resume=True, stats=stats)
    assert stats.frames_taken == 1 and stats.retaken == ["frames/shot_n1_r0.tif: checksum mismatch"]
    assert verify_session(out) == [] and main(["verify", str(out)]) == 0


def test_resume_with_another_plan_is_refused(rig, tmp_path):
    out = tmp_path / "s"
    _run(rig, out, shots_plan(default_positions_um(1, rig.mapping)))
    with pytest.raises(SessionError, match="different plan"):
        _run(rig, out, shots_plan(default_positions_um(2, rig.mapping)), resume=True)
    with pytest.raises(SessionError, match="already exists"):
        _run(rig, out, shots_plan(default_positions_um(1, rig.mapping)))


def test_manifest_never_names_a_frame_that_is_not_on_disk(rig, tmp_path):
    """At every exposure, each frame the manifest on disk lists exists with its checksum (frames are
    written before the manifest names them), and the manifest catches up with the frames."""
    out = tmp_path / "s"
    plan = shots_plan(default_positions_um(3, rig.mapping), frames_per_shot=2)
    seen = []

    def check(step, rec):
        time.sleep(0.05)           # an exposure's time: the writer (fsync) catches up meanwhile
        if (out / "session.json").exists():
            s = Session.open(out)
            assert [s.check_frame(r) for r in s.frames] == [None] * len(s.frames)
            seen.append(len(s.frames))

    acquire(out, plan, rig.camera, rig.stage, rig.light, rig.mapping, cover=rig.cover, progress=False,
            on_frame=check, manifest_every_s=0.0)
    assert verify_session(out) == []
    assert seen == sorted(seen) and max(seen) >= 3                   # listed while capturing, never unlisted
    final = Session.open(out)
    assert final.complete and len(final.frames) == plan.n_frames


def test_settle_time_runs_from_idle_before_the_exposure(tmp_path):
    """The first exposure after a move starts a full settle time after the stage reported IDLE, even
    though the read-back and the light set-up happen inside that time."""
    settle = 0.03
    r = open_sim_rig(shape=(24, 32), views=(3, 3), seed=4, rig_kw={"settle_s": settle})
    try:
        starts = []
        orig = r.camera.capture
        r.camera.capture = lambda: (starts.append(time.monotonic()), orig())[1]
        n0 = len(r.emulator._intervals)
        plan = shots_plan(default_positions_um(3, r.mapping), darks=0)
        acquire(tmp_path / "s", plan, r.camera, r.stage, r.light, r.mapping, cover=r.cover, progress=False)
        ends = [b for _, b in r.emulator._intervals[n0:]]
        assert len(starts) == 3
        for t in starts:             # the latest move end before each exposure
            last = max(e for e in ends if e <= t)
            assert t - last >= settle - 1e-3
        assert r.bench.exposed_while_moving == 0
    finally:
        r.close()


def test_a_session_that_fails_before_its_first_frame_leaves_nothing(rig, tmp_path):
    class Busy:
        def __init__(self, s):
            self.s = s

        def __getattr__(self, k):
            return getattr(self.s, k)

        def is_busy(self):
            return True

    out = tmp_path / "s"
    with pytest.raises(StageError, match="BUSY"):
        acquire(out, shots_plan(default_positions_um(1, rig.mapping), darks=1), rig.camera, Busy(rig.stage),
                rig.light, rig.mapping, cover=rig.cover, progress=False)
    assert not (out / "session.json").exists() and rig.bench.frames_exposed == 0


def test_a_signal_whose_exception_is_lost_still_stops_the_capture(rig, tmp_path):
    """Found by the soak: SIGTERM's exception raised inside a weakref callback is ignored by Python, and
    the capture ran to its end. The runner's cancel flag, set by the same signal, stops it anyway."""
    import os
    import signal

    lost = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: lost.append(signum))   # raises nothing
    mine = signal.getsignal(signal.SIGTERM)
    try:
        out = tmp_path / "s"
        plan = shots_plan(default_positions_um(3, rig.mapping), frames_per_shot=2, darks=1)
        n = [0]

        def on_frame(step, rec):
            n[0] += 1
            if n[0] == 3:
                os.kill(os.getpid(), signal.SIGTERM)

        with pytest.raises(CaptureCancelled):
            acquire(out, plan, rig.camera, rig.stage, rig.light, rig.mapping, cover=rig.cover, progress=False,
                    on_frame=on_frame)
        assert lost == [signal.SIGTERM]                                # the previous handler still ran
        assert signal.getsignal(signal.SIGTERM) is mine                # and is back in place
        assert len(Session.open(out).frames) == 3 and any("incomplete" in p for p in verify_session(out))
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_the_cover_prompt_asks_once_before_the_darks_and_once_after_them(rig, tmp_path):
    from capture.acquire import Cover

    asked = []
    cover = Cover(prompt=asked.append)
    plan = shots_plan(default_positions_um(2, rig.mapping), exposure=0.02, darks=2)
    taken = []
    acquire(tmp_path / "s", plan, rig.camera, rig.stage, rig.light, rig.mapping, cover=cover, progress=False,
            on_frame=lambda step, rec: taken.append((len(asked), step.role)))
    assert [m.split(" (")[0].split(" and")[0] for m in asked] == ["Cover the lens", "Uncover the lens"]
    assert all(m.endswith("press Enter: ") for m in asked)
    # both darks after the first prompt, every scene shot after the second
    assert [n for n, role in taken if role == "dark"] == [1, 1]
    assert {n for n, role in taken if role != "dark"} == {2}


def test_the_cover_prompt_without_a_terminal_says_how_to_go_on(rig, tmp_path):
    from capture.acquire import Cover

    def no_terminal(msg):
        raise EOFError

    plan = shots_plan(default_positions_um(1, rig.mapping), exposure=0.02, darks=1)
    with pytest.raises(StageError, match="--darks 0"):
        acquire(tmp_path / "s", plan, rig.camera, rig.stage, rig.light, rig.mapping, cover=Cover(prompt=no_terminal),
                progress=False)
