"""Images and masks at the pipeline's working resolution (:attr:`hmdo_geom.pipeline.ReconstructOptions.working_width`).

A camera at ``scale`` of its images is :meth:`hmdo_geom.camera.Camera.scaled`; these functions give its images
and masks the same size: images area-averaged (``cv2.INTER_AREA``, each working pixel the mean of the
full-resolution pixels it covers, which keeps the pixel-centre convention of ``scale_K``), masks resampled
and thresholded at one half.
"""

from __future__ import annotations

import numpy as np

__all__ = ["read_working_image", "resample_mask", "working_image", "working_scale", "working_size"]


def working_scale(sizes_wh, working_width: int | None) -> float:
    """The factor that takes the widest of ``sizes_wh`` ((w, h) per camera, pixels) to at most ``working_width``.

    Returns
    -------
    float in (0, 1]: 1 when ``working_width`` is None or no image is wider (no resampling)
    """
    if working_width is None:
        return 1.0
    widest = max(int(w) for w, _ in sizes_wh)
    return 1.0 if widest <= working_width else working_width / widest


def working_size(size_wh: tuple[int, int], scale: float) -> tuple[int, int]:
    """(width, height) of an image of ``size_wh`` at ``scale``, rounded as :meth:`~hmdo_geom.camera.Camera.scaled`."""
    w, h = (int(x) for x in size_wh)
    return (w, h) if scale == 1.0 else (max(1, round(w * scale)), max(1, round(h * scale)))


def working_image(image: np.ndarray, scale: float) -> np.ndarray:
    """``image`` (H, W[, C]) area-averaged (``cv2.INTER_AREA``) to :func:`working_size`; itself at scale 1."""
    size = working_size((image.shape[1], image.shape[0]), scale)
    if size == (image.shape[1], image.shape[0]):
        return image
    import cv2

    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def read_working_image(session, camera: str, frame: int, scale: float) -> np.ndarray:
    """(h, w, 3) uint8 RGB image of ``camera`` at ``frame`` of ``session`` at the working ``scale``: the same
    pixels as ``working_image(session.image(camera, frame), scale)``, an image file area-averaged as decoded
    (:func:`hmdo_geom.fileio.read_image` ``size_wh``: no full-size RGB copy; a 2048×1536 PNG's decode is most
    of its cost).

    Parameters
    ----------
    session : hmdo_geom.dataset.Session; camera : str; frame : int, a frame ``camera`` recorded
    scale : float in (0, 1], :func:`working_scale`
    """
    paths = session.frames.get(camera, []) if camera not in session.videos else []
    if scale == 1.0 or not 0 <= frame < len(paths) or not session.recorded(camera, frame):
        return working_image(session.image(camera, frame), scale)  # checks and messages: Session.image's
    from hmdo_geom.fileio import image_size, read_image

    path = paths[frame]
    return read_image(path, size_wh=working_size(image_size(path), scale))


def resample_mask(mask: np.ndarray, size_wh: tuple[int, int], *, where: str = "mask") -> np.ndarray:
    """(H, W) bool ``mask`` at ``size_wh`` = (w, h): itself when the size matches, otherwise the same view at
    another resolution, area-averaged (``cv2.INTER_AREA``) to a smaller size or bilinear to a larger one, then
    thresholded at one half (a working pixel is object when most of what it covers is).

    Raises
    ------
    ValueError, a mask whose aspect ratio differs from the camera's by more than a pixel (another camera's
    mask, or a crop: not the same view)
    """
    w, h = (int(x) for x in size_wh)
    mh, mw = mask.shape
    if (mh, mw) == (h, w):
        return mask
    f = w / mw
    if abs(mh * f - h) > max(1.0, f):
        raise ValueError(f"{where}: mask is {mw}x{mh} but the camera is {w}x{h}, not the same view at another "
                         "resolution (rig/mask camera mismatch)")
    import cv2

    interp = cv2.INTER_AREA if w < mw else cv2.INTER_LINEAR
    return cv2.resize(mask.astype(np.float32), (w, h), interpolation=interp) > 0.5
