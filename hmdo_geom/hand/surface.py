"""The rest surface of the open hand model, generated from its skeleton.

The palm is a flattened ellipsoid blended with tapered capsules from the wrist to every knuckle, a
thenar pad along the thumb's metacarpal and a short forearm stub; each finger is a chain of tapered
capsules between its joints, ending in the fingertip sphere. The parts are joined by polynomial
smooth unions (:mod:`hmdo_geom.mesh.sdf`), sampled on a narrow-band grid, extracted by marching
cubes (libigl) and isotropically remeshed (pymeshlab) to about the paper's 6,829 vertices (§5.1),
as the dolls are (:mod:`hmdo_geom.synth.dolls`). The result is one watertight, oriented, genus-0
component. The left hand is the exact mirror of the right (vertex for vertex, faces re-wound).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import igl
import numpy as np

from hmdo_geom.hand.skeleton import FINGER_KEYPOINTS, FINGERS, MIRROR, TIP_KEYPOINTS, Skeleton, make_skeleton
from hmdo_geom.mesh.remesh import closed_genus0_problem, remesh_to_vertex_count, signed_volume
from hmdo_geom.mesh.sdf import Ellipsoid, RoundCone, Shape, sample_narrow_band, smooth_max, smooth_min
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

GENERATOR = "hmdo_geom.hand.surface"
GENERATOR_VERSION = "1.0"
#: the paper's hand model has 6,829 vertices and 13,654 faces (§5.1)
PAPER_VERTICES = 6829
SKIN_RGB = (224, 172, 150)


@dataclass(frozen=True, kw_only=True)
class HandSurfaceOptions:
    """Knobs of :func:`make_hand_surface`.

    Attributes
    ----------
    target_vertices : int, wanted vertex count (the remesher lands within about 8 %)
    grid_step : float, metres, marching-cubes grid spacing
    coarse_factor : int, narrow-band coarse-to-fine ratio
    palm_blend, finger_blend, knuckle_blend : float, metres, smooth-union radii of palm parts, of the
        fingers onto the palm, and between phalanges of one finger
    forearm_length : float, metres, length of the wrist stub behind the wrist joint
    """

    target_vertices: int = PAPER_VERTICES
    grid_step: float = 0.0011
    coarse_factor: int = 4
    palm_blend: float = 0.018
    finger_blend: float = 0.012
    knuckle_blend: float = 0.004
    forearm_length: float = 0.022


def _palm_parts(sk: Skeleton, o: HandSurfaceOptions) -> list[Shape]:
    kp = sk.keypoints
    r0 = float(sk.radii[0])
    mcp = kp[[5, 9, 13, 17]]
    centre = 0.5 * (kp[0] + mcp.mean(axis=0)) + np.array([0.004, 0.0, -0.001])
    width = 0.5 * (np.linalg.norm(kp[5] - kp[17]) + 0.022)
    length = 0.5 * np.linalg.norm(mcp.mean(axis=0) - kp[0])
    parts: list[Shape] = [Ellipsoid(center=centre, radii=(length, width, r0))]
    for k in (5, 9, 13, 17):
        parts.append(RoundCone(a=kp[0] + 0.35 * (kp[k] - kp[0]), b=kp[k], ra=r0 * 0.95, rb=sk.radii[k] * 1.05))
    # thenar eminence along the thumb metacarpal, and the wrist/forearm stub
    parts.append(RoundCone(a=kp[0] + np.array([0.012, 0.006, -0.004]), b=kp[1] + 0.6 * (kp[2] - kp[1]),
                           ra=0.016, rb=sk.radii[2] * 1.1))
    back = np.array([-o.forearm_length, 0.0, 0.0])
    parts.append(RoundCone(a=kp[0] + back, b=kp[0] + np.array([0.012, 0.0, 0.0]), ra=0.017, rb=0.019))
    return parts


def _finger_parts(sk: Skeleton, finger: str) -> list[RoundCone]:
    kp = sk.keypoints
    ks = FINGER_KEYPOINTS[finger]
    pts = kp[list(ks)].copy()
    t = ks[3]
    d = pts[3] - pts[2]
    pts[3] = pts[3] - sk.radii[t] * d / np.linalg.norm(d)  # the tip sphere's centre
    start = 1 if finger == "thumb" else 0  # the thumb metacarpal lies inside the thenar pad
    return [RoundCone(a=pts[i], b=pts[i + 1], ra=float(sk.radii[ks[i]]), rb=float(sk.radii[ks[i + 1]]))
            for i in range(start, 3)]


def hand_field(sk: Skeleton, o: HandSurfaceOptions | None = None):
    """The hand's signed distance field ``(N, 3) float64, metres -> (N,) float64, metres`` (right hand frame)."""
    o = o or HandSurfaceOptions()
    palm = _palm_parts(sk, o)
    fingers = {f: _finger_parts(sk, f) for f in FINGERS}
    back = float(sk.keypoints[0, 0] - o.forearm_length)

    def field(p: np.ndarray) -> np.ndarray:
        d = palm[0].sdf(p)
        for s in palm[1:]:
            d = smooth_min(d, s.sdf(p), o.palm_blend)
        for f in FINGERS:
            parts = fingers[f]
            df = parts[0].sdf(p)
            for s in parts[1:]:
                df = smooth_min(df, s.sdf(p), o.knuckle_blend)
            d = smooth_min(d, df, o.finger_blend)
        # a flat cut closes the forearm stub
        return smooth_max(d, back - p[:, 0], 0.004)

    return field


