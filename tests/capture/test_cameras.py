"""OpenCV and tethered-RAW drivers on the simulated camera; the rawpy path on real DNG files."""
import time

import numpy as np
import pytest

from capture.devices import CameraError, DeviceTimeout
from capture.opencv_camera import OpenCVCamera
from capture.tethered import TetheredRawCamera, read_raw
from sim_device.bench import Bench, SensorModel
from sim_device.camera import SimTetheredShooter, SimVideoCapture, write_dng


@pytest.fixture(scope="module")
def bench():
    return Bench(shape=(24, 32), views=(3, 3), seed=2, sensor=SensorModel(black_level=(512, 510, 514, 511)))


def test_opencv_driver_gets_the_raw_mosaic(bench):
    cap = SimVideoCapture(bench)
    cam = OpenCVCamera(0, cfa="RGGB", black_level=512, white_level=bench.white_level, bits=14, exposure=0.02,
                       capture_factory=lambda i: cap)
    import cv2
    assert cap.get(cv2.CAP_PROP_CONVERT_RGB) == 0                   # the driver asked for raw
    assert cam.exposure == pytest.approx(0.02) and cap.cam.exposure == pytest.approx(0.02)
    f = cam.capture()
    assert f.dtype == np.uint16 and f.shape == (24, 32) and cam.shape == (24, 32)
    bench.covered = True
    dark = cam.capture_average(4)
    bench.covered = False
    # Eq. 36 clips electrons at 0, so a dark frame sits a little above black (σ_rd·0.4 e⁻ ≈ 13 DN)
    med = np.median(dark - bench.black_map)
    assert 5 < med < 25


def test_opencv_refuses_demosaiced_only_camera_when_asked_to(bench):
    with pytest.raises(CameraError, match="demosaiced"):
        OpenCVCamera(0, capture_factory=lambda i: SimVideoCapture(bench, raw=False), accept_demosaicked=False)


def test_opencv_takes_demosaicked_frames_as_mono_with_a_warning(bench, caplog):
    import cv2

    cap = SimVideoCapture(bench, raw=False)
    with caplog.at_level("WARNING", logger="capture.opencv_camera"):
        cam = OpenCVCamera(0, capture_factory=lambda i: cap)
    assert "demosaicked colour frames" in caplog.text and "monochrome" in caplog.text
    assert cam.cfa == "mono" and cam.info()["demosaicked"] and cam.bits == 8
    f = cam.capture()
    assert f.shape == (24, 32) and f.dtype == np.uint16
    ok, bgr = SimVideoCapture(bench, raw=False).read()          # what the camera sent, for comparison
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float64)
    assert abs(np.median(f) - np.median(grey)) < 20               # the same scene, as luma, in 8 bits


class V4L2Capture(SimVideoCapture):
    """A fake V4L2 VideoCapture: auto exposure is a menu (3 = aperture priority, 1 = manual), and
    CAP_PROP_EXPOSURE is ignored while auto exposure is on, as uvcvideo does."""

    def __init__(self, bench, manual_allowed=True, **kw):
        super().__init__(bench, **kw)
        import cv2

        self.props[cv2.CAP_PROP_AUTO_EXPOSURE] = 3.0
        self.manual_allowed = manual_allowed
        self.sets = []

    def getBackendName(self):  # noqa: N802 (OpenCV's name)
        return "V4L2"

    def set(self, prop, value):
        import cv2

        self.sets.append((prop, value))
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:
            if value not in (1.0, 3.0) or (value == 1.0 and not self.manual_allowed):
                return False
            self.props[prop] = float(value)
            return True
        if prop == cv2.CAP_PROP_EXPOSURE and self.props[cv2.CAP_PROP_AUTO_EXPOSURE] != 1.0:
            return False
        return super().set(prop, value)


def test_opencv_turns_auto_exposure_off_before_setting_the_exposure(bench):
    import cv2

    cap = V4L2Capture(bench)
    cam = OpenCVCamera(0, exposure=0.01, capture_factory=lambda i: cap)
    props = [p for p, _ in cap.sets]
    assert props.index(cv2.CAP_PROP_AUTO_EXPOSURE) < props.index(cv2.CAP_PROP_EXPOSURE)
    assert (cv2.CAP_PROP_AUTO_EXPOSURE, 1.0) in cap.sets and (cv2.CAP_PROP_AUTO_EXPOSURE, 0.25) not in cap.sets
    assert cam.auto_exposure_off and cam.exposure_settable and cam.exposure == pytest.approx(0.01)
    assert cap.cam.exposure == pytest.approx(0.01)
    assert cam.info()["bits"] == cam.bits == 16


def test_opencv_warns_when_auto_exposure_stays_on(bench, caplog):
    with caplog.at_level("WARNING", logger="capture.opencv_camera"):
        cam = OpenCVCamera(0, exposure=0.01, capture_factory=lambda i: V4L2Capture(bench, manual_allowed=False))
    assert "auto exposure off" in caplog.text
    assert not cam.auto_exposure_off and not cam.exposure_settable


