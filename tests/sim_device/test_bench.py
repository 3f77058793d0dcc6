"""The simulated bench against the forward model (optics): calibration frames match the noiseless
prediction to within the Eq. 36 noise; exposure scales signal and shot noise; defects; truth export."""
import time

import numpy as np
import pytest
import torch

from capture.acquire import acquire
from capture.plans import calibration_plan, default_positions_um
from lfio import calibration as calib_io
from lfio.session import Session
from optics import modulation, noise
from sim_device.bench import Bench
from sim_device.rig import open_sim_rig
from sim_device.zaber_emulator import ZaberEmulator


@pytest.fixture(scope="module")
def calib(tmp_path_factory):
    """A calibration session (3x3 views, 2 positions, 2 repeats) and its truth."""
    root = tmp_path_factory.mktemp("cal")
    rig = open_sim_rig(shape=(24, 32), views=(3, 3), seed=7)
    plan = calibration_plan(default_positions_um(2, rig.mapping), (3, 3), exposure=0.2, repeats=2, darks=4)
    acquire(root / "s", plan, rig.camera, rig.stage, rig.light, rig.mapping, cover=rig.cover, progress=False,
            on_frame=rig.on_frame)
    s = Session.open(root / "s")
    rig.export_truth(root / "truth", s)
    yield rig, s, calib_io.load(root / "truth" / "calibration.npz")
    rig.close()


def test_calibration_frames_match_the_forward_model(calib):
    rig, s, cal = calib
    b = rig.bench
    sn = noise.SensorNoise(bits=b.sensor.bits, full_well=b.sensor.full_well, read_noise=b.sensor.read_noise)
    good = ~cal.bad_pixels
    zs, checked = [], 0
    for rec in s.frames:
        if rec.role not in ("point", "flat"):
            continue
        I_meas = (s.read_frame(rec) - b.black_map) / (s.sensor.white_level - s.sensor.black_level)
        psi = cal.psi[rec.shot] * rec.exposure                                # per unit exposure → this one
        if rec.role == "flat":
            I_pred = psi.sum((0, 1, 4))                                      # radiance 1 everywhere
        else:
            u, v = rec.light["view"]
            c = "RGB".index(rec.light["colour"])
            I_pred = psi[u, v, :, :, c] * b.led_gain[u, v, c]                # the (unknown) LED gain
        var = noise.variance(torch.from_numpy(I_pred), sn).numpy()
        sel = good & (I_pred > 0.02)                                          # away from the 0-clip of Eq. 36
        zs.append(((I_meas - I_pred) / np.sqrt(var))[sel])
        checked += 1
    z = np.concatenate(zs)
    assert checked == 2 * (1 + 9 * 3) * 2 and z.size > 5000
    assert abs(z.mean()) < 0.05 and 0.9 < z.std() < 1.1                     # within the noise, no bias
    # a wrong prediction (LED gains ignored) is clearly rejected by the same test: take the green
    # point frame whose LED gain is furthest from 1 (the seed gives one more than 5 % away)
    rec = max((r for r in s.by_role("point") if r.light["colour"] == "G"),
              key=lambda r: abs(b.led_gain[r.light["view"][0], r.light["view"][1], 1] - 1))
    u, v = rec.light["view"]
    assert abs(b.led_gain[u, v, 1] - 1) > 0.05
    I_meas = (s.read_frame(rec) - b.black_map) / (s.sensor.white_level - s.sensor.black_level)
    wrong = cal.psi[rec.shot][u, v, :, :, 1] * rec.exposure
    right = wrong * b.led_gain[u, v, 1]
    sel = good & (right > 0.02)
    assert np.abs(I_meas - wrong)[sel].mean() > 1.5 * np.abs(I_meas - right)[sel].mean()


def test_truth_psi_is_the_optics_model_at_the_true_positions(calib):
    rig, s, cal = calib
    b = rig.bench
    assert cal.psi.shape == (2, 3, 3, 24, 32, 3) and cal.meta["exposure"] == 1.0 and cal.meta["truth"]
    offs = [tuple(p["mask_px"]) for p in cal.meta["stage_positions"]]
    assert offs[1][0] - offs[0][0] == pytest.approx(3.0, abs=0.02)          # 3 mask px per default step
    raw = modulation.interpolated(b.mask, b.views, b.cfa, b.geometry(offs)).numpy()
    resp = b.vignetting * b.prnu * ~b.dead
    assert np.allclose(cal.psi, raw * resp[None, None, None, :, :, None], atol=1e-6)
    assert (cal.psi[:, :, :, b.dead] == 0).all() and cal.bad_pixels[b.hot].all()
    # flat frames see Σψ: uniform white radiance over the aperture
    rec = s.by_role("flat")[0]
    dn = np.mean([s.read_frame(r) for r in s.by_role("flat") if r.shot == rec.shot], axis=0)
    pred = b.black_map + cal.psi[rec.shot].sum((0, 1, 4)) * rec.exposure * b.sensor.levels
    good = ~cal.bad_pixels
    assert np.abs(dn - pred)[good].mean() < 0.02 * (pred - b.black_map)[good].mean()


