"""The ``file`` backend: 2D hand keypoints made elsewhere (OpenPose, MMPose or the project's kp2d.json).

Layouts read (``SOURCE`` is ``--source``; a camera is a session camera name):

- ``openpose``: ``SOURCE/<camera>/*.json``, one OpenPose file per frame, each ``{"people": [{
  "hand_right_keypoints_2d": [x, y, c] * 21, "hand_left_keypoints_2d": [...]}]}``. The frame number
  is the last run of digits in the file name (``clip_000000000012_keypoints.json`` → 12) when every
  file has a distinct one, else the file's position in name order. An all-zero triplet is a missing
  point. Of several people, each side keeps the hand of the highest mean confidence.
- ``mmpose``: ``SOURCE/<camera>.json``, the ``--save-predictions`` file of MMPose's video demo
  (``{"meta_info": {...}, "instance_info": [{"frame_id", "instances": [...]}]}``, ``frame_id``
  counting from ``first_frame_id``, 1 in MMPose's demo), or ``SOURCE/<camera>/*.json``, one image
  result per frame (``{"meta_info", "instance_info": [instances]}``, a bare list of instances, or the
  inferencer's ``{"predictions": [[instances]]}``), frame numbers as for OpenPose. An instance has
  ``keypoints`` ``[[x, y]] * K`` and ``keypoint_scores`` ``[K]``: K = 21 is a hand model's output
  (side from the instance's ``hand_type``/``handedness`` if any, else ``FileImportOptions.hand``),
  K = 133 COCO-WholeBody (left hand 91–111, right hand 112–132, both taken).
- ``kp2d``: ``SOURCE`` is a ``kp2d.json``.

Keypoint orders: OpenPose, MediaPipe, FreiHAND, CMU Panoptic, OneHand10K and COCO-WholeBody hands
use the project's order (CONVENTIONS.md); RHD and InterHand2.6M list each finger tip first (and
InterHand puts the wrist last). A 21-point MMPose file is mapped by the keypoint names of its
``meta_info.keypoint_id2name`` when present (so an RHD model's output is reordered by name), else by
``FileImportOptions.order``. Coordinates are taken as the tools write them (pixel indices).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from hmdo_geom.conventions import HAND_KEYPOINTS
from hmdo_geom.fileio import read_json
from hmdo_geom.hand.kp2d import HAND_SIDES, N_KEYPOINTS, Keypoints2D, keypoints_from_frames, read_kp2d

logger = logging.getLogger(__name__)


class FileFormat(StrEnum):
    OPENPOSE = "openpose"
    MMPOSE = "mmpose"
    KP2D = "kp2d"


class KeypointOrder(StrEnum):
    """21-point hand keypoint orders met in files. ``project`` = MediaPipe = OpenPose = FreiHAND = Panoptic."""

    PROJECT = "project"
    RHD = "rhd"
    INTERHAND = "interhand"


def _tip_first(wrist: int, first_finger: int) -> np.ndarray:
    idx = np.empty(N_KEYPOINTS, dtype=np.int64)
    idx[0] = wrist
    for f in range(5):
        for j in range(4):  # project j: 0 = base (CMC/MCP) ... 3 = tip
            idx[1 + 4 * f + j] = first_finger + 4 * f + (3 - j)
    return idx


#: ``points_project = points_file[ORDER_INDEX[order]]``
ORDER_INDEX: dict[KeypointOrder, np.ndarray] = {
    KeypointOrder.PROJECT: np.arange(N_KEYPOINTS),
    KeypointOrder.RHD: _tip_first(0, 1),  # wrist, thumb tip..base, index tip..base, ...
    KeypointOrder.INTERHAND: _tip_first(20, 0),  # thumb tip..base, ..., little tip..base, wrist
}

#: the order of each dataset's 21 hand keypoints (as MMPose distributes them)
DATASET_ORDERS: dict[str, KeypointOrder] = {
    "freihand": KeypointOrder.PROJECT, "panoptic": KeypointOrder.PROJECT, "onehand10k": KeypointOrder.PROJECT,
    "coco_wholebody_hand": KeypointOrder.PROJECT, "openpose": KeypointOrder.PROJECT,
    "mediapipe": KeypointOrder.PROJECT, "rhd": KeypointOrder.RHD, "interhand": KeypointOrder.INTERHAND,
}

_FINGERS = ("thumb", "forefinger", "middle_finger", "ring_finger", "pinky_finger")
#: MMPose's hand keypoint names (``thumb1`` = CMC ... ``thumb4`` = tip) and the project's, to project indices
NAME_TO_INDEX: dict[str, int] = {"wrist": 0, **{f"{f}{j + 1}": 1 + 4 * i + j for i, f in enumerate(_FINGERS)
                                                  for j in range(4)},
                                 **{n: i for i, n in enumerate(HAND_KEYPOINTS)}}

#: COCO-WholeBody (133 points): the 21 left-hand then 21 right-hand points, project order
WHOLEBODY_HANDS = {"left": np.arange(91, 112), "right": np.arange(112, 133)}


def to_project_order(values: np.ndarray, order: KeypointOrder | str) -> np.ndarray:
    """``values`` (..., 21, k) from a file's keypoint order to the project's (a new array)."""
    v = np.asarray(values)
    if v.ndim < 2 or v.shape[-2] != N_KEYPOINTS:
        raise ValueError(f"keypoints: expected (..., 21, k), got shape {v.shape}")
    return v[..., ORDER_INDEX[KeypointOrder(order)], :]


def order_from_names(names: Sequence[str], where: str = "keypoint names") -> np.ndarray:
    """Index array ``idx`` with ``points_project = points_file[idx]`` from the file's 21 keypoint names."""
    names = [str(n) for n in names]
    if len(names) != N_KEYPOINTS:
        raise ValueError(f"{where}: expected 21 hand keypoint names, got {len(names)}")
    unknown = [n for n in names if n not in NAME_TO_INDEX]
    if unknown:
        raise ValueError(f"{where}: unknown hand keypoint names {unknown}; expected MMPose's (wrist, thumb1..4, "
                         "forefinger1..4, ...) or the project's")
    proj = [NAME_TO_INDEX[n] for n in names]
    if sorted(proj) != list(range(N_KEYPOINTS)):
        raise ValueError(f"{where}: names do not cover the 21 keypoints once each: {names}")
    idx = np.empty(N_KEYPOINTS, dtype=np.int64)
    idx[proj] = np.arange(N_KEYPOINTS)
    return idx


