"""Dead-leaves light fields: occluding textured shapes at random depths.

Each shape ("leaf") lies on a fronto-parallel plane with disparity d (pixels of shift
between neighbouring views). In view (u, v) it is seen translated by
``d·(u − u_c, v − v_c)`` pixels (rows, columns); leaves with a larger disparity are nearer
and occlude the others. Leaves are drawn back to front with anti-aliased edges, and their
texture is evaluated in the leaf's own coordinates, so sub-pixel parallax is exact.

Radii follow the dead-leaves power law p(r) ∝ r⁻³, which gives the scale-invariant
statistics of natural images. The default disparity distribution was chosen to match the
real training light fields (see ``docs/scenes.md``).

Given a bank of natural images (``textures``), leaves and the background are painted with
crops of them instead of flat colours and gratings ("natural dead leaves"): the occlusion
geometry stays synthetic and unlimited while the textures have natural statistics.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class DeadLeavesConfig:
    """Parameters of the generator. Lengths in pixels, disparity in pixels per view."""

    disparity_sigma: float = 0.4          # d ~ N(0, σ) ...
    disparity_max: float = 1.5            # ... clipped to [−max, max]
    r_min: float = 2.0
    r_max_fraction: float = 0.35          # r_max = fraction × min(H, W)
    coverage: float = 2.5                 # Σ leaf area / image area
    max_leaves: int = 6000
    texture_probability: float = 0.6      # share of leaves with a grating texture
    edge_softness: float = 1.0            # width of the anti-aliased edge (px)
    natural_probability: float = 0.7      # with a texture bank: share of leaves painted from it
    natural_scale: tuple[float, float] = (0.5, 2.0)   # texture pixels per scene pixel (log-uniform)

    def to_json(self) -> dict:
        return asdict(self)


def _radii(rng: np.random.Generator, n: int, r_min: float, r_max: float) -> np.ndarray:
    """n radii from p(r) ∝ r⁻³ on [r_min, r_max] (inverse CDF)."""
    u = rng.random(n)
    a, b = r_min ** -2, r_max ** -2
    return (a - u * (a - b)) ** -0.5


def _colour(rng: np.random.Generator) -> np.ndarray:
    """A natural-looking RGB colour: a grey level with a moderate, correlated tint."""
    grey = rng.beta(1.5, 1.5)
    tint = rng.normal(0.0, 0.15, 3)
    return np.clip(grey + tint, 0.0, 1.0)


def _mirror(t: np.ndarray, n: int) -> np.ndarray:
    """Fold coordinates into [0, n − 1] by mirroring at the borders (texture never runs out)."""
    if n == 1:
        return np.zeros_like(t)
    period = 2.0 * (n - 1)
    t = np.mod(t, period)
    return np.where(t > n - 1, period - t, t)


def _paint_natural(image: np.ndarray, a: np.ndarray, b: np.ndarray, rng: np.random.Generator,
                   scale_range: tuple[float, float]) -> np.ndarray:
    """Bilinear samples of ``image [Ht, Wt, 3]`` at leaf coordinates ``a, b`` (any shape, px).

    The leaf's frame maps to the image by a random offset and a log-uniform scale, so a leaf
    carries a random crop of the image, moving rigidly with the leaf across the views.
    Returns ``a.shape + (3,)``.
    """
    import cv2

    Ht, Wt = image.shape[:2]
    s = float(np.exp(rng.uniform(np.log(scale_range[0]), np.log(scale_range[1]))))
    ty = _mirror(rng.uniform(0, Ht - 1) + s * b, Ht).astype(np.float32)
    tx = _mirror(rng.uniform(0, Wt - 1) + s * a, Wt).astype(np.float32)
    # one remap call over all views at once: the maps may have any 2-D shape
    w = a.shape[-1]
    out = cv2.remap(image, tx.reshape(-1, w), ty.reshape(-1, w), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(a.shape + (3,))


def dead_leaves(shape: tuple[int, int] = (128, 128), views: tuple[int, int] = (5, 5), seed: int = 0,
                config: DeadLeavesConfig | None = None,
                textures: Sequence[np.ndarray] | None = None) -> np.ndarray:
    """Render a dead-leaves light field ``[U, V, H, W, 3]`` (float32 in [0, 1]); deterministic by seed.

    ``textures``: optional natural images ``[Ht, Wt, 3]`` in [0, 1]; when given, the background and
    a share ``config.natural_probability`` of the leaves are painted with crops of them.
    """
    cfg = config or DeadLeavesConfig()
    rng = np.random.default_rng(seed)
    H, W = shape
    U, V = views
    du = (np.arange(U) - U // 2).astype(np.float64)
    dv = (np.arange(V) - V // 2).astype(np.float64)
    r_max = max(cfg.r_min * 1.5, cfg.r_max_fraction * min(H, W))

    # Draw leaves until the requested coverage (leaves may fall partly outside the image).
    margin = cfg.disparity_max * max(U, V)
    area = (H + 2 * margin) * (W + 2 * margin)
    radii = []
    total = 0.0
    while total < cfg.coverage * area and len(radii) < cfg.max_leaves:
        r = float(_radii(rng, 1, cfg.r_min, r_max)[0])
        radii.append(r)
        total += np.pi * r * r
    n = len(radii)
    disp = np.clip(rng.normal(0.0, cfg.disparity_sigma, n), -cfg.disparity_max, cfg.disparity_max)
    order = np.argsort(disp)  # far (small d) first, near last

    yy = np.arange(H, dtype=np.float64)[:, None]
    xx = np.arange(W, dtype=np.float64)[None, :]
    natural = bool(textures) and cfg.natural_probability > 0

    # Background: a far plane with a smooth colour gradient (or a natural image behind all leaves).
    lf = np.empty((U, V, H, W, 3), np.float64)
    if natural and rng.random() < cfg.natural_probability:
        d_bg = float(disp.min()) if n else 0.0
        by = np.broadcast_to(yy[None, None] + 0.5 - d_bg * du[:, None, None, None], (U, V, H, W))
        bx = np.broadcast_to(xx[None, None] + 0.5 - d_bg * dv[None, :, None, None], (U, V, H, W))
        lf[:] = _paint_natural(textures[rng.integers(len(textures))], bx, by, rng, cfg.natural_scale)
    else:
        c0, c1 = _colour(rng), _colour(rng)
        t = np.linspace(0, 1, W)[None, :, None] * rng.random() + np.linspace(0, 1, H)[:, None, None] * rng.random()
        t = t / max(t.max(), 1e-9)
        lf[:] = (c0 * (1 - t) + c1 * t)[None, None]
    for i in order:
        r = radii[i]
        d = disp[i]
        cy = rng.uniform(-margin, H + margin)
        cx = rng.uniform(-margin, W + margin)
        kind = rng.integers(3)                       # 0 disc, 1 ellipse, 2 rectangle
        theta = rng.uniform(0, np.pi)
        aspect = 1.0 if kind == 0 else rng.uniform(0.3, 1.0)
        col = _colour(rng)
        painted = natural and rng.random() < cfg.natural_probability
        textured = not painted and rng.random() < cfg.texture_probability
        if painted:
            image = textures[rng.integers(len(textures))]
            paint_rng = np.random.default_rng(rng.integers(2 ** 62))
        if textured:
            col2 = _colour(rng)
            freq = rng.uniform(0.02, 0.35)           # cycles per pixel
            phase = rng.uniform(0, 2 * np.pi)
            tex_angle = rng.uniform(0, np.pi)
            square = rng.random() < 0.3              # square wave (hard stripes) vs sinusoid
        # bounding box over all views
        reach = r + cfg.edge_softness + abs(d) * max(U // 2, V // 2) + 1
        y0, y1 = int(max(0, np.floor(cy - reach))), int(min(H, np.ceil(cy + reach)))
        x0, x1 = int(max(0, np.floor(cx - reach))), int(min(W, np.ceil(cx + reach)))
        if y0 >= y1 or x0 >= x1:
            continue
        # local coordinates per view: [U, V, h, w]
        ly = yy[y0:y1][None, None] + 0.5 - (cy + d * du[:, None, None, None])
        lx = xx[:, x0:x1][None, None] + 0.5 - (cx + d * dv[None, :, None, None])
        ct, st = np.cos(theta), np.sin(theta)
        a = ct * lx + st * ly
        b = -st * lx + ct * ly
        if kind == 2:
            sd = np.maximum(np.abs(a) - r, np.abs(b) - r * aspect)
        else:
            q = np.sqrt(a ** 2 + (b / aspect) ** 2)
            sd = (q - r) * aspect if kind == 1 else q - r
        alpha = np.clip(0.5 - sd / cfg.edge_softness, 0.0, 1.0)[..., None]   # [U, V, h, w, 1]
        if not alpha.any():
            continue
        if painted:
            colour = _paint_natural(image, a, b, paint_rng, cfg.natural_scale)
        elif textured:
            s = np.cos(tex_angle) * a + np.sin(tex_angle) * b
            wave = 0.5 + 0.5 * np.sin(2 * np.pi * freq * s + phase)
            if square:
                wave = np.clip((wave - 0.5) * 6 + 0.5, 0, 1)
            colour = col * (1 - wave[..., None]) + col2 * wave[..., None]
        else:
            colour = col
        region = lf[:, :, y0:y1, x0:x1]
        region *= 1 - alpha
        region += alpha * colour
    return lf.astype(np.float32)
