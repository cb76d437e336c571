"""Energy terms (Eq. 9–15) and the Levenberg–Marquardt solve (§4.3) on analytic cases."""

import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.deform.contact import ContactDiffuser, ContactTargets
from hmdo_geom.deform.energy import (
    EnergyWeights,
    Term,
    contact_residuals,
    reg_residuals,
    rigid_residuals,
    silhouette_residuals,
)
from hmdo_geom.deform.graph import EmbeddedDeformation, identity_params
from hmdo_geom.deform.solver import DeformOptions, FrameDeformer
from hmdo_geom.mesh.primitives import box, icosphere
from hmdo_geom.metrics import intersection_volume_cm3
from hmdo_geom.transforms import rotvec_to_matrix
from template_builder.graph import GraphOptions, build_deformation_graph


@pytest.fixture(scope="module")
def sphere():
    mesh = icosphere(0.05, 4)
    graph = build_deformation_graph(mesh, GraphOptions(n_nodes=120, seed=0))
    return mesh, graph


def _fd_check(fun, x, J, rng, n=30, h=1e-6, atol=1e-6):
    J = J.toarray()
    for j in rng.choice(x.size, n, replace=False):
        e = np.zeros(x.size)
        e[j] = h
        fd = (fun((x.ravel() + e).reshape(x.shape)) - fun((x.ravel() - e).reshape(x.shape))) / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, atol=atol * max(1.0, np.abs(fd).max()))


def test_term_jacobians_match_finite_differences(sphere):
    mesh, graph = sphere
    m = EmbeddedDeformation.from_graph(mesh, graph)
    rng = np.random.default_rng(0)
    x = identity_params(m.n_nodes) + rng.normal(0, 0.05, (m.n_nodes, 12))
    tgt = mesh.vertices + 0.001
    ids = np.arange(0, mesh.n_vertices, 7)
    _fd_check(lambda y: contact_residuals(m, y, tgt, ids)[0], x, contact_residuals(m, x, tgt, ids)[1], rng)
    _fd_check(lambda y: reg_residuals(m, y)[0], x, reg_residuals(m, x)[1], rng)
    _fd_check(lambda y: rigid_residuals(y, scale=3.0)[0], x, rigid_residuals(x, scale=3.0)[1], rng)
    K = np.array([[500.0, 0, 160], [0, 500, 120], [0, 0, 1]])
    cams = [Camera(name="a", K=K, dist=np.array([-0.1, 0.05, 0, 0, 0]), size_wh=(320, 240),
                   R=rotvec_to_matrix(np.array([0.1, -0.2, 0.05])), t=np.array([0.0, 0.0, 0.4])),
            Camera(name="b", K=K, dist=np.zeros(5), size_wh=(320, 240), R=np.eye(3), t=np.array([0.01, 0, 0.5]))]
    sid = ids[:40]
    cam_idx = np.arange(40) % 2
    px = rng.uniform(0, 200, (40, 2))
    r, J = silhouette_residuals(m, x, sid, px, cams, cam_idx)
    _fd_check(lambda y: silhouette_residuals(m, y, sid, px, cams, cam_idx)[0], x, J, rng, atol=1e-4)
    # rigid residuals vanish on rotations
    xr = identity_params(m.n_nodes)
    xr[:, :9] = rotvec_to_matrix(np.array([0.3, -0.2, 0.5])).ravel()
    assert np.abs(rigid_residuals(xr)[0]).max() < 1e-12


class AffineTargets:
    """Private stand-in of a ContactDiffuser: every vertex targets one known affine map of the template."""

    def __init__(self, template, world_from_object, A0, t0):
        R, t = world_from_object
        self.targets_world = (template.vertices @ A0.T + t0) @ R.T + t
        self.n = template.n_vertices

    def targets(self, vertices, hand):
        all_ids = np.arange(self.n)
        return ContactTargets(penetrating=all_ids[:10], hits=self.targets_world[:10], depth=np.full(10, 1e-3),
                              targets=self.targets_world, affected=all_ids, influence=np.ones(self.n))


def test_known_affine_is_recovered(sphere):
    mesh, graph = sphere
    A0 = np.array([[1.05, 0.1, 0.0], [-0.05, 0.95, 0.02], [0.0, 0.03, 1.1]])
    t0 = np.array([0.004, -0.002, 0.003])
    pose = (rotvec_to_matrix(np.array([0.2, 0.1, -0.4])), np.array([0.1, 0.2, 0.05]))
    # a stand-in diffuser (only ``targets``): 'anchored' needs a ContactDiffuser
    fd = FrameDeformer(mesh, graph, DeformOptions(terms=(Term.CONTACT, Term.REG), max_iterations=10,
                                                  target_update="escalate"))
    hand = box((0.01, 0.01, 0.01))
    res = fd.deform(pose, hand, diffuser=AffineTargets(mesh, pose, A0, t0))
    np.testing.assert_allclose(res.vertices_object, mesh.vertices @ A0.T + t0, atol=1e-5)  # 10 µm
    np.testing.assert_allclose(res.params[:, :9], np.tile(A0.ravel(), (len(graph.nodes), 1)), atol=1e-4)
    np.testing.assert_allclose(res.vertices, res.vertices_object @ pose[0].T + pose[1], atol=1e-12)
    assert res.energies["contact"] < 1e-3 and res.energies["reg"] < 1e-3  # λ·Σ|r|², mm²


