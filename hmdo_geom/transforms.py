"""Rigid transforms: axis-angle, rotation checks, look-at, composition.

A transform ``a_from_b`` is a pair ``(R, t)`` with ``x_a = R @ x_b + t``; ``R`` is (3, 3) float64 and
``t`` is (3,) float64 in metres. Functions here are pure and vectorised over leading axes.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of vectors.

    Parameters
    ----------
    v : (..., 3) float64

    Returns
    -------
    (..., 3, 3) float64 with ``skew(v) @ w == cross(v, w)``.
    """
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack([
        np.stack([z, -v[..., 2], v[..., 1]], -1),
        np.stack([v[..., 2], z, -v[..., 0]], -1),
        np.stack([-v[..., 1], v[..., 0], z], -1),
    ], -2)


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: axis-angle vectors (radians) to rotation matrices.

    Parameters
    ----------
    rotvec : (..., 3) float64, axis times angle in radians

    Returns
    -------
    (..., 3, 3) float64 rotation matrices.
    """
    rv = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rv, axis=-1)[..., None, None]
    K = skew(rv)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrices to axis-angle vectors (radians), stable near 0 and pi.

    Parameters
    ----------
    R : (..., 3, 3) float64 rotation matrices

    Returns
    -------
    (..., 3) float64 axis-angle vectors with angle in [0, pi].
    """
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def rotation_error(R: np.ndarray) -> tuple[float, float]:
    """How far a matrix is from a rotation: (max |RᵀR − I|, det R)."""
    R = np.asarray(R, dtype=np.float64)
    return float(np.abs(R.T @ R - np.eye(3)).max()), float(np.linalg.det(R))


def is_rotation(R: np.ndarray, atol: float = 1e-6) -> bool:
    """True when ``R`` is (3, 3), orthonormal within ``atol`` and has determinant +1."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    ortho, det = rotation_error(R)
    return ortho <= atol and abs(det - 1.0) <= atol


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """The nearest rotation (Frobenius) to a (3, 3) matrix, by SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def invert(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``a_from_b`` = (R, t): returns ``b_from_a``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    Rt = np.swapaxes(R, -1, -2)
    return Rt, -(Rt @ t[..., None])[..., 0]


def compose(a_from_b: tuple[np.ndarray, np.ndarray],
            b_from_c: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``a_from_c = a_from_b ∘ b_from_c``."""
    R1, t1 = (np.asarray(x, dtype=np.float64) for x in a_from_b)
    R2, t2 = (np.asarray(x, dtype=np.float64) for x in b_from_c)
    return R1 @ R2, (R1 @ t2[..., None])[..., 0] + t1


def transform_points(R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``x' = R x + t`` to (N, 3) points; returns (N, 3) float64."""
    p = np.asarray(points, dtype=np.float64)
    return p @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)
            ) -> tuple[np.ndarray, np.ndarray]:
    """``cam_from_world`` of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``.

    Parameters
    ----------
    eye, target : (3,) float64, metres, world frame
    up : (3,) float64, world direction that appears "up" (towards −y) in the image

    Returns
    -------
    R : (3, 3) float64 and t : (3,) float64 with ``x_cam = R @ x_world + t``.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    if np.linalg.norm(z) == 0:
        raise ValueError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along up: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye
