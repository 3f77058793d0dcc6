"""Natural images to paint dead leaves with (see :func:`scenes.dead_leaves.dead_leaves`).

Two sources, neither downloaded at run time: the colour photographs bundled inside
scikit-image's wheel, and the central views of whatever real light fields the caller has.
"""
from __future__ import annotations

import numpy as np

# scikit-image's bundled colour photographs (shipped in the wheel: no fetch, no network).
BUNDLED_PHOTOS = ("astronaut.png", "chelsea.png", "coffee.png", "rocket.jpg",
                  "motorcycle_left.png", "motorcycle_right.png")


def bundled_photos() -> list[np.ndarray]:
    """scikit-image's bundled colour photographs as float32 ``[H, W, 3]`` in [0, 1].

    Read straight from the installed package's data folder, so nothing can trigger a download.
    """
    from pathlib import Path

    import cv2
    import skimage.data

    folder = Path(skimage.data.__file__).parent
    out = []
    for name in BUNDLED_PHOTOS:
        img = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"{folder / name}: scikit-image's bundled photograph is missing")
        out.append(np.ascontiguousarray(img[..., ::-1], dtype=np.float32) / 255.0)
    return out


def central_views(light_fields: list[np.ndarray]) -> list[np.ndarray]:
    """The central view ``[H, W, 3]`` of each light field ``[U, V, H, W, 3]``."""
    return [np.ascontiguousarray(lf[lf.shape[0] // 2, lf.shape[1] // 2], dtype=np.float32)
            for lf in light_fields]
