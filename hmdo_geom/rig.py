"""A rig: an ordered list of named cameras, with ``rig.json`` load/save and validation.

``rig.json``::

    {"schema_version": 1, "name": "...", "cameras": [
        {"name": "cam_00", "size_wh": [2048, 1536], "K": [[...], [...], [...]],
         "dist": [k1, k2, p1, p2, k3], "R": [[...], [...], [...]], "t": [tx, ty, tz]}, ...]}

Cameras keep their file order (never sorted by name: ``cam_10`` sorts before ``cam_2``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.camera import DIST_LENGTHS, Camera, project_points, stack_cameras
from hmdo_geom.fileio import read_json, write_json
from hmdo_geom.transforms import rotation_error

RIG_SCHEMA_VERSION = 1
_REQUIRED = ("name", "size_wh", "K", "R", "t")


@dataclass(frozen=True, kw_only=True, eq=False)
class Rig:
    """Cameras in a fixed order.

    Attributes
    ----------
    cameras : tuple of Camera, unique names
    name : str
    metadata : dict, provenance (generator, seed, calibration report)
    """

    cameras: tuple[Camera, ...]
    name: str = "rig"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"rig {self.name!r}: duplicate camera names {dup}")
        object.__setattr__(self, "cameras", cams)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            for c in self.cameras:
                if c.name == key:
                    return c
            raise KeyError(f"rig {self.name!r} has no camera {key!r}; it has {self.names}")
        return self.cameras[key]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def centers(self) -> np.ndarray:
        """(C, 3) float64 camera centres, metres."""
        return np.stack([c.center for c in self.cameras])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) world points into every camera: uv (C, N, 2) pixels, depth (C, N) metres."""
        return project_points(points, *stack_cameras(self.cameras))

    def visible(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(C, N) bool: in front of and inside the image of each camera (occlusion ignored)."""
        uv, z = self.project(points)
        return np.stack([c.in_image(uv[i], margin) for i, c in enumerate(self.cameras)]) & (z > 0)

    def scaled(self, factor: float) -> Rig:
        """Every camera resized by ``factor``."""
        return Rig(cameras=tuple(c.scaled(factor) for c in self.cameras), name=self.name,
                   metadata=dict(self.metadata))

    def subset(self, names: Sequence[str]) -> Rig:
        return Rig(cameras=tuple(self[n] for n in names), name=self.name, metadata=dict(self.metadata))


def camera_to_dict(cam: Camera) -> dict:
    d = {"name": cam.name, "size_wh": list(cam.size_wh), "K": cam.K.tolist(), "dist": cam.dist.tolist(),
         "R": cam.R.tolist(), "t": cam.t.tolist()}
    if cam.serial:
        d["serial"] = cam.serial
    return d


def rig_to_dict(rig: Rig) -> dict:
    out = {"schema_version": RIG_SCHEMA_VERSION, "name": rig.name,
           "cameras": [camera_to_dict(c) for c in rig.cameras]}
    if rig.metadata:
        out["metadata"] = rig.metadata
    return out


def _array(value, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected numbers of shape {shape}, got {type(value).__name__} "
                         f"{str(value)[:60]}") from None
    if arr.shape != shape:
        raise ValueError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: contains NaN or inf")
    return arr


def camera_from_dict(d: dict, where: str) -> Camera:
    """Build a Camera from a rig.json entry; errors name ``where`` (``"rig.json: cameras[3]"``) and the field."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")
    for key in _REQUIRED:
        if key not in d:
            raise ValueError(f"{where}.{key}: missing field (required: {', '.join(_REQUIRED)})")
    if not isinstance(d["name"], str) or not d["name"]:
        raise ValueError(f"{where}.name: expected a non-empty string, got {d['name']!r}")
    size = _array(d["size_wh"], (2,), f"{where}.size_wh")
    if np.any(size <= 0) or np.any(size != np.round(size)):
        raise ValueError(f"{where}.size_wh: expected positive integers (width, height), got {size.tolist()}")
    K = _array(d["K"], (3, 3), f"{where}.K")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{where}.K: focal lengths must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
    if np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
        raise ValueError(f"{where}.K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    try:
        dist = np.asarray(d.get("dist", []), dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{where}.dist: expected numbers (OpenCV order k1 k2 p1 p2 k3 ...), got "
                         f"{str(d.get('dist'))[:60]}") from None
    if not np.all(np.isfinite(dist)):
        raise ValueError(f"{where}.dist: contains NaN or inf")
    if dist.size not in DIST_LENGTHS:
        raise ValueError(f"{where}.dist: expected {'/'.join(map(str, DIST_LENGTHS))} coefficients "
                         f"(OpenCV order k1 k2 p1 p2 k3 ...), got {dist.size}")
    R = _array(d["R"], (3, 3), f"{where}.R")
    ortho, det = rotation_error(R)
    if ortho > 1e-6 or abs(det - 1) > 1e-6:
        raise ValueError(f"{where}.R: not a rotation matrix (max |RᵀR − I| = {ortho:.2e}, det = {det:.6f})")
    t = _array(d["t"], (3,), f"{where}.t")
    return Camera(name=d["name"], size_wh=(int(size[0]), int(size[1])), K=K, dist=dist, R=R, t=t,
                  serial=str(d.get("serial", "")))


def rig_from_dict(d: dict, source: str = "rig.json") -> Rig:
    """Validate and build a Rig; every error names ``source`` and the field."""
    if not isinstance(d, dict):
        raise ValueError(f"{source}: expected a JSON object at top level, got {type(d).__name__}")
    version = d.get("schema_version")
    if version != RIG_SCHEMA_VERSION:
        raise ValueError(f"{source}: schema_version: expected {RIG_SCHEMA_VERSION}, got {version!r}")
    cams = d.get("cameras")
    if not isinstance(cams, list) or not cams:
        raise ValueError(f"{source}: cameras: expected a non-empty list of cameras, got {cams!r:.60}")
    cameras = [camera_from_dict(c, f"{source}: cameras[{i}]") for i, c in enumerate(cams)]
    names = [c.name for c in cameras]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise ValueError(f"{source}: cameras[{i}].name: duplicate camera name {n!r}")
    meta = d.get("metadata", {})
    if not isinstance(meta, dict):
        raise ValueError(f"{source}: metadata: expected an object, got {type(meta).__name__}")
    return Rig(cameras=tuple(cameras), name=str(d.get("name", "rig")), metadata=dict(meta))


def load_rig(path: str | os.PathLike) -> Rig:
    """Read and validate a ``rig.json``."""
    return rig_from_dict(read_json(path), source=str(path))


def save_rig(path: str | os.PathLike, rig: Rig) -> Path:
    """Write ``rig.json`` atomically."""
    return write_json(path, rig_to_dict(rig))
