"""Where a command's time goes: named stages, timed from the start of the process.

``Stages()`` opens with a "start-up" stage that runs from the moment the operating system
started the process (interpreter, imports, argument parsing) to its creation; each
``with stages("name"):`` block adds one stage, and ``report()`` prints them with a total,
so the stages add up to the command's wall time. ``Stages(cpu=True)`` also keeps each stage's
process CPU time (all threads) and prints it beside the wall time: on a busy machine the two differ
by the share of the cores this process got.
"""
from __future__ import annotations

import os
import time
from contextlib import contextmanager

from lfcam.fmt import seconds


def process_age() -> float:
    """Seconds since this process started (Linux: /proc; elsewhere since lfcam was imported)."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        start_ticks = int(fields[19])          # field 22 of stat(5), counted from field 3
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return time.perf_counter() - _IMPORTED


_IMPORTED = time.perf_counter()


class Stages:
    """Ordered ``{stage: seconds}``, beginning with the process's start-up."""

    def __init__(self, cpu: bool = False) -> None:
        self._t0 = time.perf_counter() - process_age()   # the process start on perf_counter's clock
        self._last = time.perf_counter()
        self._credit = 0.0              # seconds since _last already recorded by add()
        self.times: dict[str, float] = {"start-up": self._last - self._t0}
        self.cpu: dict[str, float] | None = {"start-up": time.process_time()} if cpu else None
        self._c_last, self._c_credit = time.process_time(), 0.0

    def _add_cpu(self, name: str, c: float) -> None:
        if self.cpu is not None:
            self.cpu[name] = self.cpu.get(name, 0.0) + c

    @contextmanager
    def __call__(self, name: str):
        self.add_gap()
        t, c = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t
            self._add_cpu(name, time.process_time() - c)
            self._last, self._credit = time.perf_counter(), 0.0
            self._c_last, self._c_credit = time.process_time(), 0.0

    def add(self, name: str, t: float, cpu: float | None = None) -> None:
        """Record ``t`` seconds (and ``cpu`` CPU seconds) measured elsewhere (e.g. sub-stages of a library
        call) since the last stage; they are not counted again as "other"."""
        self.times[name] = self.times.get(name, 0.0) + t
        self._credit += t
        if cpu is not None:
            self._add_cpu(name, cpu)
            self._c_credit += cpu

    def add_gap(self) -> None:
        """Time spent between stages goes to "other", so that nothing is lost from the total."""
        now, c = time.perf_counter(), time.process_time()
        gap = now - self._last - self._credit
        if gap > 0:
            self.times["other"] = self.times.get("other", 0.0) + gap
        if c - self._c_last - self._c_credit > 0:
            self._add_cpu("other", c - self._c_last - self._c_credit)
        self._last, self._credit = now, 0.0
        self._c_last, self._c_credit = c, 0.0

    def total(self) -> float:
        return time.perf_counter() - self._t0

    def report(self, indent: str = "  ") -> list[str]:
        """Lines "name   1.23 s" for every stage, then the total wall time since process start; with
        ``cpu``, "name   1.23 s   0.98 s CPU"."""
        self.add_gap()
        times = dict(self.times)
        other = times.pop("other", 0.0)
        if other >= 0.005:
            times["other"] = other
        width = max(len(k) for k in [*times, "total"])
        cpu = self.cpu
        col = (lambda k: "") if cpu is None else (lambda k: f" {seconds(cpu.get(k, 0.0)):>10s} CPU")
        lines = [f"{indent}{k:<{width}s} {seconds(v):>10s}{col(k)}" for k, v in times.items()]
        total_cpu = "" if cpu is None else f" {seconds(time.process_time()):>10s} CPU"
        lines.append(f"{indent}{'total':<{width}s} {seconds(self.total()):>10s}{total_cpu}")
        return lines
