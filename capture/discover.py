"""What is plugged in: serial ports, cameras and HID lights, and the lfcam spec for each.

Each ``list_*`` function returns plain dicts (JSON-ready) and never raises for a missing
library or a device that does not answer: the problem is reported in the entry (``error``)
or as a one-entry list with ``error``, so one broken bus does not hide the others.

* serial ports (pyserial ``list_ports.comports``): Zaber is flagged by USB vendor id 0x2939;
  an FTDI FT232R (0403:6001, inside older Zaber devices and their USB adapters) is "maybe";
  a port this user may not open says so (Linux: the ``dialout`` group).
* OpenCV cameras: the indices of ``/dev/video*`` on Linux (else 0 … ``max_index`` − 1), each opened,
  read once and released: frame size, channels, dtype, FOURCC, backend.
* tethered cameras: ``gphoto2 --auto-detect`` when gphoto2 is on PATH.
* HID devices (hidapi ``enumerate``): the blink(1)-style light (27b8:01ed) is flagged.
"""
from __future__ import annotations

import glob
import logging
import os
import re
import shutil
import subprocess
import sys
from typing import Any, Callable

_logger = logging.getLogger(__name__)

ZABER_VID = 0x2939
FTDI_FT232R = (0x0403, 0x6001)


def _hex(x: object) -> str | None:
    return f"{x:04x}" if isinstance(x, int) else None


def list_serial(comports: Callable[..., Any] | None = None) -> list[dict[str, Any]]:
    """Serial ports with USB ids and a Zaber flag (``zaber``: "yes", "maybe" or "no")."""
    if comports is None:
        try:
            from serial.tools import list_ports
        except ImportError as e:
            return [{"error": f"pyserial is not installed ({e})"}]
        comports = list_ports.comports
    try:
        ports = sorted(comports(), key=lambda p: p.device)
    except Exception as e:
        return [{"error": f"pyserial could not list the ports ({e})"}]
    out = []
    for p in ports:
        vid, pid = getattr(p, "vid", None), getattr(p, "pid", None)
        zaber = "yes" if vid == ZABER_VID else "maybe" if (vid, pid) == FTDI_FT232R else "no"
        entry = {"device": p.device, "description": getattr(p, "description", "") or "",
                 "manufacturer": getattr(p, "manufacturer", None), "serial_number": getattr(p, "serial_number", None),
                 "vid": _hex(vid), "pid": _hex(pid), "zaber": zaber, "spec": f"serial:{p.device}"}
        if os.path.exists(p.device) and not os.access(p.device, os.R_OK | os.W_OK):
            entry["error"] = "no permission to open it (Linux: add yourself to the dialout group, log in again)"
        out.append(entry)
    return out


def _fourcc(value: float) -> str:
    code = int(value)
    s = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
    return s if code and s.isprintable() else ""


def video_indices(max_index: int = 4) -> list[int]:
    """Indices to probe: on Linux those of ``/dev/video*``, elsewhere ``range(max_index)``."""
    if sys.platform.startswith("linux"):
        found = (int(m.group(1)) for p in glob.glob("/dev/video*") if (m := re.fullmatch(r"/dev/video(\d+)", p)))
        return sorted(found)
    return list(range(max_index))


