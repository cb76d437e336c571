"""The articulated hand model: forward kinematics, linear blend skinning (Eq. 4) and keypoint Jacobians.

Pose ``θ`` (a flat vector, radians and metres): ``θ[0:3]`` global rotation vector about the rest
wrist joint, ``θ[3:6]`` translation, then the joint parameters: in :attr:`PoseMode.ANATOMICAL` mode
the 22 anatomical angles of :func:`~hmdo_geom.hand.skeleton.anatomical_dofs` (MCP flexion and
abduction, PIP and DIP flexion, thumb CMC 3, MCP 2, IP 1) with joint limits; in
:attr:`PoseMode.FREE` mode a rotation vector per joint (15 × 3), expressed in the rest hand frame.
Joint rotations act about the joint centre; an anatomical joint's rotation is
``R(flex·a_flex) R(abd·a_abd) R(twist·a_twist)`` with the axes of the joint's rest frame.

Shape: a global scale and one length scale per finger bone (15), the personalised shape the paper
pre-optimises (§4.1). The shaped rest skeleton is built down the chain; each bone's rest-to-shaped
map ``B_j(x) = j'_j + s (I + (l_j - 1) d_j d_jᵀ)(x - j_j)`` stretches along the bone, and skinning
blends ``A_j = G_j ∘ B_j`` (Eq. 4: ``v = Σ_j w_ij A_j v̄_i``).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, replace

import numpy as np

from hmdo_geom.hand.skeleton import (
    JOINT_KEYPOINT,
    KEYPOINT_JOINT,
    MIRROR,
    N_ANATOMICAL,
    N_FREE,
    N_JOINTS,
    N_KEYPOINTS,
    TIP_KEYPOINTS,
    PoseMode,
    Skeleton,
    anatomical_dofs,
    keypoints_from_joints,
    make_skeleton,
    n_pose_params,
    right_jacobian,
    rodrigues,
    skew,
)
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

_DOF_JOINT, _DOF_AXIS, _DOF_LO, _DOF_HI = anatomical_dofs()


@dataclass(frozen=True, kw_only=True, eq=False)
class FKResult:
    """Forward kinematics of one pose.

    Attributes
    ----------
    joints : (16, 3) float64, metres, posed joint centres
    keypoints : (21, 3) float64, metres, posed keypoints (CONVENTIONS order)
    transforms : (16, 3, 4) float64, ``A_j = G_j ∘ B_j`` applied to rest points (linear | translation)
    rotations : (16, 3, 3) float64, world rotation ``Gr_j`` of each joint's frame
    local : (16, 3, 3) float64, each joint's own rotation ``R_j``
    """

    joints: np.ndarray
    keypoints: np.ndarray
    transforms: np.ndarray
    rotations: np.ndarray
    local: np.ndarray


@dataclass(frozen=True, kw_only=True, eq=False)
class HandModel:
    """An articulated, skinned hand.

    Attributes
    ----------
    side : "right" or "left"
    vertices : (N, 3) float64, metres, rest surface
    faces : (F, 3) int64, counter-clockwise from outside
    weights : (N, 16) float64, skinning weights (non-negative, rows sum to 1)
    joints : (16, 3) float64, metres, rest joint centres (skeleton order, see :mod:`.skeleton`)
    parents : (16,) int64
    axes : (16, 3, 3) float64, rest joint frames (columns: flexion, abduction, twist)
    tips : (5, 3) float64, metres, rest fingertip keypoints (on the surface)
    tip_vertices : (5,) int64 or None, surface vertex at each tip
    pose_correctives : (N, 3, 135) float64 or None, MANO-style pose blend shapes on ``(R_j - I)`` of
        joints 1..15 (skeleton order)
    metadata : dict
    """

    side: str
    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    joints: np.ndarray
    parents: np.ndarray
    axes: np.ndarray
    tips: np.ndarray
    tip_vertices: np.ndarray | None = None
    pose_correctives: np.ndarray | None = None
    metadata: dict | None = None

    def __post_init__(self) -> None:
        n = len(self.vertices)
        for name, arr, shape in (("vertices", self.vertices, (n, 3)), ("weights", self.weights, (n, N_JOINTS)),
                                 ("joints", self.joints, (N_JOINTS, 3)), ("parents", self.parents, (N_JOINTS,)),
                                 ("axes", self.axes, (N_JOINTS, 3, 3)), ("tips", self.tips, (5, 3))):
            if np.shape(arr) != shape:
                raise ValueError(f"HandModel.{name}: expected shape {shape}, got {np.shape(arr)}")
        if self.side not in ("right", "left"):
            raise ValueError(f"HandModel.side: expected 'right' or 'left', got {self.side!r}")
        order = np.asarray(self.parents)
        if order[0] != -1 or np.any(order[1:] >= np.arange(1, N_JOINTS)):
            raise ValueError("HandModel.parents: expected -1 for joint 0 and parents before children")

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, side: str = "right", *, skeleton: Skeleton | None = None, surface_options=None) -> HandModel:
        """The open hand model: generated surface, bone-heat weights, tips snapped to surface vertices."""
        from hmdo_geom.hand.skinning import bone_heat_weights
        from hmdo_geom.hand.surface import make_hand_surface, tip_vertices

        sk = skeleton if skeleton is not None else make_skeleton("right")
        if sk.side != "right":
            sk = sk.mirrored()
        mesh = make_hand_surface("right", skeleton=sk, options=surface_options)
        W = bone_heat_weights(mesh.vertices, mesh.faces, sk.bone_segments(), N_JOINTS)
        tv = tip_vertices(mesh, sk)
        model = cls(side="right", vertices=mesh.vertices, faces=mesh.faces, weights=W, joints=sk.joints,
                    parents=sk.parents, axes=sk.axes, tips=mesh.vertices[tv].copy(), tip_vertices=tv,
                    metadata={"source": "hmdo_geom.hand (open model)", **mesh.metadata})
        return model if side == "right" else model.mirrored()

    def save(self, path) -> None:
        """Write the model's arrays to an ``.npz`` file (atomic); :meth:`load` reads it back."""
        from hmdo_geom.fileio import atomic_path

        arrays = {"vertices": self.vertices, "faces": self.faces, "weights": self.weights, "joints": self.joints,
                  "parents": self.parents, "axes": self.axes, "tips": self.tips, "side": np.array(self.side)}
        if self.tip_vertices is not None:
            arrays["tip_vertices"] = self.tip_vertices
        if self.pose_correctives is not None:
            arrays["pose_correctives"] = self.pose_correctives
        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path) -> HandModel:
        """Read a model written by :meth:`save` (e.g. ``truth/hand_model.npz`` of a synthetic session)."""
        from pathlib import Path

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"hand model file not found: {path}")
        with np.load(path, allow_pickle=False) as z:
            missing = {"vertices", "faces", "weights", "joints", "parents", "axes", "tips", "side"} - set(z.files)
            if missing:
                raise ValueError(f"{path}: hand model fields missing: {sorted(missing)}")
            return cls(side=str(z["side"]), vertices=z["vertices"], faces=z["faces"], weights=z["weights"],
                       joints=z["joints"], parents=z["parents"], axes=z["axes"], tips=z["tips"],
                       tip_vertices=z["tip_vertices"] if "tip_vertices" in z.files else None,
                       pose_correctives=z["pose_correctives"] if "pose_correctives" in z.files else None,
                       metadata={"source": str(path)})

    def mirrored(self) -> HandModel:
        """The other hand, vertex for vertex: equal θ (with :func:`mirror_pose`) gives mirrored meshes."""
        axes = -np.einsum("ab,jbc->jac", MIRROR, self.axes)
        axes[0] = np.eye(3)
        pc = None
        if self.pose_correctives is not None:
            # v' = M v, R' = M R M: the corrective of R' is M P(R) with P evaluated on M(R'-I)M
            n = len(self.vertices)
            P = self.pose_correctives.reshape(n, 3, N_JOINTS - 1, 3, 3)
            pc = np.einsum("ab,nbjcd,ce,df->najef", MIRROR, P, MIRROR, MIRROR).reshape(n, 3, -1)
        return replace(self, side="left" if self.side == "right" else "right", vertices=self.vertices @ MIRROR,
                       faces=np.ascontiguousarray(self.faces[:, ::-1]), joints=self.joints @ MIRROR,
                       tips=self.tips @ MIRROR, axes=axes, pose_correctives=pc)

    # ------------------------------------------------------------------ parameters
    @property
    def rest_keypoints(self) -> np.ndarray:
        """(21, 3) float64, metres."""
        return keypoints_from_joints(self.joints, self.tips)

    @property
    def rest_mesh(self) -> TriMesh:
        return TriMesh(vertices=self.vertices, faces=self.faces)

    @staticmethod
    def n_params(mode: PoseMode | str = PoseMode.ANATOMICAL) -> int:
        """Length of θ in ``mode`` (28 anatomical, 51 free)."""
        return n_pose_params(mode)

    @staticmethod
    def zero_pose(mode: PoseMode | str = PoseMode.ANATOMICAL) -> np.ndarray:
        return np.zeros(n_pose_params(mode))

    @staticmethod
    def limits(mode: PoseMode | str = PoseMode.ANATOMICAL) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds ``(P,)`` of θ (±inf for the global pose and free joints)."""
        n = n_pose_params(mode)
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        if PoseMode(mode) is PoseMode.ANATOMICAL:
            lo[6:], hi[6:] = _DOF_LO, _DOF_HI
        return lo, hi

    @classmethod
    def clamp(cls, theta: np.ndarray, mode: PoseMode | str = PoseMode.ANATOMICAL) -> np.ndarray:
        """θ with every anatomical angle clipped to its joint limits (a new array)."""
        lo, hi = cls.limits(mode)
        return np.clip(_check_theta(theta, mode), lo, hi)

    @staticmethod
    def sample_pose(rng: np.random.Generator, *, spread: float = 1.0) -> np.ndarray:
        """A random anatomical θ within limits: joint angles uniform over ``spread`` × their range."""
        th = np.zeros(n_pose_params(PoseMode.ANATOMICAL))
        mid = 0.5 * (_DOF_LO + _DOF_HI)
        half = 0.5 * (_DOF_HI - _DOF_LO) * spread
        th[6:] = np.clip(mid + rng.uniform(-1, 1, N_ANATOMICAL) * half, _DOF_LO, _DOF_HI)
        th[:3] = rng.normal(0, 0.5, 3)
        th[3:6] = rng.normal(0, 0.05, 3)
        return th

    # ------------------------------------------------------------------ kinematics
    def local_rotations(self, theta: np.ndarray, mode: PoseMode | str = PoseMode.ANATOMICAL) -> np.ndarray:
        """(16, 3, 3) float64: each joint's own rotation (identity for the wrist)."""
        theta = _check_theta(theta, mode)
        R = np.tile(np.eye(3), (N_JOINTS, 1, 1))
        if PoseMode(mode) is PoseMode.FREE:
            R[1:] = rodrigues(theta[6:].reshape(N_JOINTS - 1, 3))
            return R
        factors = rodrigues(self.axes[_DOF_JOINT, :, _DOF_AXIS] * theta[6:, None])
        for d in range(N_ANATOMICAL):  # DoF are ordered by joint, then flexion, abduction, twist
            R[_DOF_JOINT[d]] = R[_DOF_JOINT[d]] @ factors[d]
        return R

    def shaped_rest(self, shape: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Shaped rest joints ``(16, 3)`` and bone maps ``B_j`` ``(16, 3, 4)`` for shape ``[s, l_1..l_15]``."""
        B = np.zeros((N_JOINTS, 3, 4))
        if shape is None:
            B[:, :, :3] = np.eye(3)
            return self.joints.copy(), B
        shape = np.asarray(shape, dtype=np.float64)
        if shape.shape != (N_JOINTS,):
            raise ValueError(f"shape: expected (16,) [global scale, 15 bone length scales], got {shape.shape}")
        if np.any(shape <= 0):
            raise ValueError("shape: scales must be positive")
        kp = self.rest_keypoints
        child = np.array([JOINT_KEYPOINT[j] + 1 for j in range(N_JOINTS)])
        d = kp[child[1:]] - self.joints[1:]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        S = np.tile(np.eye(3), (N_JOINTS, 1, 1))
        S[1:] += (shape[1:] - 1.0)[:, None, None] * np.einsum("ja,jb->jab", d, d)
        S *= shape[0]
        jp = self.joints.copy()
        for j in range(1, N_JOINTS):
            p = self.parents[j]
            jp[j] = jp[p] + S[p] @ (self.joints[j] - self.joints[p])
        B[:, :, :3] = S
        B[:, :, 3] = jp - np.einsum("jab,jb->ja", S, self.joints)
        return jp, B

    def forward(self, theta: np.ndarray, mode: PoseMode | str = PoseMode.ANATOMICAL,
                shape: np.ndarray | None = None) -> FKResult:
        """Forward kinematics: posed joints ``f_j(θ)``, keypoints and the per-joint skinning transforms."""
        theta = _check_theta(theta, mode)
        Rl = self.local_rotations(theta, mode)
        jp, B = self.shaped_rest(shape)
        Gr = np.empty((N_JOINTS, 3, 3))
        Gt = np.empty((N_JOINTS, 3))
        Rg = rodrigues(theta[:3])
        Gr[0] = Rg
        Gt[0] = jp[0] - Rg @ jp[0] + theta[3:6]
        P = np.empty((N_JOINTS, 3))
        P[0] = jp[0] + theta[3:6]
        for j in range(1, N_JOINTS):
            p = self.parents[j]
            P[j] = Gr[p] @ jp[j] + Gt[p]
            Gr[j] = Gr[p] @ Rl[j]
            Gt[j] = P[j] - Gr[j] @ jp[j]
        A = np.empty((N_JOINTS, 3, 4))
        A[:, :, :3] = Gr @ B[:, :, :3]
        A[:, :, 3] = np.einsum("jab,jb->ja", Gr, B[:, :, 3]) + Gt
        tips = np.einsum("kab,kb->ka", A[KEYPOINT_JOINT[list(TIP_KEYPOINTS)], :, :3], self.tips) \
            + A[KEYPOINT_JOINT[list(TIP_KEYPOINTS)], :, 3]
        return FKResult(joints=P, keypoints=keypoints_from_joints(P, tips), transforms=A, rotations=Gr, local=Rl)

    def joints_posed(self, theta, mode=PoseMode.ANATOMICAL, shape=None) -> np.ndarray:
        """(16, 3) float64, metres: the posed joint centres ``f_j(θ)``."""
        return self.forward(theta, mode, shape).joints

    def keypoints(self, theta, mode=PoseMode.ANATOMICAL, shape=None) -> np.ndarray:
        """(21, 3) float64, metres: posed keypoints (CONVENTIONS order)."""
        return self.forward(theta, mode, shape).keypoints

    def skin(self, theta: np.ndarray | FKResult, mode: PoseMode | str = PoseMode.ANATOMICAL,
             shape: np.ndarray | None = None) -> np.ndarray:
        """Linear blend skinning (Eq. 4): posed vertices ``(N, 3)`` float64, metres.

        ``theta`` may be an :class:`FKResult` (from :meth:`forward`) to reuse the kinematics.
        """
        fk = theta if isinstance(theta, FKResult) else self.forward(theta, mode, shape)
        Vt = self._vertices_t
        if self.pose_correctives is not None:
            feat = (fk.local[1:] - np.eye(3)).reshape(-1)
            Vt = (self.vertices + self.pose_correctives @ feat).T
        # blended 3x4 transforms per vertex, laid out [column c, row a] x vertices: one (12, 16) @ (16, N)
        At = np.ascontiguousarray(fk.transforms.transpose(2, 1, 0).reshape(12, N_JOINTS))
        # einsum's own loop, not BLAS: a threaded BLAS on this thin product is 20-50x slower on a shared machine
        T = np.einsum("kj,jn->kn", At, self._weights_t)
        return (T[9:12] + T[0:3] * Vt[0] + T[3:6] * Vt[1] + T[6:9] * Vt[2]).T

    @functools.cached_property
    def _weights_t(self) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(self.weights, dtype=np.float64).T)

    @functools.cached_property
    def _vertices_t(self) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(self.vertices, dtype=np.float64).T)

    def posed_mesh(self, theta, mode=PoseMode.ANATOMICAL, shape=None) -> TriMesh:
        """The skinned surface as a :class:`TriMesh` (rest topology, skin colour, normals)."""
        from hmdo_geom.hand.surface import SKIN_RGB

        V = self.skin(theta, mode, shape)
        m = TriMesh(vertices=V, faces=self.faces, vertex_colors=np.tile(np.array(SKIN_RGB, np.uint8), (len(V), 1)))
        return m.copy_with(vertex_normals=m.compute_vertex_normals())

    def keypoint_jacobian(self, theta: np.ndarray, mode: PoseMode | str = PoseMode.ANATOMICAL,
                          shape: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Analytic Jacobian of the keypoints with respect to θ.

        Returns
        -------
        keypoints : (21, 3) float64, metres
        J : (21, 3, P) float64, metres per radian (rotations) and per metre (translation)
        """
        theta = _check_theta(theta, mode)
        mode = PoseMode(mode)
        fk = self.forward(theta, mode, shape)
        X = fk.keypoints
        J = np.zeros((N_KEYPOINTS, 3, len(theta)))
        jp, _ = self.shaped_rest(shape)
        # global rotation about the shaped wrist and translation
        v = (X - theta[3:6] - jp[0]) @ rodrigues(theta[:3])  # R^T (x - t - j0), row-wise
        J[:, :, 0:3] = -rodrigues(theta[:3]) @ skew(v) @ right_jacobian(theta[:3])
        J[:, :, 3:6] = np.eye(3)
        moved = keypoints_moved_by()
        if mode is PoseMode.ANATOMICAL:
            factors = rodrigues(self.axes[_DOF_JOINT, :, _DOF_AXIS] * theta[6:, None])
            pre = np.tile(np.eye(3), (N_JOINTS, 1, 1))
            for d in range(N_ANATOMICAL):
                j = _DOF_JOINT[d]
                w = fk.rotations[self.parents[j]] @ pre[j] @ self.axes[j, :, _DOF_AXIS[d]]
                pre[j] = pre[j] @ factors[d]
                ks = moved[j]
                J[ks, :, 6 + d] = np.cross(w, X[ks] - fk.joints[j])
        else:
            for j in range(1, N_JOINTS):
                ks = moved[j]
                Gp = fk.rotations[self.parents[j]]
                rv = theta[6 + 3 * (j - 1):9 + 3 * (j - 1)]
                loc = (X[ks] - fk.joints[j]) @ Gp @ fk.local[j]  # R_j^T Gp^T (x - P_j), row-wise
                # d(R(r) v)/dr = -R [v]x Jr(r), with R and Jr shared by the joint's keypoints
                J[ks, :, 6 + 3 * (j - 1):9 + 3 * (j - 1)] = -(Gp @ fk.local[j]) @ skew(loc) @ right_jacobian(rv)
        return X, J


@functools.lru_cache(maxsize=1)
def keypoints_moved_by() -> list[np.ndarray]:
    """For every joint, the keypoints its rotation moves (descendant joints' keypoints and tips).

    Returns
    -------
    list of 16 (K_j,) int64 arrays, keypoint indices (CONVENTIONS order) moved by joint ``j``
    (cached: treat as read-only)
    """
    parents = make_skeleton("right").parents
    out = []
    for j in range(N_JOINTS):
        ks = []
        for k in range(N_KEYPOINTS):
            c = int(KEYPOINT_JOINT[k])
            a = c if k in TIP_KEYPOINTS else int(parents[c])  # joints ride on their parent's rotation
            while a >= 0:
                if a == j:
                    ks.append(k)
                    break
                a = int(parents[a])
        out.append(np.array(ks, dtype=np.int64))
    return out


def _check_theta(theta: np.ndarray, mode: PoseMode | str) -> np.ndarray:
    theta = np.asarray(theta, dtype=np.float64)
    n = n_pose_params(mode)
    if theta.shape != (n,):
        raise ValueError(f"theta: expected shape ({n},) for mode {PoseMode(mode).value!r}, got {theta.shape}")
    return theta


def mirror_pose(theta: np.ndarray, mode: PoseMode | str = PoseMode.ANATOMICAL) -> np.ndarray:
    """The θ that poses the mirrored hand into the mirror image of ``theta``'s pose (through ``y = 0``)."""
    theta = _check_theta(theta, mode).copy()
    theta[:3] = -MIRROR @ theta[:3]
    theta[3:6] = MIRROR @ theta[3:6]
    if PoseMode(mode) is PoseMode.FREE:
        theta[6:] = (-(theta[6:].reshape(-1, 3)) @ MIRROR).reshape(-1)
    return theta


def anatomical_to_free(model: HandModel, theta: np.ndarray) -> np.ndarray:
    """The free-mode θ (51,) giving the same pose as an anatomical θ (28,)."""
    from hmdo_geom.transforms import matrix_to_rotvec

    theta = _check_theta(theta, PoseMode.ANATOMICAL)
    R = model.local_rotations(theta, PoseMode.ANATOMICAL)
    out = np.zeros(N_FREE + 6)
    out[:6] = theta[:6]
    out[6:] = np.concatenate([matrix_to_rotvec(R[j]) for j in range(1, N_JOINTS)])
    return out


__all__ = ["FKResult", "HandModel", "PoseMode", "anatomical_to_free", "keypoints_moved_by", "mirror_pose", "skew"]
