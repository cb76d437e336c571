"""Rig extrinsics initialised from shared board views: the co-visibility graph and pose chaining.

Every camera with intrinsics has a board pose (cam_from_board) in each usable view. Two cameras that
see the board in the same frame give a relative pose; the rig is initialised along a maximum-weight
spanning tree of the co-visibility graph rooted at the best-connected camera (its frame becomes the
rig/world frame), averaging each edge's relative pose over all shared frames (chordal mean of the
rotations, median of the translations). A rig whose graph is disconnected is a failed result that
names the cameras cut off and what they need.

Two-sided boards need nothing more here: both faces' corners live in the one board frame
(:mod:`hmdo_geom.board`), so a camera that sees only the back face gets cam_from_board poses in the same
frame as the cameras in front, and a board pose seen from both sides is an edge between them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from hmdo_geom.transforms import compose, invert, project_to_rotation

log = logging.getLogger(__name__)

Pose = tuple[np.ndarray, np.ndarray]


def covisibility(board_poses: dict[str, dict[int, Pose]], cameras: list[str]) -> np.ndarray:
    """(C, C) int64: number of frames in which cameras i and j both have a board pose (diagonal: own views)."""
    frames = [set(board_poses.get(c, {})) for c in cameras]
    n = len(cameras)
    out = np.zeros((n, n), np.int64)
    for i in range(n):
        for j in range(n):
            out[i, j] = len(frames[i] & frames[j])
    return out


def connected_components(weights: np.ndarray, min_shared: int = 1) -> list[list[int]]:
    """Components of the graph with edges where ``weights[i, j] >= min_shared`` (i ≠ j), largest first."""
    n = len(weights)
    seen, comps = set(), []
    for s in range(n):
        if s in seen:
            continue
        stack, comp = [s], []
        seen.add(s)
        while stack:
            i = stack.pop()
            comp.append(i)
            for j in range(n):
                if j != i and j not in seen and weights[i, j] >= min_shared:
                    seen.add(j)
                    stack.append(j)
        comps.append(sorted(comp))
    return sorted(comps, key=lambda c: (-len(c), c[0]))


def mean_pose(poses: list[Pose]) -> Pose:
    """Chordal rotation mean and component-wise median translation of (R, t) samples."""
    R = project_to_rotation(np.sum([p[0] for p in poses], axis=0))
    t = np.median(np.stack([p[1] for p in poses]), axis=0)
    return R, t


@dataclass(kw_only=True)
class ExtrinsicsResult:
    """Initial rig poses, or the reason there are none.

    Attributes
    ----------
    cam_from_rig : dict camera -> (R, t), metres; the root camera has the identity
    root : str, the camera whose frame is the rig frame
    covisibility : (C, C) int64 shared-frame counts, ``cameras`` order
    cameras : list of str
    tree : list of (parent, child, n_shared) edges used
    disconnected : list of str, cameras not reachable from the root
    reason : str, empty on success
    """

    cam_from_rig: dict[str, Pose] = field(default_factory=dict)
    root: str = ""
    covisibility: np.ndarray | None = None
    cameras: list[str] = field(default_factory=list)
    tree: list[tuple[str, str, int]] = field(default_factory=list)
    disconnected: list[str] = field(default_factory=list)
    reason: str = ""

    @property
    def ok(self) -> bool:
        return not self.reason


def disconnection_message(cameras: list[str], comps: list[list[int]], own_views: np.ndarray) -> str:
    main = [cameras[i] for i in comps[0]]
    parts = []
    for comp in comps[1:]:
        names = [cameras[i] for i in comp]
        for name, i in zip(names, comp, strict=True):
            if own_views[i] == 0:
                parts.append(f"{name} never sees the board (if it faces the board's back, print the back face and "
                             f"mark the board two-sided: board.json \"two_sided\": true)")
        parts.append(f"{', '.join(names)} never share{'s' if len(names) == 1 else ''} a board view with "
                     f"{', '.join(main)}")
    return ("rig is not connected: " + "; ".join(parts) +
            ". Record frames where the board is seen by one of the cut-off cameras and one of the others at once")


def init_extrinsics(board_poses: dict[str, dict[int, Pose]], cameras: list[str], *,
                    min_shared: int = 1, root: str | None = None) -> ExtrinsicsResult:
    """Chain cam_from_board poses through the co-visibility graph.

    Parameters
    ----------
    board_poses : camera -> frame -> cam_from_board (R (3, 3), t (3,)), metres
    cameras : rig order
    min_shared : int, frames two cameras must share for an edge
    root : camera defining the rig frame (default: the one sharing most views)

    Returns
    -------
    ExtrinsicsResult; failed (``reason`` naming the cut-off cameras) when the graph is disconnected
    """
    W = covisibility(board_poses, cameras)
    comps = connected_components(W, min_shared)
    res = ExtrinsicsResult(covisibility=W, cameras=list(cameras))
    if len(comps) > 1:
        res.disconnected = [cameras[i] for c in comps[1:] for i in c]
        res.reason = disconnection_message(cameras, comps, np.diag(W))
        return res
    off = W - np.diag(np.diag(W))
    r = cameras.index(root) if root else int(np.argmax(off.sum(axis=1)))
    res.root = cameras[r]
    res.cam_from_rig[cameras[r]] = (np.eye(3), np.zeros(3))
    done = {r}
    while len(done) < len(cameras):  # Prim's algorithm on shared-frame counts
        best = max(((i, j) for i in done for j in range(len(cameras)) if j not in done and off[i, j] >= min_shared),
                   key=lambda e: off[e])
        i, j = best
        ci, cj = cameras[i], cameras[j]
        shared = sorted(set(board_poses[ci]) & set(board_poses[cj]))
        rel = [compose(board_poses[cj][k], invert(*board_poses[ci][k])) for k in shared]  # cj_from_ci
        res.cam_from_rig[cj] = compose(mean_pose(rel), res.cam_from_rig[ci])
        res.tree.append((ci, cj, len(shared)))
        done.add(j)
    log.info("extrinsics initialised from root %s along %d edges", res.root, len(res.tree))
    return res


def board_in_rig(board_poses: dict[str, dict[int, Pose]], cam_from_rig: dict[str, Pose]) -> dict[int, Pose]:
    """rig_from_board per frame: the mean over the cameras that saw the board in it."""
    per_frame: dict[int, list[Pose]] = {}
    for cam, poses in board_poses.items():
        if cam not in cam_from_rig:
            continue
        rig_from_cam = invert(*cam_from_rig[cam])
        for k, p in poses.items():
            per_frame.setdefault(k, []).append(compose(rig_from_cam, p))
    return {k: mean_pose(v) for k, v in sorted(per_frame.items())}
