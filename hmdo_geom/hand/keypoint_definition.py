"""Keypoint definitions: where a 2D detector puts its 21 keypoints on a hand, relative to the model's joints.

A detector's "wrist", "MCP", ... are not the hand model's joint centres: MediaPipe's wrist sits about
1 cm from the model's, its MCPs a few mm. The offset is a matter of *definition* (the same in every
view), so it does not average out over views; it biases the fit unless the model predicts the detector's
keypoints. A :class:`KeypointDefinition` holds, per keypoint ``k``, an offset ``o_k`` rigid with the
bone that carries the keypoint (the bone ending at it: a joint's keypoint rides on its parent joint's
frame, a tip on its last joint's, the wrist on the palm), in units of the hand's palm length ``L``
(shaped rest wrist → middle MCP), so that it transfers across hand sizes:

    detector keypoint k  =  X_k(θ)  +  Gr_b(k)(θ) · L · o_k

with ``Gr_b`` the world rotation of the carrier bone's frame (identity at the rest pose: ``o_k`` is
expressed in the right hand's rest frame and mirrored for a left hand). The fit (:mod:`.fit`) compares
these predicted detector keypoints with the detections; the reported joints, keypoints and mesh stay the
model's own.

Definitions are small versioned JSON files (``hmdo_geom/hand/data/keypoint_definition_<name>.json``),
read and written only here (:func:`read_keypoint_definition`, :func:`write_keypoint_definition`); each
records how it was fitted (``provenance``). :func:`definition_for_detector` picks one from a
``kp2d.json``'s backend and model name.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.fileio import read_json, write_json
from hmdo_geom.hand.skeleton import KEYPOINT_JOINT, MIRROR, N_KEYPOINTS, TIP_KEYPOINTS

logger = logging.getLogger(__name__)

KEYPOINT_DEFINITION_SCHEMA_VERSION = 1
KIND = "hmdo keypoint definition"
#: the definitions known by name: "model" (the model's own keypoints, no offsets) and the packaged maps
DEFINITIONS = ("model", "mediapipe")
#: joint index of the middle MCP (the palm length's end)
_MIDDLE_MCP_JOINT = int(KEYPOINT_JOINT[9])
DATA_DIR = Path(__file__).with_name("data")


@dataclass(frozen=True, kw_only=True, eq=False)
class KeypointDefinition:
    """Per-keypoint offsets from the model's keypoints to a detector's, rigid with the carrier bone.

    Attributes
    ----------
    name : str, the detector the offsets describe ("mediapipe", ...)
    offsets : (21, 3) float64, offsets in units of the palm length, right hand rest frame, CONVENTIONS order
    spread : (21, 3) float64 or None, std of the offsets across the fitting draws (same units)
    provenance : dict, how the offsets were fitted (renders, detector, method)
    """

    name: str
    offsets: np.ndarray
    spread: np.ndarray | None = None
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=np.float64)
        if off.shape != (N_KEYPOINTS, 3) or not np.all(np.isfinite(off)):
            raise ValueError(f"KeypointDefinition {self.name!r}: offsets: expected 21 finite (x, y, z) rows, got "
                             f"shape {off.shape}")
        object.__setattr__(self, "offsets", off)
        if self.spread is not None:
            sp = np.asarray(self.spread, dtype=np.float64)
            if sp.shape != (N_KEYPOINTS, 3):
                raise ValueError(f"KeypointDefinition {self.name!r}: spread: expected shape (21, 3), got {sp.shape}")
            object.__setattr__(self, "spread", sp)


def carrier_bones(parents: np.ndarray) -> np.ndarray:
    """(21,) int64: the joint whose world rotation carries each keypoint's offset.

    A joint's keypoint rides on its parent's frame (the bone that ends at it), a tip on its last joint's,
    the wrist (the root) on its own (the palm).
    """
    out = np.empty(N_KEYPOINTS, dtype=np.int64)
    for k in range(N_KEYPOINTS):
        j = int(KEYPOINT_JOINT[k])
        out[k] = j if (k in TIP_KEYPOINTS or parents[j] < 0) else int(parents[j])
    return out


def palm_length(joints_rest: np.ndarray) -> float:
    """Metres: wrist → middle MCP distance of a (shaped) rest skeleton ``(16, 3)``."""
    return float(np.linalg.norm(joints_rest[_MIDDLE_MCP_JOINT] - joints_rest[0]))


def rest_offsets(definition: KeypointDefinition | None, side: str, joints_rest: np.ndarray) -> np.ndarray | None:
    """(21, 3) float64, metres, the offsets of ``definition`` for a hand of ``side`` and shaped rest joints.

    None for no definition (the model's own keypoints).
    """
    if definition is None:
        return None
    off = definition.offsets * palm_length(joints_rest)
    return off @ MIRROR if side == "left" else off


def detector_keypoints(keypoints: np.ndarray, rotations: np.ndarray, offsets: np.ndarray | None,
                       parents: np.ndarray) -> np.ndarray:
    """The detector's keypoints ``(21, 3)`` of a posed hand.

    Parameters
    ----------
    keypoints : (21, 3) float64, metres, the model's posed keypoints
    rotations : (16, 3, 3) float64, world rotations of the joint frames (:attr:`FKResult.rotations`)
    offsets : (21, 3) float64, metres, from :func:`rest_offsets` (None: ``keypoints`` unchanged)
    parents : (16,) int64, the skeleton's parents
    """
    if offsets is None:
        return np.asarray(keypoints, dtype=np.float64)
    return keypoints + np.einsum("kab,kb->ka", rotations[carrier_bones(parents)], offsets)


def offsets_from_pose(keypoints_detected: np.ndarray, keypoints_model: np.ndarray, rotations: np.ndarray,
                      parents: np.ndarray, length: float, side: str) -> np.ndarray:
    """Offsets (palm lengths, right rest frame) that map the model's keypoints onto observed detector ones.

    The inverse of :func:`detector_keypoints`: ``o_k = Gr_b(k)ᵀ (D_k − X_k) / L`` (mirrored for a left hand).

    Parameters
    ----------
    keypoints_detected : (..., 21, 3) float64, metres, e.g. triangulated detections (NaN allowed)
    keypoints_model : (..., 21, 3) float64, metres, the true pose's model keypoints
    rotations : (..., 16, 3, 3) float64, the true pose's joint frame rotations
    parents : (16,) int64
    length : float, metres, the palm length
    side : "right" or "left"
    """
    R = rotations[..., carrier_bones(parents), :, :]
    o = np.einsum("...kba,...kb->...ka", R, keypoints_detected - keypoints_model) / length
    return o @ MIRROR if side == "left" else o


# ----------------------------------------------------------------------------------------- files
def definition_path(name: str) -> Path:
    """The packaged file of definition ``name``."""
    return DATA_DIR / f"keypoint_definition_{name}.json"


def write_keypoint_definition(path: str | Path, definition: KeypointDefinition) -> Path:
    """Write ``definition`` as versioned JSON (atomically)."""
    doc = {"schema_version": KEYPOINT_DEFINITION_SCHEMA_VERSION, "kind": KIND, "name": definition.name,
           "frame": "right hand rest frame, rotating with each keypoint's carrier bone",
           "unit": "palm length (shaped rest wrist to middle MCP)",
           "offsets": np.round(definition.offsets, 6),
           "spread": None if definition.spread is None else np.round(definition.spread, 6),
           "provenance": definition.provenance}
    return write_json(path, doc)


def read_keypoint_definition(path: str | Path) -> KeypointDefinition:
    """Read a definition written by :func:`write_keypoint_definition`.

    Raises
    ------
    ValueError with one line naming the file and the field when the file is not a valid definition.
    """
    path = Path(path)
    doc = read_json(path)
    if not isinstance(doc, dict) or doc.get("kind") != KIND:
        raise ValueError(f"{path}: kind: expected {KIND!r} (a keypoint definition), got "
                         f"{doc.get('kind') if isinstance(doc, dict) else type(doc).__name__!r}")
    if doc.get("schema_version") != KEYPOINT_DEFINITION_SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version: expected {KEYPOINT_DEFINITION_SCHEMA_VERSION}, got "
                         f"{doc.get('schema_version')!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{path}: name: expected the detector's name, got {name!r}")
    arrays = {}
    for key in ("offsets", "spread"):
        value = doc.get(key)
        if value is None and key == "spread":
            arrays[key] = None
            continue
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != (N_KEYPOINTS, 3) or not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: {key}: expected 21 rows of 3 finite numbers, got shape {a.shape}")
        arrays[key] = a
    prov = doc.get("provenance", {})
    if not isinstance(prov, dict):
        raise ValueError(f"{path}: provenance: expected an object, got {type(prov).__name__}")
    return KeypointDefinition(name=name, offsets=arrays["offsets"], spread=arrays["spread"], provenance=prov)


@functools.lru_cache(maxsize=8)
def load_definition(name: str) -> KeypointDefinition | None:
    """The packaged definition ``name`` (cached), None for ``"model"``.

    Raises
    ------
    ValueError for an unknown name.
    """
    if name == "model":
        return None
    if name not in DEFINITIONS:
        raise ValueError(f"keypoint_definition: expected one of {', '.join(DEFINITIONS)}, got {name!r}")
    return read_keypoint_definition(definition_path(name))


def definition_for_detector(backend: str, model: str | None = None) -> str:
    """The keypoint definition of detections from ``backend`` (``kp2d.json``'s backend and model fields).

    ``mediapipe`` detections, and the honest simulated detector (which imitates MediaPipe's errors, its
    bias included): ``"mediapipe"``. Everything else (the oracle simulator, whose keypoints are the
    model's own plus noise; files of unknown origin): ``"model"``.
    """
    b = (backend or "").lower()
    m = (model or "").lower()
    if b == "mediapipe" or "mediapipe" in m:
        return "mediapipe"
    if b == "simulated" and "honest" in m:
        return "mediapipe"
    return "model"


__all__ = ["DEFINITIONS", "KEYPOINT_DEFINITION_SCHEMA_VERSION", "KeypointDefinition", "carrier_bones",
           "definition_for_detector", "definition_path", "detector_keypoints", "load_definition",
           "offsets_from_pose", "palm_length", "read_keypoint_definition", "rest_offsets",
           "write_keypoint_definition"]
