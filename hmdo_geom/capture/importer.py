"""Sessions from recordings made by other tools (``hmdo capture import``).

A source folder holds one video per camera (``cam_0.mp4``, caliscope's ``port_1.mp4``, a GoPro's
``GX010001.MP4``; .mp4/.avi/.mkv), one folder of images per camera (``cam0/000123.png``, any sortable
names), or one flat folder of ``<camera><number>`` images (OpenCV's ``left01.jpg`` / ``right01.jpg``),
optionally with a timestamps CSV beside them. :func:`import_session` writes a session (CONVENTIONS.md)
whose frames share one frame grid:

* **timestamps** (caliscope's ``frame_time_history.csv``: ``sync_index,port,frame_index,frame_time``, or our
  own ``frame,camera,timestamp_s``): every frame goes to the grid frame nearest its timestamp, the grid
  being the reference camera's phase stepped by ``1 / fps``; a frame a camera lacks (it started late,
  dropped one) is **marked missing** (listed in the manifest's ``missing_frames``, its file absent, every
  other frame keeps its number), never shifted;
* **frame offsets** (``frame_offsets``): source frame ``j`` of a camera is grid frame ``j + K``;
* otherwise frames are aligned by index (the number in an image's name, or a video's frame position).

Frames are written as PNG under ``cams/<camera>/<frame:06d>.png`` (exact frame numbers whatever the
codec), or, with ``transfer=copy|link`` and nothing to re-time or rotate, copied (linked) as they are.
Rotations (``rotations_deg``, else a video's orientation metadata) are applied while writing. The timestamps
CSV and the grid alignment live in :mod:`hmdo_geom.capture.sync`; docs/capture.md shows an example.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from hmdo_geom.capture.sync import (
    Alignment,
    align_by_offsets,
    align_by_timestamps,
    apply_offsets,
    read_timestamps_csv,
    select_frames,
)
from hmdo_geom.dataset import (
    IMAGE_EXTS,
    VIDEO_EXTS,
    SessionLayout,
    SessionManifest,
    provenance,
    write_session_manifest,
    write_timestamps,
)
from hmdo_geom.fileio import atomic_path, atomic_write_bytes, read_json, write_json
from hmdo_geom.frame_range import FrameRange

log = logging.getLogger(__name__)

__all__ = ["ImportOptions", "ImportResult", "SourceCamera", "Transfer", "align_cameras", "import_session",
           "match_timestamps", "natural_key", "scan_source"]

ROTATIONS_DEG = (0, 90, 180, 270)
PLAN_NAME = ".import_plan.json"


class Transfer(StrEnum):
    """How frames reach the session: decoded and written as PNG, or the source files copied / linked."""

    DECODE = "decode"
    COPY = "copy"
    LINK = "link"


@dataclass(frozen=True, kw_only=True)
class ImportOptions:
    """What ``hmdo capture import`` does (every CLI default comes from here).

    Attributes
    ----------
    fps : float or None, frame rate of the grid, Hz (None: from the timestamps, else the first video's)
    frame_offsets : {camera: K}, frames: source frame j of the camera is grid frame j + K (added after a
        timestamp alignment)
    timestamps : Path or None, the CSV (None: the one ``*.csv`` beside the recordings, if any)
    rotations_deg : {camera: 0 | 90 | 180 | 270}, clockwise rotation applied while writing (default: a
        video's orientation metadata)
    names : camera names in source order (None: from the file / folder names)
    reference : camera whose timestamps set the grid's phase (None: the first camera)
    frames : FrameRange of grid frames to keep (renumbered from 0), None: all
    transfer : Transfer
    max_rate_mismatch_frac : a camera's frame interval may differ from the grid's by this fraction
    rig_name : the manifest's rig name
    """

    fps: float | None = None
    frame_offsets: Mapping[str, int] = field(default_factory=dict)
    timestamps: Path | None = None
    rotations_deg: Mapping[str, int] = field(default_factory=dict)
    names: tuple[str, ...] | None = None
    reference: str | None = None
    frames: FrameRange | None = None
    transfer: Transfer = Transfer.DECODE
    max_rate_mismatch_frac: float = 0.01
    rig_name: str = "imported"

    def __post_init__(self) -> None:
        if self.fps is not None and not self.fps > 0:
            raise ValueError(f"--fps: expected a positive rate, Hz, got {self.fps}")
        for cam, deg in self.rotations_deg.items():
            if deg not in ROTATIONS_DEG:
                raise ValueError(f"--rotate-deg: {cam}={deg}: expected one of {ROTATIONS_DEG} degrees")
        if not 0 < self.max_rate_mismatch_frac < 0.5:
            raise ValueError(f"--max-rate-mismatch-frac: expected 0 < f < 0.5, got {self.max_rate_mismatch_frac}")


@dataclass(frozen=True, kw_only=True)
class SourceCamera:
    """One camera of a source folder.

    Attributes
    ----------
    name : str, session camera name
    kind : "video" or "images"
    path : the video, or the image folder
    files : image Paths in frame order (empty for a video)
    numbers : per image the number in its name (None: the names carry no number, or a video)
    n_frames : int, frames in the source
    size_wh : (width, height) of the first frame, pixels (before rotation)
    fps : float or None, a video's frame-rate metadata, Hz
    rotation_meta_deg : int, a video's orientation metadata (0 for images)
    """

    name: str
    kind: str
    path: Path
    files: tuple[Path, ...] = ()
    numbers: tuple[int, ...] | None = None
    n_frames: int
    size_wh: tuple[int, int]
    fps: float | None = None
    rotation_meta_deg: int = 0


@dataclass(frozen=True, kw_only=True)
class ImportResult:
    """What :func:`import_session` did: the session root, its alignment, frames written, whether it resumed."""

    root: Path
    alignment: Alignment
    written: int
    skipped: int
    already_complete: bool = False


# -- the source folder ------------------------------------------------------------------------------
def natural_key(name: str) -> list:
    """Sort key that orders ``cam_2`` before ``cam_10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _images(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS
                   and not p.name.startswith(".")), key=lambda p: natural_key(p.name))


def _numbers(files: list[Path]) -> tuple[int, ...] | None:
    """The trailing number of every file's stem (None when one has none, or two share one)."""
    nums = [re.search(r"(\d+)$", p.stem) for p in files]
    if not all(nums):
        return None
    out = tuple(int(m.group(1)) for m in nums)
    return out if len(set(out)) == len(out) else None


def _flat_groups(src: Path) -> dict[str, list[Path]]:
    """``<camera><number>.<ext>`` images directly in ``src``, grouped by camera prefix."""
    groups: dict[str, list[Path]] = {}
    for p in _images(src):
        m = re.fullmatch(r"(.*?[^\d_\-.])[_\-.]?(\d+)", p.stem)
        if m:
            groups.setdefault(m.group(1), []).append(p)
    return groups


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: not an image OpenCV can read (corrupt or truncated?)")
    return img.shape[1], img.shape[0]


def _probe_video(name: str, path: Path) -> SourceCamera:
    """A video camera: frame count, size of its first frame, frame rate and orientation metadata."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ValueError(f"{path}: cannot open the video (OpenCV found no readable stream)")
        rot = int(round(cap.get(cv2.CAP_PROP_ORIENTATION_META) or 0)) % 360
        cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        ok, img = cap.read()
    finally:
        cap.release()
    if not ok or img is None or n <= 0:
        raise ValueError(f"{path}: cannot decode the video's first frame (corrupt, empty or an unknown codec)")
    if rot not in ROTATIONS_DEG:
        log.warning("%s: orientation metadata %d° is not a multiple of 90°: ignored", path, rot)
        rot = 0
    return SourceCamera(name=name, kind="video", path=path, n_frames=n, size_wh=(img.shape[1], img.shape[0]),
                        fps=fps if fps > 0 else None, rotation_meta_deg=rot)


def _image_camera(name: str, folder: Path, files: list[Path]) -> SourceCamera:
    return SourceCamera(name=name, kind="images", path=folder, files=tuple(files), numbers=_numbers(files),
                        n_frames=len(files), size_wh=_image_size(files[0]))


def scan_source(src: str | os.PathLike, names: tuple[str, ...] | None = None) -> list[SourceCamera]:
    """The cameras of a source folder, in natural name order.

    Parameters
    ----------
    src : folder of videos, of image folders (or its ``cams/``), or of ``<camera><number>`` images
    names : session names for the cameras found, in that order (None: file / folder names)

    Raises
    ------
    FileNotFoundError : no such folder. ValueError : nothing to import, an unreadable video or image,
        two cameras with one name, ``names`` of the wrong length
    """
    src = Path(src)
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such source folder")
    root = src / "cams" if (src / "cams").is_dir() else src
    found: list[tuple[str, Path, list[Path] | None]] = []
    for p in sorted(root.iterdir(), key=lambda q: natural_key(q.name)):
        if p.name.startswith("."):
            continue
        if p.is_file() and p.suffix.lower() in VIDEO_EXTS:
            found.append((p.stem, p, None))
        elif p.is_dir() and (imgs := _images(p)):
            found.append((p.name, p, imgs))
    if not any(files is not None for _, _, files in found):
        found += [(cam, root, files) for cam, files in sorted(_flat_groups(root).items(),
                                                              key=lambda kv: natural_key(kv[0]))]
    if not found:
        raise ValueError(f"{src}: nothing to import: no videos ({', '.join(VIDEO_EXTS)}), no folders of images "
                         f"and no <camera><number> images")
    found.sort(key=lambda f: natural_key(f[0]))
    if names is not None:
        if len(names) != len(found):
            raise ValueError(f"--names: expected {len(found)} names (cameras found: "
                             f"{', '.join(f[0] for f in found)}), got {len(names)}")
        found = [(n, p, files) for n, (_, p, files) in zip(names, found, strict=True)]
    seen = [f[0] for f in found]
    dup = sorted({n for n in seen if seen.count(n) > 1})
    if dup:
        where = [str(p) for n, p, _ in found if n == dup[0]]
        raise ValueError(f"{src}: camera name {dup[0]!r} given twice ({', '.join(where)}): rename one or use --names")
    return [_probe_video(n, p) if files is None else _image_camera(n, p, files) for n, p, files in found]


def _camera_for_key(key: str, names: list[str]) -> str | None:
    """The camera a CSV key means: its name, or (a port number) the camera whose name ends with that number."""
    if key in names:
        return key
    if not key.isdigit():
        return None
    hits = [n for n in names if (m := re.search(r"(\d+)$", n)) and int(m.group(1)) == int(key)]
    return hits[0] if len(hits) == 1 else None


def match_timestamps(path: Path, cameras: list[SourceCamera]) -> dict[str, np.ndarray]:
    """Each camera's timestamps by source frame: ``{camera: (n_frames,) float64 seconds, NaN where none}``.

    Raises
    ------
    ValueError : a camera without rows, more rows than frames, an unknown frame, a repeated frame
    """
    style, rows = read_timestamps_csv(path)
    names = [c.name for c in cameras]
    by_cam: dict[str, list[tuple[int | None, float]]] = {}
    for key, rs in rows.items():
        cam = _camera_for_key(key, names)
        if cam is None:
            log.warning("%s: camera %r matches no source camera (%s): its rows are ignored", path, key, names)
            continue
        by_cam.setdefault(cam, []).extend(rs)
    out = {}
    for c in cameras:
        rs = by_cam.get(c.name)
        if not rs:
            raise ValueError(f"{path}: camera {c.name}: no timestamp rows (keys found: {sorted(rows)})")
        if len(rs) > c.n_frames:
            raise ValueError(f"{path}: camera {c.name}: {len(rs)} timestamp rows for {c.n_frames} frames in {c.path}")
        out[c.name] = _times_by_frame(path, c, style, rs)
    return out


def _times_by_frame(path: Path, cam: SourceCamera, style: str, rows: list[tuple[int | None, float]]) -> np.ndarray:
    t = np.full(cam.n_frames, np.nan)
    if style == "caliscope":  # the video's frames are the port's rows ranked by time (as caliscope reads them)
        t[: len(rows)] = np.sort([r[1] for r in rows])
        if np.any(np.diff(t[: len(rows)]) <= 0):
            raise ValueError(f"{path}: camera {cam.name}: two frames share one frame_time")
        return t
    index = {n: j for j, n in enumerate(cam.numbers)} if cam.numbers is not None else None
    for frame, ts in rows:
        j = index.get(frame) if index is not None else frame
        if j is None or not 0 <= j < cam.n_frames:
            raise ValueError(f"{path}: camera {cam.name}: frame {frame}: no such frame in {cam.path} "
                             f"({cam.n_frames} frames)")
        if not np.isnan(t[j]):
            raise ValueError(f"{path}: camera {cam.name}: frame {frame}: two timestamp rows")
        t[j] = ts
    if np.any(np.diff(t[~np.isnan(t)]) <= 0):
        raise ValueError(f"{path}: camera {cam.name}: timestamps do not increase with the frame number")
    return t


def _find_csv(src: Path) -> Path | None:
    """The timestamps CSV beside the recordings: the only ``*.csv``, or caliscope's / our name among several."""
    csvs = sorted(p for p in src.glob("*.csv") if p.is_file())
    if len(csvs) <= 1:
        return csvs[0] if csvs else None
    for name in ("frame_time_history.csv", "timestamps.csv"):
        if (src / name) in csvs:
            return src / name
    raise ValueError(f"{src}: {len(csvs)} CSV files ({', '.join(p.name for p in csvs)}): name the timestamps "
                     f"with --timestamps")


def _source_indices(cameras: list[SourceCamera]) -> dict[str, list[int]]:
    """Each source frame's index for an alignment by offsets: the number in an image's name (less the smallest
    over all cameras) when every image of every camera has one, else the frame position."""
    if all(c.kind == "images" and c.numbers is not None for c in cameras):
        base = min(min(c.numbers) for c in cameras)
        return {c.name: [n - base for n in c.numbers] for c in cameras}
    return {c.name: list(range(c.n_frames)) for c in cameras}


def align_cameras(cameras: list[SourceCamera], timestamps: Path | None, options: ImportOptions) -> Alignment:
    """The grid of an import: by timestamps when there are any, else by frame offsets / index."""
    names = [c.name for c in cameras]
    for flag, given in (("--frame-offsets", options.frame_offsets), ("--rotate-deg", options.rotations_deg),
                        ("--reference", [options.reference] if options.reference else [])):
        unknown = [c for c in given if c not in names]
        if unknown:
            raise ValueError(f"{flag}: no camera {unknown[0]!r}; cameras are {names}")
    if timestamps is not None:
        al = align_by_timestamps(match_timestamps(timestamps, cameras), fps=options.fps,
                                 reference=options.reference, max_rate_mismatch_frac=options.max_rate_mismatch_frac)
        al = apply_offsets(al, options.frame_offsets)
    else:
        fps = options.fps or next((c.fps for c in cameras if c.fps), None)
        if fps is None:
            raise ValueError("--fps: required: no timestamps CSV and no video frame rate to take it from")
        al = align_by_offsets(_source_indices(cameras), options.frame_offsets, 1.0 / fps)
    return select_frames(al, options.frames)


# -- writing ----------------------------------------------------------------------------------------
def _rotation(cam: SourceCamera, options: ImportOptions) -> tuple[int, str]:
    """(clockwise degrees, where from: "flag" | "metadata" | "none")."""
    if cam.name in options.rotations_deg:
        return int(options.rotations_deg[cam.name]), "flag"
    if cam.rotation_meta_deg:
        return cam.rotation_meta_deg, "metadata"
    return 0, "none"


def _storage(cam: SourceCamera, sources: dict[int, int], n_frames: int, rotation: int, transfer: Transfer) -> str:
    """How a camera's frames are stored: "png", "copy", "link", "video-copy" or "video-link"."""
    if transfer is Transfer.DECODE or rotation:
        if transfer is not Transfer.DECODE:
            log.info("%s: rotated %d°: frames decoded to PNG (--transfer %s needs unrotated frames)",
                     cam.name, rotation, transfer)
        return "png"
    if cam.kind == "images":
        return str(transfer)
    if cam.n_frames == n_frames and sources == {k: k for k in range(n_frames)}:
        return f"video-{transfer}"
    log.info("%s: its frames move on the grid (offset, missing or selected frames): decoded to PNG", cam.name)
    return "png"


def _rotate(img: np.ndarray, deg: int) -> np.ndarray:
    import cv2

    flags = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}
    return img if deg == 0 else cv2.rotate(img, flags[deg])