@dataclass(frozen=True, kw_only=True)
class FileImportOptions:
    """Options of the ``file`` backend.

    Attributes
    ----------
    source : Path, the folder (openpose, mmpose) or file (kp2d)
    format : FileFormat, or None to guess (a ``.json`` file: kp2d; a folder whose files hold
        ``people``: openpose; otherwise mmpose)
    hand : side of 21-point MMPose instances that carry no side
    order : KeypointOrder of 21-point MMPose instances when the file names no keypoints
    first_frame_id : the ``frame_id`` of session frame 0 in an MMPose video result (1 in MMPose's demo)
    """

    source: Path
    format: FileFormat | None = None
    hand: str = "right"
    order: KeypointOrder = KeypointOrder.PROJECT
    first_frame_id: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "source", Path(self.source))
        if self.format is not None:
            object.__setattr__(self, "format", FileFormat(self.format))
        object.__setattr__(self, "order", KeypointOrder(self.order))
        if self.hand not in HAND_SIDES:
            raise ValueError(f"hand: expected 'right' or 'left', got {self.hand!r}")


def _frame_numbers(files: list[Path]) -> list[int]:
    nums = []
    for f in files:
        digits = re.findall(r"\d+", f.stem.replace("_keypoints", ""))
        nums.append(int(digits[-1]) if digits else None)
    if None in nums or len(set(nums)) != len(nums):
        logger.warning("%s: file names carry no distinct frame numbers; using name order", files[0].parent)
        return list(range(len(files)))
    return nums


