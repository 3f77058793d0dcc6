"""OpenCV camera driver (``cv2.VideoCapture``) for USB / machine-vision cameras.

Reconstruction needs the raw CFA mosaic, so the driver asks for it: ``CAP_PROP_CONVERT_RGB = 0``, and
when frames still come demosaiced, ``CAP_PROP_FORMAT = -1`` (raw mode of the V4L2 backend)
(and, where the backend hands out an undecoded buffer, reshapes a 16-bit raw buffer of H·W
values). A camera that still delivers 3-channel frames (most UVC webcams) can only give
demosaicked, usually tone-mapped colour: the driver then converts each frame to monochrome
(``COLOR_BGR2GRAY``), records the CFA as ``mono`` and logs a warning that the frames are
demosaicked (``accept_demosaicked=False`` refuses such a camera with a
:class:`~capture.devices.CameraError` instead).

OpenCV does not know the sensor's CFA phase or black/white levels: they are given to the
driver (``cfa``, ``black_level``, ``white_level``; defaults: RGGB, 0, full range of the delivered dtype).
Exposure: the driver first turns auto exposure off where the backend allows it
(``CAP_PROP_AUTO_EXPOSURE``: 1 = manual on V4L2, 0.25 on DirectShow / Media Foundation; read
back to check), then sends ``CAP_PROP_EXPOSURE`` = ``seconds × exposure_scale`` (units depend on
the backend; default 10⁴, V4L2's 100 µs units) and reads it back. ``bits`` is the sample depth
(given, else 16 for uint16 frames and 8 for uint8).
"""
from __future__ import annotations

import logging
from typing import Any, Callable, cast

import numpy as np

from capture.devices import CameraError, ExposureGainState

_logger = logging.getLogger(__name__)

# CAP_PROP_AUTO_EXPOSURE values that mean "manual", per backend (OpenCV passes V4L2's menu value
# through: 1 = V4L2_EXPOSURE_MANUAL, while 0 would be auto; DirectShow/MSMF use 0.25 / 0.75)
MANUAL_EXPOSURE = {"V4L2": (1.0,), "DSHOW": (0.25,), "MSMF": (0.25,)}
MANUAL_EXPOSURE_DEFAULT = (1.0, 0.25)


class _Demosaiced(CameraError):
    """The backend delivered 3-channel (demosaiced) frames."""


