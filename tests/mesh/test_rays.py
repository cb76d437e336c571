"""RayCaster / cast_rays against analytic ray–sphere intersections, posed bodies and several bodies."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.mesh.rays import RayCaster, RayHits, cast_rays
from hmdo_geom.mesh.trimesh import TriMesh

R_SPHERE = 0.1


def inradius(mesh: TriMesh, center=(0.0, 0.0, 0.0)) -> float:
    """Smallest distance from ``center`` to a face plane: the mesh lies between it and the radius."""
    n = mesh.face_normals()
    return float(np.min(np.einsum("ij,ij->i", n, mesh.vertices[mesh.faces[:, 0]] - np.asarray(center))))


def sphere_t(o: np.ndarray, d: np.ndarray, r: float) -> np.ndarray:
    """Analytic first ray parameter s >= 0 with |o + s d| = r (inf on a miss); o outside the sphere."""
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * np.einsum("ij,ij->i", o, d)
    c = np.einsum("ij,ij->i", o, o) - r * r
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where((disc >= 0) & (t >= 0), t, np.inf)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def rays_at_sphere(rng, n, r, impact_max):
    """Unit rays from a shell at 0.5 m aimed near the centre, and their impact parameters
    (distance from the centre to the ray's line), up to about ``impact_max * r``."""
    o = rng.normal(size=(n, 3))
    o *= 0.5 / np.linalg.norm(o, axis=1, keepdims=True)
    # aim at a random point in the disc through the centre orthogonal to -o
    w = -o / np.linalg.norm(o, axis=1, keepdims=True)
    a = np.cross(w, rng.normal(size=(n, 3)))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.uniform(0, impact_max * r, n)
    target = a * b[:, None]
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d, np.linalg.norm(np.cross(o, d), axis=1)


@pytest.fixture(scope="module")
def sphere() -> TriMesh:
    return icosphere(R_SPHERE, 4)  # 2562 vertices, 5120 faces


@pytest.fixture(scope="module")
def caster(sphere) -> RayCaster:
    return RayCaster([sphere])


def test_sphere_hits_match_analytic(sphere, caster):
    rng = np.random.default_rng(0)
    r_in = inradius(sphere)
    assert R_SPHERE - r_in < 2e-4  # chord error of the mesh: 0.11 mm
    o, d, b = rays_at_sphere(rng, 20000, R_SPHERE, 1.3)
    hits = caster.cast(o, d)
    assert isinstance(hits, RayHits)
    assert hits.t_hit.dtype == np.float64 and hits.t_hit.shape == (20000,)
    assert hits.geometry_id.dtype == np.int64 and hits.triangle_id.dtype == np.int64
    assert hits.barycentric_uv.shape == (20000, 2) and hits.normals.shape == (20000, 3)

    t_outer = sphere_t(o, d, R_SPHERE)
    t_inner = sphere_t(o, d, r_in)
    # Rays that miss the circumscribed sphere miss the mesh; rays that hit the inscribed one hit it.
    miss = b > R_SPHERE
    sure = b < r_in
    assert miss.sum() > 1000 and sure.sum() > 1000
    assert not hits.hit[miss].any()
    assert hits.hit[sure].all()
    assert np.all(np.isinf(hits.t_hit[miss]))
    assert np.all(hits.geometry_id[miss] == -1) and np.all(hits.triangle_id[miss] == -1)
    assert np.all(hits.normals[miss] == 0)
    # The mesh surface lies between the inscribed and circumscribed spheres: so does the hit.
    h = hits.hit
    assert np.all(hits.t_hit[h] >= t_outer[h] - 1e-6)
    assert np.all(hits.t_hit[h] <= t_inner[h] + 1e-6)
    assert np.all(hits.geometry_id[h] == 0)
    assert np.all((hits.triangle_id[h] >= 0) & (hits.triangle_id[h] < sphere.n_faces))
    # Normals: unit, outward, close to radial, equal to the face normal of the triangle hit.
    p = hits.points(o, d)
    radial = p[h] / np.linalg.norm(p[h], axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(hits.normals[h], axis=1), 1.0, atol=1e-6)
    assert np.min(np.einsum("ij,ij->i", hits.normals[h], radial)) > 0.995
    # (Embree computes them in float32)
    np.testing.assert_allclose(hits.normals[h], sphere.face_normals()[hits.triangle_id[h]], atol=2e-5)
    assert np.all(np.isnan(p[~h]))


def test_unnormalised_directions_scale_t(caster):
    rng = np.random.default_rng(1)
    o, d, _ = rays_at_sphere(rng, 5000, R_SPHERE, 0.9)
    scale = rng.uniform(0.2, 5.0, (5000, 1))
    unit = caster.cast(o, d)
    scaled = caster.cast(o, d * scale)
    assert unit.hit.all() and scaled.hit.all()
    np.testing.assert_allclose(scaled.t_hit * scale[:, 0], unit.t_hit, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(scaled.points(o, d * scale), unit.points(o, d), atol=1e-6)


def test_pinhole_directions_give_z_depth(caster):
    # Camera at z = -0.4 looking along +z; directions (x, y, 1) as K^-1 [u, v, 1] gives them.
    h, w = 24, 32
    xs, ys = np.meshgrid(np.linspace(-0.5, 0.5, w), np.linspace(-0.4, 0.4, h))
    dirs = np.stack([xs, ys, np.ones_like(xs)], axis=-1)  # (H, W, 3)
    centre = np.array([0.0, 0.0, -0.4])
    hits = caster.cast(centre, dirs)
    assert hits.t_hit.shape == (h, w) and hits.normals.shape == (h, w, 3) and hits.hit.shape == (h, w)
    assert hits.hit.any() and not hits.hit.all()
    p = hits.points(centre, dirs)
    np.testing.assert_allclose(p[hits.hit][:, 2] - centre[2], hits.t_hit[hits.hit], atol=1e-6)
    # the batched result is the flat result reshaped; float32 input agrees to float32 precision
    flat = caster.cast(np.broadcast_to(centre, (h * w, 3)), dirs.reshape(-1, 3))
    np.testing.assert_array_equal(flat.t_hit.reshape(h, w), hits.t_hit)
    np.testing.assert_array_equal(flat.triangle_id.reshape(h, w), hits.triangle_id)
    f32 = caster.cast(centre.astype(np.float32), dirs.astype(np.float32))
    np.testing.assert_array_equal(f32.hit, hits.hit)
    np.testing.assert_allclose(f32.t_hit[hits.hit], hits.t_hit[hits.hit], atol=1e-6)


def test_barycentric_uv_reconstructs_hit_point(sphere, caster):
    rng = np.random.default_rng(2)
    o, d, _ = rays_at_sphere(rng, 5000, R_SPHERE, 1.1)
    hits = caster.cast(o, d)
    h = hits.hit
    tri = sphere.vertices[sphere.faces[hits.triangle_id[h]]]  # (M, 3 vertices, 3)
    u, v = hits.barycentric_uv[h, 0], hits.barycentric_uv[h, 1]
    assert np.all(u >= -1e-6) and np.all(v >= -1e-6) and np.all(u + v <= 1 + 1e-6)
    p_uv = (1 - u - v)[:, None] * tri[:, 0] + u[:, None] * tri[:, 1] + v[:, None] * tri[:, 2]
    np.testing.assert_allclose(p_uv, hits.points(o, d)[h], atol=1e-6)
    w = hits.barycentric_weights()
    np.testing.assert_allclose(np.einsum("mk,mkj->mj", w[h], tri), p_uv, atol=1e-12)
    assert np.all(w[~h] == 0)


@pytest.mark.parametrize("rebuild_factor", [0, 10**9], ids=["mesh-moved", "rays-moved"])
def test_posed_body_matches_explicitly_transformed_mesh(rebuild_factor):
    rng = np.random.default_rng(3)
    m = o3d.geometry.TriangleMesh.create_torus(
        torus_radius=0.08, tube_radius=0.03, radial_resolution=40, tubular_resolution=20
    )
    torus = TriMesh(vertices=np.asarray(m.vertices) + [0.01, -0.02, 0.03], faces=np.asarray(m.triangles))
    R = random_rotation(rng)
    t = np.array([0.05, -0.03, 0.6])
    posed = RayCaster([torus])
    posed.rebuild_factor = rebuild_factor  # both ways of serving a pose must agree with a moved mesh
    moved = RayCaster([torus.transformed(R, t)])
    # rays from a camera at the origin towards the torus' neighbourhood
    n = 20000
    o = np.zeros((n, 3)) + rng.normal(scale=0.01, size=(n, 3))
    d = t + rng.normal(scale=0.07, size=(n, 3)) - o
    a = posed.cast(o, d, world_from_body={0: (R, t)})
    b = moved.cast(o, d)
    assert 0.2 < a.hit.mean() < 0.9
    same = a.hit == b.hit
    assert same.mean() > 0.999  # only rays grazing the silhouette may differ in float32
    both = a.hit & b.hit
    # Embree is float32: a grazing hit (ray nearly in the face's plane) amplifies rounding, so 1e-6
    # holds where the incidence is not grazing and 1e-5 everywhere.
    cos_inc = np.abs(np.einsum("ij,ij->i", a.normals, d)) / np.linalg.norm(d, axis=1)
    steep = both & (cos_inc > 0.2)
    assert steep.sum() > 0.9 * both.sum()
    np.testing.assert_allclose(a.t_hit[steep], b.t_hit[steep], atol=1e-6)
    np.testing.assert_allclose(a.points(o, d)[steep], b.points(o, d)[steep], atol=1e-6)
    np.testing.assert_allclose(a.t_hit[both], b.t_hit[both], atol=1e-5)
    same_tri = both & (a.triangle_id == b.triangle_id)
    assert same_tri.sum() > 0.999 * both.sum()
    np.testing.assert_allclose(a.normals[same_tri], b.normals[same_tri], atol=5e-5)
    # the barycentric uv in the body's mesh, moved to the world, is the world hit point
    tri = torus.vertices[torus.faces[a.triangle_id[both]]]
    w = a.barycentric_weights()[both]
    p_body = np.einsum("mk,mkj->mj", w, tri)
    np.testing.assert_allclose(p_body @ R.T + t, a.points(o, d)[both], atol=1e-5)
    np.testing.assert_allclose((p_body @ R.T + t)[steep[both]], a.points(o, d)[steep], atol=1e-6)
    # an exact identity pose keeps the fast path and gives the unposed answer
    c = posed.cast(o, d, world_from_body={0: (np.eye(3), np.zeros(3))})
    np.testing.assert_array_equal(c.t_hit, posed.cast(o, d).t_hit)


def test_two_bodies_nearest_wins_with_ids():
    near = icosphere(0.05, 3, center=(0, 0, 0.3))
    far = icosphere(0.15, 3, center=(0, 0, 0.6))
    caster = RayCaster([far, near])  # id 0 = far, id 1 = near
    o = np.zeros((4, 3))
    d = np.array(
        [
            [0.0, 0.0, 1.0],  # through both centres: the near one wins
            [0.2, 0.0, 1.0],  # passes 0.059 from the near centre (r 0.05), 0.118 from the far (r 0.15)
            [0.0, 0.5, 1.0],  # misses both
            [0.0, 0.0, -1.0],  # away from both
        ]
    )
    hits = caster.cast(o, d)
    np.testing.assert_array_equal(hits.geometry_id, [1, 0, -1, -1])
    np.testing.assert_allclose(hits.t_hit[0], 0.25, atol=1e-3)  # near sphere's front pole
    assert np.isinf(hits.t_hit[2:]).all()
    only_far = caster.cast(o, d, geometry_ids=[0])
    np.testing.assert_array_equal(only_far.geometry_id, [0, 0, -1, -1])
    np.testing.assert_allclose(only_far.t_hit[0], 0.45, atol=2e-3)
    only_near = caster.cast(o, d, geometry_ids=[1])
    np.testing.assert_array_equal(only_near.geometry_id, [1, -1, -1, -1])
    # the per-body loop (a pose given) agrees with the single-scene fast path
    looped = caster.cast(o, d, world_from_body={0: (np.eye(3), np.array([0.0, 0.0, 1e-12]))})
    np.testing.assert_array_equal(looped.geometry_id, hits.geometry_id)
    np.testing.assert_allclose(looped.t_hit[:2], hits.t_hit[:2], atol=1e-6)
    np.testing.assert_array_equal(looped.triangle_id, hits.triangle_id)


def test_one_template_at_two_poses():
    template = icosphere(0.05, 3)
    caster = RayCaster([template, template])
    rot = random_rotation(np.random.default_rng(4))
    poses = {0: (np.eye(3), np.array([0.15, 0.0, 0.6])), 1: (rot, np.array([0.0, 0.0, 0.3]))}
    o = np.zeros((3, 3))
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.15, 0.0, 0.6]])  # last: 0.073 from body 1
    hits = caster.cast(o, d, world_from_body=poses)
    np.testing.assert_array_equal(hits.geometry_id, [1, 1, 0])
    np.testing.assert_allclose(hits.t_hit[:2], [0.25, 0.125], atol=2e-3)
    # world normals at the front poles point back at the camera
    np.testing.assert_allclose(hits.normals[:2], [[0, 0, -1], [0, 0, -1]], atol=0.05)
    swapped = caster.cast(o, d, world_from_body={0: poses[1], 1: poses[0]})
    np.testing.assert_array_equal(swapped.geometry_id, [0, 0, 1])