def _write_png_bgr(path: Path, bgr: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of shape {bgr.shape}")
    atomic_write_bytes(path, buf.tobytes())


def _place_file(src: Path, dst: Path, how: str) -> None:
    """Copy (atomically) or symlink ``src`` to ``dst``."""
    if how.endswith("copy"):
        with atomic_path(dst) as tmp:
            shutil.copyfile(src, tmp)
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.link")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(src.resolve(), tmp)
    os.replace(tmp, dst)


def _check_size(where: str, img: np.ndarray | None, cam: SourceCamera) -> np.ndarray:
    if img is None:
        raise ValueError(f"{where}: not an image OpenCV can read (corrupt or truncated?)")
    if (img.shape[1], img.shape[0]) != cam.size_wh:
        raise ValueError(f"{where}: frame size {img.shape[1]}×{img.shape[0]} differs from camera {cam.name}'s "
                         f"first frame {cam.size_wh[0]}×{cam.size_wh[1]}")
    return img


def _video_frames(cam: SourceCamera, wanted: set[int]):
    """Yield ``(j, BGR image)`` for the wanted source frames, decoding the video in order (no seeking)."""
    import cv2

    cap = cv2.VideoCapture(str(cam.path))
    cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)
    try:
        last = max(wanted, default=-1)
        for j in range(last + 1):
            ok = cap.grab()
            img = cap.retrieve()[1] if ok and j in wanted else None
            if not ok or (j in wanted and img is None):
                raise ValueError(f"{cam.path}: frame {j}: cannot decode (the video ends or is corrupt after "
                                 f"{j} of {cam.n_frames} frames)")
            if j in wanted:
                yield j, img
    finally:
        cap.release()


