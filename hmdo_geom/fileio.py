"""Atomic file writes, JSON helpers and input hashing shared by every writer.

Every output of the project goes through :func:`atomic_write_bytes` (temp file in the same folder,
``fsync``, ``os.replace``), so a killed run never leaves a half-written file behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    Parameters
    ----------
    path : path-like
        Final destination. Its parent folder is created when missing.
    suffix : str, optional
        Suffix of the temporary file (defaults to the destination's, so writers that choose
        a format by extension keep working).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp",
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically and return the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically; numpy arrays and scalars become lists and numbers."""
    return atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file, raising ``FileNotFoundError``/``ValueError`` that name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start}): expected a JSON file") from None


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an image array (H, W) or (H, W, 3) RGB uint8/uint16 as PNG, atomically.

    Colour images are given in RGB order and converted to OpenCV's BGR here, in one place.
    """
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = img[:, :, ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of shape {img.shape}, {img.dtype}")
    return atomic_write_bytes(path, buf.tobytes())


def read_image(path: str | os.PathLike, *, unchanged: bool = False,
               size_wh: tuple[int, int] | None = None) -> np.ndarray:
    """Read an image file; colour images come back RGB, (H, W, 3) uint8.

    Parameters
    ----------
    path : image file
    unchanged : bool, the file's own channels and depth (``cv2.IMREAD_UNCHANGED``) instead of 8-bit colour
    size_wh : (w, h) pixels or None: the decoded image area-averaged (``cv2.INTER_AREA``) to this size before
        the RGB reorder (the same pixels as resizing the RGB image, without a full-size copy); None or the
        file's own size: as decoded
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: not an image OpenCV can read")
    if size_wh is not None and tuple(int(x) for x in size_wh) != (img.shape[1], img.shape[0]):
        img = cv2.resize(img, tuple(int(x) for x in size_wh), interpolation=cv2.INTER_AREA)
    if img.ndim == 3 and img.shape[2] == 3:
        img = img[:, :, ::-1]
    return np.ascontiguousarray(img)


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of an image file, pixels: a PNG's from its header (no decoding: a 2048×1536 frame
    decodes in ~0.06 s), any other image by reading it."""
    import struct

    with open(path, "rb") as f:
        head = f.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return int(w), int(h)
    img = read_image(path)
    return img.shape[1], img.shape[0]


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """SHA-256 hex digest of a file's bytes (for provenance records)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