def test_count_intersections_and_occupancy(sphere, caster):
    # (directions skewed off the axes: a ray through a shared vertex may be counted twice)
    o = np.array([[0.001, 0.002, -0.5], [0.0, 0.0, 0.0], [0.0, 0.5, -0.5]])
    d = np.array([[0.003, -0.001, 1.0], [0.3, 0.2, 1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(caster.count_intersections(o, d), [2, 1, 0])
    np.testing.assert_array_equal(caster.count_intersections(o, d, 0), [2, 1, 0])
    two = RayCaster([sphere, icosphere(0.1, 3, center=(0, 0, 0.5))])
    np.testing.assert_array_equal(two.count_intersections(o, d), [4, 1, 0])
    np.testing.assert_array_equal(two.count_intersections(o, d, 1), [2, 0, 0])
    R = random_rotation(np.random.default_rng(5))
    np.testing.assert_array_equal(
        two.count_intersections(o, d, world_from_body={1: (R, np.array([0.0, 0.0, 3.0]))}), [2, 1, 0]
    )

    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.098], [0.0, 0.0, 0.102], [0.3, 0.0, 0.0]])
    np.testing.assert_array_equal(caster.occupancy(pts), [True, True, False, False])
    # overlapping bodies are each tested on their own
    overlap = RayCaster([sphere, sphere])
    np.testing.assert_array_equal(overlap.occupancy(pts), [True, True, False, False])
    moved = overlap.occupancy(pts, world_from_body={1: (np.eye(3), np.array([0.3, 0.0, 0.0]))})
    np.testing.assert_array_equal(moved, [True, True, False, True])
    np.testing.assert_array_equal(
        overlap.occupancy(pts, 1, world_from_body={1: (np.eye(3), np.array([0.3, 0.0, 0.0]))}),
        [False, False, False, True],
    )
    assert caster.occupancy(pts.reshape(2, 2, 3)).shape == (2, 2)