def make_hand_surface(side: str = "right", *, skeleton: Skeleton | None = None,
                      options: HandSurfaceOptions | None = None) -> TriMesh:
    """The rest hand surface: one watertight, outward-oriented, genus-0 triangle mesh.

    Parameters
    ----------
    side : "right" or "left"
    skeleton : Skeleton, optional, a right-hand skeleton (default :func:`make_skeleton`); the left
        surface is built from the right one and mirrored
    options : HandSurfaceOptions, optional

    Returns
    -------
    TriMesh
        ``vertices (N, 3) float64, metres`` in the hand frame, ``faces (F, 3) int64`` counter-clockwise
        from outside, skin-coloured ``vertex_colors``, ``vertex_normals``, metadata (side, generator).

    Raises
    ------
    ValueError
        Bad ``side``.
    RuntimeError
        If the generated mesh is not a closed genus-0 manifold (a generator bug), naming the reason.
    """
    if side not in ("right", "left"):
        raise ValueError(f"side: expected 'right' or 'left', got {side!r}")
    o = options or HandSurfaceOptions()
    sk = skeleton if skeleton is not None else make_skeleton("right")
    if sk.side != "right":
        sk = sk.mirrored()
    field = hand_field(sk, o)
    lo = sk.keypoints.min(axis=0) - 0.03
    hi = sk.keypoints.max(axis=0) + 0.03
    lo[0] = sk.keypoints[0, 0] - o.forearm_length - 0.01
    S, GV, (nx, ny, nz) = sample_narrow_band(field, lo, hi, o.grid_step, o.coarse_factor)
    V, F, _ = igl.marching_cubes(S, GV, nx, ny, nz, 0.0)
    if signed_volume(V, F) < 0:
        F = F[:, ::-1]
    V, F, edge = remesh_to_vertex_count(V, F, int(o.target_vertices))
    if signed_volume(V, F) < 0:
        F = np.ascontiguousarray(F[:, ::-1])
    problem = closed_genus0_problem(V, F)
    if problem is not None:
        raise RuntimeError(f"make_hand_surface: generated mesh is invalid: {problem}")
    if side == "left":
        V = V @ MIRROR
        F = np.ascontiguousarray(F[:, ::-1])
    colors = np.tile(np.array(SKIN_RGB, dtype=np.uint8), (len(V), 1))
    mesh = TriMesh(vertices=V, faces=F, vertex_colors=colors)
    logger.info("hand surface (%s): %d vertices, %d faces, edge %.2f mm", side, len(V), len(F), edge * 1e3)
    return mesh.copy_with(vertex_normals=mesh.compute_vertex_normals(), metadata={
        "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "side": side,
        "edge_length": edge, "grid_step": o.grid_step})


def tip_vertices(mesh: TriMesh, sk: Skeleton) -> np.ndarray:
    """(5,) int64: the vertex nearest each fingertip keypoint (thumb to little)."""
    kp = sk.keypoints[list(TIP_KEYPOINTS)]
    d = np.linalg.norm(mesh.vertices[None, :, :] - kp[:, None, :], axis=2)
    return np.argmin(d, axis=1).astype(np.int64)
