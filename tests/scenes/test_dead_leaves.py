import numpy as np

from scenes import DeadLeavesConfig, dead_leaves


def test_deterministic_by_seed_and_any_size():
    a = dead_leaves((20, 33), (5, 5), seed=7)
    b = dead_leaves((20, 33), (5, 5), seed=7)
    c = dead_leaves((20, 33), (5, 5), seed=8)
    assert a.shape == (5, 5, 20, 33, 3) and a.dtype == np.float32
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.min() >= 0 and a.max() <= 1
    assert dead_leaves((9, 4), (3, 7), seed=0).shape == (3, 7, 9, 4, 3)


def _best_shift(ref, img, shifts):
    errs = [np.mean((np.roll(img, -s, axis=1)[:, 8:-8] - ref[:, 8:-8]) ** 2) for s in shifts]
    return shifts[int(np.argmin(errs))]


def test_single_plane_shows_the_configured_parallax():
    """With every leaf at disparity d, view v is view v_c shifted by d·(v − v_c) columns."""
    cfg = DeadLeavesConfig(disparity_sigma=100.0, disparity_max=2.0, texture_probability=1.0)
    lf = dead_leaves((64, 96), (5, 5), seed=3, config=cfg)   # clipped at ±2: all leaves at ±2
    centre = lf[2, 2]
    shifts = list(range(-6, 7))
    right = _best_shift(centre, lf[2, 4], shifts)   # two views to the right
    assert abs(right) == 4   # |d|·2 with |d| = 2


def test_occlusion_near_leaves_cover_far_ones():
    cfg = DeadLeavesConfig(disparity_sigma=0.8, disparity_max=1.5)
    lf = dead_leaves((48, 48), (5, 5), seed=1, config=cfg)
    # views differ (parallax) but share most content
    d = np.abs(lf[0, 0] - lf[4, 4]).mean()
    assert 0.005 < d < 0.3


def test_default_disparity_matches_the_real_data_scale():
    cfg = DeadLeavesConfig()
    assert cfg.disparity_max <= 1.5 and cfg.disparity_sigma <= 0.6


def test_natural_textures_paint_background_and_leaves_from_the_bank():
    """With every leaf painted from a one-colour image, the whole light field is that colour."""
    colour = np.array([0.1, 0.9, 0.3], np.float32)
    bank = [np.broadcast_to(colour, (40, 60, 3)).copy()]
    cfg = DeadLeavesConfig(natural_probability=1.0)
    lf = dead_leaves((32, 40), (5, 5), seed=4, config=cfg, textures=bank)
    assert np.allclose(lf, colour, atol=1e-5)
    # deterministic by seed with a bank, and the bank changes the scene
    grad = np.dstack([*np.meshgrid(np.linspace(0, 1, 60), np.linspace(0, 1, 40)), np.full((40, 60), 0.5)])
    a = dead_leaves((32, 40), (5, 5), seed=4, textures=[grad.astype(np.float32)])
    b = dead_leaves((32, 40), (5, 5), seed=4, textures=[grad.astype(np.float32)])
    assert np.array_equal(a, b) and not np.allclose(a, dead_leaves((32, 40), (5, 5), seed=4))


def test_natural_textures_keep_the_configured_parallax():
    from scenes.textures import bundled_photos

    cfg = DeadLeavesConfig(disparity_sigma=100.0, disparity_max=2.0, natural_probability=1.0)
    lf = dead_leaves((64, 96), (5, 5), seed=3, config=cfg, textures=bundled_photos()[:2])
    assert abs(_best_shift(lf[2, 2], lf[2, 4], list(range(-6, 7)))) == 4