def test_opencv_falls_back_to_the_raw_format_mode(bench):
    """A backend that demosaics even with CONVERT_RGB = 0 but gives the buffer with CAP_PROP_FORMAT = -1."""
    import cv2
    cap = SimVideoCapture(bench, raw="format")
    cam = OpenCVCamera(0, capture_factory=lambda i: cap)
    assert cap.get(cv2.CAP_PROP_FORMAT) == -1 and cam.info()["raw_mode"] == "format=-1"
    f = cam.capture()
    assert f.dtype == np.uint16 and f.shape == (24, 32) and cam.bits == 16
    assert 400 < np.median(f) < 16000                               # DN around the black level + signal, not bytes


def test_opencv_raw_buffer_is_reshaped(bench):
    class Buffer(SimVideoCapture):
        def read(self):
            ok, f = super().read()
            return ok, f.reshape(1, -1).view(np.uint8)               # undecoded 16-bit buffer

    cam = OpenCVCamera(0, capture_factory=lambda i: Buffer(bench))
    assert cam.capture().shape == (24, 32)


def test_dng_round_trip_with_per_colour_black(tmp_path):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="22x22"):
        write_dng(tmp_path / "tiny.dng", np.zeros((12, 18), np.uint16))
    for cfa in ("RGGB", "GRBG", "GBRG", "BGGR"):
        mosaic = rng.integers(0, 16895, (22, 30)).astype(np.uint16)
        p = tmp_path / f"{cfa}.dng"
        write_dng(p, mosaic, cfa, (512, 510, 514, 511), 16895)
        f = read_raw(p)
        assert np.array_equal(f.mosaic, mosaic), cfa               # bit-exact
        assert f.cfa == cfa and f.white == 16895
        # black per colour index, mapped back to the tile positions
        assert [f.black_per_colour[c] for c in f.colors[:2, :2].reshape(-1)] == [512, 510, 514, 511]
        assert np.allclose(f.black_map[:2, :2], [[512, 510], [514, 511]])
        norm = f.normalise()
        expect = (mosaic - f.black_map) / (16895 - f.black_map)
        assert np.allclose(norm, expect, atol=1e-6)


def test_tethered_waits_for_a_complete_new_file(bench, tmp_path):
    shooter = SimTetheredShooter(bench, tmp_path, write_delay_s=0.15, background=True)
    (tmp_path / "notes.txt").write_text("not a raw file")
    cam = TetheredRawCamera(tmp_path, trigger=shooter, exposure=0.03, timeout_s=5, stable_s=0.02)
    t0 = time.monotonic()
    f = cam.capture()
    assert time.monotonic() - t0 >= 0.15                            # did not read the half-written file
    assert f.shape == (24, 32) and f.dtype == np.uint16
    assert cam.cfa == "RGGB" and cam.white_level == bench.white_level
    assert cam.black_level == pytest.approx(bench.black_level)
    assert cam.info()["black_level_per_cfa"] == [512, 510, 514, 511]
    assert shooter.cam.exposure == pytest.approx(0.03)              # the trigger got the exposure
    f2 = cam.capture()
    assert cam.files_read == 2 and not np.array_equal(f, f2)        # a new file each time


def test_tethered_frame_equals_what_the_bench_rendered(bench, tmp_path):
    """The mosaic the driver reads is bit-exactly what the simulated camera exposed."""
    got = {}

    class Spy(SimTetheredShooter):
        def __call__(self, exposure, gain=1.0):
            orig = self.cam.capture
            self.cam.capture = lambda: got.setdefault("m", orig())
            return super().__call__(exposure, gain)

    cam = TetheredRawCamera(tmp_path, trigger=Spy(bench, tmp_path), stable_s=0.0)
    assert np.array_equal(cam.capture(), got["m"])


def test_tethered_timeout(tmp_path):
    cam = TetheredRawCamera(tmp_path, trigger=lambda e, g: None, timeout_s=0.2)
    with pytest.raises(DeviceTimeout, match="no complete new RAW file"):
        cam.capture()
    with pytest.raises(CameraError, match="not a folder"):
        TetheredRawCamera(tmp_path / "missing")


def test_shutter_speeds_are_written_as_cameras_name_them():
    from capture.tethered import shutter_speed

    assert shutter_speed(0.05) == "1/20"
    assert shutter_speed(1 / 4000) == "1/4000"
    assert shutter_speed(0.0166) == "1/60"
    assert shutter_speed(0.3) == "0.3" and shutter_speed(1.0) == "1" and shutter_speed(2.5) == "2.5"
    assert shutter_speed(30) == "30"
    with pytest.raises(ValueError):
        shutter_speed(0)


