"""Contact targets (Eq. 9–11): an icosphere "object" pressed by box "hands", checked analytically and
against the whole-template heat method (HeatGeodesicSolver)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hmdo_geom.deform.contact import (
    ContactDiffuser,
    ContactOptions,
    DiffusionDirection,
    RayDirection,
    Reduction,
    contact_targets,
)
from hmdo_geom.mesh.geodesics import HeatGeodesicSolver
from hmdo_geom.mesh.primitives import box, icosphere
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.transforms import look_at

R_OBJ = 0.05


@pytest.fixture(scope="module")
def sphere() -> TriMesh:
    return icosphere(R_OBJ, 4)  # 2,562 vertices, mean edge ~3.4 mm


#: Eq. 10-11 as the paper writes them (λ_c = 0.2 per mm, along the vertex normal); the defaults spread wider
#: along the penetration direction (ContactOptions' docstring), tested in test_the_defaults_push_where_the_hand_does
PAPER = ContactOptions(lambda_c=0.2, diffusion_direction=DiffusionDirection.VERTEX_NORMAL, reduction=Reduction.MEAN)


@pytest.fixture(scope="module")
def diffuser(sphere) -> ContactDiffuser:
    return ContactDiffuser(sphere, PAPER)


@pytest.fixture(scope="module")
def heat(sphere) -> HeatGeodesicSolver:
    return HeatGeodesicSolver(sphere)


def _merge(*meshes: TriMesh) -> TriMesh:
    v, f, off = [], [], 0
    for m in meshes:
        v.append(m.vertices)
        f.append(m.faces + off)
        off += m.n_vertices
    return TriMesh(vertices=np.concatenate(v), faces=np.concatenate(f))


def _pressing_box(point: np.ndarray, depth: float, size: float = 0.004, length: float = 0.02) -> TriMesh:
    """A box whose inner face lies ``depth`` below the sphere point ``point``, perpendicular to its radius."""
    n = point / np.linalg.norm(point)
    R_cam, _ = look_at(np.zeros(3), n)  # rows: x, y, z = n
    world_from_box = R_cam.T
    centre = point - depth * n + 0.5 * length * n
    return box((size, size, length)).transformed(world_from_box, centre)


def test_penetrating_vertices_and_targets_analytic(sphere, diffuser):
    lo, hi = np.array([0.04, -0.0105, -0.0105]), np.array([0.09, 0.0105, 0.0105])
    hand = box(tuple(hi - lo), tuple((hi + lo) / 2))
    v = sphere.vertices
    margin = np.min(np.abs(np.concatenate([v - lo, v - hi], axis=1)))
    assert margin > 2e-5  # no vertex within float32 reach of a face: the analytic answer is unambiguous
    truth = np.flatnonzero(np.all((v > lo) & (v < hi), axis=1))
    ct = diffuser.targets(v, hand)
    np.testing.assert_array_equal(ct.penetrating, truth)
    assert ct.penetrating.dtype == np.int64 and len(truth) > 20
    # rays along the inward normal (−v/|v| on the sphere, up to the mesh normal's tilt) leave the box
    # through its face x = 0.04
    np.testing.assert_allclose(ct.hits[:, 0], 0.04, atol=1e-6)
    assert np.all(np.abs(ct.hits[:, 1:]) <= 0.0105 + 1e-6)
    np.testing.assert_allclose(ct.depth, np.linalg.norm(ct.hits - v[truth], axis=1), atol=1e-12)
    radial = v[truth] * (1 - 0.04 / v[truth, 0])[:, None]  # the exit along the exact radius
    np.testing.assert_allclose(ct.depth, np.linalg.norm(radial, axis=1), rtol=0.02)
    np.testing.assert_allclose(ct.targets[truth], ct.hits)
    assert set(truth) <= set(ct.affected)


def test_single_contact_influence_follows_eq11(sphere, diffuser, heat):
    k = int(np.argmax(sphere.vertices[:, 0]))  # the vertex at (R, 0, 0)
    depth = 0.003
    hand = _pressing_box(sphere.vertices[k], depth)
    ct = diffuser.targets(sphere.vertices, hand)
    np.testing.assert_array_equal(ct.penetrating, [k])
    np.testing.assert_allclose(ct.depth, [depth], atol=2e-7)
    np.testing.assert_allclose(ct.hits[0], sphere.vertices[k] * (1 - depth / R_OBJ), atol=2e-7)

    g_mm = heat.distance(k) * 1000.0
    expect = depth * 1000.0 * np.exp(-0.2 * g_mm)  # mm
    others = np.arange(sphere.n_vertices) != k
    aff = np.zeros(sphere.n_vertices, bool)
    aff[ct.affected] = True
    # the cut-off at I = 0.02 (a band of ±25 % around it left to the geodesic's error)
    assert np.all(aff[others & (expect >= 0.025)])
    assert not np.any(aff[others & (expect <= 0.015)])
    assert np.all(ct.influence[~aff] == 0) and np.all(ct.influence[aff & others] >= 0.02)
    # influence = d · exp(−λ G): the patch heat method agrees with the whole-template one
    sel = others & aff & (expect >= 0.025)
    np.testing.assert_allclose(np.log(ct.influence[sel]), np.log(expect[sel]), atol=0.05)
    # N = 1: each affected vertex moves by its influence along its inward normal
    disp = ct.targets - sphere.vertices
    np.testing.assert_allclose(np.linalg.norm(disp[sel], axis=1) * 1000, ct.influence[sel], rtol=1e-9)
    radial = sphere.vertices[sel] / R_OBJ
    cos = -(disp[sel] * radial).sum(axis=1) / np.linalg.norm(disp[sel], axis=1)
    assert cos.min() > 0.999
    # decays with geodesic distance (great circle on the sphere): monotone beyond the heat error
    gc = R_OBJ * np.arccos(np.clip(sphere.vertices @ sphere.vertices[k] / R_OBJ**2, -1, 1)) * 1000
    order = np.argsort(gc[sel])
    infl, dist = ct.influence[sel][order], gc[sel][order]
    later = dist[None, :] > dist[:, None] + 1.0  # at least 1 mm farther
    assert not np.any(later & (infl[None, :] > infl[:, None]))
    # reach: nothing beyond ln(d/cutoff)/λ (+ the heat method's error)
    assert gc[aff].max() <= np.log(3.0 / 0.02) / 0.2 + 1.0
    assert ct.n_affecting[sel].max() == 1


def test_two_contacts_average_over_affecting(sphere, diffuser, heat):
    v = sphere.vertices
    a = int(np.argmax(v[:, 0]))
    b = int(np.argmax(v @ np.array([np.cos(0.25), np.sin(0.25), 0.0])))  # ~12 mm away along the sphere
    assert a != b
    hand = _merge(_pressing_box(v[a], 0.003), _pressing_box(v[b], 0.0015))
    ct = diffuser.targets(v, hand)
    np.testing.assert_array_equal(ct.penetrating, sorted([a, b]))
    d = dict(zip(ct.penetrating.tolist(), ct.depth.tolist(), strict=True))
    assert d[a] == pytest.approx(0.003, abs=2e-7) and d[b] == pytest.approx(0.0015, abs=2e-7)
    Ia = 3.0 * np.exp(-0.2 * heat.distance(a) * 1000)
    Ib = 1.5 * np.exp(-0.2 * heat.distance(b) * 1000)
    # vertices clearly affected by both (and not a contact): the mean of the two, along −n
    both = (Ia >= 0.025) & (Ib >= 0.025)
    both[[a, b]] = False
    assert both.sum() > 50
    mag = np.linalg.norm(ct.targets - v, axis=1) * 1000
    np.testing.assert_allclose(mag[both], 0.5 * (Ia + Ib)[both], rtol=0.08)
    np.testing.assert_array_equal(ct.n_affecting[both], 2)
    np.testing.assert_allclose(ct.influence[both], (Ia + Ib)[both], rtol=0.08)
    # one only: its own influence, not halved
    only_a = (Ia >= 0.025) & (Ib <= 0.015)
    only_a[[a, b]] = False
    assert only_a.any()
    np.testing.assert_allclose(mag[only_a], Ia[only_a], rtol=0.08)
    # Reduction.MAX (beyond the paper): the strongest contact alone
    ct_max = ContactDiffuser(sphere, replace(PAPER, reduction=Reduction.MAX)).targets(v, hand)
    mag_max = np.linalg.norm(ct_max.targets - v, axis=1) * 1000
    np.testing.assert_allclose(mag_max[both], np.maximum(Ia, Ib)[both], rtol=0.08)
    np.testing.assert_array_equal(ct_max.affected, ct.affected)


def test_no_contact_is_identity(sphere, diffuser):
    hand = box((0.02, 0.02, 0.02), (0.2, 0.0, 0.0))
    ct = diffuser.targets(sphere.vertices, hand)
    assert not ct.in_contact
    np.testing.assert_array_equal(ct.targets, sphere.vertices)
    for arr, shape in ((ct.penetrating, (0,)), (ct.affected, (0,)), (ct.depth, (0,)), (ct.hits, (0, 3))):
        assert arr.shape == shape
    assert ct.penetrating.dtype == np.int64 and ct.affected.dtype == np.int64
    np.testing.assert_array_equal(ct.influence, 0.0)
    assert ct.summary()["n_penetrating"] == 0


def test_units_metres_options_and_one_shot(sphere):
    k = int(np.argmax(sphere.vertices[:, 0]))
    hand = _pressing_box(sphere.vertices[k], 0.003)
    # in metres, d = 0.003 < cutoff 0.02: no vertex but the contact itself is affected
    ct = contact_targets(sphere, sphere.vertices, hand, ContactOptions(units_mm=False))
    np.testing.assert_array_equal(ct.affected, [k])
    np.testing.assert_array_equal(np.flatnonzero(np.any(ct.targets != sphere.vertices, axis=1)), [k])
    # the penetration direction (from p̂_o to p̂_h, here −x) moves the neighbours along −x
    ct = contact_targets(sphere, sphere.vertices, hand,
                         ContactOptions(diffusion_direction=DiffusionDirection.PENETRATION))
    disp = (ct.targets - sphere.vertices)[ct.affected]
    disp = disp[np.linalg.norm(disp, axis=1) > 0]
    np.testing.assert_allclose(disp / np.linalg.norm(disp, axis=1, keepdims=True), [[-1.0, 0, 0]] * len(disp),
                               atol=1e-6)
    # closest-point targets: the 4 mm box's side faces (2 mm away) are nearer than its inner face (3 mm)
    ct = contact_targets(sphere, sphere.vertices, hand, ContactOptions(ray_direction=RayDirection.CLOSEST))
    np.testing.assert_allclose(ct.depth, [0.002], atol=2e-7)


def test_the_defaults_push_where_the_hand_does(sphere, heat):
    """Default ContactOptions: λ_c = 0.1/mm and the mean of I_i u_i, so a lone contact moves its neighbours along
    its own push by d · exp(−0.1 G), farther than the paper's 0.2 reaches."""
    k = int(np.argmax(sphere.vertices[:, 0]))
    hand = _pressing_box(sphere.vertices[k], 0.003)
    ct = ContactDiffuser(sphere).targets(sphere.vertices, hand)
    disp = ct.targets - sphere.vertices
    expect = 3.0 * np.exp(-0.1 * heat.distance(k) * 1000)
    sel = (expect >= 0.05) & (np.arange(sphere.n_vertices) != k)
    np.testing.assert_allclose(np.linalg.norm(disp[sel], axis=1) * 1000, expect[sel], rtol=0.1)
    np.testing.assert_allclose(disp[sel] / np.linalg.norm(disp[sel], axis=1, keepdims=True), [[-1.0, 0, 0]] * sel.sum(),
                               atol=1e-6)
    paper = ContactDiffuser(sphere, PAPER).targets(sphere.vertices, hand)
    assert len(ct.affected) > 2 * len(paper.affected)


