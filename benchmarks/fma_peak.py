"""Benchmark: this CPU's fp32 FMA peak, its clock, and whether its cores share execution units.

    .venv/bin/python benchmarks/fma_peak.py [--threads 2] [--repeats 3]

Compiles ``benchmarks/fma_peak.c`` with the C compiler (``$CC``, else gcc or cc; optional: without
one it says so and stops) and runs it ``--repeats`` times. For T = 1 .. threads running together,
each thread reports the clock it ran at (a chain of 1-cycle integer adds), its GFLOP/s of
256-bit FMAs and FLOP per cycle, all per second of its own CPU time, so that the other processes
on a shared machine are left out (docs/benchmarks.md). Two FMA pipes of 8 fp32 lanes give 32
FLOP per cycle; two threads on SMT siblings of one physical core would each get about half.
Also prints what the kernel says of the topology (lscpu, thread_siblings_list).
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

SOURCE = Path(__file__).with_name("fma_peak.c")
FLAGS = ["-O2", "-mavx2", "-mfma", "-pthread"]


def compiler() -> str | None:
    for cc in (os.environ.get("CC"), "gcc", "cc"):
        if cc and shutil.which(cc):
            return cc
    return None


def run(threads: int = 2, reps: int = 100_000_000) -> list[dict] | None:
    """One run of the kernel: ``[{"T", "thread", "ghz", "gflops", "flop_per_cycle"}]``; None
    (with a message on stdout) when no C compiler is found or the kernel cannot run here."""
    cc = compiler()
    if cc is None:
        print("fma_peak: no C compiler (set CC, or install gcc): the FMA peak is not measured")
        return None
    with tempfile.TemporaryDirectory() as d:
        exe = Path(d) / "fma_peak"
        build = subprocess.run([cc, *FLAGS, str(SOURCE), "-o", str(exe)], capture_output=True, text=True)
        if build.returncode:
            print(f"fma_peak: {cc} could not build {SOURCE.name}: {build.stderr.strip()[:300]}")
            return None
        out = subprocess.run([str(exe), str(threads), str(reps)], capture_output=True, text=True)
        if out.returncode:       # e.g. SIGILL on a CPU without AVX2/FMA
            print(f"fma_peak: the kernel failed here (exit {out.returncode}; needs AVX2 and FMA)")
            return None
    rows = []
    for line in out.stdout.strip().splitlines():
        T, t, ghz, gflops, fpc = line.split()
        rows.append(dict(T=int(T), thread=int(t), ghz=float(ghz), gflops=float(gflops), flop_per_cycle=float(fpc)))
    return rows


def peak(threads: int = 2, repeats: int = 3, reps: int = 100_000_000) -> dict | None:
    """Medians over ``repeats`` runs: per-core GFLOP/s alone (T = 1) and beside T - 1 others, the
    clock (GHz) and FLOP/cycle; None without a compiler."""
    runs = [run(threads, reps) for _ in range(repeats)]
    if any(r is None for r in runs):
        return None
    res: dict = {"runs": runs}
    for T in range(1, threads + 1):
        rows = [x for r in runs for x in r if x["T"] == T]
        res[T] = {k: statistics.median(x[k] for x in rows) for k in ("ghz", "gflops", "flop_per_cycle")}
    return res


def topology() -> str:
    lines = []
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        keep = ("Model name", "Thread(s) per core", "Core(s) per socket", "Socket(s)", "Hypervisor", "CPU(s):")
        lines += [x.strip() for x in lscpu.splitlines() if x.strip().startswith(keep)]
    except OSError:
        pass
    sib = sorted(Path("/sys/devices/system/cpu").glob("cpu[0-9]*/topology/thread_siblings_list"))
    if sib:
        lines.append("thread_siblings_list: " + ", ".join(f"{p.parts[-3]}: {p.read_text().strip()}" for p in sib))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="up to this many threads at once")
    ap.add_argument("--repeats", type=int, default=3, help="runs; medians are printed")
    a = ap.parse_args()
    print(topology())
    res = peak(a.threads, a.repeats)
    if res is None:
        return
    print(f"\nmedians of {a.repeats} runs, per thread, per second of its own CPU time")
    print(f"{'threads at once':>15} {'GHz':>6} {'GFLOP/s':>8} {'FLOP/cycle':>10}")
    for T in range(1, a.threads + 1):
        r = res[T]
        print(f"{T:>15} {r['ghz']:>6.2f} {r['gflops']:>8.1f} {r['flop_per_cycle']:>10.1f}")
    one, many = res[1]["gflops"], res[a.threads]["gflops"]
    verdict = "separate physical cores (each keeps its FMA rate)" if many > 0.75 * one else \
        "sharing FMA units (SMT siblings, or one core time-sliced below the OS)"
    print(f"\n{a.threads} threads at once: {many / one:.2f} of the one-thread rate each: {verdict}")
    print(f"peak: {one:.1f} GFLOP/s per core = {res[1]['flop_per_cycle']:.1f} FLOP/cycle x {res[1]['ghz']:.2f} GHz")


if __name__ == "__main__":
    main()
