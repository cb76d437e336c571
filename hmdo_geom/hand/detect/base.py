"""The 2D hand keypoint backend interface and the per-image → per-session loop.

An *image backend* (:class:`KeypointBackend`) turns one RGB image into a list of
:class:`HandDetection` (21 points in the project order, pixels, OpenCV convention, per-point
confidences and a side); :func:`detect_images` runs one over every camera and frame of a session and
stacks the result into :class:`~hmdo_geom.hand.kp2d.Keypoints2D`. Backends that do not look at
images (``file``: keypoints made elsewhere; ``simulated``: the synthetic world's) produce a
``Keypoints2D`` directly.
"""

from __future__ import annotations

import abc
import argparse
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Protocol

import numpy as np

from hmdo_geom.hand.kp2d import HAND_SIDES, N_KEYPOINTS, Keypoints2D, empty_keypoints, order_hands

logger = logging.getLogger(__name__)

#: progress callback: ``progress(done, total)``
Progress = Callable[[int, int], None]


class DetectBackend(StrEnum):
    """The keypoint backends of ``hmdo hand detect``."""

    MEDIAPIPE = "mediapipe"
    FILE = "file"
    SIMULATED = "simulated"


class SessionDetector(Protocol):
    """A plug-in detector run on a whole session (entry-point group ``hmdo_geom.keypoint_detectors``).

    Registered by the package that provides it (:mod:`hmdo_geom.plugins`); ``hmdo hand detect --backend
    NAME`` shows its arguments in their own group and runs it, the pipeline runs it with its defaults.

    Attributes
    ----------
    title : str, the heading of its argument group in ``--help``
    needs_truth : bool, it reads ``SESSION/truth`` (a synthetic session) rather than the images
    """

    title: str
    needs_truth: bool

    def add_arguments(self, group: argparse._ArgumentGroup) -> None:
        """Add the detector's own flags (their defaults are its options' defaults) to ``group``."""

    def from_args(self, args: argparse.Namespace) -> tuple[object, int]:
        """``(options, seed)`` from the parsed flags of :meth:`add_arguments`."""

    def config(self, options: object) -> dict:
        """JSON-ready record of ``options`` (the ``provenance.config`` of ``kp2d.json``)."""

    def detect(self, session_root: str | Path, options: object | None = None, seed: int = 0, *,
               progress: Progress | None = None) -> Keypoints2D:
        """Keypoints of every camera and frame of the session (``options`` None: the defaults)."""


class DuplicatePolicy(StrEnum):
    """What to do when a backend reports the same side twice in one image.

    ``drop``: keep the detection of the higher hand score; ``relabel``: give the lower one the other
    side when that side is free (handedness classifiers confuse sides more often than they invent hands).
    """

    DROP = "drop"
    RELABEL = "relabel"


@dataclass(frozen=True, kw_only=True, eq=False)
class HandDetection:
    """One hand found in one image.

    Attributes
    ----------
    hand : str, ``"right"`` or ``"left"`` (the subject's anatomical side)
    points : (21, 2) float64, pixels (OpenCV convention), project keypoint order; NaN where missing
    confidence : (21,) float64 in [0, 1], 0 where missing
    score : float in [0, 1], the backend's confidence in the whole hand
    """

    hand: str
    points: np.ndarray
    confidence: np.ndarray
    score: float = 1.0

    def __post_init__(self) -> None:
        if self.hand not in HAND_SIDES:
            raise ValueError(f"HandDetection.hand: expected 'right' or 'left', got {self.hand!r}")
        pts = np.array(self.points, dtype=np.float64)
        conf = np.array(self.confidence, dtype=np.float64)
        if pts.shape != (N_KEYPOINTS, 2):
            raise ValueError(f"HandDetection.points: expected shape (21, 2), got {pts.shape}")
        if conf.shape != (N_KEYPOINTS,):
            raise ValueError(f"HandDetection.confidence: expected shape (21,), got {conf.shape}")
        missing = ~np.isfinite(pts).all(axis=1) | ~np.isfinite(conf)
        pts[missing] = np.nan
        conf = np.clip(np.where(missing, 0.0, conf), 0.0, 1.0)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "score", float(self.score))


