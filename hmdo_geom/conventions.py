"""Frame and pixel conventions, and the one place where other conventions are converted.

The project uses OpenCV's: camera x right, y down, z forward; pixel (0, 0) is the *centre* of the
top-left pixel; image sizes are ``size_wh = (width, height)``; arrays are indexed ``[row, col]``.

COLMAP puts pixel (0, 0) at the top-left *corner* of the top-left pixel (so its principal point is
ours + 0.5), and OpenGL/Blender cameras look down −z with y up. Converters call the functions below
and nothing else does these flips. A shift by 0.5 px and back is exact in float64 unless ``x + 0.5``
crosses a power of two (then it is off by at most one ulp, ~1e-14 px at 128 px).
"""

from __future__ import annotations

import numpy as np

#: 21 hand keypoints in MediaPipe/OpenPose order.
HAND_KEYPOINTS: tuple[str, ...] = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "little_mcp", "little_pip", "little_dip", "little_tip",
)

#: Rotation taking OpenGL camera axes (x right, y up, z backward) to OpenCV ones; its own inverse.
OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0])

#: Instance ids written by the renderer and read by segmentation/evaluation.
INSTANCE_BACKGROUND = 0
INSTANCE_OBJECT = 1
INSTANCE_HAND = 2  # hands get 2, 3, ... in order


def colmap_from_opencv_pixels(uv: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) from the OpenCV origin (pixel centre) to COLMAP's (pixel corner)."""
    return np.asarray(uv, dtype=np.float64) + 0.5


def opencv_from_colmap_pixels(uv: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) from COLMAP's origin (pixel corner) to OpenCV's (pixel centre)."""
    return np.asarray(uv, dtype=np.float64) - 0.5


def colmap_K_from_opencv(K: np.ndarray) -> np.ndarray:
    """Intrinsic matrix (3, 3) with the principal point moved to COLMAP's pixel origin."""
    K = np.array(K, dtype=np.float64)
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


def opencv_K_from_colmap(K: np.ndarray) -> np.ndarray:
    """Inverse of :func:`colmap_K_from_opencv`."""
    K = np.array(K, dtype=np.float64)
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return K


def opengl_cam_from_opencv_cam_pose(R_cam_from_world: np.ndarray, t_cam_from_world: np.ndarray
                                    ) -> tuple[np.ndarray, np.ndarray]:
    """An OpenCV ``cam_from_world`` as the OpenGL camera's ``glcam_from_world`` (flip y and z)."""
    return OPENCV_FROM_OPENGL @ np.asarray(R_cam_from_world), OPENCV_FROM_OPENGL @ np.asarray(t_cam_from_world)


def opencv_cam_from_opengl_cam_pose(R_glcam_from_world: np.ndarray, t_glcam_from_world: np.ndarray
                                    ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`opengl_cam_from_opencv_cam_pose` (the flip is its own inverse)."""
    return opengl_cam_from_opencv_cam_pose(R_glcam_from_world, t_glcam_from_world)


def scale_K(K: np.ndarray, factor: float) -> np.ndarray:
    """Intrinsics of an image resized by ``factor`` (0.25 = a quarter of the width), OpenCV origin.

    With pixel centres at integers, a pixel edge sits at −0.5, so ``c' = (c + 0.5) * s − 0.5``.
    """
    K2 = np.array(K, dtype=np.float64)
    K2[0, 0] *= factor
    K2[1, 1] *= factor
    K2[0, 1] *= factor
    K2[0, 2] = (K2[0, 2] + 0.5) * factor - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * factor - 0.5
    return K2
