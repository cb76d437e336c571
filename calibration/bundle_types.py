"""The rig bundle adjustment's problem and result, shared by its two solvers.

:func:`calibration.bundle.bundle_adjust` (this package's Levenberg–Marquardt) and
:func:`calibration.colmap_ba.bundle_adjust_colmap` (pycolmap's bundle adjuster) take the same
:class:`BundleOptions` and :class:`Observations` and return the same :class:`BundleResult`; they live here so
that neither solver module imports the other (:mod:`calibration.bundle` re-exports them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from hmdo_geom.rig import Rig

#: a rigid transform ``(R (3, 3), t (3,))`` float64, metres
Pose = tuple[np.ndarray, np.ndarray]

__all__ = ["BundleBackend", "BundleOptions", "BundleResult", "Observations", "Pose", "robust_sigma_px"]


class BundleBackend(StrEnum):
    """The solver of the global rig adjustment."""

    PYCOLMAP = "pycolmap"  # pycolmap's bundle adjuster (Ceres), OPENCV cameras (k3 = 0): calibration.colmap_ba
    SCIPY = "scipy"        # this module's Levenberg–Marquardt (k3 refined unless fix_k3)


@dataclass(frozen=True, kw_only=True)
class BundleOptions:
    """Attributes
    ----------
    backend : BundleBackend, which solver runs the global adjustment (same model, same robust loss)
    refine_intrinsics : bool, refine fx, fy, cx, cy and distortion per camera (else fixed)
    fix_extrinsics : bool, keep every cam_from_rig fixed (only board poses, and intrinsics if asked, move):
        checking a known rig against new board views
    fix_k3 : bool, keep k3 at its initial value
    loss : str, robust loss ('linear' or 'huber')
    loss_scale_px : float or None, where the Huber loss starts to bend, pixels; None: automatic,
        ``huber_sigmas`` × the robust residual std (see the module docstring)
    huber_sigmas : float, the automatic threshold in robust standard deviations
    outlier_px : float, after a first solve, observations above max(outlier_px, 4 × RMS) are dropped
    max_iterations : int, Levenberg–Marquardt iterations per round
    """

    backend: BundleBackend = BundleBackend.PYCOLMAP
    refine_intrinsics: bool = True
    fix_extrinsics: bool = False
    fix_k3: bool = False
    loss: str = "huber"
    loss_scale_px: float | None = None
    huber_sigmas: float = 2.0
    outlier_px: float = 1.0
    max_iterations: int = 100


@dataclass(kw_only=True)
class Observations:
    """Board-corner observations: flat arrays of one row per corner seen.

    Attributes
    ----------
    cam : (M,) int64 camera index; frame : (M,) int64 frame number; point : (M,) int64 corner id
    uv : (M, 2) float64 pixels, OpenCV origin
    """

    cam: np.ndarray
    frame: np.ndarray
    point: np.ndarray
    uv: np.ndarray


@dataclass(kw_only=True)
class BundleResult:
    """Attributes
    ----------
    rig : Rig, cam_from_world with world = the root camera's frame (rig frame)
    rig_from_board : dict frame -> (R, t)
    residuals_px : (M, 2) float64 final residuals of every observation (outliers included)
    inlier : (M,) bool
    rms_px : float over inliers; success : bool; message : str; nfev : int
    """

    rig: Rig
    rig_from_board: dict[int, Pose]
    observations: Observations
    residuals_px: np.ndarray
    inlier: np.ndarray
    rms_px: float
    success: bool
    message: str
    nfev: int = 0
    metadata: dict = field(default_factory=dict)


def robust_sigma_px(residuals: np.ndarray) -> float:
    """Per-axis noise std from 2-D residuals, robust to outliers: median |r| / 1.1774 (the Rayleigh median)."""
    e = np.linalg.norm(np.asarray(residuals, np.float64).reshape(-1, 2), axis=1)
    return float(np.median(e) / np.sqrt(2 * np.log(2))) if len(e) else 0.0
