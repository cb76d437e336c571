"""The synthetic forearm: a tapered, slightly elliptical tube attached at the hand model's wrist.

The hand model ends at the wrist, and a hand floating without an arm is not what hand detectors were
trained on. The forearm here is rendered with the hand (as part of the hand occluder: same instance id)
but it is *not* part of the hand model's truth: no keypoints, no pose, no contact.

Geometry, in the **hand frame** of :func:`hand_frame` (origin at the wrist keypoint; x towards the middle
knuckle, y towards the thumb side, z out of the back of the hand): the arm's axis leaves the wrist along −x,
bends over its first ``bend_length`` (the wrist joint) by a flexion angle about y (positive: the forearm
towards the back of the hand, i.e. the hand flexed towards the palm) and a deviation angle about z
(positive: the forearm towards the little-finger side, i.e. radial deviation), then runs straight. Its
cross-section is an ellipse (width along the bent y, thickness along the bent z) growing from the hand
model's wrist stub to ``far_width`` × ``far_thickness``; both ends are closed by flattened caps.

:func:`plan_forearm` picks one wrist bend and length per sequence (the arm then moves rigidly with the
hand): the bend, within a wrist's range of motion, that keeps the arm clear of the doll and above the table
in every frame, leaves the workspace (its far end farther from the workspace centre than the wrist) and
comes from above at a natural slope; when no bend clears the doll at full length the arm is shortened.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)


#: cost of the wrist's bend (per radian) against that of the arm's slope missing the preferred one (per radian):
#: a relaxed wrist, unless the arm would stand straight up or lie flat
BEND_COST = 0.7
#: gain (per metre) of the arm's far end moving away from the doll's centre: an arm reaches in from outside rather
#: than across the doll (it then hides less of the doll from the cameras)
AWAY_GAIN = 2.0


@dataclass(frozen=True, kw_only=True)
class ForearmOptions:
    """Shape and placement of the synthetic forearm (metres, degrees).

    Attributes
    ----------
    length : float, wrist keypoint to the far end of the axis
    attach_width, attach_thickness : float, cross-section at the wrist keypoint (the hand model's wrist stub
        is about 4.6 × 4.4 cm there: the arm covers it)
    wrist_width, wrist_thickness : float, cross-section ``bend_length`` from the wrist
    far_width, far_thickness : float, cross-section at the far end
    bend_length : float, the wrist bend happens over this much of the axis
    flexion_range_deg, deviation_range_deg : (min, max), the wrist bends tried (a wrist's range of motion)
    step_deg : float, grid step of the bends tried
    doll_clearance : float, the arm's surface stays this far from the doll's (rest) vertices
    table_clearance : float, the arm's surface stays this far above the table plane z = 0
    min_length : float, the arm is shortened (by 2.5 cm steps) at most down to this length
    preferred_elevation_deg : float, the slope (above the horizontal) a reaching forearm has
    n_rings, n_around : int, mesh resolution along and around the arm
    """

    length: float = 0.25
    attach_width: float = 0.048
    attach_thickness: float = 0.044
    wrist_width: float = 0.060
    wrist_thickness: float = 0.045
    far_width: float = 0.070
    far_thickness: float = 0.058
    bend_length: float = 0.04
    flexion_range_deg: tuple[float, float] = (-60.0, 60.0)
    deviation_range_deg: tuple[float, float] = (-30.0, 20.0)
    step_deg: float = 10.0
    doll_clearance: float = 0.01
    table_clearance: float = 0.005
    min_length: float = 0.10
    preferred_elevation_deg: float = 40.0
    n_rings: int = 40
    n_around: int = 24

    def __post_init__(self) -> None:
        if not 0 < self.min_length <= self.length:
            raise ValueError(f"ForearmOptions.min_length: expected 0 < min_length <= length ({self.length}), "
                             f"got {self.min_length}")
        if min(self.attach_width, self.attach_thickness, self.wrist_width, self.wrist_thickness,
               self.far_width, self.far_thickness) <= 0:
            raise ValueError("ForearmOptions: widths and thicknesses must be positive metres")
        if self.n_rings < 4 or self.n_around < 8:
            raise ValueError(f"ForearmOptions: expected n_rings >= 4 and n_around >= 8, got {self.n_rings}, "
                             f"{self.n_around}")


@dataclass(frozen=True, kw_only=True)
class ForearmPose:
    """The forearm relative to the hand: wrist bend (radians) and length (metres); ``clear`` says whether the
    planner found it clear of the doll and the table in every frame."""

    flexion: float = 0.0
    deviation: float = 0.0
    length: float = 0.25
    clear: bool = True


def hand_frame(keypoints: np.ndarray, side: str = "right") -> tuple[np.ndarray, np.ndarray]:
    """The hand's rigid frame from its 21 keypoints.

    Parameters
    ----------
    keypoints : (21, 3) float, metres, world (CONVENTIONS order: 0 wrist, 5 index MCP, 9 middle MCP, 17 little
        MCP)
    side : "right" or "left"

    Returns
    -------
    (world_from_hand R (3, 3), origin (3,)) : columns x (wrist → middle knuckle), y, z (out of the back of the
        hand); y points to the thumb side for a right hand, to the little-finger side for a left one (the frame
        stays right-handed)
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape != (21, 3):
        raise ValueError(f"hand_frame: keypoints: expected shape (21, 3), got {kp.shape}")
    if side not in ("right", "left"):
        raise ValueError(f"hand_frame: side: expected 'right' or 'left', got {side!r}")
    x = kp[9] - kp[0]
    x /= np.linalg.norm(x)
    across = kp[5] - kp[17]
    y = across - (across @ x) * x
    y /= np.linalg.norm(y)
    if side == "left":
        y = -y
    return np.column_stack([x, y, np.cross(x, y)]), kp[0].copy()


def _smooth(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _bend(flexion: np.ndarray, deviation: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations Rz(deviation) Ry(flexion) of the hand frame (the bent cross-section frames)."""
    cf, sf, cd, sd = np.cos(flexion), np.sin(flexion), np.cos(deviation), np.sin(deviation)
    ry = np.zeros((len(flexion), 3, 3))
    ry[:, 0, 0], ry[:, 0, 2], ry[:, 1, 1], ry[:, 2, 0], ry[:, 2, 2] = cf, -sf, 1.0, sf, cf
    rz = np.zeros_like(ry)
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = cd, -sd, sd, cd, 1.0
    return rz @ ry


def forearm_axis(pose: ForearmPose, options: ForearmOptions | None = None,
                 n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The forearm's axis in the hand frame.

    Parameters
    ----------
    pose : ForearmPose
    options : ForearmOptions
    n : int, samples (default ``options.n_rings``)

    Returns
    -------
    s : (n,) arc length from the wrist, metres
    points : (n, 3) axis points, metres, hand frame
    frames : (n, 3, 3) columns: axis direction (away from the hand), width axis, thickness axis
    semi_axes : (n, 2) half width and half thickness, metres
    """
    o = options or ForearmOptions()
    n = n or o.n_rings
    s = np.linspace(0.0, pose.length, n)
    f = _smooth(s / o.bend_length)
    R = _bend(f * pose.flexion, f * pose.deviation)
    d = -R[:, :, 0]  # the axis leaves the wrist along -x
    ds = np.diff(s)
    mid = 0.5 * (d[1:] + d[:-1])
    points = np.concatenate([np.zeros((1, 3)), np.cumsum(mid * ds[:, None], axis=0)])
    frames = np.stack([d, R[:, :, 1], R[:, :, 2]], axis=2)
    near = _smooth(s / o.bend_length)
    far = np.clip((s - o.bend_length) / max(o.length - o.bend_length, 1e-9), 0.0, 1.0)
    width = np.where(s < o.bend_length, o.attach_width + near * (o.wrist_width - o.attach_width),
                     o.wrist_width + far * (o.far_width - o.wrist_width))
    thick = np.where(s < o.bend_length, o.attach_thickness + near * (o.wrist_thickness - o.attach_thickness),
                     o.wrist_thickness + far * (o.far_thickness - o.wrist_thickness))
    return s, points, frames, 0.5 * np.column_stack([width, thick])


def forearm_local_mesh(pose: ForearmPose, options: ForearmOptions | None = None) -> TriMesh:
    """The closed forearm surface in the hand frame (no colours; faces counter-clockwise from outside).

    Rings of ``n_around`` vertices at the ``n_rings`` axis samples, closed at each end by a flattened cap (two
    smaller rings and a pole, half the half-width deep).
    """
    o = options or ForearmOptions()
    _, c, F, ab = forearm_axis(pose, o)
    m = o.n_around
    phi = 2.0 * np.pi * np.arange(m) / m
    cos, sin = np.cos(phi)[:, None], np.sin(phi)[:, None]

    def ring(i: int, out: float, scale: float) -> np.ndarray:  # (m, 3): ring i moved ``out`` along the axis
        centre = c[i] + out * F[i, :, 0]
        return centre + scale * (ab[i, 0] * cos * F[i, :, 1] + ab[i, 1] * sin * F[i, :, 2])

    depth = [-0.5 * ab[0, 0], 0.5 * ab[-1, 0]]
    rings = [ring(0, f * depth[0], np.sqrt(1.0 - f * f)) for f in (0.85, 0.55)]
    rings += [ring(i, 0.0, 1.0) for i in range(len(c))]
    rings += [ring(len(c) - 1, f * depth[1], np.sqrt(1.0 - f * f)) for f in (0.55, 0.85)]
    poles = [c[0] + depth[0] * F[0, :, 0], c[-1] + depth[1] * F[-1, :, 0]]
    V = np.concatenate([np.concatenate(rings), np.stack(poles)])
    nr = len(rings)
    j = np.arange(m)
    jn = (j + 1) % m
    faces = []
    for r in range(nr - 1):  # two triangles per quad between rings r and r + 1
        a, b, a2, b2 = r * m + j, r * m + jn, (r + 1) * m + j, (r + 1) * m + jn
        faces += [np.column_stack([a, b, b2]), np.column_stack([a, b2, a2])]
    last = (nr - 1) * m
    faces += [np.column_stack([np.full(m, nr * m), jn, j]), np.column_stack([np.full(m, nr * m + 1), last + j,
                                                                            last + jn])]
    return _outward(TriMesh(vertices=V, faces=np.concatenate(faces).astype(np.int64)), c)


def _outward(mesh: TriMesh, axis_points: np.ndarray) -> TriMesh:
    """The mesh with its faces turned to point away from the axis (the ring layout fixes one winding)."""
    V, Fc = mesh.vertices, mesh.faces
    tri = V[Fc]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(axis=1)
    k = np.argmin(np.linalg.norm(centre[:, None, :] - axis_points[None], axis=2), axis=1)
    if np.sum(np.einsum("ij,ij->i", nrm, centre - axis_points[k])) < 0:
        return mesh.copy_with(faces=Fc[:, ::-1].copy())
    return mesh


def forearm_mesh(hand_keypoints: np.ndarray, pose: ForearmPose | None = None, *, side: str = "right",
                 options: ForearmOptions | None = None, colored: bool = True) -> TriMesh:
    """The forearm attached at the wrist of a hand, in the world frame.

    Parameters
    ----------
    hand_keypoints : (21, 3) float, metres, world: the hand's keypoints (its frame: :func:`hand_frame`)
    pose : ForearmPose (default: straight, full length)
    side : "right" or "left"
    options : ForearmOptions
    colored : bool, give it skin albedo (:func:`hmdo_geom.synth.render.skin_albedo`, fixed on the arm) with a
        slightly darker back side

    Returns
    -------
    TriMesh, closed, with vertex normals (and colours with ``colored``)
    """
    o = options or ForearmOptions()
    pose = pose or ForearmPose(length=o.length)
    local = forearm_local_mesh(pose, o)
    R, t = hand_frame(hand_keypoints, side)
    mesh = local.transformed(R, t)
    if colored:
        mesh = mesh.copy_with(vertex_colors=forearm_colors(local))
    return mesh.copy_with(vertex_normals=mesh.compute_vertex_normals())


def forearm_colors(local: TriMesh) -> np.ndarray:
    """(N, 3) uint8 skin albedo of a forearm mesh given in the hand frame (back side, +z, a little darker)."""
    from hmdo_geom.synth.render import DORSAL_TINT, skin_albedo

    n = local.compute_vertex_normals()
    back = _smooth((n[:, 2] + 0.25) / 0.6)[:, None]
    alb = skin_albedo(local.vertices) * (1.0 + back * (np.asarray(DORSAL_TINT) - 1.0))
    return np.clip(np.round(alb * 255.0), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- placement


def _capsule_gap(points: np.ndarray, pose: ForearmPose, options: ForearmOptions) -> np.ndarray:
    """(N,) gap (metres, negative inside) of hand-frame points to the forearm, its half width as the radius (a
    conservative bound: the arm's thickness is smaller)."""
    from scipy.spatial import cKDTree

    n = max(int(np.ceil(pose.length / 0.003)), 8)
    _, c, _, ab = forearm_axis(pose, options, n)
    d, k = cKDTree(c).query(points)
    return d - ab[k, 0]


def forearm_checks(pose: ForearmPose, hand_frames: list[tuple[np.ndarray, np.ndarray]], doll_points: np.ndarray,
                   workspace_center, options: ForearmOptions | None = None, doll_centers=None) -> dict:
    """How a forearm pose fares over a sequence.

    Parameters
    ----------
    pose : ForearmPose
    hand_frames : per frame (world_from_hand R (3, 3), wrist (3,)), from :func:`hand_frame`
    doll_points : (N, 3) float, metres, the doll's surface points in the **hand frame**, all frames together
    workspace_center : (3,) metres, world
    doll_centers : (K, 3) metres, world, the doll's centre per frame (optional)

    Returns
    -------
    dict: ``doll_gap`` (m, smallest gap of the doll's points to the arm), ``table_gap`` (m, lowest point of the arm's
    surface above z = 0, with its half width as the radius), ``outward`` (m, smallest over frames of the far end's
    distance from the workspace centre minus the wrist's), ``elevation`` (rad, mean slope of the arm above the
    horizontal, wrist to far end), ``away`` (m, mean over frames of the far end's distance from the doll's centre
    minus the wrist's; 0 without ``doll_centers``)
    """
    o = options or ForearmOptions()
    c0 = np.asarray(workspace_center, dtype=np.float64)
    _, c, _, ab = forearm_axis(pose, o, 24)
    doll_gap = float(_capsule_gap(doll_points, pose, o).min()) if len(doll_points) else np.inf
    table, outward, elev, away = np.inf, np.inf, [], []
    for i, (R, t) in enumerate(hand_frames):
        w = c @ R.T + t
        table = min(table, float((w[:, 2] - ab[:, 0]).min()))
        outward = min(outward, float(np.linalg.norm(w[-1] - c0) - np.linalg.norm(w[0] - c0)))
        d = w[-1] - w[0]
        elev.append(np.arcsin(np.clip(d[2] / np.linalg.norm(d), -1.0, 1.0)))
        if doll_centers is not None:
            dc = np.asarray(doll_centers[i], dtype=np.float64)
            away.append(np.linalg.norm(w[-1] - dc) - np.linalg.norm(w[0] - dc))
    return {"doll_gap": doll_gap, "table_gap": table, "outward": outward, "elevation": float(np.mean(elev)),
            "away": float(np.mean(away)) if away else 0.0}


def _doll_points_in_hand(hand_frames, doll_world) -> np.ndarray:
    """The doll's points of every frame in its hand frame, thinned to one per 3 mm cell."""
    pts = np.concatenate([(np.asarray(P, np.float64) - t) @ R for (R, t), P in zip(hand_frames, doll_world,
                                                                                   strict=True)])
    _, keep = np.unique(np.floor(pts / 0.003).astype(np.int64), axis=0, return_index=True)
    return pts[np.sort(keep)]


def plan_forearm(hand_keypoints: np.ndarray, doll_world: list[np.ndarray], *, side: str = "right",
                 workspace_center=(0.0, 0.0, 0.15), options: ForearmOptions | None = None) -> ForearmPose:
    """One wrist bend and length for a whole sequence.

    Parameters
    ----------
    hand_keypoints : (K, 21, 3) float, metres, world, the hand's keypoints per frame
    doll_world : K arrays (N_k, 3), metres, the doll's surface points (vertices) in the world per frame
    side : "right" or "left"
    workspace_center : (3,) metres, world
    options : ForearmOptions

    Returns
    -------
    ForearmPose: among the bends on the grid of the ranges, those whose arm keeps ``doll_clearance`` off the doll,
    ``table_clearance`` above the table and ends farther from the workspace centre than the wrist in every frame;
    of those, the one of least cost: its slope's miss of ``preferred_elevation_deg`` (rad) plus
    :data:`BEND_COST` × the bend (rad) less :data:`AWAY_GAIN` × how far (m) its far end gets from the doll's
    centre beyond the wrist (and half its outward gain from the workspace centre). The longest length (from
    ``length`` down to ``min_length`` in 2.5 cm steps) with such a bend wins; when none has one, the full-length
    bend that comes closest, with ``clear=False`` (logged).
    """
    o = options or ForearmOptions()
    kps = np.asarray(hand_keypoints, dtype=np.float64)
    if kps.ndim != 3 or kps.shape[1:] != (21, 3):
        raise ValueError(f"plan_forearm: hand_keypoints: expected shape (K, 21, 3), got {kps.shape}")
    if len(doll_world) != len(kps):
        raise ValueError(f"plan_forearm: doll_world: expected {len(kps)} frames, got {len(doll_world)}")
    frames = [hand_frame(k, side) for k in kps]
    doll = _doll_points_in_hand(frames, doll_world)
    centers = [np.asarray(P, np.float64).mean(axis=0) for P in doll_world]
    flex = np.deg2rad(np.arange(o.flexion_range_deg[0], o.flexion_range_deg[1] + 1e-9, o.step_deg))
    dev = np.deg2rad(np.arange(o.deviation_range_deg[0], o.deviation_range_deg[1] + 1e-9, o.step_deg))
    if side == "left":
        dev = -dev[::-1]  # the left frame's y is the little-finger side: the same anatomical range, mirrored
    pref = np.deg2rad(o.preferred_elevation_deg)
    lengths = np.arange(o.length, o.min_length - 1e-9, -0.025)
    best_unclear: tuple[float, ForearmPose] | None = None
    for L in lengths:
        ranked = []
        for a in flex:
            for b in dev:
                pose = ForearmPose(flexion=float(a), deviation=float(b), length=float(L))
                chk = forearm_checks(pose, frames, doll, workspace_center, o, centers)
                slack = min(chk["doll_gap"] - o.doll_clearance, chk["table_gap"] - o.table_clearance,
                            chk["outward"])
                if slack >= 0:
                    cost = (abs(chk["elevation"] - pref) + BEND_COST * np.hypot(a, b) - 0.5 * chk["outward"]
                            - AWAY_GAIN * chk["away"])
                    ranked.append((cost, pose))
                elif L == lengths[0] and (best_unclear is None or slack > best_unclear[0]):
                    best_unclear = (slack, pose)
        if ranked:
            pose = min(ranked, key=lambda r: r[0])[1]
            logger.info("forearm: flexion %.0f°, deviation %.0f°, %.0f cm", np.rad2deg(pose.flexion),
                        np.rad2deg(pose.deviation), 100 * pose.length)
            return pose
    slack, pose = best_unclear
    logger.warning("forearm: no wrist bend keeps a %.0f cm arm clear of the doll and the table in every frame; "
                   "the closest misses by %.1f mm", 100 * pose.length, -1e3 * slack)
    return ForearmPose(flexion=pose.flexion, deviation=pose.deviation, length=pose.length, clear=False)