def _write_camera(layout: SessionLayout, cam: SourceCamera, sources: dict[int, int], how: str, rotation: int,
                  tick: Callable[[], None]) -> tuple[int, int]:
    """Write one camera's grid frames; frames already on disk (a resumed import) are kept.

    Returns
    -------
    (frames written, frames kept)
    """
    import cv2

    if how.startswith("video-"):
        dst = layout.cams / f"{cam.name}{cam.path.suffix.lower()}"
        done = dst.is_file()
        if not done:
            _place_file(cam.path, dst, how)
        for _ in sources:
            tick()
        return (0, 1) if done else (1, 0)
    dst_of = {g: layout.image(cam.name, g, ".png" if how == "png" else cam.files[j].suffix.lower())
              for g, j in sources.items()}
    todo = {g: j for g, j in sources.items() if not (dst_of[g].is_file() or dst_of[g].is_symlink())}
    for _ in range(len(sources) - len(todo)):
        tick()
    if cam.kind == "video":
        grid_of = {j: g for g, j in todo.items()}
        for j, img in _video_frames(cam, set(grid_of)):
            _write_png_bgr(dst_of[grid_of[j]], _rotate(_check_size(f"{cam.path}: frame {j}", img, cam), rotation))
            tick()
        return len(todo), len(sources) - len(todo)
    for g, j in todo.items():
        src = cam.files[j]
        if how == "png":
            img = _check_size(str(src), cv2.imread(str(src), cv2.IMREAD_COLOR), cam)
            _write_png_bgr(dst_of[g], _rotate(img, rotation))
        else:
            _place_file(src, dst_of[g], how)
        tick()
    return len(todo), len(sources) - len(todo)