def _camera_dirs(source: Path, camera_names: Sequence[str] | None, suffix: str = "") -> dict[str, Path]:
    if not source.is_dir():
        raise FileNotFoundError(f"{source}: no such folder of per-camera keypoint files")
    if suffix:
        found = {p.stem: p for p in sorted(source.iterdir()) if p.is_file() and p.suffix == suffix}
        found.update({p.name: p for p in sorted(source.iterdir()) if p.is_dir() and any(p.glob("*.json"))})
    else:
        found = {p.name: p for p in sorted(source.iterdir()) if p.is_dir() and any(p.glob("*.json"))}
    if not found:
        raise ValueError(f"{source}: expected one folder of .json files per camera{' or <camera>.json' * bool(suffix)}"
                         ", found none")
    if camera_names is not None:
        return {c: found[c] for c in camera_names if c in found} | {c: p for c, p in found.items()
                                                                    if c not in camera_names}
    return {c: found[c] for c in sorted(found, key=natural_key)}


def natural_key(name: str) -> tuple:
    """Sort key putting ``cam_2`` before ``cam_10`` (used only when no rig gives the camera order)."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def _det(hand: str, xyc: np.ndarray) -> dict:
    """A kp2d detection dict from (21, 3) x, y, confidence (project order); all-zero rows are missing."""
    xyc = np.asarray(xyc, dtype=np.float64)
    missing = np.all(xyc == 0, axis=1) | ~np.isfinite(xyc[:, :2]).all(axis=1)
    pts = [[None, None] if m else [float(x), float(y)] for (x, y, _), m in zip(xyc, missing, strict=True)]
    conf = np.clip(np.nan_to_num(xyc[:, 2]), 0.0, 1.0)
    conf[missing] = 0.0
    return {"hand": hand, "points": pts, "confidence": conf.tolist()}


def _best_per_side(dets: list[dict]) -> list[dict]:
    best: dict[str, dict] = {}
    for d in dets:
        if d["hand"] not in best or np.mean(d["confidence"]) > np.mean(best[d["hand"]]["confidence"]):
            best[d["hand"]] = d
    return [best[h] for h in HAND_SIDES if h in best]


# -- OpenPose -------------------------------------------------------------------------------------
def openpose_detections(doc, where: str) -> list[dict]:
    """kp2d detection dicts of one OpenPose frame file (best hand per side)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("people"), list):
        raise ValueError(f"{where}: people: expected an OpenPose object with a people list")
    dets = []
    for i, person in enumerate(doc["people"]):
        for side in HAND_SIDES:
            flat = person.get(f"hand_{side}_keypoints_2d") if isinstance(person, dict) else None
            if not flat:
                continue
            if not isinstance(flat, list) or len(flat) != 3 * N_KEYPOINTS:
                got = len(flat) if isinstance(flat, list) else type(flat).__name__
                raise ValueError(f"{where}: people[{i}].hand_{side}_keypoints_2d: expected 63 numbers "
                                 f"(21 x, y, c triplets), got {got}")
            xyc = np.array([np.nan if v is None else v for v in flat], dtype=np.float64).reshape(N_KEYPOINTS, 3)
            if np.any(xyc[:, 2] > 0):
                dets.append(_det(side, xyc))
    return _best_per_side(dets)


def read_openpose(source: str | Path, *, camera_names: Sequence[str] | None = None) -> Keypoints2D:
    """Keypoints from OpenPose JSON: ``source/<camera>/<frame files>.json`` (see the module notes)."""
    source = Path(source)
    frames: dict[int, dict[str, list]] = {}
    for cam, folder in _camera_dirs(source, camera_names).items():
        files = sorted(folder.glob("*.json"))
        for k, f in zip(_frame_numbers(files), files, strict=True):
            frames.setdefault(k, {})[cam] = openpose_detections(read_json(f), str(f))
    return _assemble(frames, "openpose", camera_names, str(source))


# -- MMPose ---------------------------------------------------------------------------------------
def _meta_order(meta, where: str) -> np.ndarray | None:
    names = meta.get("keypoint_id2name") if isinstance(meta, dict) else None
    if names is None:
        return None
    if isinstance(names, dict):
        names = [names[k] for k in sorted(names, key=int)]
    if len(names) != N_KEYPOINTS:
        return None
    return order_from_names(names, f"{where}: meta_info.keypoint_id2name")


