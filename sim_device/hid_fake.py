"""A fake ``hid.device`` (the hidapi API) that decodes blink(1) feature reports and lights the bench.

Reports are 9 bytes ``[1, cmd, a, b, c, d, e, f, 0]``: ``c`` (fade to r, g, b; ledn in byte 7: 0 all point
LEDs, 1..U·V one LED, U·V + 1 the flat panel), ``n`` (set r, g, b now on every LED and the panel), ``v``
(version request; the answer is read with ``get_feature_report(1, 9)``).
"""
from __future__ import annotations

from sim_device.bench import Bench

VENDOR_ID = 0x27B8
PRODUCT_ID = 0x01ED


class FakeHidDevice:
    """``open(vid, pid)``, ``open_path(path)``, ``send_feature_report(data)``, ``get_feature_report(id, n)``,
    ``close()`` as in hidapi. ``fail_open``: raise ``OSError('open failed')`` like hidapi without permission;
    ``unplugged``: ``send_feature_report`` returns −1. ``reports`` logs every decoded command."""

    def __init__(self, bench: Bench | None = None, vid: int = VENDOR_ID, pid: int = PRODUCT_ID,
                 fail_open: bool = False, firmware: str = "21"):
        self.bench = bench
        self.vid, self.pid = vid, pid
        self.fail_open = fail_open
        self.unplugged = False
        self.is_open = False
        self.firmware = firmware
        self.reports: list[dict] = []
        self._pending: list[int] | None = None

    def open(self, vendor_id: int = 0, product_id: int = 0, serial_number=None) -> None:
        if self.fail_open or (vendor_id, product_id) != (self.vid, self.pid):
            raise OSError("open failed")
        self.is_open = True

    def open_path(self, path: bytes) -> None:
        if self.fail_open or path != self.path:
            raise OSError("open failed")
        self.is_open = True

    @property
    def path(self) -> bytes:
        return b"/dev/hidraw-sim"

    def send_feature_report(self, data) -> int:
        data = list(bytes(data))
        if not self.is_open:
            raise ValueError("not open")
        if self.unplugged:
            return -1
        if len(data) != 9 or data[0] != 1:
            return -1
        cmd = chr(data[1])
        if cmd == "c":
            r, g, b, th, tl, ledn = data[2:8]
            rep = {"cmd": "fade", "rgb": (r, g, b), "fade_ms": (th * 256 + tl) * 10, "ledn": ledn}
            if self.bench is not None:
                self.bench.set_led(ledn, (r, g, b))
        elif cmd == "n":
            r, g, b = data[2:5]
            rep = {"cmd": "set", "rgb": (r, g, b)}
            if self.bench is not None:
                self.bench.set_led(0, (r, g, b))
                U, V = self.bench.views
                self.bench.set_led(U * V + 1, (r, g, b))
        elif cmd == "v":
            rep = {"cmd": "version"}
            self._pending = [1, ord("v"), 0, ord(self.firmware[0]), ord(self.firmware[1]), 0, 0, 0, 0]
        else:
            rep = {"cmd": f"unknown {cmd!r}"}
        self.reports.append(rep)
        return len(data)

    def get_feature_report(self, report_num: int, max_length: int) -> list[int]:
        if not self.is_open:
            raise ValueError("not open")
        if self.unplugged:
            raise OSError("read error")
        out = self._pending or [report_num] + [0] * 8
        self._pending = None
        return out[:max_length]

    def close(self) -> None:
        self.is_open = False


class FakeHidModule:
    """Stands in for the ``hid`` module of hidapi: ``device()`` and ``enumerate(vid, pid)``."""

    def __init__(self, bench: Bench | None = None, **kw):
        self.bench = bench
        self.kw = kw
        self.devices: list[FakeHidDevice] = []

    def device(self) -> FakeHidDevice:
        d = FakeHidDevice(self.bench, **self.kw)
        self.devices.append(d)
        return d

    def enumerate(self, vendor_id: int = 0, product_id: int = 0) -> list[dict]:
        vid, pid = self.kw.get("vid", VENDOR_ID), self.kw.get("pid", PRODUCT_ID)
        if vendor_id in (0, vid) and product_id in (0, pid):
            return [{"path": b"/dev/hidraw-sim", "vendor_id": vid, "product_id": pid, "product_string": "blink(1) sim"}]
        return []
