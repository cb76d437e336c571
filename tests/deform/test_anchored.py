"""Contact targets anchored on the rigidly posed template (hmdo_geom.deform.anchored) and the solve on them."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.deform.anchored import AnchoredContacts
from hmdo_geom.deform.contact import ContactDiffuser, ContactOptions
from hmdo_geom.deform.energy import Term
from hmdo_geom.deform.solver import DeformOptions, FrameDeformer
from hmdo_geom.mesh.primitives import box, icosphere
from template_builder.graph import GraphOptions, build_deformation_graph

X_FACE = 0.04  # the box "finger" occupies x > 0.04 near the sphere's +x pole


@pytest.fixture(scope="module")
def sphere():
    return icosphere(0.05, 4)


@pytest.fixture(scope="module")
def finger():
    lo, hi = np.array([X_FACE, -0.0105, -0.0105]), np.array([0.09, 0.0105, 0.0105])
    return box(tuple(hi - lo), tuple((hi + lo) / 2))


def test_first_update_is_eq9_to_11_on_the_posed_template(sphere, finger):
    diffuser = ContactDiffuser(sphere, ContactOptions(target_margin=0.0))  # Eq. 9-11 as written: on the hand
    ref = sphere.vertices
    expected = diffuser.targets(ref, finger)
    got = AnchoredContacts(diffuser, ref, finger).update(ref)
    np.testing.assert_array_equal(got.penetrating, expected.penetrating)
    np.testing.assert_array_equal(got.affected, expected.affected)
    np.testing.assert_allclose(got.targets, expected.targets, atol=1e-12)


def test_targets_stay_put_and_sources_only_grow(sphere, finger):
    diffuser = ContactDiffuser(sphere, ContactOptions(target_margin=0.0))
    ref = sphere.vertices
    an = AnchoredContacts(diffuser, ref, finger)
    first = an.update(ref)
    src0 = an.sources.copy()
    # the solve moved the penetrating vertices out onto the finger face: no new source, the same targets
    moved = ref.copy()
    moved[src0, 0] = X_FACE - 1e-4
    again = an.update(moved)
    np.testing.assert_array_equal(an.sources, src0)
    assert len(again.penetrating) == 0  # nothing inside now ...
    np.testing.assert_array_equal(again.targets, first.targets)  # ... yet the targets did not move
    # a vertex beside the finger dragged into it by the solve becomes a source; its posed inward ray (towards
    # the centre) never meets the finger, so its target is the finger point closest to where it was dragged:
    # on the side face y = 0.0105, 1.5 mm away
    beside = np.flatnonzero((ref[:, 1] > 0.012) & (ref[:, 1] < 0.016) & (np.abs(ref[:, 2]) < 0.004)
                            & (ref[:, 0] > X_FACE + 2e-3))
    assert beside.size
    j = int(beside[0])
    dragged = moved.copy()
    dragged[j] = [ref[j, 0], 0.009, ref[j, 2]]
    third = an.update(dragged)
    assert j in an.sources and set(src0) <= set(an.sources)
    assert j in third.penetrating
    np.testing.assert_allclose(third.targets[j], [ref[j, 0], 0.0105, ref[j, 2]], atol=1e-6)
    # the others did not move: a source only adds its own diffusion, within its reach
    depth_j = np.linalg.norm(third.targets[j] - ref[j])  # the new source's depth (from its posed position)
    far = np.linalg.norm(ref - ref[j], axis=1) > float(diffuser.options.reach(np.array([depth_j]))[0])
    np.testing.assert_allclose(third.targets[far], first.targets[far], atol=1e-12)
    # every target is a function of the sources alone: a fresh object with the same sources agrees
    fresh = AnchoredContacts(diffuser, ref, finger)
    fresh.update(ref)
    fresh.update(dragged)
    np.testing.assert_allclose(fresh.update(dragged).targets, third.targets, atol=1e-12)


def test_reference_shape_is_checked(sphere, finger):
    with pytest.raises(ValueError, match="reference"):
        AnchoredContacts(ContactDiffuser(sphere), sphere.vertices[:-1], finger)


@pytest.fixture(scope="module")
def pressed():
    mesh = icosphere(0.05, 4)
    graph = build_deformation_graph(mesh, GraphOptions(n_nodes=150, seed=0))
    depth = 0.006
    hand = box((0.03, 0.02, 0.02), center=(0.05 + 0.015 - depth, 0.0, 0.0))
    return mesh, graph, hand, 0.05 - depth


def test_anchored_solve_reaches_the_finger_face_and_does_not_drift(pressed):
    """A flat finger 6 mm into a sphere: the vertices it covers end on its face, and iterating longer
    leaves them there (targets measured on the current mesh walked on as the mesh moved)."""
    mesh, graph, hand, face_x = pressed
    fd = FrameDeformer(mesh, graph)
    pose = (np.eye(3), np.zeros(3))
    terms = (Term.CONTACT, Term.REG, Term.RIGID)
    res = {its: fd.deform(pose, hand, diffuser=ContactDiffuser(mesh),
                          options=DeformOptions(terms=terms, max_iterations=its)) for its in (6, 15)}
    v = mesh.vertices
    # inside the finger at the rigid pose, 2 mm clear of its side faces
    under = np.flatnonzero((v[:, 0] > face_x + 1e-3) & np.all(np.abs(v[:, 1:]) < 0.008, axis=1))
    assert len(under) > 20
    for its, r in res.items():
        x = r.vertices[under, 0]
        # on the face: not left inside the finger, not pushed on past it (ED blending of 150 nodes rounds
        # the dent's rim, hence the millimetre)
        assert x.max() < face_x + 0.5e-3, (its, x.max() - face_x)
        assert x.min() > face_x - 1.5e-3, (its, x.min() - face_x)
    np.testing.assert_allclose(res[15].vertices, res[6].vertices, atol=1e-3)


def test_anchored_mode_refuses_a_diffuser_without_anchored_contacts(pressed):
    """A stand-in with only ``targets`` is refused under 'anchored' (no silent fallback) and solves as
    'escalate' when asked to, like a ContactDiffuser does."""
    mesh, graph, hand, _ = pressed
    d = ContactDiffuser(mesh, ContactOptions())

    class Plain:
        def targets(self, v, h):
            return d.targets(v, h)

    fd = FrameDeformer(mesh, graph)
    pose = (np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"DeformOptions\.target_update: got 'anchored'.*Plain.*"
                                         r"'escalate', 'keep', 'integrate', 'replace'"):
        fd.deform(pose, hand, diffuser=Plain(), options=DeformOptions(terms=(Term.CONTACT, Term.REG)))
    escalate = DeformOptions(terms=(Term.CONTACT, Term.REG), target_update="escalate")
    a = fd.deform(pose, hand, diffuser=Plain(), options=escalate)
    b = fd.deform(pose, hand, diffuser=d, options=escalate)
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-9)


def test_target_margin_places_sources_just_outside_the_hand(sphere, finger):
    ref = sphere.vertices
    plain = AnchoredContacts(ContactDiffuser(sphere, ContactOptions(target_margin=0.0)), ref, finger).update(ref)
    skin = AnchoredContacts(ContactDiffuser(sphere, ContactOptions(target_margin=5e-4)), ref, finger).update(ref)
    src = plain.penetrating
    np.testing.assert_allclose(plain.targets[src, 0], X_FACE, atol=1e-6)  # the rays leave through the face
    # 0.5 mm farther along each ray (the posed inward normal, nearly −x near the pole)
    np.testing.assert_allclose(np.linalg.norm(skin.targets[src] - plain.targets[src], axis=1), 5e-4, rtol=1e-6)
    assert np.all(skin.targets[src, 0] < X_FACE - 4e-4)
    with pytest.raises(ValueError, match="target_margin"):
        ContactOptions(target_margin=-1e-3)
