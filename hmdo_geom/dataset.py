"""On-disk layouts (CONVENTIONS.md): rig, capture session, template and reconstructed sequence.

Readers validate and raise ``ValueError``/``FileNotFoundError`` naming the file and field; writers are
atomic (:mod:`hmdo_geom.fileio`) and every output folder records its provenance.

Session::

    session/manifest.json            rig name, fps, frame count, cameras (name, serial), trigger log
    session/timestamps.csv           frame,camera,timestamp_s
    session/cams/<camera>/<frame:06d>.png   (or .jpg, or session/cams/<camera>.mp4)
    session/background/<camera>.png  optional background plates
    session/truth/...                synthetic sessions only: ground truth (never read by reconstruction)
"""

from __future__ import annotations

import csv
import io
import os
import platform
import sys
import time
from collections.abc import Iterable
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom import __version__
from hmdo_geom.fileio import atomic_write_text, read_image, read_json, sha256_file, write_json

SESSION_SCHEMA_VERSION = 1
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
VIDEO_EXTS = (".mp4", ".avi", ".mkv")


def provenance(tool: str, *, config: dict | None = None, seed: int | None = None,
               inputs: Iterable[str | os.PathLike] = ()) -> dict:
    """What made an output: tool, package version, time, platform, config, seed and input hashes."""
    return {
        "tool": tool,
        "package": "hmdo-geom",
        "version": __version__,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "config": config or {},
        "seed": seed,
        "inputs": {str(p): sha256_file(p) for p in inputs},
    }


# -- capture session -------------------------------------------------------------------------------
@dataclass(frozen=True)
class SessionLayout:
    """Paths of a capture session folder (nothing is read or created)."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def timestamps(self) -> Path:
        return self.root / "timestamps.csv"

    @property
    def cams(self) -> Path:
        return self.root / "cams"

    @property
    def truth(self) -> Path:
        return self.root / "truth"

    @property
    def keypoints(self) -> Path:
        """``kp2d.json``: 2D hand keypoints of the session (``hmdo hand detect``, or the synthetic world's)."""
        return self.root / "kp2d.json"

    def image(self, camera: str, frame: int, ext: str = ".png") -> Path:
        return self.cams / camera / f"{frame:06d}{ext}"

    def background(self, camera: str) -> Path:
        return self.root / "background" / f"{camera}.png"

    def truth_image(self, kind: str, camera: str, frame: int) -> Path:
        """``truth/<kind>/<camera>/<frame:06d>.png`` (kind: masks, hand_masks, instance, depth)."""
        return self.truth / kind / camera / f"{frame:06d}.png"


@dataclass(frozen=True, kw_only=True)
class SessionManifest:
    """``manifest.json`` of a session.

    Attributes
    ----------
    rig_name : str
    fps : float, trigger rate, Hz
    n_frames : int
    cameras : list of {"name": str, "serial": str}, rig order
    trigger_log : list of dict, what the trigger reported (empty for synthetic sessions)
    synthetic : bool, True when ``truth/`` holds ground truth
    provenance : dict
    extra : dict, stage-specific fields (e.g. the depth scale of truth depth maps)
    """

    rig_name: str
    fps: float
    n_frames: int
    cameras: list[dict]
    trigger_log: list = field(default_factory=list)
    synthetic: bool = False
    provenance: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"schema_version": SESSION_SCHEMA_VERSION, "rig_name": self.rig_name, "fps": self.fps,
                "n_frames": self.n_frames, "cameras": self.cameras, "trigger_log": self.trigger_log,
                "synthetic": self.synthetic, "provenance": self.provenance, **self.extra}

    @classmethod
    def from_dict(cls, d: dict, source: str) -> SessionManifest:
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a JSON object, got {type(d).__name__}")
        if d.get("schema_version") != SESSION_SCHEMA_VERSION:
            raise ValueError(f"{source}: schema_version: expected {SESSION_SCHEMA_VERSION}, "
                             f"got {d.get('schema_version')!r}")
        for key in ("rig_name", "fps", "n_frames", "cameras"):
            if key not in d:
                raise ValueError(f"{source}: {key}: missing field")
        if not isinstance(d["n_frames"], int) or d["n_frames"] < 0:
            raise ValueError(f"{source}: n_frames: expected a non-negative integer, got {d['n_frames']!r}")
        if not isinstance(d["fps"], (int, float)) or d["fps"] <= 0:
            raise ValueError(f"{source}: fps: expected a positive number, got {d['fps']!r}")
        cams = d["cameras"]
        if not isinstance(cams, list) or not all(isinstance(c, dict) and "name" in c for c in cams):
            raise ValueError(f"{source}: cameras: expected a list of {{'name', 'serial'}} objects")
        for i, c in enumerate(cams):
            if not isinstance(c["name"], str) or not c["name"] or "/" in c["name"] or c["name"] in (".", ".."):
                raise ValueError(f"{source}: cameras[{i}].name: expected a folder name, got {c['name']!r}")
        for key, kind, name in (("trigger_log", list, "a list"), ("provenance", dict, "an object")):
            if not isinstance(d.get(key, kind()), kind):
                raise ValueError(f"{source}: {key}: expected {name}, got {type(d[key]).__name__}")
        for i, p in enumerate(d.get("trigger_log", [])):
            if not isinstance(p, dict):
                raise ValueError(f"{source}: trigger_log[{i}]: expected an object, got {type(p).__name__}")
            for key, kind in (("index", int), ("device_time_s", (int, float))):
                if key in p and (not isinstance(p[key], kind) or isinstance(p[key], bool)):
                    raise ValueError(f"{source}: trigger_log[{i}].{key}: expected a number, got {p[key]!r}")
        if isinstance(d["n_frames"], bool) or isinstance(d["fps"], bool):
            raise ValueError(f"{source}: n_frames / fps: expected numbers, got a boolean")
        known = {"schema_version", "rig_name", "fps", "n_frames", "cameras", "trigger_log", "synthetic",
                 "provenance"}
        return cls(rig_name=str(d["rig_name"]), fps=float(d["fps"]), n_frames=d["n_frames"], cameras=cams,
                   trigger_log=list(d.get("trigger_log", [])), synthetic=bool(d.get("synthetic", False)),
                   provenance=dict(d.get("provenance", {})),
                   extra={k: v for k, v in d.items() if k not in known})