# -- the session ------------------------------------------------------------------------------------
def _plan(src: Path, cameras: list[SourceCamera], al: Alignment, timestamps: Path | None, options: ImportOptions,
          how: dict[str, str], rot: dict[str, tuple[int, str]]) -> dict:
    """Everything that decides the import's output (a rerun with the same plan resumes; another is refused)."""
    return {
        "source": str(src.resolve()),
        "timestamps": str(timestamps.resolve()) if timestamps else None,
        "options": {"fps": options.fps, "frame_offsets": dict(options.frame_offsets),
                    "rotations_deg": dict(options.rotations_deg), "reference": options.reference,
                    "frames": str(options.frames) if options.frames else None, "transfer": str(options.transfer),
                    "max_rate_mismatch_frac": options.max_rate_mismatch_frac, "rig_name": options.rig_name},
        "n_frames": al.n_frames, "period_s": al.period_s, "method": al.method,
        "cameras": [{"name": c.name, "kind": c.kind, "path": str(c.path.resolve()), "n_frames": c.n_frames,
                     "bytes": c.path.stat().st_size if c.kind == "video" else sum(p.stat().st_size for p in c.files),
                     "rotation_deg": rot[c.name][0], "storage": how[c.name],
                     "grid": sorted(al.sources[c.name].items())} for c in cameras],
    }


