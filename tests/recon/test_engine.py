"""recon.engine: the allocator setting is safe to repeat and stops fresh feature maps from faulting."""
from __future__ import annotations

import platform
import subprocess
import sys

import pytest
import torch

from recon import engine

# a fresh interpreter: the allocator setting is process-wide and cannot be undone. Blocks as torch's
# CPU allocator takes them (posix_memalign, 64-byte aligned), without importing torch
PROBE = """
import ctypes, resource, sys
from recon import engine
if sys.argv[1] == "tuned":
    assert engine.tune_allocator()
libc = ctypes.CDLL("libc.so.6")
libc.posix_memalign.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_size_t, ctypes.c_size_t]
libc.memset.argtypes, libc.free.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t], [ctypes.c_void_p]
n = 48 * 376 * 541 * 4                     # 39 MB, a feature map of the shipped prior
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(40):                        # a fresh block each time, written, freed at once
    p = ctypes.c_void_p()
    assert libc.posix_memalign(ctypes.byref(p), 64, n) == 0
    libc.memset(p, 1, n)
    libc.free(p)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


def test_tune_allocator_is_idempotent_and_keeps_memory_usable():
    first = engine.tune_allocator()
    assert engine.tune_allocator() is first
    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert first is True
    x = torch.ones(16, 1024, 1024)               # 64 MB, over glibc's default mmap threshold
    assert x.sum().item() == 16 * 1024 * 1024


def test_freed_feature_maps_are_reused_without_page_faults():
    if not (sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"):
        pytest.skip("mallopt is glibc's")
    faults = {}
    for mode in ("default", "tuned"):
        r = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, timeout=120,
                           env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
        assert r.returncode == 0, r.stderr[-2000:]
        faults[mode] = int(r.stdout.split()[-1])
    # default: each 39 MB block is mapped afresh (~9 600 pages of 4 KiB per tensor)
    assert faults["default"] > 40 * 5000
    # tuned: the heap holds a few such blocks (posix_memalign splits them) and then reuses them
    assert faults["tuned"] < faults["default"] / 5