def write_session_manifest(root: str | os.PathLike, manifest: SessionManifest) -> Path:
    return write_json(SessionLayout(Path(root)).manifest, manifest.to_dict())


def write_timestamps(root: str | os.PathLike, rows: SequenceABC[tuple[int, str, float]]) -> Path:
    """``timestamps.csv`` with one row per (frame, camera, timestamp_s)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "camera", "timestamp_s"])
    for frame, cam, ts in rows:
        w.writerow([int(frame), cam, f"{float(ts):.9f}"])
    return atomic_write_text(SessionLayout(Path(root)).timestamps, buf.getvalue())


@dataclass(frozen=True, kw_only=True)
class Session:
    """A capture session as found on disk.

    Attributes
    ----------
    root : Path
    manifest : SessionManifest or None (None: an unsynchronised folder of images per camera)
    camera_names : list of str, manifest order (sorted folder names when there is no manifest)
    frames : dict camera -> list of image Paths, frame order (empty for video sessions)
    videos : dict camera -> video Path
    missing : dict camera -> sorted frame numbers the camera lacks (manifest ``missing_frames``, e.g. a
        dropped frame of an imported recording): their files are absent, ``frames[camera]`` keeps their
        would-be paths so every other frame keeps its number
    """

    root: Path
    manifest: SessionManifest | None
    camera_names: list[str]
    frames: dict[str, list[Path]]
    videos: dict[str, Path]
    missing: dict[str, list[int]] = field(default_factory=dict)

    @property
    def layout(self) -> SessionLayout:
        return SessionLayout(self.root)

    @property
    def n_frames(self) -> int:
        if self.manifest is not None:
            return self.manifest.n_frames
        return min((self.n_frames_of(c) for c in self.camera_names), default=0)

    def n_frames_of(self, camera: str) -> int:
        """Frames of one camera: its images, or the frame count of its video."""
        if camera in self.videos:
            import cv2

            cap = cv2.VideoCapture(str(self.videos[camera]))
            try:
                n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
            finally:
                cap.release()
            if n <= 0:
                raise ValueError(f"{self.videos[camera]}: cannot read the video (no frames)")
            return n
        return len(self.frames.get(camera, []))

    @property
    def has_truth(self) -> bool:
        return self.layout.truth.is_dir()

    def recorded(self, camera: str, frame: int) -> bool:
        """Whether ``camera`` recorded ``frame`` (False for a frame of its manifest ``missing_frames``)."""
        return frame not in self.missing.get(camera, ())

    def missing_views(self, frames: Iterable[int], cameras: Iterable[str] | None = None) -> dict[int, list[str]]:
        """{frame: cameras (session order) that did not record it}, for the ``frames`` where any did not.

        Parameters
        ----------
        frames : frame numbers
        cameras : the cameras to consider (default all of the session's)
        """
        cams = list(self.camera_names) if cameras is None else list(cameras)
        out = {}
        for k in frames:
            gone = [c for c in cams if not self.recorded(c, int(k))]
            if gone:
                out[int(k)] = gone
        return out

    def image(self, camera: str, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of ``camera`` at ``frame``."""
        if camera not in self.camera_names:
            raise ValueError(f"{self.root}: no camera {camera!r}; cameras are {self.camera_names}")
        if frame in self.missing.get(camera, ()):
            raise ValueError(f"{self.root}: frame {frame} of camera {camera!r} is missing "
                             f"(manifest.json missing_frames)")
        if camera in self.videos:
            import cv2

            cap = cv2.VideoCapture(str(self.videos[camera]))
            try:
                # frames as stored: a kept video's rotation is 0 (the importer decodes a rotated one; a
                # --rotate-deg 0 overrides its metadata), and the manifest's size_wh is the stored size
                cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)
                cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
                ok, img = cap.read()
            finally:
                cap.release()
            if not ok:
                raise ValueError(f"{self.videos[camera]}: cannot read frame {frame}")
            return np.ascontiguousarray(img[:, :, ::-1])
        paths = self.frames[camera]
        if not 0 <= frame < len(paths):
            raise ValueError(f"{self.root}: frame {frame} out of range [0, {len(paths)}) for {camera!r}")
        return read_image(paths[frame])

    def timestamps(self) -> dict[tuple[int, str], float]:
        """{(frame, camera): seconds} from ``timestamps.csv`` (empty when absent)."""
        path = self.layout.timestamps
        if not path.is_file():
            return {}
        out = {}
        with open(path, newline="") as f:
            for i, row in enumerate(csv.DictReader(f), start=2):
                try:
                    out[(int(row["frame"]), row["camera"])] = float(row["timestamp_s"])
                except (KeyError, TypeError, ValueError):
                    raise ValueError(f"{path}: line {i}: expected frame,camera,timestamp_s, got {row}") from None
        return out