def test_exposure_scales_signal_and_shot_noise():
    b = Bench(shape=(24, 32), views=(3, 3), seed=3, sensor=None)
    b.set_led(b.views[0] * b.views[1] + 1, (255, 255, 255))                 # flat panel
    frames = {t: np.array([b.expose(t).astype(float) for _ in range(30)]) for t in (0.01, 0.04)}
    good = ~(b.hot | b.dead)
    sig = {t: (f.mean(0) - b.black_map)[good] for t, f in frames.items()}
    ratio = np.median(sig[0.04] / sig[0.01])
    assert ratio == pytest.approx(4.0, rel=0.03)
    var = {t: f.var(0, ddof=1)[good] for t, f in frames.items()}
    read_dn2 = (b.sensor.read_noise * b.sensor.levels / b.sensor.full_well) ** 2
    shot = {t: np.median(var[t]) - read_dn2 for t in var}
    assert shot[0.04] / shot[0.01] == pytest.approx(4.0, rel=0.25)          # Poisson: variance ∝ signal


def test_defects_and_led_gains():
    b = Bench(shape=(24, 32), views=(5, 5), seed=5)
    assert b.hot.sum() == 4 and b.dead.sum() == 3 and not (b.hot & b.dead).any()
    b.covered = True
    dark = b.expose(1.0).astype(float)
    assert (dark[b.dead] == b.black_map[b.dead]).all()
    assert dark[b.hot].min() > dark[~b.hot].max()                            # hot pixels glow in darks
    assert 0.8 <= b.led_gain.min() and b.led_gain.max() <= 1.2 and b.led_gain.std() > 0.05
    assert b.vignetting[12, 16] > b.vignetting[0, 0]                          # darker corners


def test_emulator_move_time_follows_velocity():
    emu = ZaberEmulator(velocity=20000, accel=200000, time_scale=1.0, homed=True, start_steps=0)
    try:
        emu.handle("/1 1 move abs 4000")
        t0 = time.monotonic()
        while emu.moving():
            time.sleep(0.002)
        dt = time.monotonic() - t0
        expected = 4000 / 20000 + 20000 / 200000                              # trapezoid: d/v + v/a
        assert dt == pytest.approx(expected, abs=0.03)
        assert emu.motor_position_steps()[0] == pytest.approx(4000, abs=4)
        assert emu.true_position_steps()[0] == pytest.approx(4000 - emu.backlash / 2, abs=4)
        assert emu.handle("/1 1 move abs 999999")[0].endswith("BADDATA")     # beyond limit.max
    finally:
        emu.close()


def test_learned_optics_give_the_bench_their_cfa_tile_and_mask_instance():
    from optics import cfa as cfa_mod
    from optics.learned import LearnedOptics

    optics = LearnedOptics("interpolated", seed=4, view_shift=(6.0, 6.0))
    b = Bench(shape=(24, 32), views=(3, 3), seed=2, optics=optics, optics_seed=5,
              optics_source={"model": "m.safetensors", "sha256": "ab" * 32})
    tile = optics.cfa.tile.detach()
    assert b.cfa_name == cfa_mod.periodic_spec(tile) and b.sensor_info().cfa == b.cfa_name
    assert torch.allclose(b.cfa[4:8, 8:12], tile, atol=5e-7)            # the tile, repeated over the sensor
    assert b.view_shift == (6.0, 6.0)
    assert torch.equal(b.mask, optics.mask_instance(b.mask_shape, 5))     # the instance of seed 5, 16-bit values
    dn = b.mask.double() * 65535
    assert float((dn - torch.round(dn)).abs().max()) < 0.01                # float32 of k / 65535
    assert b.mask_id == "learned-abababababab-mask-5"
    assert b.info()["optics"]["mask_seed"] == 5 and b.info()["cfa"] == b.cfa_name
    # ψ is this mask through this CFA (the bench's own interpolated optics)
    psi = b.psi_mask((0.0, 0.0))
    want = modulation.interpolated(b.mask, (3, 3), b.cfa, b.geometry([(0.0, 0.0)]))[0]
    assert torch.allclose(psi, want)
    assert (psi > 0).all()                                               # every pixel passes every colour
    other = Bench(shape=(24, 32), views=(3, 3), seed=2, optics=optics, optics_seed=6)
    assert not torch.equal(other.mask, b.mask) and other.mask_id == "learned-mask-6"
