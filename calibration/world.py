"""The rig's world frame from a board lying on the table (the "ground board" shot of a calibration take).

A board calibration leaves the world frame free: :mod:`calibration.extrinsics` roots the rig at its
best-connected camera. The reconstruction stages want the world of CONVENTIONS.md instead: +z up, the origin
at the centre of the table top (object-pose search ranges, the table plane and the synthetic world all use
it). Labs fix it the way EasyMocap and most mocap suites do: one frame of the calibration take shows the
board lying flat on the table, printed face up, centred on the table's centre mark, its columns along the
table's x axis. That frame's board pose, estimated by the same bundle adjustment as the rest, defines the
world:

* origin at the centre of the board's squared area (on the table top: the print's thickness is ignored);
* x along the board's columns (its +x), z up, out of the printed face (the board's −z: OpenCV boards have
  +z into the print), y = z × x (the board's −y).

``hmdo calib charuco SESSION --board board.json --out rig.json --world-frame K`` applies it
(:func:`rig_in_world`; the board's pose is :func:`hmdo_geom.board.world_from_ground_board`, re-exported
here). The synthetic board session puts that shot at frame 0 with ``hmdo synth board
--ground-frame``.
"""

from __future__ import annotations

import numpy as np

from hmdo_geom.board import world_from_ground_board
from hmdo_geom.rig import Rig
from hmdo_geom.transforms import compose, invert

Pose = tuple[np.ndarray, np.ndarray]

__all__ = ["rig_in_world", "world_from_ground_board"]


def rig_in_world(rig: Rig, rig_from_board: Pose, world_from_board: Pose) -> Rig:
    """Re-express a rig (cam_from_rig per camera) in the world of a board pose.

    Parameters
    ----------
    rig : Rig whose extrinsics are cam_from_rig (any gauge the calibration left)
    rig_from_board : (R, t) of the ground board in that gauge, metres (a bundle adjustment's frame pose)
    world_from_board : (R, t) where that board lies in the world (:func:`world_from_ground_board`)

    Returns
    -------
    Rig with cam_from_world extrinsics, intrinsics unchanged; metadata records the world definition
    """
    R_rb, t_rb = (np.asarray(a, np.float64) for a in rig_from_board)
    R_wb, t_wb = (np.asarray(a, np.float64) for a in world_from_board)
    if R_rb.shape != (3, 3) or t_rb.shape != (3,) or R_wb.shape != (3, 3) or t_wb.shape != (3,):
        raise ValueError("rig_from_board / world_from_board: expected (R (3, 3), t (3,)) each")
    rig_from_world = compose((R_rb, t_rb), invert(R_wb, t_wb))
    cams = []
    for c in rig:
        R, t = compose((c.R, c.t), rig_from_world)
        cams.append(c.with_pose(R, t))
    meta = dict(rig.metadata)
    meta["world"] = "ground board: origin at the board centre on the table, +z up, x along the board's columns"
    return Rig(cameras=tuple(cams), name=rig.name, metadata=meta)