def read_session(root: str | os.PathLike) -> Session:
    """Open a session folder and check it is complete.

    A folder with ``manifest.json`` must hold every camera it names, each with ``n_frames`` images
    (or one video), less the frames it lists under ``missing_frames`` (``{camera: [frame, ...]}``: those
    cameras' files must be named ``<frame:06d>.<ext>``). Without a manifest, every sub-folder of ``cams/``
    (or of the root) holding images is a camera of an unsynchronised session (good for intrinsics only).
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such session folder")
    layout = SessionLayout(root)
    manifest = None
    if layout.manifest.is_file():
        manifest = SessionManifest.from_dict(read_json(layout.manifest), str(layout.manifest))
        names = [c["name"] for c in manifest.cameras]
        cams_dir = layout.cams
    else:
        cams_dir = layout.cams if layout.cams.is_dir() else root
        names = sorted(p.name for p in cams_dir.iterdir() if p.is_dir() and _images_in(p))
        names += sorted(p.stem for p in cams_dir.iterdir() if p.suffix.lower() in VIDEO_EXTS)
        if not names:
            raise ValueError(f"{root}: no manifest.json and no camera folders of images under {cams_dir}")
    frames: dict[str, list[Path]] = {}
    videos: dict[str, Path] = {}
    missing = _missing_frames(manifest, layout.manifest) if manifest is not None else {}
    for name in names:
        folder = cams_dir / name
        vids = [cams_dir / f"{name}{e}" for e in VIDEO_EXTS if (cams_dir / f"{name}{e}").is_file()]
        if folder.is_dir():
            frames[name] = _images_in(folder)
        elif vids:
            videos[name] = vids[0]
            frames[name] = []
        else:
            raise ValueError(f"{layout.manifest}: cameras: camera {name!r} has neither {folder} nor a video")
        if manifest is not None and name in frames and name not in videos and missing.get(name):
            frames[name] = _frames_with_gaps(folder, frames[name], manifest.n_frames, missing[name])
        elif manifest is not None and name in frames and name not in videos \
                and len(frames[name]) != manifest.n_frames:
            raise ValueError(f"{folder}: expected {manifest.n_frames} frames (manifest n_frames), "
                             f"found {len(frames[name])}")
    return Session(root=root, manifest=manifest, camera_names=names, frames=frames, videos=videos,
                   missing={c: v for c, v in missing.items() if c in frames and c not in videos})


def _missing_frames(manifest: SessionManifest, source: Path) -> dict[str, list[int]]:
    """The manifest's ``missing_frames`` ({camera: sorted frames}), checked against its cameras and n_frames."""
    raw = manifest.extra.get("missing_frames", {})
    names = {c["name"] for c in manifest.cameras}
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: missing_frames: expected {{camera: [frame, ...]}}, got {type(raw).__name__}")
    out = {}
    for cam, ks in raw.items():
        if cam not in names or not isinstance(ks, list) or not all(
                isinstance(k, int) and not isinstance(k, bool) and 0 <= k < manifest.n_frames for k in ks):
            raise ValueError(f"{source}: missing_frames.{cam}: expected frames 0..{manifest.n_frames - 1} of a "
                             f"camera of the manifest, got {ks!r}")
        out[cam] = sorted(set(ks))
    return out