class OpenCVCamera(ExposureGainState):
    """A :class:`capture.devices.Camera` on ``cv2.VideoCapture(index[, backend])``.

    ``capture_factory(index)`` (or ``capture_factory(index, backend)``) makes the capture object
    (default ``cv2.VideoCapture``); anything with ``isOpened``, ``set``, ``get``, ``read`` and
    ``release`` works.
    """

    def __init__(self, index: int | str = 0, cfa: str = "RGGB", black_level: float = 0.0,
                 white_level: float | None = None, bits: int | None = None, backend: int | None = None,
                 exposure: float | None = None, gain: float | None = None, exposure_scale: float = 1e4,
                 capture_factory: Callable[..., Any] | None = None, accept_demosaicked: bool = True):
        import cv2

        self._cv2 = cv2
        factory = capture_factory or cv2.VideoCapture
        self.index = index
        self._cap = factory(index) if backend is None else factory(index, backend)
        if self._cap is None or not self._cap.isOpened():
            raise CameraError(f"OpenCV camera {index}: cannot open it (no such device, in use by another "
                              f"program, or no permission on /dev/video*)")
        self._cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        self.raw_mode = "convert_rgb=0"
        self.exposure_scale = exposure_scale
        self._exposure = float("nan")
        self._gain = 1.0
        self.exposure_settable = True
        self.demosaicked = False
        self.auto_exposure_off = self._manual_exposure()
        if not self.auto_exposure_off:
            _logger.warning("OpenCV camera %s: could not turn auto exposure off (CAP_PROP_AUTO_EXPOSURE); "
                            "the camera may change its exposure between darks, flats and shots", index)
        if exposure is not None:
            self.set_exposure(exposure)
        if gain is not None:
            self.set_gain(gain)
        try:
            probe = self._read()
        except _Demosaiced:
            # some backends (V4L2) hand out the undecoded buffer only in raw mode: CAP_PROP_FORMAT = -1
            try:
                if not self._cap.set(cv2.CAP_PROP_FORMAT, -1):
                    raise
                self.raw_mode = "format=-1"
                probe = self._read()
            except _Demosaiced:
                if not accept_demosaicked:
                    raise
                self.demosaicked = True
                self.raw_mode = "demosaicked"
                probe = self._read()
                _logger.warning(
                    "OpenCV camera %s delivers demosaicked colour frames, not the raw Bayer mosaic: they are "
                    "converted to monochrome and the CFA is taken as 'mono'. The colour code of the mask is "
                    "then blurred by the camera's demosaicking and tone curve, so expect lower quality; use a "
                    "raw pixel format (BA81, RG16, ...) or the tethered RAW driver if the camera has one.", index)
        self._shape = probe.shape
        self._dtype = probe.dtype
        self._cfa = "mono" if self.demosaicked else cfa.upper()
        self._bits = bits or (16 if probe.dtype == np.uint16 else 8)
        self._black = float(black_level)
        self._white = float(white_level if white_level is not None else 2 ** self._bits - 1)

    def _manual_exposure(self) -> bool:
        """Turn the camera's auto exposure off; True when the backend reads the manual value back."""
        cv2 = self._cv2
        try:
            backend = str(self._cap.getBackendName()).upper()
        except (AttributeError, cv2.error) as e:   # no getBackendName (older OpenCV, fakes) or the backend refuses
            _logger.debug("OpenCV camera: no backend name (%s)", e)
            backend = ""
        for value in MANUAL_EXPOSURE.get(backend, MANUAL_EXPOSURE_DEFAULT):
            if self._cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, value) and \
                    abs(self._cap.get(cv2.CAP_PROP_AUTO_EXPOSURE) - value) < 1e-6:
                return True
        return False

    def _read(self) -> np.ndarray:
        ok, frame = self._cap.read()
        if not ok or frame is None:
            raise CameraError(f"OpenCV camera {self.index}: no frame (camera unplugged or stream stopped)")
        frame = np.asarray(frame)
        if frame.ndim == 3 and frame.shape[2] == 1:
            frame = frame[:, :, 0]
        if frame.ndim == 3 and self.demosaicked:
            frame = self._cv2.cvtColor(frame[:, :, :3], self._cv2.COLOR_BGR2GRAY)
        if frame.ndim == 3:
            raise _Demosaiced(f"OpenCV camera {self.index}: the camera/backend only delivers demosaiced "
                              f"{frame.shape[2]}-channel colour frames, even with CAP_PROP_CONVERT_RGB=0; "
                              f"reconstruction needs the raw Bayer mosaic (use a raw/Bayer pixel format such "
                              f"as BA81/RG16 or the tethered RAW driver)")
        if frame.ndim == 1 or (frame.ndim == 2 and frame.shape[0] == 1):
            H = int(self._cap.get(self._cv2.CAP_PROP_FRAME_HEIGHT))
            W = int(self._cap.get(self._cv2.CAP_PROP_FRAME_WIDTH))
            buf = frame.reshape(-1).view(np.uint8)
            if buf.size == 2 * H * W:
                frame = buf.view("<u2").reshape(H, W)
            elif buf.size == H * W:
                frame = buf.reshape(H, W)
            else:
                raise CameraError(f"OpenCV camera {self.index}: raw buffer of {buf.size} bytes does not match "
                                  f"{H}x{W} 8- or 16-bit pixels")
        if frame.dtype not in (np.uint8, np.uint16):
            raise CameraError(f"OpenCV camera {self.index}: unsupported pixel type {frame.dtype}")
        return frame

    # -- Camera interface -------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return cast("tuple[int, int]", tuple(self._shape))

    @property
    def cfa(self) -> str:
        return self._cfa

    @property
    def black_level(self) -> float:
        return self._black

    @property
    def white_level(self) -> float:
        return self._white

    @property
    def bits(self) -> int:
        return self._bits

    def set_exposure(self, seconds: float) -> None:
        cv2 = self._cv2
        ok = self._cap.set(cv2.CAP_PROP_EXPOSURE, seconds * self.exposure_scale)
        got = self._cap.get(cv2.CAP_PROP_EXPOSURE)
        if not ok or got <= 0:
            self.exposure_settable = False
            self._exposure = float(seconds)   # as asked; the camera's own auto exposure may differ
            return
        self._exposure = float(got) / self.exposure_scale

    def set_gain(self, gain: float) -> None:
        ok = self._cap.set(self._cv2.CAP_PROP_GAIN, gain)
        self._gain = float(self._cap.get(self._cv2.CAP_PROP_GAIN)) if ok else float(gain)

    def capture(self) -> np.ndarray:
        f = self._read()
        if f.shape != self._shape:
            raise CameraError(f"OpenCV camera {self.index}: frame size changed from {self._shape} to {f.shape}")
        return f.astype(np.uint16)

    def capture_average(self, k: int) -> np.ndarray:
        return cast(np.ndarray, np.mean([self.capture().astype(np.float64) for _ in range(k)], axis=0).astype(np.float32))

    def info(self) -> dict[str, Any]:
        return {"kind": "opencv", "index": self.index, "shape": list(self._shape), "dtype": str(self._dtype),
                "cfa": self._cfa, "black_level": self._black, "white_level": self._white,
                "bits": self._bits, "exposure_scale": self.exposure_scale,
                "exposure_settable": self.exposure_settable, "auto_exposure_off": self.auto_exposure_off,
                "raw_mode": self.raw_mode, "demosaicked": self.demosaicked}

    def close(self) -> None:
        try:
            self._cap.release()
        except (AttributeError, self._cv2.error) as e:   # no release (fakes), or the driver fails while closing
            _logger.debug("OpenCV camera: release failed (%s)", e)
