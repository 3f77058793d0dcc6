"""Dead-leaves light fields: occluding textured shapes at random depths.

Each shape ("leaf") lies on a fronto-parallel plane with disparity d (pixels of shift
between neighbouring views). In view (u, v) it is seen translated by
``d·(u − u_c, v − v_c)`` pixels (rows, columns); leaves with a larger disparity are nearer
and occlude the others. Leaves are drawn back to front with anti-aliased edges, and their
texture is evaluated in the leaf's own coordinates, so sub-pixel parallax is exact.

Radii follow the dead-leaves power law p(r) ∝ r⁻³, which gives the scale-invariant
statistics of natural images. The default disparity distribution was chosen to match the
real training light fields (see ``docs/scenes.md``).
"""
from __future__ import annotations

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


def dead_leaves(shape: tuple[int, int] = (128, 128), views: tuple[int, int] = (5, 5), seed: int = 0,
                config: DeadLeavesConfig | None = None) -> np.ndarray:
    """Render a dead-leaves light field ``[U, V, H, W, 3]`` (float32 in [0, 1]); deterministic by seed."""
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

    # Background: a far plane with a smooth colour gradient.
    lf = np.empty((U, V, H, W, 3), np.float64)
    c0, c1 = _colour(rng), _colour(rng)
    t = np.linspace(0, 1, W)[None, :, None] * rng.random() + np.linspace(0, 1, H)[:, None, None] * rng.random()
    t = t / max(t.max(), 1e-9)
    lf[:] = (c0 * (1 - t) + c1 * t)[None, None]

    yy = np.arange(H, dtype=np.float64)[:, None]
    xx = np.arange(W, dtype=np.float64)[None, :]
    for i in order:
        r = radii[i]
        d = disp[i]
        cy = rng.uniform(-margin, H + margin)
        cx = rng.uniform(-margin, W + margin)
        kind = rng.integers(3)                       # 0 disc, 1 ellipse, 2 rectangle
        theta = rng.uniform(0, np.pi)
        aspect = 1.0 if kind == 0 else rng.uniform(0.3, 1.0)
        col = _colour(rng)
        textured = rng.random() < cfg.texture_probability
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
        if textured:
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
