"""The synthetic soft-body truth: dents follow the hand, stay smooth and local, release to rest, deterministic."""

import numpy as np
import open3d as o3d
import pytest

from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.synth.contact_truth import (
    ContactOptions,
    ContactSimulator,
    edge_stretch,
    flipped_faces,
    solve_contact_deformation,
)


def _box(half: float, center) -> TriMesh:
    m = o3d.geometry.TriangleMesh.create_box(2 * half, 2 * half, 2 * half)
    return TriMesh(vertices=np.asarray(m.vertices) - half + np.asarray(center), faces=np.asarray(m.triangles))


@pytest.fixture(scope="module")
def ball(uv_sphere) -> TriMesh:
    return uv_sphere(0.05, [0, 0, 0.05], 40)


def test_a_fingertip_dent_is_as_deep_as_the_press_smooth_and_local(ball, uv_sphere, depth_inside):
    """A 1 cm ball pressed 4 mm into the side of a 5 cm ball: the vertex under it goes in 4 mm (+ margin),
    no face turns over, edges barely stretch, and the dent has died out a few falloff lengths away."""
    finger = uv_sphere(0.01, [0.056, 0, 0.05], 20)
    opts = ContactOptions(preserve_volume=False)
    res = solve_contact_deformation(ball, finger.vertices, finger.faces, opts)
    assert res.converged and res.n_constrained >= 1 and res.n_hand_constrained >= 1
    assert depth_inside(res.vertices, finger) <= 0.2e-3 + 1e-5  # tolerance, float32 BVH
    deformed = ball.copy_with(vertices=res.vertices)
    assert depth_inside(finger.vertices, deformed) <= 0.2e-3
    tip = int(np.argmax(ball.vertices[:, 0] - 10 * np.abs(ball.vertices[:, 2] - 0.05)))
    assert res.vertices[tip, 0] == pytest.approx(0.046 - opts.margin, abs=0.3e-3)
    assert flipped_faces(ball.vertices, res.vertices, ball.faces).size == 0 and res.n_flipped_faces == 0
    assert res.max_edge_stretch == pytest.approx(edge_stretch(ball.vertices, res.vertices, ball.faces).max())
    assert res.max_edge_stretch < 1.2
    moved = np.linalg.norm(res.vertices - ball.vertices, axis=1)
    far = np.linalg.norm(ball.vertices - ball.vertices[tip], axis=1) > 6 * opts.falloff_length
    assert moved[far].max() < 0.05 * moved.max()
    base = ball.vertices[:, 2] < opts.base_height
    np.testing.assert_array_equal(res.vertices[base], ball.vertices[base])


def test_volume_is_restored_on_the_output(ball, uv_sphere):
    finger = uv_sphere(0.01, [0.056, 0, 0.05], 20)
    res = solve_contact_deformation(ball, finger.vertices, finger.faces)
    assert res.converged and res.volume_ratio == pytest.approx(1.0, abs=1e-3)


def test_a_sharp_corner_does_not_poke_through_between_vertices(ball, depth_inside):
    """A box corner has few vertices: only the hand-vertex constraints keep it outside the doll."""
    box = _box(0.01, [0.05 + 0.01 * np.sqrt(3) - 0.003, 0.0, 0.05])
    R = np.linalg.qr(np.array([[1.0, 1, 1], [-1, 1, 0], [-1, -1, 2]]).T)[0]  # a corner points at the ball
    corner = box.vertices.mean(axis=0)
    box = box.copy_with(vertices=(box.vertices - corner) @ R.T + corner)
    tip = box.vertices[np.argmin(box.vertices[:, 0])]
    box = box.copy_with(vertices=box.vertices + [0.05 - 0.003 - tip[0], -tip[1], 0.05 - tip[2]])
    with_h = solve_contact_deformation(ball, box.vertices, box.faces, ContactOptions(preserve_volume=False))
    without = solve_contact_deformation(ball, box.vertices, box.faces,
                                        ContactOptions(preserve_volume=False, hand_constraints=False))
    assert with_h.converged
    assert depth_inside(box.vertices, ball.copy_with(vertices=with_h.vertices)) <= 0.2e-3
    assert depth_inside(box.vertices, ball.copy_with(vertices=without.vertices)) > 1e-3


def test_release_returns_to_rest_and_runs_are_deterministic(ball, uv_sphere):
    finger = uv_sphere(0.01, [0.056, 0, 0.05], 20)
    path = [finger.vertices + [d, 0, 0] for d in (0.01, 0.0, -0.001, 0.0, 0.02)]
    runs = []
    for _ in range(2):
        sim = ContactSimulator(ball, finger.faces)
        runs.append([sim.step(h) for h in path])
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a.vertices, b.vertices)
    first, deepest, last = runs[0][0], runs[0][2], runs[0][-1]
    np.testing.assert_array_equal(first.vertices, ball.vertices)  # not touching yet
    assert np.linalg.norm(deepest.vertices - ball.vertices, axis=1).max() > 4.5e-3 and runs[0][1].substeps > 1
    np.testing.assert_array_equal(last.vertices, ball.vertices)  # elastic: back at rest
    assert last.n_constrained == 0 and last.converged


def test_bad_input_gives_one_clear_error(ball):
    with pytest.raises(ValueError, match="falloff_length"):
        ContactOptions(falloff_length=0.0)
    with pytest.raises(ValueError, match="max_rounds"):
        ContactOptions(max_rounds=0)
    sim = ContactSimulator(ball, np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="hand_vertices"):
        sim.step(np.zeros((2, 3)))
