"""Light-field sources by name: a procedural scene spec or a light-field file.

``dead-leaves``, ``dead-leaves:SEED`` and ``dead-leaves:SEED:HxW`` (default seed 0, 128x128) render
a dead-leaves scene (:func:`scenes.dead_leaves.dead_leaves`); anything else is read by
:func:`lfio.lightfield.load` (a folder of views or an ``.npz``). The file formats stay below the
scenes: :mod:`lfio` reads files only and refuses scene specs.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lfio import lightfield, schema
from lfio.errors import LightFieldError, SchemaError
from scenes.dead_leaves import dead_leaves

__all__ = ["SCENE_PREFIX", "LightFieldError", "dead_leaves_source", "is_scene_spec", "load"]

SCENE_PREFIX = "dead-leaves"


def is_scene_spec(source: str | Path) -> bool:
    """Whether ``source`` names a procedural scene rather than a file."""
    return str(source).startswith(SCENE_PREFIX)


def load(source: str | Path, views: tuple[int, int] = (5, 5), layout: str = "auto") -> tuple[np.ndarray, dict[str, Any]]:
    """Load a light field from ``dead-leaves[:SEED[:HxW]]``, a folder of views or an ``.npz``.

    Returns ``(lf [U, V, H, W, 3] float32, meta)``; raises :class:`LightFieldError`."""
    if is_scene_spec(source):
        return dead_leaves_source(str(source), views)
    p = Path(source)
    if p.is_file() and p.suffix != ".npz":
        raise LightFieldError(f"{p}: not a light field (expected a folder of views, an .npz or dead-leaves[:seed])")
    return lightfield.load(p, views, layout)


def dead_leaves_source(spec: str, views: tuple[int, int] = (5, 5)) -> tuple[np.ndarray, dict[str, Any]]:
    """``dead-leaves``, ``dead-leaves:SEED`` or ``dead-leaves:SEED:HxW`` (default seed 0, 128x128)."""
    parts = spec.split(":")
    try:
        seed = int(parts[1]) if len(parts) > 1 and parts[1] else 0
        if len(parts) > 2:
            h, w = (int(t) for t in parts[2].lower().split("x"))
        else:
            h, w = 128, 128
    except ValueError:
        raise LightFieldError(f"bad scene spec {spec!r}: expected dead-leaves[:SEED[:HxW]]") from None
    if len(parts) > 3 or parts[0] != SCENE_PREFIX or not 0 <= seed <= schema.MAX_SEED:
        raise LightFieldError(f"bad scene spec {spec!r}: expected dead-leaves[:SEED[:HxW]] with 0 <= SEED < 2^32")
    try:
        schema.check_lf_shape((*views, h, w, 3), f"scene {spec!r}")
    except SchemaError as e:
        raise LightFieldError(str(e)) from None
    lf = dead_leaves((h, w), views, seed)
    return lf, {"source": "dead-leaves", "seed": seed, "shape": [h, w]}