def _plan_sha(plan: dict) -> str:
    import hashlib
    import json

    return hashlib.sha256(json.dumps(plan, sort_keys=True, default=str).encode()).hexdigest()


def _prepare_out(layout: SessionLayout, plan: dict) -> bool:
    """Check ``out`` before an import; True when it already holds this very import (nothing to do).

    A folder holding another session, another import's partial output, or anything else is refused; a
    partial output of the same plan is resumed.
    """
    sha = _plan_sha(plan)
    plan_file = layout.root / PLAN_NAME
    if layout.root.exists() and not layout.root.is_dir():
        raise ValueError(f"{layout.root}: --out exists and is not a folder")
    if layout.manifest.is_file():
        done = read_json(layout.manifest)
        if isinstance(done, dict) and done.get("import", {}).get("plan_sha256") == sha:
            return True
        raise ValueError(f"{layout.manifest}: the output folder already holds a session (another import or capture): "
                         f"choose a new --out")
    if plan_file.is_file():
        if _plan_sha(read_json(plan_file)) != sha:
            raise ValueError(f"{plan_file}: a partial import of other recordings or options: choose a new --out "
                             f"(or delete that folder)")
        log.info("%s: resuming a partial import", layout.root)
        return False
    if layout.root.is_dir() and any(layout.root.iterdir()):
        raise ValueError(f"{layout.root}: --out is a folder that is not empty and holds no import: choose a new --out")
    write_json(plan_file, plan)
    return False