def test_patch_geodesics_match_whole_template(sphere, diffuser, heat):
    src = np.array([3, 700, 2000])
    reach = np.full(3, 0.02)
    patch, G = diffuser.geodesic_columns(src, reach)
    assert len(patch) < sphere.n_vertices
    for j, s in enumerate(src):
        ref = heat.distance(s)[patch]
        inside = ref < reach[j]
        assert inside.sum() > 30
        np.testing.assert_allclose(G[inside, j], ref[inside], atol=0.2 * diffuser.mean_edge_length)
    patch, G = diffuser.geodesic_columns(src)  # whole template
    np.testing.assert_allclose(G[:, 0], heat.distance(3), atol=0.3 * diffuser.mean_edge_length)


def test_bad_input_gives_one_clear_error(sphere, diffuser):
    hand = box((0.02, 0.02, 0.02), (0.05, 0.0, 0.0))
    open_hand = TriMesh(vertices=hand.vertices, faces=hand.faces[:-1])
    with pytest.raises(ValueError, match="hand: expected a watertight mesh"):
        diffuser.targets(sphere.vertices, open_hand)
    with pytest.raises(ValueError, match=r"vertices: expected shape \(2562, 3\)"):
        diffuser.targets(sphere.vertices[:-1], hand)
    with pytest.raises(ValueError, match="lambda_c"):
        ContactOptions(lambda_c=0.0)
    with pytest.raises(ValueError, match="referenced by no face"):
        ContactDiffuser(TriMesh(vertices=np.vstack([sphere.vertices, [[1.0, 1, 1]]]), faces=sphere.faces))


