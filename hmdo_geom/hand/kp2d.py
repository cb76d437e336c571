"""2D hand keypoints of a session: the in-memory form of ``kp2d.json`` (CONVENTIONS.md).

File schema (``schema_version`` 1)::

    {"schema_version": 1, "backend": str,
     "cameras": [str, ...],            optional: the camera order (written by :func:`write_kp2d`)
     "hands": ["right", "left"],       optional: the hand sides present
     "frames": [{"frame": int,
                 "views": {"<camera name>": [{"hand": "right" | "left",
                                              "points": [[u, v] x 21],
                                              "confidence": [21 floats in [0, 1]]}, ...]}}, ...],
     "provenance": {...}}              optional

Pixels follow the OpenCV convention (pixel (0, 0) is the centre of the top-left pixel); the 21 points
follow the MediaPipe/OpenPose order of :data:`hmdo_geom.conventions.HAND_KEYPOINTS`.

A missing keypoint is written ``[null, null]`` with confidence 0; a hand that was not found in a view
is simply absent from that view's list; a camera with no detections in a frame has an empty list.
``NaN``/``inf`` coordinates found in a file are read as missing (confidence 0) with a warning. A hand
side found twice in one view keeps the detection of the higher mean confidence (with a warning).

In memory (:class:`Keypoints2D`), missing keypoints are NaN with confidence 0. The converse does not
hold: a detector may report a finite point with confidence 0 (e.g. outside the image).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hmdo_geom.fileio import read_json, write_json

logger = logging.getLogger(__name__)

KP2D_SCHEMA_VERSION = 1
N_KEYPOINTS = 21
#: hand sides in the order they are stacked along the H axis
HAND_SIDES: tuple[str, ...] = ("right", "left")


@dataclass(frozen=True, kw_only=True, eq=False)
class Keypoints2D:
    """2D hand keypoints of F frames in V views for H hands.

    Attributes
    ----------
    frames : (F,) int64, frame numbers, strictly ascending
    cameras : tuple of V str, camera names (the rig's order when one was given)
    hands : tuple of H str, hand sides present, ordered as :data:`HAND_SIDES` (``("right",)``,
        ``("right", "left")``, ``("left",)``)
    points : (F, V, H, 21, 2) float64, pixels (OpenCV convention), NaN where missing
    confidence : (F, V, H, 21) float64 in [0, 1], 0 where missing
    backend : str, what produced them (``mediapipe``, ``file``, ``simulated``, ...)
    model : str or None, the detector model when the file names one (``kp2d.json``'s optional ``model``,
        e.g. ``"simulated (honest)"``); it selects the keypoint definition of the fit
        (:func:`hmdo_geom.hand.keypoint_definition.definition_for_detector`)
    """

    frames: np.ndarray
    cameras: tuple[str, ...]
    hands: tuple[str, ...]
    points: np.ndarray
    confidence: np.ndarray
    backend: str
    model: str | None = None

    def __post_init__(self) -> None:
        frames = np.asarray(self.frames, dtype=np.int64).reshape(-1)
        cams = tuple(str(c) for c in self.cameras)
        hands = tuple(str(h) for h in self.hands)
        F, V, H = len(frames), len(cams), len(hands)
        pts = np.array(self.points, dtype=np.float64)
        conf = np.array(self.confidence, dtype=np.float64)
        if pts.shape != (F, V, H, N_KEYPOINTS, 2):
            raise ValueError(f"Keypoints2D.points: expected shape {(F, V, H, N_KEYPOINTS, 2)}, got {pts.shape}")
        if conf.shape != (F, V, H, N_KEYPOINTS):
            raise ValueError(f"Keypoints2D.confidence: expected shape {(F, V, H, N_KEYPOINTS)}, got {conf.shape}")
        if F > 1 and not np.all(np.diff(frames) > 0):
            raise ValueError(f"Keypoints2D.frames: expected strictly ascending frame numbers, got {frames.tolist()}")
        if len(set(cams)) != V:
            raise ValueError(f"Keypoints2D.cameras: expected unique names, got {list(cams)}")
        bad = [h for h in hands if h not in HAND_SIDES]
        if bad or len(set(hands)) != H:
            raise ValueError(f"Keypoints2D.hands: expected unique sides among {HAND_SIDES}, got {list(hands)}")
        if not np.all(np.isfinite(conf)) or conf.min(initial=0.0) < 0.0 or conf.max(initial=0.0) > 1.0:
            raise ValueError("Keypoints2D.confidence: expected finite values in [0, 1]")
        missing = ~np.isfinite(pts).all(axis=-1)
        pts[missing] = np.nan
        conf[missing] = 0.0
        pts.flags.writeable = False
        conf.flags.writeable = False
        frames.flags.writeable = False
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "hands", hands)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "backend", str(self.backend))

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    @property
    def n_views(self) -> int:
        return len(self.cameras)

    @property
    def valid(self) -> np.ndarray:
        """(F, V, H, 21) bool: keypoints with a finite position and a positive confidence."""
        return np.isfinite(self.points).all(axis=-1) & (self.confidence > 0)

    def hand_index(self, hand: str) -> int:
        """Index along the H axis of ``hand`` (``"right"``/``"left"``); ValueError when absent."""
        if hand not in self.hands:
            raise ValueError(f"kp2d ({self.backend}): no {hand!r} hand; hands present are {list(self.hands)}")
        return self.hands.index(hand)

    def frame_index(self, frame: int) -> int:
        """Index along the F axis of frame number ``frame``; ValueError when absent."""
        i = int(np.searchsorted(self.frames, frame))
        if i >= len(self.frames) or self.frames[i] != frame:
            raise ValueError(f"kp2d ({self.backend}): no frame {frame}; frames are "
                             f"{_span(self.frames)}")
        return i

    def for_cameras(self, names: Sequence[str]) -> Keypoints2D:
        """The same keypoints with the views selected and ordered as ``names`` (e.g. the rig's order).

        Raises
        ------
        ValueError naming the cameras of ``names`` absent from these keypoints.
        """
        names = [str(n) for n in names]
        missing = [n for n in names if n not in self.cameras]
        if missing:
            raise ValueError(f"kp2d ({self.backend}): rig/keypoint camera mismatch: no keypoints for camera(s) "
                             f"{missing}; keypoint cameras are {list(self.cameras)}")
        idx = [self.cameras.index(n) for n in names]
        return Keypoints2D(frames=self.frames, cameras=tuple(names), hands=self.hands,
                           points=self.points[:, idx], confidence=self.confidence[:, idx], backend=self.backend,
                           model=self.model)

    def for_frames(self, frames: Sequence[int]) -> Keypoints2D:
        """The keypoints of the given frame numbers (ascending); ValueError for a frame that is absent."""
        idx = [self.frame_index(int(f)) for f in sorted(set(int(f) for f in frames))]
        return Keypoints2D(frames=self.frames[idx], cameras=self.cameras, hands=self.hands,
                           points=self.points[idx], confidence=self.confidence[idx], backend=self.backend,
                           model=self.model)

    def to_frames(self) -> list[dict]:
        """The JSON ``frames`` list: missing keypoints as ``[null, null]``, wholly missing hands left out."""
        out = []
        for fi, frame in enumerate(self.frames):
            views: dict[str, list[dict]] = {}
            for vi, cam in enumerate(self.cameras):
                dets = []
                for hi, hand in enumerate(self.hands):
                    p = self.points[fi, vi, hi]
                    ok = np.isfinite(p).all(axis=1)
                    if not ok.any():
                        continue
                    pairs = [[float(u), float(v)] if k else [None, None] for (u, v), k in zip(p, ok, strict=True)]
                    dets.append({"hand": hand, "points": pairs,
                                 "confidence": [float(c) for c in self.confidence[fi, vi, hi]]})
                views[cam] = dets
            out.append({"frame": int(frame), "views": views})
        return out


def _span(frames: np.ndarray) -> str:
    if len(frames) == 0:
        return "none"
    return f"{len(frames)} in [{int(frames[0])}, {int(frames[-1])}]"


def empty_keypoints(frames: Sequence[int], cameras: Sequence[str], hands: Sequence[str], *,
                    backend: str) -> tuple[np.ndarray, np.ndarray]:
    """(points NaN (F, V, H, 21, 2), confidence 0 (F, V, H, 21)) arrays to fill for a :class:`Keypoints2D`."""
    shape = (len(frames), len(cameras), len(hands), N_KEYPOINTS)
    return np.full((*shape, 2), np.nan), np.zeros(shape)


def order_hands(sides) -> tuple[str, ...]:
    """The given hand sides in :data:`HAND_SIDES` order, without repeats."""
    s = set(sides)
    return tuple(h for h in HAND_SIDES if h in s)


def _number(x, where: str) -> float:
    if x is None:
        return math.nan
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"{where}: expected a number, got {x!r}")
    return float(x)


def _parse_detection(det, where: str) -> tuple[str, np.ndarray, np.ndarray, int]:
    """(hand, points (21, 2) NaN where missing, confidence (21,), number of non-finite values found)."""
    if not isinstance(det, dict):
        raise ValueError(f"{where}: expected an object with hand, points, confidence, got {type(det).__name__}")
    for key in ("hand", "points", "confidence"):
        if key not in det:
            raise ValueError(f"{where}.{key}: missing field")
    hand = det["hand"]
    if hand not in HAND_SIDES:
        raise ValueError(f"{where}.hand: expected 'right' or 'left', got {hand!r}")
    raw = det["points"]
    if not isinstance(raw, list) or len(raw) != N_KEYPOINTS:
        got = len(raw) if isinstance(raw, list) else type(raw).__name__
        raise ValueError(f"{where}.points: expected {N_KEYPOINTS} [u, v] pairs, got {got}")
    pts = np.empty((N_KEYPOINTS, 2))
    for k, p in enumerate(raw):
        if not isinstance(p, list) or len(p) != 2:
            raise ValueError(f"{where}.points[{k}]: expected an [u, v] pair, got {p!r}")
        pts[k] = (_number(p[0], f"{where}.points[{k}][0]"), _number(p[1], f"{where}.points[{k}][1]"))
    rc = det["confidence"]
    if not isinstance(rc, list) or len(rc) != N_KEYPOINTS:
        got = len(rc) if isinstance(rc, list) else type(rc).__name__
        raise ValueError(f"{where}.confidence: expected {N_KEYPOINTS} numbers, got {got}")
    conf = np.array([_number(c, f"{where}.confidence[{k}]") for k, c in enumerate(rc)])
    n_bad = 0
    nulls = np.array([p[0] is None or p[1] is None for p in raw])
    nonfinite = ~np.isfinite(pts).all(axis=1) & ~nulls
    n_bad += int(nonfinite.sum())
    bad_conf = ~np.isfinite(conf)
    n_bad += int(bad_conf.sum())
    conf[bad_conf] = 0.0
    if conf.min() < 0.0 or conf.max() > 1.0:
        k = int(np.argmax((conf < 0) | (conf > 1)))
        raise ValueError(f"{where}.confidence[{k}]: expected a value in [0, 1], got {conf[k]}")
    missing = ~np.isfinite(pts).all(axis=1)
    pts[missing] = np.nan
    conf[missing] = 0.0
    return hand, pts, conf, n_bad


def keypoints_from_frames(frames: list[dict], *, backend: str, camera_names: Sequence[str] | None = None,
                          hands: Sequence[str] = (), source: str = "kp2d.json") -> Keypoints2D:
    """Build :class:`Keypoints2D` from the JSON ``frames`` list of ``kp2d.json``.

    Parameters
    ----------
    frames : list of ``{"frame": int, "views": {camera: [{"hand", "points", "confidence"}, ...]}}``
    backend : str
    camera_names : the rig's cameras, optional. Given, the views follow this order, and a camera of the
        keypoints absent from it, or one of it absent from every frame of the keypoints, raises ValueError
        (the rig/keypoint camera mismatch). Without it, the cameras appear in the order first met.
    hands : hand sides to include even when never detected (e.g. the file's ``hands`` field)
    source : str, the file name used in messages

    Raises
    ------
    ValueError with one line naming ``source``, the field, what was received and what was expected.
    """
    if not isinstance(frames, list):
        raise ValueError(f"{source}: frames: expected a list of frame objects, got {type(frames).__name__}")
    if not frames:
        raise ValueError(f"{source}: frames: expected at least one frame, got an empty list")
    parsed: dict[int, dict[str, list]] = {}
    seen_cams: dict[str, None] = {}
    sides: set[str] = set(hands)
    n_bad = 0
    for i, fr in enumerate(frames):
        where = f"{source}: frames[{i}]"
        if not isinstance(fr, dict):
            raise ValueError(f"{where}: expected an object with frame and views, got {type(fr).__name__}")
        if "frame" not in fr:
            raise ValueError(f"{where}.frame: missing field")
        k = fr["frame"]
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"{where}.frame: expected a non-negative integer, got {k!r}")
        if k in parsed:
            raise ValueError(f"{where}.frame: frame {k} appears twice")
        views = fr.get("views")
        if not isinstance(views, dict):
            raise ValueError(f"{where}.views: expected an object {{camera: [detections]}}, got "
                             f"{type(views).__name__ if 'views' in fr else 'nothing'}")
        parsed[k] = {}
        for cam, dets in views.items():
            seen_cams.setdefault(cam, None)
            if not isinstance(dets, list):
                raise ValueError(f"{where}.views.{cam}: expected a list of hand detections, got {type(dets).__name__}")
            per_side: dict[str, tuple[np.ndarray, np.ndarray]] = {}
            for j, det in enumerate(dets):
                hand, pts, conf, nb = _parse_detection(det, f"{where}.views.{cam}[{j}]")
                n_bad += nb
                if nb:
                    logger.warning("%s.views.%s[%d]: %d non-finite value(s) read as missing keypoints",
                                   where, cam, j, nb)
                if hand in per_side:
                    logger.warning("%s.views.%s: two %s hands; keeping the one of higher mean confidence",
                                   where, cam, hand)
                    if per_side[hand][1].mean() >= conf.mean():
                        continue
                per_side[hand] = (pts, conf)
                sides.add(hand)
            parsed[k][cam] = per_side
    if camera_names is not None:
        names = [str(c) for c in camera_names]
        extra = [c for c in seen_cams if c not in names]
        absent = [c for c in names if c not in seen_cams]
        if extra or absent:
            parts = []
            if extra:
                parts.append(f"camera(s) {extra} in the keypoints are not in the rig")
            if absent:
                parts.append(f"rig camera(s) {absent} have no keypoints")
            raise ValueError(f"{source}: views: rig/keypoint camera mismatch: {'; '.join(parts)} "
                             f"(rig cameras {names})")
    else:
        names = list(seen_cams)
    frame_ids = sorted(parsed)
    hand_order = order_hands(sides)
    pts, conf = empty_keypoints(frame_ids, names, hand_order, backend=backend)
    for fi, k in enumerate(frame_ids):
        for vi, cam in enumerate(names):
            for side, (p, c) in parsed[k].get(cam, {}).items():
                hi = hand_order.index(side)
                pts[fi, vi, hi] = p
                conf[fi, vi, hi] = c
    if n_bad:
        logger.warning("%s: %d non-finite keypoint value(s) in all were read as missing", source, n_bad)
    return Keypoints2D(frames=np.array(frame_ids, dtype=np.int64), cameras=tuple(names), hands=hand_order,
                       points=pts, confidence=conf, backend=backend)


def read_kp2d(path: str | os.PathLike, *, camera_names: Sequence[str] | None = None) -> Keypoints2D:
    """Read and validate ``kp2d.json``.

    Parameters
    ----------
    path : the file
    camera_names : the rig's camera names, optional; see :func:`keypoints_from_frames`

    Raises
    ------
    FileNotFoundError when the file is absent; ValueError with one line naming the file and field.
    """
    path = Path(path)
    doc = read_json(path)
    src = str(path)
    if not isinstance(doc, dict):
        raise ValueError(f"{src}: expected a JSON object with schema_version, backend, frames, got "
                         f"{type(doc).__name__}")
    if doc.get("schema_version") != KP2D_SCHEMA_VERSION:
        raise ValueError(f"{src}: schema_version: expected {KP2D_SCHEMA_VERSION}, got {doc.get('schema_version')!r}")
    backend = doc.get("backend")
    if not isinstance(backend, str) or not backend:
        raise ValueError(f"{src}: backend: expected a backend name, got {backend!r}")
    if "frames" not in doc:
        raise ValueError(f"{src}: frames: missing field")
    hands = doc.get("hands", [])
    if not isinstance(hands, list) or any(h not in HAND_SIDES for h in hands):
        raise ValueError(f"{src}: hands: expected a list of 'right'/'left', got {hands!r}")
    kp = keypoints_from_frames(doc["frames"], backend=backend, camera_names=camera_names, hands=hands, source=src)
    order = doc.get("cameras")
    if camera_names is None and order is not None:
        if not isinstance(order, list) or sorted(map(str, order)) != sorted(kp.cameras):
            raise ValueError(f"{src}: cameras: expected the {len(kp.cameras)} cameras of the frames "
                             f"{sorted(kp.cameras)}, got {order!r}")
        kp = kp.for_cameras(order)
    model = doc.get("model")
    if model is not None and not isinstance(model, str):
        raise ValueError(f"{src}: model: expected the detector model's name, got {model!r}")
    return replace(kp, model=model) if model else kp


def write_kp2d(path: str | os.PathLike, kp: Keypoints2D, *, provenance: dict | None = None) -> Path:
    """Write ``kp`` as ``kp2d.json`` atomically (with its camera order, hand sides and provenance)."""
    doc = {"schema_version": KP2D_SCHEMA_VERSION, "backend": kp.backend, "cameras": list(kp.cameras),
           "hands": list(kp.hands), "frames": kp.to_frames()}
    if kp.model:
        doc["model"] = kp.model
    if provenance is not None:
        doc["provenance"] = provenance
    return write_json(Path(path), doc)