class FixedTargets(AffineTargets):
    """Private stand-in of a ContactDiffuser with given world targets."""

    def __init__(self, targets_world):
        self.targets_world = targets_world
        self.n = len(targets_world)


def test_per_node_affines_are_recovered(sphere):
    mesh, graph = sphere
    m = EmbeddedDeformation.from_graph(mesh, graph)
    rng = np.random.default_rng(5)
    x_true = identity_params(m.n_nodes) + np.concatenate(
        [rng.normal(0, 0.03, (m.n_nodes, 9)), rng.normal(0, 0.002, (m.n_nodes, 3))], axis=1)
    pose = (np.eye(3), np.zeros(3))
    fd = FrameDeformer(mesh, graph, DeformOptions(terms=(Term.CONTACT,), target_update="replace", max_iterations=4))
    res = fd.deform(pose, box((0.01, 0.01, 0.01)), diffuser=FixedTargets(m.apply(x_true)))
    np.testing.assert_allclose(res.vertices, m.apply(x_true), atol=1e-5)
    # the parameters are recovered wherever the vertices determine them (A's column along a flat
    # patch's normal is not): the difference lies in the Jacobian's null space
    assert np.abs(m.jacobian @ (res.params - x_true).ravel()).max() < 1e-5


@pytest.fixture(scope="module")
def pressed(sphere):
    """A sphere posed in the world and a box 'finger' pressing 6 mm into it along the world +x axis."""
    mesh, graph = sphere
    R = rotvec_to_matrix(np.array([0.0, 0.0, 0.7]))
    t = np.array([0.2, -0.1, 0.05])
    finger = box((0.03, 0.015, 0.015), center=(0.2 + 0.05 + 0.015 - 0.006, -0.1, 0.05))
    return mesh, graph, (R, t), finger


def test_contact_pulls_mesh_onto_hand_and_keeps_rest(pressed):
    mesh, graph, (R, t), finger = pressed
    diffuser = ContactDiffuser(mesh)
    fd = FrameDeformer(mesh, graph)
    res = fd.deform((R, t), finger, diffuser=diffuser)
    rigid = mesh.vertices @ R.T + t
    assert res.n_penetrating > 0 and res.reason in ("converged", "max iterations")
    before = intersection_volume_cm3(mesh.copy_with(vertices=rigid), finger, voxel_mm=0.5)
    after = intersection_volume_cm3(mesh.copy_with(vertices=res.vertices), finger, voxel_mm=0.5)
    assert before > 0.1
    assert after < 0.25 * before, (before, after)
    disp = np.linalg.norm(res.vertices - rigid, axis=1)
    far = rigid[:, 0] < 0.2 - 0.01  # the half of the sphere away from the finger
    assert disp[far].max() < 0.3e-3
    # the dent moves inwards (-x in the world) by about the 6 mm press
    assert 3e-3 < disp.max() < 9e-3
    # smooth: no face turns over, neighbouring vertices move alike
    f = mesh.faces
    n0 = np.cross(rigid[f[:, 1]] - rigid[f[:, 0]], rigid[f[:, 2]] - rigid[f[:, 0]])
    V = res.vertices
    n1 = np.cross(V[f[:, 1]] - V[f[:, 0]], V[f[:, 2]] - V[f[:, 0]])
    cos = np.einsum("ij,ij->i", n0, n1) / np.linalg.norm(n0, axis=1) / np.linalg.norm(n1, axis=1)
    assert cos.min() > 0.3
    e = mesh.edges_unique()
    d = res.vertices - rigid
    assert np.linalg.norm(d[e[:, 0]] - d[e[:, 1]], axis=1).max() < 0.5 * disp.max()


def test_regularisation_smooths_the_dent(pressed):
    mesh, graph, pose, finger = pressed
    diffuser = ContactDiffuser(mesh)
    fd = FrameDeformer(mesh, graph)
    rough = {}
    for name, terms in (("contact", (Term.CONTACT,)), ("reg", (Term.CONTACT, Term.REG, Term.RIGID))):
        res = fd.deform(pose, finger, diffuser=diffuser, options=DeformOptions(terms=terms))
        # E_reg itself: how far neighbouring nodes' maps disagree, mm
        rough[name] = float(np.abs(fd.model.node_predictions(res.params)).max())
    assert rough["reg"] < 0.7 * rough["contact"], rough