def test_one_shot_matches_caster(sphere, caster):
    rng = np.random.default_rng(6)
    o, d, _ = rays_at_sphere(rng, 1000, R_SPHERE, 1.2)
    a = cast_rays(sphere, o, d)
    b = caster.cast(o, d)
    np.testing.assert_array_equal(a.t_hit, b.t_hit)
    np.testing.assert_array_equal(a.triangle_id, b.triangle_id)


def test_empty_batch(caster):
    hits = caster.cast(np.zeros((0, 3)), np.zeros((0, 3)))
    assert hits.t_hit.shape == (0,) and hits.normals.shape == (0, 3)


def test_bad_input_raises(caster, sphere):
    o = np.zeros((5, 3))
    with pytest.raises(ValueError, match=r"origins.*\(5, 2\)"):
        caster.cast(np.zeros((5, 2)), o)
    with pytest.raises(ValueError, match="broadcastable"):
        caster.cast(o, np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"world_from_body\[0\]: R expected shape \(3, 3\)"):
        caster.cast(o, o, world_from_body={0: (np.eye(2), np.zeros(3))})
    with pytest.raises(ValueError, match="rotation"):
        caster.cast(o, o, world_from_body={0: (2 * np.eye(3), np.zeros(3))})
    with pytest.raises(ValueError, match="key 3"):
        caster.cast(o, o, world_from_body={3: (np.eye(3), np.zeros(3))})
    with pytest.raises(ValueError, match="geometry_ids"):
        caster.cast(o, o, geometry_ids=[1])
    with pytest.raises(ValueError, match="meshes"):
        RayCaster([])
    with pytest.raises(ValueError, match="nsamples"):
        caster.occupancy(o, nsamples=2)