def mmpose_detections(instances, where: str, options: FileImportOptions, order: np.ndarray | None) -> list[dict]:
    """kp2d detection dicts of one image's MMPose instances (best hand per side)."""
    if not isinstance(instances, list):
        raise ValueError(f"{where}: expected a list of MMPose instances, got {type(instances).__name__}")
    idx = ORDER_INDEX[options.order] if order is None else order
    dets = []
    for i, inst in enumerate(instances):
        w = f"{where}: instances[{i}]"
        if not isinstance(inst, dict) or "keypoints" not in inst or "keypoint_scores" not in inst:
            raise ValueError(f"{w}: expected an object with keypoints and keypoint_scores")
        kp = np.array(inst["keypoints"], dtype=np.float64)
        sc = np.array(inst["keypoint_scores"], dtype=np.float64).reshape(-1)
        if kp.ndim != 2 or kp.shape[1] < 2 or len(sc) != len(kp):
            raise ValueError(f"{w}.keypoints: expected [[x, y]] * K with K keypoint_scores, got shape {kp.shape} "
                             f"and {len(sc)} scores")
        xyc = np.column_stack([kp[:, :2], sc])
        if len(kp) == N_KEYPOINTS:
            side = str(inst.get("hand_type", inst.get("handedness", options.hand))).lower()
            if side not in HAND_SIDES:
                raise ValueError(f"{w}.hand_type: expected 'right' or 'left', got {side!r}")
            dets.append(_det(side, xyc[idx]))
        elif len(kp) == 133:
            for side, rows in WHOLEBODY_HANDS.items():
                if np.any(xyc[rows, 2] > 0):
                    dets.append(_det(side, xyc[rows]))
        else:
            raise ValueError(f"{w}.keypoints: expected 21 (hand) or 133 (COCO-WholeBody) keypoints, got {len(kp)}")
    return _best_per_side(dets)


def _mmpose_image_instances(doc, where: str):
    if isinstance(doc, list):
        return doc, None
    if isinstance(doc, dict) and "instance_info" in doc:
        return doc["instance_info"], doc.get("meta_info")
    if isinstance(doc, dict) and "predictions" in doc:
        preds = doc["predictions"]
        return (preds[0] if preds and isinstance(preds[0], list) else preds), None
    raise ValueError(f"{where}: expected an MMPose result (instance_info, predictions or a list of instances)")


def read_mmpose(source: str | Path, *, camera_names: Sequence[str] | None = None,
                options: FileImportOptions | None = None) -> Keypoints2D:
    """Keypoints from MMPose results: ``source/<camera>.json`` (video) or ``source/<camera>/*.json`` (images)."""
    source = Path(source)
    o = options or FileImportOptions(source=source, format=FileFormat.MMPOSE)
    frames: dict[int, dict[str, list]] = {}
    for cam, path in _camera_dirs(source, camera_names, suffix=".json").items():
        if path.is_file():
            doc = read_json(path)
            if not isinstance(doc, dict) or not isinstance(doc.get("instance_info"), list):
                raise ValueError(f"{path}: instance_info: expected MMPose's video result "
                                 "[{frame_id, instances}, ...]")
            order = _meta_order(doc.get("meta_info"), str(path))
            for j, entry in enumerate(doc["instance_info"]):
                if not isinstance(entry, dict) or not isinstance(entry.get("frame_id"), int):
                    raise ValueError(f"{path}: instance_info[{j}].frame_id: expected an integer frame id")
                k = entry["frame_id"] - o.first_frame_id
                if k < 0:
                    raise ValueError(f"{path}: instance_info[{j}].frame_id: expected >= first_frame_id "
                                     f"{o.first_frame_id}, got {entry['frame_id']}")
                frames.setdefault(k, {})[cam] = mmpose_detections(entry.get("instances", []),
                                                                  f"{path}: instance_info[{j}]", o, order)
        else:
            files = sorted(path.glob("*.json"))
            for k, f in zip(_frame_numbers(files), files, strict=True):
                inst, meta = _mmpose_image_instances(read_json(f), str(f))
                frames.setdefault(k, {})[cam] = mmpose_detections(inst, str(f), o, _meta_order(meta, str(f)))
    return _assemble(frames, "mmpose", camera_names, str(source))


