"""How the prior's convolutions run on the CPU: torch eager, with the allocator kept from faulting.

:func:`tune_allocator` keeps freed memory in the C heap for reuse. By default glibc serves each
block over its mmap threshold (at most 32 MB; a 376×541 feature map of F = 48 is 39 MB, the light
field 61 MB) with a fresh ``mmap`` and unmaps it on ``free``, so every layer of every iteration
page-faults its output in afresh and the kernel zeroes it: one proximal operator of the shipped
model spent 0.53 s of its 1.28 s CPU time in the kernel (161 000 minor faults), and ran at 34 % of
the FMA peak instead of 61 % (docs/benchmarks.md, ``benchmarks/engines.py``).

The engines measured against torch eager on the prior (docs/benchmarks.md): channels-last
layout, ``torch.compile``, ONNX Runtime and OpenVINO. The product runs eager PyTorch with the
light field in channels-last layout through all the iterations on the CPU
(:meth:`recon.unrolled.UnrolledHQS.memory_format`): oneDNN's convolutions then read and write NHWC
maps without reordering them, and the closed-form data step, per pixel, works on the same memory,
so nothing is converted between the priors. Converting the light field in and out around each
prior instead costs more than the convolutions gain; the three runtimes cost seconds per proximal
operator to compile or convert, more than one light field gains.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
HEAP_KEEP = 1 << 30          # bytes: blocks up to this size come from (and go back to) the heap

_allocator_tuned: bool | None = None


def tune_allocator() -> bool:
    """Serve allocations up to 1 GiB from the heap and keep up to 1 GiB of freed memory there.

    Process-wide and idempotent; True when in effect (glibc), False elsewhere (a no-op). Host
    memory only: a GPU's memory has torch's own caching allocator. The resident memory stays
    near its peak between steps instead of shrinking; the peak itself barely changes, since the
    same blocks are reused (docs/benchmarks.md).
    """
    global _allocator_tuned
    if _allocator_tuned is None:
        _allocator_tuned = False
        if sys.platform.startswith("linux"):
            try:
                mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
            except (OSError, AttributeError):      # musl and others: no mallopt
                return False
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            _allocator_tuned = bool(mallopt(_M_MMAP_THRESHOLD, HEAP_KEEP)) and \
                bool(mallopt(_M_TRIM_THRESHOLD, HEAP_KEEP))
    return _allocator_tuned