def _manifest(src: Path, cameras: list[SourceCamera], al: Alignment, timestamps: Path | None, plan: dict,
              rot: dict[str, tuple[int, str]], how: dict[str, str]) -> SessionManifest:
    cams, per = [], {}
    for c in cameras:
        deg = rot[c.name][0]
        size = c.size_wh if deg in (0, 180) else c.size_wh[::-1]
        cams.append({"name": c.name, "serial": "", "backend": "import", "source": str(c.path), "size_wh": list(size)})
        missing = al.missing(c.name)
        per[c.name] = {"source": str(c.path), "kind": c.kind, "source_frames": c.n_frames, "storage": how[c.name],
                       "imported": len(al.sources[c.name]), "offset_frames": al.offset_frames(c.name),
                       "first_source_frame": al.sources[c.name][min(al.sources[c.name])],
                       "missing": missing, "unassigned": al.unassigned.get(c.name, []),
                       "rotation_deg": deg, "rotation_from": rot[c.name][1],
                       "residual_max_ms": 1e3 * al.residual_max_s.get(c.name, 0.0)}
    imp = {"source": str(src), "timestamps": str(timestamps) if timestamps else None, "method": al.method,
           "period_s": al.period_s, "timestamps_kind": "measured" if al.times_s else "nominal",
           "plan_sha256": _plan_sha(plan), "cameras": per}
    missing = {c.name: al.missing(c.name) for c in cameras if al.missing(c.name)}
    return SessionManifest(rig_name=plan["options"]["rig_name"], fps=1.0 / al.period_s, n_frames=al.n_frames,
                           cameras=cams, synthetic=False,
                           provenance=provenance("hmdo capture import", config=plan["options"],
                                                 inputs=[timestamps] if timestamps else []),
                           extra={"missing_frames": missing, "import": imp})