def test_no_contact_leaves_template_undeformed(pressed):
    mesh, graph, (R, t), finger = pressed
    away = finger.copy_with(vertices=finger.vertices + np.array([0.05, 0.0, 0.0]))
    fd = FrameDeformer(mesh, graph)
    res = fd.deform((R, t), away, diffuser=ContactDiffuser(mesh))
    assert res.reason == "no contact" and res.n_iterations == 0
    np.testing.assert_array_equal(res.vertices_object, mesh.vertices)
    np.testing.assert_allclose(res.vertices, mesh.vertices @ R.T + t, atol=0)
    np.testing.assert_array_equal(res.params, identity_params(len(graph.nodes)))
    none = fd.deform((R, t), None)
    assert none.reason == "no hand"
    np.testing.assert_array_equal(none.vertices_object, mesh.vertices)


def test_options_are_checked():
    with pytest.raises(ValueError, match="max_iterations"):
        DeformOptions(max_iterations=0)
    with pytest.raises(ValueError, match="EnergyWeights.reg"):
        EnergyWeights(reg=-1.0)
    with pytest.raises(ValueError):
        DeformOptions(terms=("contact", "bogus"))
    with pytest.raises(ValueError, match="contour_interval"):
        DeformOptions(contour_interval=0)
    with pytest.raises(ValueError, match="cg_tolerance"):
        DeformOptions(cg_tolerance=0.0)
    with pytest.raises(ValueError):
        DeformOptions(target_update="sticky")


def test_a_frame_does_not_depend_on_earlier_calls(pressed):
    """The diffuser reuses geodesics within a frame only: the same frame solved again gives the same result."""
    mesh, graph, pose, finger = pressed
    diffuser = ContactDiffuser(mesh)
    fd = FrameDeformer(mesh, graph)
    a = fd.deform(pose, finger, diffuser=diffuser)
    closer = (pose[0], pose[1] + np.array([0.003, 0.012, 0.0]))  # the same hand object, elsewhere and deeper
    fd.deform(closer, finger, diffuser=diffuser)  # another frame in between (a wider patch)
    b = fd.deform(pose, finger, diffuser=diffuser)
    c = FrameDeformer(mesh, graph).deform(pose, finger, diffuser=ContactDiffuser(mesh))
    np.testing.assert_array_equal(b.params, a.params)
    np.testing.assert_allclose(c.vertices, a.vertices, rtol=0, atol=1e-12)


def test_keep_update_holds_first_targets(pressed):
    mesh, graph, (R, t), finger = pressed
    diffuser = ContactDiffuser(mesh)
    fd = FrameDeformer(mesh, graph)
    rigid = mesh.vertices @ R.T + t
    first = diffuser.targets(rigid, finger)
    res = fd.deform((R, t), finger, diffuser=diffuser, options=DeformOptions(target_update="keep"))
    before = intersection_volume_cm3(mesh.copy_with(vertices=rigid), finger, voxel_mm=0.5)
    after = intersection_volume_cm3(mesh.copy_with(vertices=res.vertices), finger, voxel_mm=0.5)
    assert after < 0.25 * before, (before, after)
    # the penetrating vertices end near their rigid-pose targets (on the finger's face, 6 mm in)
    gap = np.linalg.norm(res.vertices[first.penetrating] - first.targets[first.penetrating], axis=1)
    assert np.median(gap) < 1.5e-3, np.median(gap)


def _cameras(centre):
    from hmdo_geom.transforms import look_at

    K = np.array([[400.0, 0, 160], [0, 400, 120], [0, 0, 1]])
    cams = []
    for i, eye in enumerate([(0.45, 0.05, 0.2), (-0.1, 0.45, 0.15), (0.2, -0.4, 0.3), (-0.4, -0.2, 0.1)]):
        R, t = look_at(np.array(eye) + centre, centre)
        cams.append(Camera(name=f"c{i}", K=K, dist=np.zeros(5), size_wh=(320, 240), R=R, t=t))
    return cams


