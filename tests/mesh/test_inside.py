"""InsideTester / contains on a sphere and a cube with analytically known answers."""

from __future__ import annotations

import logging

import numpy as np
import open3d as o3d
import pytest

from hmdo_geom.mesh.inside import InsideTester, contains
from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.mesh.trimesh import TriMesh

R_SPHERE = 0.1
SIDE = 0.1


def cube() -> TriMesh:
    """The 12-triangle cube [0, SIDE]³ (outward faces)."""
    m = o3d.geometry.TriangleMesh.create_box(SIDE, SIDE, SIDE)
    return TriMesh(vertices=np.asarray(m.vertices), faces=np.asarray(m.triangles))


@pytest.fixture(scope="module")
def sphere_tester() -> InsideTester:
    mesh = icosphere(R_SPHERE, 4)  # chord error 0.11 mm, well below the 2 mm margins
    return InsideTester(mesh)


def test_sphere_points_near_surface(sphere_tester):
    rng = np.random.default_rng(0)
    u = rng.normal(size=(20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    inner = u * (R_SPHERE - 0.002)
    outer = u * (R_SPHERE + 0.002)
    assert sphere_tester.contains(inner).all()
    assert not sphere_tester.contains(outer).any()
    deep = u[:1000] * rng.uniform(0, R_SPHERE - 0.002, (1000, 1))
    far = u[:1000] * rng.uniform(R_SPHERE + 0.002, 1.0, (1000, 1))
    np.testing.assert_array_equal(sphere_tester.contains(np.zeros(3)), True)
    assert sphere_tester.contains(deep).all()
    assert not sphere_tester.contains(far).any()
    # float32 input, batched shape
    got = sphere_tester.contains(np.stack([inner[:50], outer[:50]]).astype(np.float32))
    assert got.shape == (2, 50) and got[0].all() and not got[1].any()


def test_sphere_winding_number(sphere_tester):
    rng = np.random.default_rng(1)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    np.testing.assert_allclose(sphere_tester.winding_number(u * (R_SPHERE - 0.002)), 1.0, atol=0.02)
    np.testing.assert_allclose(sphere_tester.winding_number(u * (R_SPHERE + 0.002)), 0.0, atol=0.02)
    assert sphere_tester.winding_number(np.zeros((0, 3))).shape == (0,)


def test_cube_known_points():
    tester = InsideTester(cube())
    m = 0.002
    inside = np.array(
        [
            [0.05, 0.05, 0.05],
            [m, m, m],  # near a corner
            [SIDE - m, SIDE - m, SIDE - m],  # near the opposite corner, on the diagonal
            [SIDE - m, 0.05, 0.05],
            [0.05, m, SIDE - m],  # near an edge
            [0.05, 0.05, m],
        ]
    )
    outside = np.array(
        [
            [-m, 0.05, 0.05],
            [SIDE + m, 0.05, 0.05],
            [0.05, SIDE + m, 0.05],
            [0.05, 0.05, -m],
            [SIDE + m, SIDE + m, SIDE + m],  # beyond a corner, on the diagonal
            [-m, -m, -m],
            [0.05, -m, SIDE + m],
            [1.0, 1.0, 1.0],
        ]
    )
    assert tester.contains(inside).all()
    assert not tester.contains(outside).any()
    np.testing.assert_allclose(tester.winding_number(inside), 1.0, atol=0.02)
    np.testing.assert_allclose(tester.winding_number(outside), 0.0, atol=0.02)


def test_cube_grid_aligned_with_faces():
    # A grid whose rows run along the cube's faces and edges: rays from its points meet edges and
    # vertices in the same way, the classic failure of ray parity.
    g = np.concatenate([np.linspace(-0.02, 0.12, 15), [-0.002, 0.002, SIDE - 0.002, SIDE + 0.002]])
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1)  # (19, 19, 19, 3)
    truth = np.all((pts > 0) & (pts < SIDE), axis=-1)
    margin = np.min(np.abs(np.concatenate([pts, SIDE - pts], axis=-1)), axis=-1)
    keep = margin >= 0.002 - 1e-12  # stay 2 mm or more from every face plane
    got = InsideTester(cube(), nsamples=1).contains(pts)
    assert got.shape == truth.shape
    np.testing.assert_array_equal(got[keep], truth[keep])
    np.testing.assert_array_equal(contains(cube(), pts)[keep], truth[keep])


def test_one_shot_matches_tester(sphere_tester):
    pts = np.random.default_rng(2).uniform(-0.15, 0.15, (3000, 3))
    mesh = icosphere(R_SPHERE, 4)
    np.testing.assert_array_equal(contains(mesh, pts), sphere_tester.contains(pts))
    r = np.linalg.norm(pts, axis=1)
    clear = np.abs(r - R_SPHERE) > 0.002
    np.testing.assert_array_equal(contains(mesh, pts)[clear], (r < R_SPHERE)[clear])


def test_open_mesh_warns(caplog):
    mesh = icosphere(R_SPHERE, 2)
    holed = mesh.copy_with(faces=mesh.faces[1:])
    with caplog.at_level(logging.WARNING, logger="hmdo_geom.mesh.inside"):
        InsideTester(holed)
    assert "not closed" in caplog.text


def test_bad_input_raises(sphere_tester):
    with pytest.raises(ValueError, match=r"points.*\(4, 2\)"):
        sphere_tester.contains(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="nsamples"):
        InsideTester(cube(), nsamples=2)
    with pytest.raises(ValueError, match="mesh"):
        InsideTester(np.zeros((3, 3)))