def _frames_with_gaps(folder: Path, paths: list[Path], n_frames: int, gaps: list[int]) -> list[Path]:
    """``n_frames`` paths of a camera with ``gaps``: its files by frame number, the absent ones' would-be paths."""
    by_frame = {int(p.stem): p for p in paths if p.stem.isdigit()}
    want = set(range(n_frames)) - set(gaps)
    if set(by_frame) != want or len(by_frame) != len(paths):
        odd = sorted(set(by_frame) ^ want)[:5]
        raise ValueError(f"{folder}: expected the frames 0..{n_frames - 1} less missing_frames {gaps[:5]}… as "
                         f"<frame:06d> files, found {len(paths)} files (frames {odd} differ)")
    ext = paths[0].suffix if paths else ".png"
    return [by_frame.get(k, folder / f"{k:06d}{ext}") for k in range(n_frames)]


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and not p.name.startswith("."))


# -- template --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TemplateLayout:
    """Paths of a template folder: ``template.ply``, ``template.json``, ``graph.npz``."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def mesh(self) -> Path:
        return self.root / "template.ply"

    @property
    def report(self) -> Path:
        return self.root / "template.json"

    @property
    def graph(self) -> Path:
        return self.root / "graph.npz"


def write_template(root: str | os.PathLike, mesh, report: dict, *, graph: dict | None = None,
                   prov: dict | None = None) -> TemplateLayout:
    """Write ``template.ply``, ``template.json`` (the report plus provenance) and optionally ``graph.npz``."""
    from hmdo_geom.fileio import atomic_path
    from hmdo_geom.mesh.io import save_mesh

    layout = TemplateLayout(Path(root))
    save_mesh(layout.mesh, mesh)
    if graph is not None:
        with atomic_path(layout.graph) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **graph)
    write_json(layout.report, {**report, "provenance": prov or provenance("write_template")})
    return layout


def read_template(root: str | os.PathLike):
    """(mesh, report dict) of a template folder; the mesh must be watertight and genus 0."""
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.mesh.topology import topology_report

    layout = TemplateLayout(Path(root))
    if not layout.mesh.is_file():
        raise FileNotFoundError(f"{layout.mesh}: no template mesh (expected {layout.root}/template.ply)")
    mesh = load_mesh(layout.mesh)
    report = read_json(layout.report) if layout.report.is_file() else {}
    problems = topology_report(mesh).problems()
    if problems:
        raise ValueError(f"{layout.mesh}: not a watertight genus-0 template: {'; '.join(problems)}")
    return mesh, report


# -- reconstructed sequence -------------------------------------------------------------------------
@dataclass(frozen=True)
class SequenceLayout:
    """Paths of a reconstructed sequence folder (CONVENTIONS.md)."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    def hand(self, frame: int, hand: str = "") -> Path:
        return self.root / "hand" / (f"{frame:06d}_{hand}.ply" if hand else f"{frame:06d}.ply")

    def object(self, frame: int) -> Path:
        return self.root / "object" / f"{frame:06d}.ply"

    def contact(self, frame: int, ext: str = ".npz") -> Path:
        return self.root / "contact" / f"{frame:06d}{ext}"

    def overlay(self, frame: int, camera: str) -> Path:
        return self.root / "overlays" / camera / f"{frame:06d}.png"

    @property
    def poses(self) -> Path:
        return self.root / "poses.json"

    @property
    def report(self) -> Path:
        return self.root / "report.json"

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def keypoints(self) -> Path:
        """``kp2d.json``: the 2D hand keypoints the reconstruction used (detected or copied)."""
        return self.root / "kp2d.json"

    @property
    def hand_track(self) -> Path:
        """``hand/track.json``: per hand and frame, the fit and its filter state."""
        return self.root / "hand" / "track.json"

    @property
    def masks(self) -> Path:
        """``masks/``: the object masks the pipeline segmented, ``masks/<camera>/<frame:06d>.png``
        (grey levels: :func:`encode_mask`)."""
        return self.root / "masks"

    def stage_report(self, stage: str) -> Path:
        """``reports/<stage>.json``: a stage's per-frame report (``hand``, ``object_pose``, ``deform``,
        ``pipeline``, ``quality``)."""
        return self.root / "reports" / f"{stage}.json"

    @property
    def evaluation(self) -> Path:
        """``evaluation.json``: ``hmdo evaluate``'s metrics against a synthetic truth."""
        return self.root / "evaluation.json"