def _timestamp_rows(cameras: list[SourceCamera], al: Alignment) -> list[tuple[int, str, float]]:
    """(grid frame, camera, seconds from grid frame 0): measured, else nominal ``frame / fps``."""
    rows = []
    for g in range(al.n_frames):
        for c in cameras:
            if g in al.sources[c.name]:
                rows.append((g, c.name, al.times_s[c.name][g] if al.times_s else g * al.period_s))
    return rows


def import_session(src: str | os.PathLike, out: str | os.PathLike, options: ImportOptions | None = None, *,
                   progress: Callable[[int, int], None] | None = None) -> ImportResult:
    """Write the session ``out`` from the recordings in ``src`` (see the module docstring).

    Parameters
    ----------
    src : source folder
    out : session folder to write (absent, empty, or a partial import of the same plan: resumed)
    options : ImportOptions
    progress : callable(frames done, frames to do)

    Returns
    -------
    ImportResult

    Raises
    ------
    FileNotFoundError, ValueError : one line naming the file, camera or flag at fault (nothing is written
        before the sources are scanned and aligned)
    """
    o = options or ImportOptions()
    src = Path(src)
    cameras = scan_source(src, o.names)
    timestamps = o.timestamps if o.timestamps is not None else _find_csv(src)
    al = align_cameras(cameras, timestamps, o)
    rot = {c.name: _rotation(c, o) for c in cameras}
    how = {c.name: _storage(c, al.sources[c.name], al.n_frames, rot[c.name][0], o.transfer) for c in cameras}
    plan = _plan(src, cameras, al, timestamps, o, how, rot)
    layout = SessionLayout(Path(out))
    if _prepare_out(layout, plan):
        log.info("%s: already holds this import: nothing to do", layout.root)
        return ImportResult(root=layout.root, alignment=al, written=0, skipped=0, already_complete=True)
    total = sum(len(s) for s in al.sources.values())
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    written = skipped = 0
    for c in cameras:
        w, s = _write_camera(layout, c, al.sources[c.name], how[c.name], rot[c.name][0], tick)
        written, skipped = written + w, skipped + s
    write_timestamps(layout.root, _timestamp_rows(cameras, al))
    write_session_manifest(layout.root, _manifest(src, cameras, al, timestamps, plan, rot, how))
    (layout.root / PLAN_NAME).unlink(missing_ok=True)
    for c in cameras:
        if al.missing(c.name):
            log.warning("%s: %d of %d frames missing (marked in manifest.json missing_frames): %s", c.name,
                        len(al.missing(c.name)), al.n_frames, al.missing(c.name)[:10])
    return ImportResult(root=layout.root, alignment=al, written=written, skipped=skipped)