def test_memoised_geodesics_do_not_change_the_result(sphere, diffuser):
    """Targets from a warmed memo, a fresh diffuser and one whose tiny budget evicts fields are bit-identical."""
    hand = icosphere(0.02, 3, center=(0.06, 0.0, 0.0))
    diffuser.targets(sphere.vertices, _pressing_box(sphere.vertices[7], 0.004, size=0.02))  # other fields first
    a = diffuser.targets(sphere.vertices, hand)
    b = ContactDiffuser(sphere, PAPER).targets(sphere.vertices, hand)
    tiny = ContactDiffuser(sphere, replace(PAPER, geodesic_cache_mb=0.01))
    c = tiny.targets(sphere.vertices, hand)
    assert len(a.penetrating) > 14 and len(tiny.geodesics) < len(a.penetrating)  # it evicted
    for other in (b, c):
        np.testing.assert_array_equal(other.affected, a.affected)
        np.testing.assert_array_equal(other.targets, a.targets)
        np.testing.assert_array_equal(other.influence, a.influence)
        np.testing.assert_array_equal(other.n_affecting, a.n_affecting)
    # the same hand object reuses its BVH; a deformed state is re-detected (fewer contacts once pushed)
    c = diffuser.targets(a.targets, hand)
    assert len(c.penetrating) < len(a.penetrating)