@dataclass(frozen=True, kw_only=True)
class SequenceFrame:
    """Everything a reconstructed sequence holds for one frame (absent parts are ``None`` / empty).

    Attributes
    ----------
    frame : int
    hands : dict side -> TriMesh, world frame (side ``""`` for a single unnamed hand)
    hand_state : dict side -> the frame's entry of ``hand/track.json`` (theta, joints, keypoints, flags)
    object : TriMesh or None, the deformed object in template topology, world frame
    world_from_object : ((3, 3), (3,)) or None, the object's rigid pose (metres)
    pose_state : dict or None, the frame's entry of ``poses.json``
    displacement_mm : (N, 3) float64 or None, per-vertex displacement from the rigidly posed template
    """

    frame: int
    hands: dict
    hand_state: dict
    object: object | None
    world_from_object: tuple | None
    pose_state: dict | None
    displacement_mm: np.ndarray | None


class Sequence:
    """Reader of a reconstructed sequence folder (CONVENTIONS.md), for people training on the result.

    ``Sequence(root).frames`` lists the frame numbers with any output; ``seq[k]`` (or iteration) gives
    :class:`SequenceFrame` objects, read lazily from disk.

    Examples
    --------
    >>> seq = Sequence("out/seq")                                  # doctest: +SKIP
    >>> for fr in seq:                                             # doctest: +SKIP
    ...     print(fr.frame, fr.object.vertices.shape, fr.displacement_mm.max())
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.layout = SequenceLayout(Path(root))
        if not self.layout.root.is_dir():
            raise FileNotFoundError(f"{self.layout.root}: no such sequence folder")
        self._poses = self._frames_of(self.layout.poses, "frames")
        self._track = self._hand_frames(self.layout.root / "hand" / "track.json")
        found: set[int] = set(self._poses) | {k for rows in self._track.values() for k in rows}
        for sub in ("hand", "object", "contact"):
            folder = self.layout.root / sub
            if folder.is_dir():
                for p in folder.iterdir():
                    stem = p.stem.split("_")[0]
                    if p.suffix in (".ply", ".npz") and stem.isdigit():
                        found.add(int(stem))
        self.frames: list[int] = sorted(found)

    @staticmethod
    def _frames_of(path: Path, key: str, *, doc: dict | None = None, where: str | None = None) -> dict[int, dict]:
        if doc is None:
            if not path.is_file():
                return {}
            doc = read_json(path)
        where = where or key
        rows = doc.get(key) if isinstance(doc, dict) else None
        if not isinstance(rows, list):
            raise ValueError(f"{path}: {where}: expected a list of per-frame entries")
        out = {}
        for i, row in enumerate(rows):
            if not isinstance(row, dict) or not isinstance(row.get("frame"), int):
                raise ValueError(f"{path}: {where}[{i}].frame: expected an integer frame number")
            out[row["frame"]] = row
        return out

    @classmethod
    def _hand_frames(cls, path: Path) -> dict[str, dict[int, dict]]:
        """``hand/track.json`` (``{"hands": [{"hand": side, "frames": [...]}]}``) as side -> frame -> entry."""
        if not path.is_file():
            return {}
        doc = read_json(path)
        hands = doc.get("hands") if isinstance(doc, dict) else None
        if not isinstance(hands, list):
            raise ValueError(f"{path}: hands: expected a list of {{'hand': side, 'frames': [...]}}")
        out = {}
        for i, h in enumerate(hands):
            if not isinstance(h, dict) or not isinstance(h.get("hand"), str):
                raise ValueError(f"{path}: hands[{i}].hand: expected 'right' or 'left'")
            out[h["hand"]] = cls._frames_of(path, "frames", doc=h, where=f"hands[{i}].frames")
        return out

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return (self[k] for k in self.frames)

    def __getitem__(self, frame: int) -> SequenceFrame:
        from hmdo_geom.mesh.io import load_mesh

        if frame not in self.frames:
            raise KeyError(f"{self.layout.root}: no frame {frame} (frames {self.frames[:3]}…{self.frames[-3:]})")
        hands = {}
        hand_dir = self.layout.root / "hand"
        if hand_dir.is_dir():
            for p in sorted(hand_dir.glob(f"{frame:06d}*.ply")):
                side = p.stem[7:] if p.stem[6:7] == "_" else ""
                hands[side] = load_mesh(p)
        obj_path = self.layout.object(frame)
        pose = self._poses.get(frame)
        world_from_object = None
        if pose is not None and "R" in pose and "t" in pose:
            world_from_object = (np.asarray(pose["R"], dtype=np.float64), np.asarray(pose["t"], dtype=np.float64))
        disp = None
        if self.layout.contact(frame).is_file():
            with np.load(self.layout.contact(frame)) as z:
                disp = np.asarray(z["displacement_mm"], dtype=np.float64)
        hand_state = {side: rows[frame] for side, rows in self._track.items() if frame in rows}
        return SequenceFrame(frame=frame, hands=hands, hand_state=hand_state,
                             object=load_mesh(obj_path) if obj_path.is_file() else None,
                             world_from_object=world_from_object, pose_state=pose, displacement_mm=disp)


def write_poses(path: str | os.PathLike, records: Iterable[dict], config: dict) -> Path:
    """Write a sequence's ``poses.json`` atomically: world_from_object per frame, metres.

    Parameters
    ----------
    path : the file (``SequenceLayout.poses``)
    records : dicts with ``frame`` (int) and, where the frame has a pose, ``R`` (3, 3) and ``t`` (3,) metres,
        plus the stage's own fields (raw pose, mIoU, seconds…); written in frame order
    config : the options that produced them (a rerun with other options recomputes)
    """
    doc = {"frame_of": "world_from_object", "units": "metres", "config": config,
           "frames": sorted(records, key=lambda r: r["frame"])}
    return write_json(path, doc)


def read_poses_document(path: str | os.PathLike) -> dict:
    """The ``poses.json`` document as :func:`write_poses` wrote it (``frame_of``, ``config``, ``frames``).

    ``path`` is the file or its SEQ folder. ``FileNotFoundError``/``ValueError`` name the file and field.
    """
    p = Path(path)
    if p.is_dir():
        p = SequenceLayout(p).poses
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no object poses (expected SEQ/poses.json from `hmdo object pose`)")
    d = read_json(p)
    if not isinstance(d, dict):
        raise ValueError(f"{p}: expected a JSON object with frame_of and frames, got {type(d).__name__}")
    if d.get("frame_of", "world_from_object") != "world_from_object":
        raise ValueError(f"{p}: frame_of: got {d.get('frame_of')!r}, expected 'world_from_object'")
    if not isinstance(d.get("frames"), list):
        raise ValueError(f"{p}: frames: expected a list of {{frame, R, t}}, got {type(d.get('frames')).__name__}")
    for i, f in enumerate(d["frames"]):
        if not isinstance(f, dict) or not isinstance(f.get("frame"), int):
            raise ValueError(f"{p}: frames[{i}]: expected an object with an integer 'frame'")
    return d


def read_object_poses(path: str | os.PathLike) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """``{frame: (R (3, 3), t (3,) metres)}`` world_from_object from a ``poses.json`` (file or SEQ folder).

    Frames without a pose (``R``/``t`` null: the search failed) are left out; a malformed pose raises
    ``ValueError`` naming the file and the record.
    """
    d = read_poses_document(path)
    where = Path(path) if not Path(path).is_dir() else SequenceLayout(path).poses
    out = {}
    for i, f in enumerate(d["frames"]):
        if f.get("R") is None or f.get("t") is None:
            continue
        try:
            R = np.asarray(f["R"], dtype=np.float64)
            t = np.asarray(f["t"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: frames[{i}]: R and t must be numbers") from None
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"{where}: frames[{i}]: R {R.shape} / t {t.shape}, expected (3, 3) and (3,)")
        if abs(np.linalg.det(R) - 1) > 1e-3:
            raise ValueError(f"{where}: frames[{i}]: R has determinant {np.linalg.det(R):.4f}, expected a rotation")
        out[int(f["frame"])] = (R, t)
    return out


def read_sequence(root: str | os.PathLike) -> Sequence:
    """Open a reconstructed sequence folder (see :class:`Sequence`)."""
    return Sequence(root)


def hand_mesh_paths(folder: str | os.PathLike, frame: int) -> list[Path]:
    """Hand meshes of ``frame`` in a folder of ``<frame:06d>.ply`` (one hand) or ``<frame:06d>_<side>.ply``
    (several; sorted), as a sequence's ``hand/`` and a synthetic session's ``truth/hand/`` hold them."""
    folder = Path(folder)
    one = folder / f"{frame:06d}.ply"
    return [one] if one.is_file() else sorted(folder.glob(f"{frame:06d}_*.ply"))


#: grey level of an object pixel in a mask PNG (any value > 127 reads as object)
MASK_OBJECT = 255
#: grey level of a pixel where an unmodelled occluder (the segmenter's skin: forearm, hand) is seen in front;
#: below 128, so every reader that thresholds at 127 sees background there
MASK_OCCLUDER = 64


def encode_mask(obj: np.ndarray, occluder: np.ndarray | None = None) -> np.ndarray:
    """(H, W) uint8 mask image: :data:`MASK_OBJECT` on ``obj``, :data:`MASK_OCCLUDER` on ``occluder`` pixels that
    are not object, 0 elsewhere (both (H, W) bool)."""
    out = np.where(np.asarray(obj, bool), MASK_OBJECT, 0).astype(np.uint8)
    if occluder is not None:
        out[np.asarray(occluder, bool) & (out == 0)] = MASK_OCCLUDER
    return out


def decode_mask(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(object, occluder) (H, W) bool of a mask image (grey or its first channel): object > 127, occluder in
    (0, 127] (a plain 0/255 mask has no occluder pixels)."""
    m = image if image.ndim == 2 else image[..., 0]
    return m > 127, (m > 0) & (m <= 127)