def test_shutter_speed_snaps_to_the_cameras_own_list():
    from capture.tethered import parse_gphoto2_choices, shutter_speed

    listing = ("Label: Shutter Speed\nReadonly: 0\nType: RADIO\nCurrent: 1/60\n"
               "Choice: 0 bulb\nChoice: 1 30\nChoice: 2 0.3\nChoice: 3 1/4\nChoice: 4 1/15\nChoice: 5 1/20\n"
               "Choice: 6 1/25\nChoice: 7 1/60\nEND\n")
    choices = parse_gphoto2_choices(listing)
    assert choices == ["bulb", "30", "0.3", "1/4", "1/15", "1/20", "1/25", "1/60"]
    assert shutter_speed(0.05, choices) == "1/20"
    assert shutter_speed(0.045, choices) == "1/20"          # nearest in stops, never "bulb"
    assert shutter_speed(0.5, choices) == "0.3"
    assert shutter_speed(100, choices) == "30"


FAKE_GPHOTO2 = r'''#!{python}
"""A stand-in for gphoto2 --capture-image-and-download: "shoots" the DNG prepared for the
shutter speed asked and writes it where --filename says (standard library only: fast)."""
import shutil, sys, time
args = sys.argv[1:]
with open({log!r}, "a") as f:
    f.write(" ".join(args) + "\n")
assert "--capture-image-and-download" in args
n = len(open({log!r}).readlines())
name = time.strftime(args[args.index("--filename") + 1].replace("%n", str(n)).replace("%C", "dng"))
speed = [a.split("=", 1)[1] for a in args if a.startswith("shutterspeed=")][0]
shutil.copy({shots!r} + "/" + speed.replace("/", "_") + ".dng", name + ".part")
shutil.move(name + ".part", name)
'''


def test_the_gphoto2_recipe_downloads_into_the_watched_folder(tmp_path, monkeypatch):
    import os
    import sys

    bindir, watched, shots, log = tmp_path / "bin", tmp_path / "tether", tmp_path / "shots", tmp_path / "calls.txt"
    for d in (bindir, watched, shots):
        d.mkdir()
    for speed, level in (("1_20", 3000), ("1_4", 15000)):     # what the camera gives at each shutter speed
        write_dng(shots / f"{speed}.dng", np.full((24, 32), level, np.uint16), "RGGB", (0, 0, 0, 0), 65535)
    script = bindir / "gphoto2"
    script.write_text(FAKE_GPHOTO2.format(python=sys.executable, log=str(log), shots=str(shots)))
    script.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bindir}{os.pathsep}{os.environ['PATH']}")
    trigger = ("gphoto2 --set-config shutterspeed={shutter} --set-config iso={iso} "
               f"--capture-image-and-download --filename {watched}/lfcam-%Y%m%d-%H%M%S-%n.%C")
    cam = TetheredRawCamera(watched, trigger=trigger, exposure=0.05, gain=2.0, timeout_s=20, stable_s=0.0)
    f = cam.capture()
    assert "shutterspeed=1/20 --set-config iso=200 --capture-image-and-download" in log.read_text()
    assert f.shape == (24, 32) and int(f[0, 0]) == 3000            # the shot at the shutter speed we asked for
    cam.set_exposure(0.25)
    assert int(cam.capture()[0, 0]) == 15000 and "shutterspeed=1/4 " in log.read_text()
    assert len(list(watched.glob("lfcam-*.dng"))) == 2


def test_a_trigger_that_hangs_or_is_missing_is_a_clear_error(tmp_path):
    cam = TetheredRawCamera(tmp_path, trigger="sleep 5", timeout_s=0.3)
    with pytest.raises(DeviceTimeout, match="--tether-timeout"):
        cam.capture()
    with pytest.raises(CameraError, match="program not found"):
        TetheredRawCamera(tmp_path, trigger="no-such-gphoto2-here --capture-image-and-download").capture()
    with pytest.raises(CameraError, match="unknown field"):
        TetheredRawCamera(tmp_path, trigger="gphoto2 {shutterspeed}").capture()


def test_tether_timeout_reaches_the_driver(tmp_path):
    from capture.open import open_camera
    from lfcam.cli import build_parser

    a = build_parser().parse_args(["capture", "--camera", f"tethered:{tmp_path}", "--tether-timeout", "75",
                                   "--out", str(tmp_path / "s")])
    cam = open_camera(a.camera, trigger=a.trigger, timeout_s=a.tether_timeout)
    assert cam.timeout_s == 75.0


def test_opencv_close_logs_a_failing_release_and_lets_other_errors_through(bench, caplog):
    import cv2

    class Failing(SimVideoCapture):
        error: BaseException = cv2.error("release failed")

        def release(self):
            raise self.error

    cap = Failing(bench)
    cam = OpenCVCamera(0, capture_factory=lambda i: cap)
    with caplog.at_level("DEBUG", logger="capture.opencv_camera"):
        cam.close()                                          # OpenCV's own error: logged, not raised
    assert "release failed" in caplog.text
    cap.error = RuntimeError("a bug")
    with pytest.raises(RuntimeError, match="a bug"):          # anything else is not swallowed
        cam.close()