def test_influence_stays_in_its_connected_component():
    a = icosphere(0.02, 3)
    b = icosphere(0.02, 3, center=(0.0, 0.0, 0.041))  # 1 mm gap: close in space, no path on the surface
    two = _merge(a, b)
    k = int(np.argmax(a.vertices[:, 2]))  # top of the lower sphere, facing the upper one
    hand = _pressing_box(two.vertices[k], 0.004, size=0.002, length=0.0045)  # ends 0.5 mm above the top
    ct = ContactDiffuser(two).targets(two.vertices, hand)
    np.testing.assert_array_equal(ct.penetrating, [k])
    assert len(ct.affected) > 10
    assert ct.affected.max() < a.n_vertices  # nothing on the upper sphere, 1 mm away in space


def test_inward_facing_hand_is_handled(sphere, diffuser):
    k = int(np.argmax(sphere.vertices[:, 0]))
    hand = _pressing_box(sphere.vertices[k], 0.003)
    flipped = TriMesh(vertices=hand.vertices, faces=hand.faces[:, ::-1])  # clockwise: normals point inwards
    a, b = diffuser.targets(sphere.vertices, hand), diffuser.targets(sphere.vertices, flipped)
    np.testing.assert_allclose(b.depth, a.depth, atol=1e-9)  # the ray hit, not the closest-point fallback
    np.testing.assert_allclose(b.targets, a.targets, atol=1e-9)


def test_memoised_fields_equal_fresh_ones(sphere):
    """A kept field is the fresh single-source solve truncated at the kept radius, bit for bit; asking again
    solves nothing, asking farther solves it again and keeps it farther; the hand cache is cleared alone."""
    from hmdo_geom.deform.patch_geodesics import PatchSystem

    d = ContactDiffuser(sphere)
    memo = d.geodesics
    fresh = PatchSystem(d._geometry)
    for v in (5, 900, 5, 2100):
        rows, dist = memo.field(v, 0.01)
        full = fresh.distances(v)
        keep = np.flatnonzero(full <= memo.radius)
        np.testing.assert_array_equal(rows, keep)
        np.testing.assert_array_equal(dist, full[keep])
    assert memo.n_solved == 3 and len(memo) == 3
    rows, dist = memo.field(900, 2.0 * memo.radius)  # farther than kept: solved again, kept farther
    assert memo.n_solved == 4 and len(rows) > len(keep) and np.isfinite(dist).all()
    full = fresh.distances(900)
    np.testing.assert_array_equal(dist, full[rows])
    np.testing.assert_array_equal(rows, np.flatnonzero(full <= 2.5 * memo.radius))
    k = int(np.argmax(sphere.vertices[:, 0]))
    d.targets(sphere.vertices, _pressing_box(sphere.vertices[k], 0.004, size=0.02))
    d.clear_cache()
    assert d._hand is None and d._memo is memo and len(memo) > 4
    d.clear_geodesics()
    assert d._memo is None
