"""A tiny rendered studio scene with known masks: a two-sphere "doll" held by a skin-coloured "finger".

Rendered once per test session by the synthetic renderer (shadows on the table, sensor noise), 2 cameras at
1/8 scale (256×192), so the classical segmenter sees what it sees in the synthetic sessions.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.mesh.trimesh import TriMesh


def two_sphere_doll() -> TriMesh:
    """An orange body sphere with a black band and a head sphere (vertex colours), base near z = 0."""
    body = icosphere(0.05, 3, center=(0.0, 0.0, 0.05))
    head = icosphere(0.035, 3, center=(0.0, 0.0, 0.125))
    V = np.concatenate([body.vertices, head.vertices])
    F = np.concatenate([body.faces, head.faces + len(body.vertices)])
    col = np.tile(np.array([236, 138, 38], np.uint8), (len(V), 1))
    col[np.abs(V[:, 2] - 0.06) < 0.008] = (30, 25, 20)  # a dark stripe
    col[(V[:, 2] > 0.12) & (V[:, 0] > 0.025)] = (246, 240, 228)  # a white muzzle
    return TriMesh(vertices=V, faces=F, vertex_colors=col)


def finger() -> TriMesh:
    """A skin-coloured ellipsoid (no vertex colours: the renderer's skin albedo), 9 cm long."""
    s = icosphere(1.0, 2)
    return TriMesh(vertices=s.vertices * np.array([0.012, 0.045, 0.012]), faces=s.faces)


@pytest.fixture(scope="session")
def tiny_scene():
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig

    rig = make_rig(SynthRigOptions(n_cameras=2, distortion=False), seed=0)
    renderer = RigRenderer(rig, RenderOptions(scale=0.125, seed=3))
    doll = two_sphere_doll()
    hand_pose = (np.eye(3), np.array([0.03, -0.02, 0.1]))
    views = renderer.render([SceneBody(mesh=doll, instance_id=1), SceneBody(mesh=finger(), instance_id=2,
                                                                              world_from_body=hand_pose)])
    plates = renderer.background_plates()
    return {"doll": doll, "views": views, "plates": plates, "rig": renderer.rig}
