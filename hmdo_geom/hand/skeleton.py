"""The kinematic skeleton of the open hand model: 16 joints, 15 bones, 21 keypoints, left/right.

Hand frame (metres), for the right hand: origin at the wrist joint, +x from the wrist towards the
middle finger, +y towards the thumb side, +z out of the back of the hand (the palm faces -z). The
left hand is the mirror image through the plane ``y = 0``.

Joints (MediaPipe order without the tips, so joint ``j`` is keypoint ``j`` for the 16 joints that are
not fingertips): 0 wrist; thumb CMC, MCP, IP; index, middle, ring, little MCP, PIP, DIP. The bone
of joint ``j`` runs from ``j`` to its child (the next joint, or the fingertip); the wrist's bone is
the palm. Proportions follow an adult hand of about 19 cm length (wrist crease to middle fingertip)
and 8.5 cm palm breadth.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from hmdo_geom.conventions import HAND_KEYPOINTS
from hmdo_geom.transforms import rotvec_to_matrix, skew

logger = logging.getLogger(__name__)

MIRROR = np.diag([1.0, -1.0, 1.0])
FINGERS = ("thumb", "index", "middle", "ring", "little")
N_JOINTS = 16
N_KEYPOINTS = 21
#: keypoint index of each finger's joints and tip, in CONVENTIONS order
FINGER_KEYPOINTS = {f: tuple(range(1 + 4 * i, 5 + 4 * i)) for i, f in enumerate(FINGERS)}
#: the 21 keypoints: index of the joint whose transform carries each keypoint (tips ride on the last joint)
TIP_KEYPOINTS = (4, 8, 12, 16, 20)

# nominal right-hand design (metres): base joint, direction in the xy plane (deg), segment lengths,
# radii at each joint and the tip
_FINGER_DESIGN = {
    # name: (base, yaw_deg, pitch_deg, lengths, radii)
    "index": ((0.088, 0.026, 0.0), 7.0, 0.0, (0.041, 0.024, 0.019), (0.0095, 0.0082, 0.0073, 0.0066)),
    "middle": ((0.093, 0.005, 0.0), 0.0, 0.0, (0.045, 0.028, 0.020), (0.0097, 0.0085, 0.0075, 0.0068)),
    "ring": ((0.087, -0.015, 0.0), -7.0, 0.0, (0.042, 0.027, 0.020), (0.0090, 0.0080, 0.0071, 0.0064)),
    "little": ((0.077, -0.033, -0.001), -15.0, 0.0, (0.033, 0.020, 0.018), (0.0080, 0.0071, 0.0064, 0.0058)),
    "thumb": ((0.020, 0.020, -0.010), 42.0, -18.0, (0.044, 0.032, 0.027), (0.0150, 0.0105, 0.0092, 0.0082)),
}
#: rotation of the thumb's flexion axis about its bone (pronation of the thumb column), degrees
THUMB_PRONATION_DEG = 55.0


@dataclass(frozen=True, kw_only=True, eq=False)
class Skeleton:
    """Rest skeleton of one hand.

    Attributes
    ----------
    side : {"right", "left"}
    joints : (16, 3) float64, metres, rest joint centres in the hand frame
    parents : (16,) int64, parent joint (-1 for the wrist)
    tips : (5, 3) float64, metres, fingertip keypoints (thumb to little), on the skin surface
    radii : (21,) float64, metres, tube radius of the finger at each keypoint (the wrist: palm half-thickness)
    axes : (16, 3, 3) float64, rest joint frames; columns: flexion axis (positive angle curls the finger
        towards the palm), abduction axis, twist axis (along the bone)
    """

    side: str
    joints: np.ndarray
    parents: np.ndarray
    tips: np.ndarray
    radii: np.ndarray
    axes: np.ndarray

    @property
    def keypoints(self) -> np.ndarray:
        """(21, 3) float64, metres: rest keypoints in CONVENTIONS order."""
        return keypoints_from_joints(self.joints, self.tips)

    @property
    def children(self) -> np.ndarray:
        """(16,) int64: the keypoint at the far end of each joint's bone (-1 for the wrist: the palm)."""
        return bone_child_keypoint(self.parents)

    def bone_segments(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Segments of every bone: ``(joint, a (3,), b (3,))``, the palm as five segments of the wrist."""
        kp = self.keypoints
        segs = [(0, kp[0], kp[FINGER_KEYPOINTS[f][0]]) for f in FINGERS]
        for j in range(1, N_JOINTS):
            segs.append((j, self.joints[j], kp[self.children[j]]))
        return segs

    def mirrored(self) -> Skeleton:
        """The other hand: geometry reflected through ``y = 0``, joint axes so that equal angles mirror."""
        other = "left" if self.side == "right" else "right"
        # a reflection maps a rotation about a to one about -M a: negated mirrored axes keep angles' meaning
        axes = -np.einsum("ab,jbc->jac", MIRROR, self.axes)
        axes[0] = np.eye(3)  # the wrist has no anatomical degrees of freedom (the global pose moves it)
        return replace(self, side=other, joints=self.joints @ MIRROR, tips=self.tips @ MIRROR, axes=axes)


def keypoints_from_joints(joints: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """(…, 21, 3): interleave 16 joints and 5 tips into the CONVENTIONS keypoint order."""
    joints = np.asarray(joints)
    tips = np.asarray(tips)
    out = np.empty(joints.shape[:-2] + (N_KEYPOINTS, 3), dtype=np.result_type(joints, tips))
    tip_set = set(TIP_KEYPOINTS)
    joint_kp = [k for k in range(N_KEYPOINTS) if k not in tip_set]
    out[..., joint_kp, :] = joints[..., _KP_TO_JOINT[joint_kp], :]
    out[..., list(TIP_KEYPOINTS), :] = tips
    return out


def _kp_to_joint() -> np.ndarray:
    m = np.full(N_KEYPOINTS, -1, dtype=np.int64)
    j = 0
    for k in range(N_KEYPOINTS):
        if k not in TIP_KEYPOINTS:
            m[k] = j
            j += 1
    return m


#: joint index of every non-tip keypoint (-1 for tips)
_KP_TO_JOINT = _kp_to_joint()
#: keypoint index of every joint
JOINT_KEYPOINT = np.flatnonzero(_KP_TO_JOINT >= 0)
#: joint names (keypoint names without the tips)
JOINT_NAMES = tuple(HAND_KEYPOINTS[k] for k in JOINT_KEYPOINT)
#: the joint whose transform carries each keypoint: a joint's keypoint rides on the joint's parent
#: only for its position, but on the joint itself equally (it is the rotation centre); tips ride on the
#: last joint of their finger
KEYPOINT_JOINT = np.array([_KP_TO_JOINT[k] if k not in TIP_KEYPOINTS else _KP_TO_JOINT[k - 1]
                           for k in range(N_KEYPOINTS)], dtype=np.int64)


def default_parents() -> np.ndarray:
    """(16,) int64 parents: each finger a chain from the wrist."""
    p = np.full(N_JOINTS, -1, dtype=np.int64)
    for f in FINGERS:
        ks = FINGER_KEYPOINTS[f][:3]
        js = [int(_KP_TO_JOINT[k]) for k in ks]
        p[js[0]] = 0
        p[js[1]] = js[0]
        p[js[2]] = js[1]
    return p


def bone_child_keypoint(parents: np.ndarray) -> np.ndarray:
    """(16,) int64: keypoint at the far end of each joint's bone (the next joint or the tip; -1 for the wrist)."""
    del parents  # the chain structure is fixed by the keypoint order
    out = np.full(N_JOINTS, -1, dtype=np.int64)
    for j in range(1, N_JOINTS):
        out[j] = JOINT_KEYPOINT[j] + 1
    return out


def joint_frames(keypoints: np.ndarray, side: str = "right", *,
                 thumb_pronation_deg: float = THUMB_PRONATION_DEG) -> np.ndarray:
    """Anatomical joint frames from rest keypoints.

    Parameters
    ----------
    keypoints : (21, 3) float64, metres
    side : "right" or "left"
    thumb_pronation_deg : float, degrees, rotation of the thumb's flexion axis about its bones

    Returns
    -------
    (16, 3, 3) float64; columns flexion, abduction, twist. For the wrist the world axes.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape != (N_KEYPOINTS, 3):
        raise ValueError(f"keypoints: expected shape (21, 3), got {kp.shape}")
    if side not in ("right", "left"):
        raise ValueError(f"side: expected 'right' or 'left', got {side!r}")
    if side == "left":
        right = joint_frames(kp @ MIRROR, "right", thumb_pronation_deg=thumb_pronation_deg)
        # see Skeleton.mirrored: negated mirrored axes keep the meaning of angles under reflection
        axes = -np.einsum("ab,jbc->jac", MIRROR, right)
        axes[0] = np.eye(3)
        return axes
    # back-of-hand normal from the palm triangle (wrist, little MCP, index MCP)
    n = np.cross(kp[17] - kp[0], kp[5] - kp[0])
    n /= np.linalg.norm(n)
    axes = np.zeros((N_JOINTS, 3, 3))
    axes[0] = np.eye(3)
    for j in range(1, N_JOINTS):
        k = JOINT_KEYPOINT[j]
        d = kp[k + 1] - kp[k]
        d /= np.linalg.norm(d)
        nn = n - (n @ d) * d
        nn /= np.linalg.norm(nn)
        flex = np.cross(nn, d)  # rotating d about flex by +angle moves it towards -n (the palm)
        if k in FINGER_KEYPOINTS["thumb"]:
            flex = rotvec_to_matrix(d * np.deg2rad(thumb_pronation_deg)) @ flex
        abd = np.cross(d, flex)
        axes[j] = np.stack([flex, abd, d], axis=1)
    return axes


def make_skeleton(side: str = "right", *, scale: float = 1.0) -> Skeleton:
    """The nominal adult hand skeleton.

    Parameters
    ----------
    side : "right" or "left"
    scale : float, uniform size factor (1: about 19 cm wrist to middle fingertip)

    Returns
    -------
    Skeleton
    """
    if side not in ("right", "left"):
        raise ValueError(f"side: expected 'right' or 'left', got {side!r}")
    if not scale > 0:
        raise ValueError(f"scale: expected > 0, got {scale}")
    kp = np.zeros((N_KEYPOINTS, 3))
    radii = np.zeros(N_KEYPOINTS)
    radii[0] = 0.013
    for f in FINGERS:
        base, yaw, pitch, lengths, rr = _FINGER_DESIGN[f]
        yaw, pitch = np.deg2rad(yaw), np.deg2rad(pitch)
        d = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
        ks = FINGER_KEYPOINTS[f]
        p = np.asarray(base, dtype=float)
        kp[ks[0]] = p
        radii[ks[0]] = rr[0]
        # fingers rest slightly curled (a relaxed hand), each segment pitched a little more towards the palm
        for i, L in enumerate(lengths):
            bend = np.deg2rad(6.0 * (i + 1)) if f != "thumb" else np.deg2rad(4.0 * i)
            ax = np.cross([0.0, 0.0, 1.0], d)
            R = rotvec_to_matrix(ax / max(np.linalg.norm(ax), 1e-12) * bend)
            di = R @ d
            p = p + L * di
            kp[ks[i + 1]] = p
            radii[ks[i + 1]] = rr[i + 1]
    # the tip keypoint sits on the skin: the tip sphere's far pole (the sphere's centre is the bone end)
    for t in TIP_KEYPOINTS:
        d = kp[t] - kp[t - 1]
        kp[t] = kp[t] + radii[t] * d / np.linalg.norm(d)
    kp *= scale
    radii *= scale
    joints = kp[JOINT_KEYPOINT]
    tips = kp[list(TIP_KEYPOINTS)]
    sk = Skeleton(side="right", joints=joints, parents=default_parents(), tips=tips, radii=radii,
                  axes=joint_frames(kp, "right"))
    return sk if side == "right" else sk.mirrored()


# --------------------------------------------------------------------------- rotations and degrees of freedom


class PoseMode(StrEnum):
    """Pose parameterisations: anatomical angles with limits, or a free rotation vector per joint."""

    ANATOMICAL = "anatomical"
    FREE = "free"


#: Rotation matrices (..., 3, 3) from rotation vectors (..., 3), radians (the project's Rodrigues).
rodrigues = rotvec_to_matrix


def right_jacobian(rv: np.ndarray) -> np.ndarray:
    """Right Jacobian ``(..., 3, 3)`` of SO(3): ``d(R(r) v)/dr = -R(r) [v]x Jr(r)``."""
    rv = np.asarray(rv, dtype=np.float64)
    th = np.linalg.norm(rv, axis=-1)[..., None, None]
    K = skew(rv)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th ** 2 / 24.0, (1.0 - np.cos(ths)) / ths ** 2)
    b = np.where(small, 1.0 / 6.0 - th ** 2 / 120.0, (ths - np.sin(ths)) / ths ** 3)
    return np.eye(3) - a * K + b * (K @ K)


def d_rotate(rv: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Derivative ``(..., 3, 3)`` of ``R(rv) @ v`` with respect to ``rv``; ``rv, v : (..., 3)``."""
    return -rodrigues(rv) @ skew(v) @ right_jacobian(rv)


# anatomical degrees of freedom: joint name -> (axis columns used: 0 flexion, 1 abduction, 2 twist),
# limits in degrees per axis
_ANATOMY = {
    "thumb_cmc": ((0, 1, 2), ((-20.0, 50.0), (-30.0, 45.0), (-25.0, 25.0))),
    "thumb_mcp": ((0, 1), ((-10.0, 60.0), (-12.0, 12.0))),
    "thumb_ip": ((0,), ((-15.0, 85.0),)),
}
for _f in ("index", "middle", "ring", "little"):
    _ANATOMY[f"{_f}_mcp"] = ((0, 1), ((-30.0, 90.0), (-22.0, 22.0)))
    _ANATOMY[f"{_f}_pip"] = ((0,), ((-5.0, 110.0),))
    _ANATOMY[f"{_f}_dip"] = ((0,), ((-10.0, 80.0),))


def anatomical_dofs() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The anatomical degrees of freedom, in joint order.

    Returns
    -------
    joint : (D,) int64, joint of each DoF (1..15)
    axis : (D,) int64, axis column of the joint frame (0 flexion, 1 abduction, 2 twist)
    lower, upper : (D,) float64, radians, joint limits (0 lies inside: the rest pose is valid)
    """
    joint, axis, lo, hi = [], [], [], []
    for j in range(1, N_JOINTS):
        cols, lims = _ANATOMY[JOINT_NAMES[j]]
        for c, (a, b) in zip(cols, lims, strict=True):
            joint.append(j)
            axis.append(c)
            lo.append(np.deg2rad(a))
            hi.append(np.deg2rad(b))
    return (np.array(joint, dtype=np.int64), np.array(axis, dtype=np.int64), np.array(lo), np.array(hi))


#: number of anatomical joint DoF (22) and of free ones (45)
N_ANATOMICAL = len(anatomical_dofs()[0])
N_FREE = 3 * (N_JOINTS - 1)


def n_pose_params(mode: PoseMode | str) -> int:
    """Length of θ: 3 global rotation + 3 translation + the joint DoF of ``mode``."""
    return 6 + (N_ANATOMICAL if PoseMode(mode) is PoseMode.ANATOMICAL else N_FREE)