def _assemble(frames: dict[int, dict[str, list]], fmt: str, camera_names, source: str) -> Keypoints2D:
    if not frames:
        raise ValueError(f"{source}: no frames found")
    cams = list(dict.fromkeys(c for k in sorted(frames) for c in frames[k]))
    listed = [{"frame": k, "views": {c: frames[k].get(c, []) for c in cams}} for k in sorted(frames)]
    return keypoints_from_frames(listed, backend=f"file:{fmt}", camera_names=camera_names, source=source)


def guess_format(source: Path) -> FileFormat:
    """The format of ``source`` (see :class:`FileImportOptions`)."""
    if source.is_file():
        return FileFormat.KP2D
    if not source.is_dir():
        raise FileNotFoundError(f"{source}: no such keypoint file or folder")
    for f in sorted(source.glob("*/*.json"))[:1]:
        doc = read_json(f)
        return FileFormat.OPENPOSE if isinstance(doc, dict) and "people" in doc else FileFormat.MMPOSE
    return FileFormat.MMPOSE


def import_keypoints(options: FileImportOptions, *, camera_names: Sequence[str] | None = None) -> Keypoints2D:
    """Keypoints made elsewhere, read from ``options.source`` and checked against ``camera_names``."""
    fmt = options.format or guess_format(options.source)
    if fmt is FileFormat.KP2D:
        return read_kp2d(options.source, camera_names=camera_names)
    if fmt is FileFormat.OPENPOSE:
        return read_openpose(options.source, camera_names=camera_names)
    return read_mmpose(options.source, camera_names=camera_names, options=options)


# -- labelled hand images (COCO-style annotation files, e.g. MMPose's test data) ------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class LabelledHand:
    """One labelled hand of a COCO-style annotation file, in the project order.

    Attributes
    ----------
    image : Path
    size_wh : (width, height) pixels
    hand : "right", "left" or None when the file does not say
    points : (21, 2) float64, pixels
    visible : (21,) bool, labelled (visibility flag > 0)
    """

    image: Path
    size_wh: tuple[int, int]
    hand: str | None
    points: np.ndarray
    visible: np.ndarray

    @property
    def box_size(self) -> float:
        """max(w, h) of the tight box of the labelled points, pixels (the PCK reference)."""
        p = self.points[self.visible]
        return float(np.max(p.max(axis=0) - p.min(axis=0))) if len(p) else float("nan")


def read_coco_hand_labels(path: str | Path, *, order: KeypointOrder | str | None = None) -> list[LabelledHand]:
    """Hands of a COCO-style keypoint file, reordered to the project order.

    ``order`` defaults to the dataset named in ``info.description`` (:data:`DATASET_ORDERS`).
    Keypoints may be flat ``[x, y, v] * 21`` or ``[[x, y, v]] * 21``.
    """
    path = Path(path)
    doc = read_json(path)
    if not isinstance(doc, dict) or "images" not in doc or "annotations" not in doc:
        raise ValueError(f"{path}: expected a COCO keypoint file with images and annotations")
    if order is None:
        name = str(doc.get("info", {}).get("description", "")).lower()
        if name not in DATASET_ORDERS:
            raise ValueError(f"{path}: info.description: dataset {name!r} has no known keypoint order; "
                             f"give order= one of {[str(o) for o in KeypointOrder]}")
        order = DATASET_ORDERS[name]
    images = {im["id"]: im for im in doc["images"]}
    out = []
    for i, ann in enumerate(doc["annotations"]):
        kp = np.array(ann.get("keypoints", []), dtype=np.float64).reshape(-1)
        if kp.size != 3 * N_KEYPOINTS:
            raise ValueError(f"{path}: annotations[{i}].keypoints: expected 21 x, y, v triplets, got {kp.size} values")
        xyv = to_project_order(kp.reshape(N_KEYPOINTS, 3), order)
        im = images.get(ann.get("image_id"))
        if im is None:
            raise ValueError(f"{path}: annotations[{i}].image_id: no image with id {ann.get('image_id')!r}")
        side = ann.get("hand_type")
        out.append(LabelledHand(image=path.parent / im["file_name"], size_wh=(int(im["width"]), int(im["height"])),
                                hand=str(side).lower() if side in ("left", "right") else None,
                                points=xyv[:, :2].copy(), visible=xyv[:, 2] > 0))
    return out
