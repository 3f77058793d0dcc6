import numpy as np

from scenes.textures import BUNDLED_PHOTOS, bundled_photos, central_views


def test_bundled_photos_are_rgb_in_unit_range():
    photos = bundled_photos()
    assert len(photos) == len(BUNDLED_PHOTOS)
    for p in photos:
        assert p.ndim == 3 and p.shape[2] == 3 and p.dtype == np.float32
        assert 0 <= p.min() and p.max() <= 1 and p.std() > 0.05   # real content, not a blank


def test_central_views_pick_the_centre():
    lf = np.zeros((5, 3, 4, 6, 3), np.float32)
    lf[2, 1] = 0.7
    (view,) = central_views([lf])
    assert view.shape == (4, 6, 3) and np.all(view == 0.7)
