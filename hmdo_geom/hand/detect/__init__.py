"""2D hand keypoint backends behind one interface (paper §4.1, first step of every frame).

- ``mediapipe``: the real detector (:mod:`.mediapipe_backend`), an image backend, by default wrapped
  in the search over crops, rotations and mirror images of :mod:`.search` (:class:`SearchingBackend`)
  for the hands MediaPipe misses plain; with a calibrated rig, :mod:`.multiview` adds tracking crops
  and multi-view bootstrapping;
- ``file``: keypoints made elsewhere — OpenPose, MMPose or kp2d.json (:mod:`.file_backend`);
- ``simulated``: the synthetic world's detector. It reads a session's ground truth, so it lives in
  :mod:`hmdo_geom.synth.keypoints` (reconstruction stages never import ``hmdo_geom.synth``) and reaches
  ``hmdo hand detect --backend simulated`` and ``hmdo reconstruct --detector simulated`` as a plug-in
  (:class:`~hmdo_geom.hand.detect.base.SessionDetector`, entry-point group ``hmdo_geom.keypoint_detectors``,
  :mod:`hmdo_geom.plugins`), with its own flags.

:func:`detect_session` runs ``mediapipe`` or ``file`` on a session and returns
:class:`~hmdo_geom.hand.kp2d.Keypoints2D` with the session's cameras in the manifest order.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

from hmdo_geom.hand.detect.base import (
    DetectBackend,
    DuplicatePolicy,
    HandDetection,
    KeypointBackend,
    Progress,
    SessionDetector,
    detect_images,
    select_hands,
)
from hmdo_geom.hand.detect.file_backend import FileFormat, FileImportOptions, KeypointOrder, import_keypoints
from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend, MediaPipeOptions, mediapipe_available
from hmdo_geom.hand.detect.search import SearchingBackend, SearchOptions, detect_in_box, search_hands
from hmdo_geom.hand.kp2d import Keypoints2D

logger = logging.getLogger(__name__)

__all__ = ["DetectBackend", "DuplicatePolicy", "FileFormat", "FileImportOptions", "HandDetection",
           "KeypointBackend", "KeypointOrder", "MediaPipeBackend", "MediaPipeOptions", "SearchOptions",
           "SearchingBackend", "SessionDetector", "detect_images", "detect_in_box",
           "detect_session", "import_keypoints", "make_backend", "mediapipe_available", "search_hands",
           "select_hands"]


def make_backend(backend: DetectBackend | str, options=None, *,
                 search: SearchOptions | bool = True) -> KeypointBackend:
    """An image backend by name (only ``mediapipe`` looks at images).

    Parameters
    ----------
    backend : ``mediapipe``
    options : MediaPipeOptions, optional
    search : True (default: :class:`SearchOptions` defaults), a SearchOptions, or False for plain MediaPipe
    """
    b = DetectBackend(backend)
    if b is DetectBackend.MEDIAPIPE:
        if options is not None and not isinstance(options, MediaPipeOptions):
            raise ValueError(f"mediapipe backend: expected MediaPipeOptions, got {type(options).__name__}")
        if search is not False and search is not True and not isinstance(search, SearchOptions):
            raise ValueError(f"search: expected True, False or SearchOptions, got {type(search).__name__}")
        inner = MediaPipeBackend(options)
        if search is False:
            return inner
        return SearchingBackend(inner, SearchOptions() if search is True else search)
    raise ValueError(f"backend {str(b)!r} is not an image backend; expected 'mediapipe'")


def detect_session(session_root: str | os.PathLike, *, backend: DetectBackend | str, options=None,
                   frames: Sequence[int] | None = None, progress: Progress | None = None,
                   search: SearchOptions | bool = True) -> Keypoints2D:
    """2D hand keypoints of every camera and frame of a session.

    Parameters
    ----------
    session_root : the session folder (read with :func:`hmdo_geom.dataset.read_session`)
    backend : ``mediapipe`` or ``file`` (``simulated``: see
        :func:`hmdo_geom.synth.keypoints.simulate_session_keypoints`)
    options : MediaPipeOptions (mediapipe, optional) or FileImportOptions (file, required)
    frames : frame numbers for ``mediapipe``, default all
    progress : callable(done, total), optional (per image)
    search : ``mediapipe`` only: see :func:`make_backend` (default on)

    Returns
    -------
    Keypoints2D, views in the session's camera order. A file's cameras must match the session's
    (ValueError naming the mismatch).
    """
    from hmdo_geom.dataset import read_session

    b = DetectBackend(backend)
    session = read_session(session_root)
    if b is DetectBackend.FILE:
        if not isinstance(options, FileImportOptions):
            raise ValueError("file backend: expected FileImportOptions with the source of the keypoints "
                             "(--source PATH)")
        kp = import_keypoints(options, camera_names=session.camera_names)
        if frames is not None:
            kp = kp.for_frames(frames)
        if session.n_frames and len(kp.frames) and int(kp.frames[-1]) >= session.n_frames:
            raise ValueError(f"{options.source}: frames: frame {int(kp.frames[-1])} is beyond the session's "
                             f"{session.n_frames} frames")
        return kp
    if b is DetectBackend.SIMULATED:
        raise ValueError("the simulated backend reads ground truth: call "
                         "hmdo_geom.synth.keypoints.simulate_session_keypoints (or hmdo hand detect --backend "
                         "simulated)")
    with make_backend(b, options, search=search) as det:
        return detect_images(det, session, frames=frames, progress=progress)
