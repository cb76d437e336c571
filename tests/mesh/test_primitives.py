import numpy as np
import pytest

from hmdo_geom.mesh.primitives import box, icosphere
from hmdo_geom.mesh.topology import topology_report


@pytest.mark.parametrize("level", [0, 2, 4])
def test_icosphere_is_a_closed_outward_sphere(level):
    m = icosphere(0.1, level, center=(0.0, 0.2, 0.0))
    assert m.n_vertices == 10 * 4**level + 2
    rep = topology_report(m)
    assert rep.is_watertight and rep.genus == 0 and rep.volume > 0
    np.testing.assert_allclose(np.linalg.norm(m.vertices - [0, 0.2, 0], axis=1), 0.1)
    if level == 4:
        assert abs(rep.volume - 4 / 3 * np.pi * 0.1**3) / (4 / 3 * np.pi * 0.1**3) < 0.01


def test_box_volume_and_orientation():
    m = box((0.1, 0.2, 0.3), center=(1.0, 0.0, 0.0))
    rep = topology_report(m)
    assert rep.is_watertight and rep.genus == 0
    assert rep.volume == pytest.approx(0.006, rel=1e-12)
    np.testing.assert_allclose(m.bounds(), [[0.95, -0.1, -0.15], [1.05, 0.1, 0.15]])
    with pytest.raises(ValueError, match="extents"):
        box((0.1, -1.0, 0.1))