def test_contour_correspondences_lie_on_the_mask_contour(pressed):
    from hmdo_geom.deform.energy import MaskContours, contour_correspondences, edge_faces
    from hmdo_geom.metrics import render_silhouette

    mesh, _, (R, t), _ = pressed
    cams = _cameras(t)
    posed = mesh.transformed(R, t)
    masks = [render_silhouette(posed, c) for c in cams]
    cams_obj = [c.with_pose(c.R @ R, c.R @ t + c.t) for c in cams]
    ids, px, ci = contour_correspondences(mesh.vertices, mesh.faces, edge_faces(mesh.faces), cams_obj,
                                          MaskContours(masks), None)
    assert set(ci.tolist()) == {0, 1, 2, 3} and len(ids) > 100
    uv = np.concatenate([cams_obj[c].project(mesh.vertices[ids[ci == c]])[0] for c in range(4)])
    order = np.concatenate([np.flatnonzero(ci == c) for c in range(4)])
    gap = np.linalg.norm(uv - px[order], axis=1)
    assert np.median(gap) < 1.0 and gap.max() <= 10.0  # pixels: the rim projects onto the mask's contour
    # rim vertices face sideways: normal ⟂ viewing ray
    n = mesh.vertices[ids] / np.linalg.norm(mesh.vertices[ids], axis=1, keepdims=True)
    view = mesh.vertices[ids] - np.stack([cams_obj[c].center for c in ci])
    cos = np.abs(np.einsum("ij,ij->i", n, view / np.linalg.norm(view, axis=1, keepdims=True)))
    assert np.median(cos) < 0.1


def test_silhouette_term_pulls_the_rim_to_larger_masks(pressed):
    from hmdo_geom.metrics import render_silhouette

    mesh, graph, (R, t), finger = pressed
    cams = _cameras(t)
    bigger = mesh.copy_with(vertices=mesh.vertices * 1.04).transformed(R, t)  # 2 mm larger radius
    masks = [render_silhouette(bigger, c, occluder=finger) for c in cams]
    # E_cont over the contact region only: over every vertex (the default) it holds the rim in place
    fd = FrameDeformer(mesh, graph, DeformOptions(contact_all_vertices=False))
    diffuser = ContactDiffuser(mesh)
    with_sil = fd.deform((R, t), finger, cameras=cams, masks=masks, diffuser=diffuser)
    without = fd.deform((R, t), finger, diffuser=diffuser, options=DeformOptions(
        contact_all_vertices=False, terms=(Term.CONTACT, Term.TEMPORAL, Term.RIGID, Term.REG)))
    assert with_sil.n_contour > 100 and "silhouette" in with_sil.energies
    assert with_sil.energies["silhouette"] < with_sil.energies_initial["silhouette"]
    r_with = np.linalg.norm(with_sil.vertices_object, axis=1)
    r_without = np.linalg.norm(without.vertices_object, axis=1)
    far = (mesh.vertices @ R.T)[:, 0] < -0.01  # away from the finger
    assert np.median(r_with[far]) - np.median(r_without[far]) > 0.3e-3  # the rim grows towards the masks


def test_warm_start_from_previous_frame(pressed):
    mesh, graph, pose, finger = pressed
    diffuser = ContactDiffuser(mesh)
    fd = FrameDeformer(mesh, graph)
    first = fd.deform(pose, finger, diffuser=diffuser)
    second = fd.deform(pose, finger, diffuser=diffuser, previous=first)
    assert "temporal" in second.energies and "temporal" not in first.energies
    assert second.n_penetrating == first.n_penetrating  # counted on the rigidly posed template either way
    rigid = mesh.transformed(*pose)
    v1 = intersection_volume_cm3(mesh.copy_with(vertices=first.vertices), finger, voxel_mm=0.5)
    v2 = intersection_volume_cm3(mesh.copy_with(vertices=second.vertices), finger, voxel_mm=0.5)
    assert v2 <= v1 + 0.02 and v2 < 0.25 * intersection_volume_cm3(rigid, finger, voxel_mm=0.5)
    # a previous frame never makes a frame without contact deform
    away = finger.copy_with(vertices=finger.vertices + np.array([0.05, 0.0, 0.0]))
    res = fd.deform(pose, away, diffuser=diffuser, previous=second)
    assert res.reason == "no contact"
    np.testing.assert_array_equal(res.vertices_object, mesh.vertices)


def test_mask_contours_nearest_on_a_disk():
    """The distance transform runs on a crop around the mask; far points get inf, near ones the circle."""
    from hmdo_geom.deform.energy import MaskContours, SilhouetteOptions

    h, w, cx, cy, r = 200, 300, 180.0, 90.0, 40.0
    yy, xx = np.mgrid[0:h, 0:w]
    mask = (xx - cx) ** 2 + (yy - cy) ** 2 <= r**2
    mc = MaskContours([mask, None], SilhouetteOptions(max_distance_px=10.0))
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    for rad in (r - 6.0, r + 7.0):
        uv = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1)
        tgt, dist = mc.nearest(0, uv)
        np.testing.assert_allclose(np.linalg.norm(tgt - [cx, cy], axis=1), r, atol=1.5)
        np.testing.assert_allclose(dist, abs(rad - r), atol=1.5)
    _, far = mc.nearest(0, np.array([[5.0, 5.0], [cx, cy + r + 30.0], [-4.0, 10.0]]))
    assert np.all(far > 10.0)
    assert np.all(np.isinf(mc.nearest(1, np.array([[cx, cy]]))[1]))