def list_opencv(indices: list[int] | None = None, capture_factory: Callable[..., Any] | None = None) -> list[dict[str, Any]]:
    """Probe each OpenCV camera index: opened, one frame read, released."""
    try:
        import cv2
    except ImportError as e:
        return [{"error": f"OpenCV is not installed ({e})"}]
    factory = capture_factory or cv2.VideoCapture
    out = []
    for i in (video_indices() if indices is None else indices):
        entry: dict[str, Any] = {"index": i, "spec": f"opencv:{i}"}
        cap = None
        try:
            cap = factory(i)
            if cap is None or not cap.isOpened():
                entry["error"] = "cannot open (in use, no permission on /dev/video*, or not a capture device)"
            else:
                try:
                    entry["backend"] = str(cap.getBackendName())
                except (AttributeError, cv2.error) as e:     # fakes and old OpenCV builds
                    _logger.debug("camera %d: no backend name (%s)", i, e)
                entry["fourcc"] = _fourcc(cap.get(cv2.CAP_PROP_FOURCC))
                ok, frame = cap.read()
                if not ok or frame is None:
                    entry["error"] = "opened, but gave no frame"
                else:
                    shape = tuple(int(x) for x in frame.shape)
                    entry.update(width=shape[1] if len(shape) > 1 else shape[0], height=shape[0],
                                 channels=shape[2] if len(shape) == 3 else 1, dtype=str(frame.dtype))
                    entry["raw"] = entry["channels"] == 1
        except Exception as e:           # a driver that throws on open or read: report, go on
            entry["error"] = f"{type(e).__name__}: {e}"
        finally:
            if cap is not None:
                try:
                    cap.release()
                except (AttributeError, cv2.error) as e:     # fakes, or a driver that fails while closing
                    _logger.debug("camera %d: release failed (%s)", i, e)
        out.append(entry)
    return out


def list_gphoto2(run: Callable[..., Any] | None = None, timeout_s: float = 10.0) -> list[dict[str, Any]]:
    """Cameras ``gphoto2 --auto-detect`` sees (an ``error`` entry when gphoto2 is not on PATH)."""
    if run is None:
        if shutil.which("gphoto2") is None:
            return [{"error": "gphoto2 is not installed (Debian/Ubuntu: apt install gphoto2), so tethered "
                              "cameras are not listed"}]
        run = subprocess.run
    try:
        r = run(["gphoto2", "--auto-detect"], capture_output=True, text=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as e:
        return [{"error": f"gphoto2 --auto-detect failed ({e})"}]
    if r.returncode != 0:
        return [{"error": f"gphoto2 --auto-detect failed: {(r.stderr or r.stdout).strip()[:200]}"}]
    out = []
    lines = r.stdout.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.startswith("---")) + 1
    except StopIteration:
        return []
    for line in lines[start:]:
        m = re.match(r"^(.*\S)\s{2,}(\S+)\s*$", line)
        if m:
            out.append({"model": m.group(1), "port": m.group(2), "spec": "tethered:FOLDER",
                        "note": "RAW files via gphoto2 --capture-image-and-download (docs/real-rig.md)"})
    return out


def list_hid(enumerate_fn: Callable[..., Any] | None = None) -> list[dict[str, Any]]:
    """HID devices; ``light`` marks the calibration light lfcam drives (blink(1) protocol)."""
    from capture.hid_light import PRODUCT_ID, VENDOR_ID

    if enumerate_fn is None:
        try:
            from capture.hid_light import import_hid
            enumerate_fn = import_hid().enumerate
        except Exception as e:            # LightError with the fix in its message
            return [{"error": str(e)}]
    try:
        devices = list(enumerate_fn())
    except Exception as e:               # hidapi cannot read the bus (permissions, no backend)
        return [{"error": f"hidapi enumerate failed ({e})"}]
    out, seen = [], set()
    for d in devices:
        vid, pid = d.get("vendor_id"), d.get("product_id")
        key = (vid, pid, d.get("serial_number"))
        if key in seen:                   # one entry per device, not per HID interface
            continue
        seen.add(key)
        light = (vid, pid) == (VENDOR_ID, PRODUCT_ID)
        out.append({"vid": _hex(vid), "pid": _hex(pid), "product": d.get("product_string") or "",
                    "manufacturer": d.get("manufacturer_string") or "", "serial_number": d.get("serial_number"),
                    "light": light, "spec": "hid" if light else f"hid:{_hex(vid)}:{_hex(pid)}"})
    return sorted(out, key=lambda e: (not e["light"], e["vid"] or "", e["pid"] or ""))


def list_all(max_index: int = 4) -> dict[str, Any]:
    """Everything: ``{"serial", "cameras", "tethered", "hid"}``."""
    idx = video_indices(max_index)
    return {"serial": list_serial(), "cameras": list_opencv(idx), "tethered": list_gphoto2(), "hid": list_hid()}
