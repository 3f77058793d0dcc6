"""How the prior's convolutions run: the memory layout of the proximal operators, and the allocator.

Two engines, both plain PyTorch and so on every device, and ``auto`` (the default), which picks
``channels-last`` on the CPU and ``eager`` elsewhere (not measured on a GPU):

* ``eager`` — the convolutions in the NCHW layout the data steps use.
* ``channels-last`` — the conv2d prior's weights in channels-last (NHWC) layout:
  oneDNN then keeps the feature maps in that layout from the first convolution to the last,
  instead of reordering each layer's input and output; :class:`recon.priors.LearnedProx` writes
  its result back in the layout of its input. The same sums in another order: it matches
  ``eager`` to ~1e-5 (the shipped models, benchmarks/engines.py).

ONNX Runtime, OpenVINO and ``torch.compile`` were measured against these (``benchmarks/engines.py``,
docs/benchmarks.md): none is meaningfully faster than ``channels-last`` on the prior, and each costs
seconds per proximal operator to convert or compile, more than one light field gains; they are not
engines here.

:func:`tune_allocator` keeps freed memory in the C heap for reuse: by default glibc returns each
block over 32 MB (a 376×541 feature map is 39 MB) to the kernel on ``free`` and the next one
page-faults its pages in afresh, which cost about 40 % of a convolution's time in the kernel.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

import torch
import torch.nn as nn

from recon.names import DEFAULT_ENGINE, ENGINES  # noqa: F401  (defined without torch for the CLI)

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_HEAP_KEEP = 1 << 30          # bytes: blocks up to this size come from (and go back to) the heap

_allocator_tuned: bool | None = None


def tune_allocator() -> bool:
    """Serve allocations up to 1 GiB from the heap and keep up to 1 GiB of freed memory there.

    Process-wide and idempotent; True when in effect (glibc), False elsewhere (no-op). The
    resident memory then stays near its peak instead of shrinking between steps: the peak itself
    barely changes (docs/benchmarks.md), since the same blocks are reused.
    """
    global _allocator_tuned
    if _allocator_tuned is None:
        _allocator_tuned = False
        if sys.platform.startswith("linux"):
            try:
                libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
                mallopt = libc.mallopt
            except (OSError, AttributeError):      # musl and others: no mallopt
                return False
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            _allocator_tuned = bool(mallopt(_M_MMAP_THRESHOLD, _HEAP_KEEP)) and \
                bool(mallopt(_M_TRIM_THRESHOLD, _HEAP_KEEP))
    return _allocator_tuned


def check_engine(engine: str) -> str:
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINES)}")
    return engine


def prepare(model: nn.Module, engine: str = DEFAULT_ENGINE) -> nn.Module:
    """Lay out ``model``'s proximal operators (``model.prox``) for ``engine``, in place; returns it.

    The parameters keep their values, names and shapes (only their strides change), so the model
    saves, loads and trains as before; ``eager`` puts them back in NCHW.
    """
    from recon.priors import Conv2dResidual

    check_engine(engine)
    if engine == "auto":
        on_cpu = all(p.device.type == "cpu" for p in model.parameters())
        engine = "channels-last" if on_cpu else "eager"
    fmt = torch.channels_last if engine == "channels-last" else torch.contiguous_format
    for prox in getattr(model, "prox", ()):
        if not isinstance(prox.residual, Conv2dResidual):
            continue          # measured on the conv2d prior only; the others keep NCHW
        for m in prox.residual.modules():
            if isinstance(m, nn.Conv2d):
                m.weight.data = m.weight.data.contiguous(memory_format=fmt)
    return model