class KeypointBackend(abc.ABC):
    """An image backend: ``detect(image) -> [HandDetection, ...]``; usable as a context manager."""

    name: str = "backend"

    @abc.abstractmethod
    def detect(self, image: np.ndarray) -> list[HandDetection]:
        """Hands in one image.

        Parameters
        ----------
        image : (H, W, 3) uint8, RGB

        Returns
        -------
        list of HandDetection, any number, possibly several of one side
        """

    def config(self) -> dict:
        """What to record in provenance."""
        return {"backend": self.name}

    def close(self) -> None:  # noqa: B027 (optional hook: most backends hold nothing)
        """Release the backend's resources (models, graphs); the default holds none."""

    def __enter__(self) -> KeypointBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_image(image: np.ndarray, where: str = "image") -> np.ndarray:
    """The image as a C-contiguous (H, W, 3) uint8 array; ValueError naming the shape/dtype otherwise."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"{where}: expected an (H, W, 3) uint8 RGB image, got shape {img.shape}, {img.dtype}")
    return np.ascontiguousarray(img)


def select_hands(detections: Sequence[HandDetection], policy: DuplicatePolicy | str = DuplicatePolicy.DROP,
                 where: str = "image") -> dict[str, HandDetection]:
    """At most one detection per side: ``{side: HandDetection}``, duplicates resolved by ``policy``."""
    policy = DuplicatePolicy(policy)
    out: dict[str, HandDetection] = {}
    for det in sorted(detections, key=lambda d: -d.score):
        if det.hand not in out:
            out[det.hand] = det
            continue
        other = "left" if det.hand == "right" else "right"
        if policy is DuplicatePolicy.RELABEL and other not in out:
            logger.info("%s: second %s hand (score %.2f) relabelled %s", where, det.hand, det.score, other)
            out[other] = HandDetection(hand=other, points=det.points, confidence=det.confidence, score=det.score)
        else:
            logger.info("%s: extra %s hand (score %.2f) dropped", where, det.hand, det.score)
    return out


def detect_images(backend: KeypointBackend, session, *, frames: Sequence[int] | None = None,
                  cameras: Sequence[str] | None = None, hands: Sequence[str] = (),
                  policy: DuplicatePolicy | str = DuplicatePolicy.DROP,
                  progress: Progress | None = None) -> Keypoints2D:
    """Run an image backend over a session's frames and cameras.

    Parameters
    ----------
    backend : KeypointBackend
    session : :class:`hmdo_geom.dataset.Session`
    frames : frame numbers, default every frame of the session
    cameras : camera names, default the session's (manifest order)
    hands : sides always present along the H axis, even if never detected (default: those detected)
    policy : DuplicatePolicy, for a side found twice in one image
    progress : callable(done, total) per image, optional

    Returns
    -------
    Keypoints2D with ``backend = backend.name``
    """
    frame_ids = list(range(session.n_frames)) if frames is None else [int(f) for f in frames]
    if not frame_ids:
        raise ValueError(f"{session.root}: no frames to detect in (n_frames = {session.n_frames})")
    cams = list(session.camera_names) if cameras is None else [str(c) for c in cameras]
    unknown = [c for c in cams if c not in session.camera_names]
    if unknown:
        raise ValueError(f"{session.root}: cameras: {unknown} not in the session (it has {session.camera_names})")
    found: dict[tuple[int, int], dict[str, HandDetection]] = {}
    total, done = len(frame_ids) * len(cams), 0
    for fi, k in enumerate(frame_ids):
        for vi, cam in enumerate(cams):
            where = f"{session.root}: {cam} frame {k}"
            if session.recorded(cam, k):  # a view the camera did not record (missing_frames): NaN, conf 0
                image = check_image(session.image(cam, k), where)
                found[fi, vi] = select_hands(backend.detect(image), policy, where)
            done += 1
            if progress is not None:
                progress(done, total)
    sides = order_hands([*hands, *(h for d in found.values() for h in d)])
    pts, conf = empty_keypoints(frame_ids, cams, sides, backend=backend.name)
    for (fi, vi), per_side in found.items():
        for side, det in per_side.items():
            pts[fi, vi, sides.index(side)] = det.points
            conf[fi, vi, sides.index(side)] = det.confidence
    n_found = int(sum(len(d) for d in found.values()))
    logger.info("%s: %d hand detection(s) in %d image(s)", backend.name, n_found, total)
    return Keypoints2D(frames=np.array(frame_ids, dtype=np.int64), cameras=tuple(cams), hands=sides,
                       points=pts, confidence=conf, backend=backend.name)
