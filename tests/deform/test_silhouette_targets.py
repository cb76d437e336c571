"""E_silh's mask-contour targets lie on the silhouette itself, not half a pixel inside it."""

import numpy as np

from hmdo_geom.deform.energy import MaskContours, SilhouetteOptions


def test_contour_targets_are_unbiased_on_a_disk():
    """A pixel is in the mask when its centre lies in the disk; the targets found from outside and from inside
    average the disk's radius (the inner contour pixels' centres alone average half a pixel less)."""
    h, w, cx, cy = 240, 320, 160.3, 118.7
    yy, xx = np.mgrid[0:h, 0:w]
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    for r in (23.4, 61.0):
        mask = (xx - cx) ** 2 + (yy - cy) ** 2 <= r**2
        mc = MaskContours([mask], SilhouetteOptions(max_distance_px=10.0))
        bias = []
        for q in (4.0, 1.0, -1.0, -3.0):  # query points this far outside (> 0) or inside the circle, pixels
            tgt, dist = mc.nearest(0, np.stack([cx + (r + q) * np.cos(ang), cy + (r + q) * np.sin(ang)], axis=1))
            radius = np.linalg.norm(tgt - [cx, cy], axis=1)
            bias.append(radius.mean() - r)
            assert np.abs(radius - r).max() < 0.75  # every target within a pixel's half-diagonal of the circle
            np.testing.assert_allclose(dist, abs(q), atol=0.8)
        assert np.abs(bias).max() < 0.3 and abs(np.mean(bias)) < 0.1, bias
