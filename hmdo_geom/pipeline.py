"""The reconstruction pipeline end to end (paper §4): keypoints → hands → masks → object pose → deformation.

:func:`reconstruct` chains the stages through the files of the sequence folder ``SEQ``
(:class:`~hmdo_geom.dataset.SequenceLayout`, CONVENTIONS.md), each stage reading only what the previous
ones wrote:

1. **keypoints**: a given ``kp2d.json``, or one detected into ``SEQ/kp2d.json`` (MediaPipe, or a
   caller-supplied detector such as the synthetic world's simulated one, which the CLI passes in);
2. **hand** (§4.1): :func:`hmdo_geom.hand.track.track_hands` → ``SEQ/hand/<frame>.ply``, ``hand/track.json``;
3. **masks**: a given masks folder, or :func:`hmdo_geom.segment.session.segment_session` into ``SEQ/masks/``;
4. **object pose** (§4.2): :func:`hmdo_geom.objpose.track.track_object` → ``SEQ/poses.json``, occluded by
   the tracked hands of ``SEQ/hand/``;
5. **deform** (§4.3): :func:`hmdo_geom.deform.track.deform_sequence` → ``SEQ/object/``, ``SEQ/contact/``.

Stage order. The paper runs, per frame T, hand → pose → deform, each using the history of T−1. Here each
stage runs over all frames in order before the next starts, which gives the same result because no stage
at frame T reads a later stage's result at T−1 (checked in the stage code): the hand tracker's history is
its own previous fit and filter state (it never reads the object); the pose search reads the hand mesh at
T (an earlier stage) and its own raw and smoothed poses at T−1 (it fits the *rigid* template's silhouettes,
never the deformed mesh of T−1); the deformation reads the pose and hand at T and its own mesh at T−1.

Resume. Every stage keeps its complete frames (hand: ``track.json`` entries with their filter state;
masks: PNGs on disk; pose: complete ``poses.json`` records; deform: mesh + contact maps + report record),
and each file is written atomically, so a run killed at any point and restarted continues where it
stopped, with the same result as an uninterrupted run: each stage restores the history its next frame
needs from its files (the hand filter state in ``track.json``; the raw and smoothed poses in ``poses.json``;
the deformation's warm start and temporal term in ``SEQ/deform/<frame>.npz``), and the frame-wise seeds
do not depend on where a run started. ``tests/test_pipeline.py`` checks it array by array, for a run
interrupted in every stage in turn and for a ``kill -9``.

Missing views. A camera that did not record a frame (the session manifest's ``missing_frames``, as
``hmdo capture import`` writes it for a dropped frame) is absent from that frame in every stage: its keypoints
are NaN with confidence 0 (a given keypoint file's entries there are cleared), no mask is made for it, the pose
search and the silhouette term leave it out. A frame no camera recorded is skipped. Each stage logs the
counts once and its record in ``reports/pipeline.json`` holds ``missing_views`` and ``skipped_frames``.

Records: ``SEQ/manifest.json`` (provenance: configuration, versions, input hashes; a rerun with another
configuration or other inputs into the same ``SEQ`` is refused) and ``SEQ/reports/pipeline.json`` (per run
and stage: wall seconds, frames computed and kept, seconds per computed frame).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from enum import StrEnum
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import SequenceLayout, TemplateLayout, provenance, read_session
from hmdo_geom.fileio import read_json, write_json

log = logging.getLogger(__name__)

__all__ = ["Detector", "STAGES", "PipelineInputs", "ReconstructOptions", "ReconstructResult", "check_inputs",
           "hand_stage", "hand_track_options", "log_absent_views", "reconstruct", "without_absent_views"]

#: stage names, in run order (also the keys of ``reports/pipeline.json``)
STAGES = ("keypoints", "hand", "masks", "object_pose", "deform")
IMAGE_MAGIC = {b"\x89PNG": "png", b"\xff\xd8\xff": "jpeg"}

Progress = Callable[[str, int, int], None]


class Detector(StrEnum):
    """2D hand keypoint detector run when no keypoint file is given."""

    MEDIAPIPE = "mediapipe"
    SIMULATED = "simulated"  # the synthetic world's (reads SESSION/truth): supplied by the caller


@dataclass(frozen=True, kw_only=True)
class ReconstructOptions:
    """Options of :func:`reconstruct`.

    Attributes
    ----------
    keypoints : Path or None, a ``kp2d.json`` to use (else ``detector`` writes ``SEQ/kp2d.json``)
    detector : Detector or None, when ``keypoints`` is None
    masks : Path or None, a masks folder ``<camera>/<frame:06d>.png`` (else ``segment`` writes ``SEQ/masks``)
    segment : ``"classical"`` or ``"net"`` (:class:`hmdo_geom.segment.session.SegmentMethod`)
    segment_model : Path or None, the ONNX network of ``segment = "net"``
    background : Path or None, the empty-studio plates of ``segment``: a folder of ``<camera>.png`` or a capture
        session of the empty studio (its first frame per camera); None: ``SESSION/background``
    frames : (a, b) or None, frames a ≤ f < b (None: all)
    fps : float or None, Hz (None: the session manifest's)
    noise_px : float, 2D keypoint noise σ, pixels (hand fit weights; RANSAC threshold max(4σ, 1 % diagonal))
    min_confidence : float, 2D keypoint confidence threshold (Eq. 1)
    hand_model : Path or None, a ``HandModel.save`` file (None: the open hand model)
    pose : PoseSearchOptions or None (defaults: the paper's 500 × 20, then 500 × 1)
    pose_smoothing : float, temporal smoothing weight of the object pose (0: off)
    overlay_frames : int, frames with mask/silhouette overlays from the pose stage
    deform : SequenceDeformOptions or None (defaults)
    seed : int, the pose search's seed (frame k uses seed + k)
    working_width : int or None, pixels: the masks, the object pose and the deformation's silhouette term run on
        images at most this wide: a rig whose widest camera is W > working_width is scaled by working_width / W
        (:func:`hmdo_geom.segment.resample.working_scale`, :meth:`hmdo_geom.rig.Rig.scaled`), each image
        area-averaged once per view and the masks written at that size (docs/reconstruction.md, "Working
        resolution"). The default 512 runs 2048×1536 captures at 512×384 and leaves 512×384 input unchanged;
        None: the images' own resolution. The hands always use the full-resolution keypoints and rig.
    """

    keypoints: Path | None = None
    detector: Detector | None = None
    masks: Path | None = None
    segment: str = "classical"
    segment_model: Path | None = None
    background: Path | None = None
    frames: tuple[int, int] | None = None
    fps: float | None = None
    noise_px: float = 2.0
    min_confidence: float = 0.6
    hand_model: Path | None = None
    pose: object = None
    pose_smoothing: float = 0.3
    overlay_frames: int = 3
    deform: object = None
    seed: int = 0
    working_width: int | None = 512

    def __post_init__(self) -> None:
        if self.working_width is not None and not self.working_width >= 1:
            raise ValueError(f"working_width: expected a positive pixel width or None, got {self.working_width}")
        if self.keypoints is None and self.detector is None:
            raise ValueError("keypoints: give a kp2d.json (--keypoints) or a detector (--detector)")
        if self.detector is not None:
            object.__setattr__(self, "detector", Detector(self.detector))
        if self.frames is not None:
            a, b = self.frames
            if not 0 <= a < b:
                raise ValueError(f"frames: expected 0 <= a < b, got {self.frames}")
        if not self.noise_px > 0:
            raise ValueError(f"noise_px: expected a positive pixel std, got {self.noise_px}")
        if self.fps is not None and not self.fps > 0:
            raise ValueError(f"fps: expected a positive rate, got {self.fps}")

    def to_dict(self) -> dict:
        """JSON-ready configuration (what the manifest records and compares on a rerun)."""
        d = {k: v for k, v in asdict(self).items() if k not in ("pose", "deform")}
        d = {k: (str(v) if isinstance(v, (Path, StrEnum)) else v) for k, v in d.items()}
        d["pose"] = {k: (v if isinstance(v, (int, float, str, type(None), tuple, list)) else str(v))
                     for k, v in asdict(self.pose_options()).items()}
        d["deform"] = self.deform_options().to_dict()  # the deform driver's own record of its options
        return json.loads(json.dumps(d))

    def pose_options(self):
        from hmdo_geom.objpose.estimate import PoseSearchOptions

        return self.pose if self.pose is not None else PoseSearchOptions()

    def deform_options(self):
        from hmdo_geom.deform.track import SequenceDeformOptions

        return self.deform if self.deform is not None else SequenceDeformOptions()


@dataclass(frozen=True, kw_only=True, eq=False)
class ReconstructResult:
    """What :func:`reconstruct` did.

    Attributes
    ----------
    out : Path, the SEQ folder
    frames : list of int, the frames reconstructed
    stages : dict stage -> {"seconds", "frames", "computed", "kept", "seconds_per_frame", ...}
    reports : dict stage -> the stage's own report (dict) where it returns one
    """

    out: Path
    frames: list[int]
    stages: dict
    reports: dict = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True, eq=False)
class PipelineInputs:
    """The checked inputs of one reconstruction, as :func:`check_inputs` returns them to every stage.

    Attributes
    ----------
    session : hmdo_geom.dataset.Session, the capture session
    rig : hmdo_geom.rig.Rig, cam_from_world per camera, at the images' scale
    template_dir : Path, the template folder
    template : hmdo_geom.mesh.Mesh, the watertight genus-0 template (object frame, metres)
    graph : the template's deformation graph (``graph.npz``)
    keypoints : hmdo_geom.hand.kp2d.Keypoints2D or None, the given keypoint file in rig order
    frames : tuple of int, the selected frames (ascending, within the session) that at least one camera recorded
    fps : float, the frame rate, Hz (the hand filter's time step)
    missing : dict frame -> list of str, the cameras that did not record a frame of ``frames`` (the session
        manifest's ``missing_frames``): those views are absent from every stage of that frame
    skipped : tuple of int, selected frames no camera recorded (left out of ``frames``, named in the reports)
    scale : float in (0, 1], the working resolution relative to the images
        (:func:`hmdo_geom.segment.resample.working_scale` of ``ReconstructOptions.working_width``)
    working_rig : Rig, ``rig`` scaled by ``scale`` (``rig`` itself at 1): the cameras of the masks, the object
        pose and the deformation
    """

    session: object
    rig: object
    template_dir: Path
    template: object
    graph: object
    keypoints: object | None
    frames: tuple[int, ...]
    fps: float
    missing: dict = field(default_factory=dict)
    skipped: tuple[int, ...] = ()
    scale: float = 1.0
    working_rig: object = None

    def __post_init__(self) -> None:
        if self.working_rig is None:
            object.__setattr__(self, "working_rig", self.rig if self.scale == 1.0 else self.rig.scaled(self.scale))

    @property
    def span(self) -> list[int]:
        """[first, last + 1] of the selected frames (the manifest's ``frames``)."""
        return [self.frames[0], self.frames[-1] + 1]

    def views_record(self) -> dict:
        """What each stage's record in ``reports/pipeline.json`` says of absent views and skipped frames."""
        return {"missing_views": sum(len(v) for v in self.missing.values()), "skipped_frames": list(self.skipped)}


# ----------------------------------------------------------------------------------------- checks
def _check_image(path: Path) -> None:
    with open(path, "rb") as f:
        head = f.read(4)
    if not any(head.startswith(m) for m in IMAGE_MAGIC):
        raise ValueError(f"{path}: unreadable frame (neither PNG nor JPEG data)")


def check_inputs(session_root: str | os.PathLike, rig, template_dir: str | os.PathLike,
                 options: ReconstructOptions) -> PipelineInputs:
    """Check every input before any work; return what the stages need.

    Raises ``ValueError``/``FileNotFoundError`` with one line naming the file and field: a session that does
    not open, a rig whose cameras differ from the session's or whose image sizes differ, an unreadable
    frame, a template that is not watertight genus 0 or lacks its graph, a keypoint file of other cameras,
    a masks folder missing a camera or frame, missing background plates (classical segmentation).

    Returns
    -------
    PipelineInputs
    """
    from hmdo_geom.deform.track import load_template_and_graph
    from hmdo_geom.fileio import image_size
    from hmdo_geom.rig import Rig, load_rig
    from hmdo_geom.segment.resample import working_scale

    session = read_session(session_root)
    rig_name = "rig" if isinstance(rig, Rig) else str(rig)
    rig = rig if isinstance(rig, Rig) else load_rig(rig)
    names, cams = list(rig.names), list(session.camera_names)
    if set(names) != set(cams):
        missing = [c for c in cams if c not in names]
        extra = [c for c in names if c not in cams]
        raise ValueError(f"{rig_name}: cameras differ from the session {session.root}: "
                         + (f"the rig lacks {missing}" if missing else "") + ("; " if missing and extra else "")
                         + (f"the session lacks {extra}" if extra else ""))
    n = session.n_frames
    if n == 0:
        raise ValueError(f"{session.root}: the session has no frames")
    a, b = options.frames if options.frames is not None else (0, n)
    if a >= n:
        raise ValueError(f"frames: {a}:{b} selects none of the session's frames [0, {n})")
    frames = list(range(a, min(b, n)))
    absent = session.missing_views(frames, names)
    skipped = tuple(k for k, gone in absent.items() if len(gone) == len(names))
    frames = [k for k in frames if k not in skipped]
    if not frames:
        raise ValueError(f"{session.root}: missing_frames: no camera recorded any of frames {a}..{min(b, n) - 1}")
    for cam in rig:
        paths = session.frames.get(cam.name, [])
        shot = [k for k in frames if k < len(paths) and session.recorded(cam.name, k)]
        for k in shot:
            _check_image(paths[k])
        if shot:
            iw, ih = image_size(paths[shot[0]])
            if (iw, ih) != tuple(cam.size_wh):
                raise ValueError(f"{paths[shot[0]]}: image size {iw}x{ih} differs from rig "
                                 f"camera {cam.name!r} size_wh {cam.size_wh[0]}x{cam.size_wh[1]} (give the rig at "
                                 "the images' scale)")
    template, graph = load_template_and_graph(template_dir)
    kp = None
    if options.keypoints is not None:
        from hmdo_geom.hand.kp2d import read_kp2d

        if not Path(options.keypoints).is_file():
            raise FileNotFoundError(f"{options.keypoints}: no such keypoint file (make one with `hmdo hand detect`)")
        kp = read_kp2d(options.keypoints, camera_names=names)
        missing = sorted(set(frames) - {int(f) for f in kp.frames})
        if len(missing) == len(frames):
            raise ValueError(f"{options.keypoints}: frames: none of frames {a}..{frames[-1]} has keypoints")
    if options.masks is not None:
        from hmdo_geom.objpose.track import mask_frames

        have = set(mask_frames(Path(options.masks), names, absent=absent))
        lack = [k for k in frames if k not in have]
        if lack:
            raise ValueError(f"{options.masks}: frames {lack[:5]} lack a mask in some rig camera "
                             "(expected MASKS/<camera>/<frame:06d>.png)")
    elif options.segment == "classical":
        from hmdo_geom.segment.session import plate_path

        folder = Path(options.background) if options.background is not None else session.root / "background"
        for c in names:
            if plate_path(session.root, c, options.background) is None:
                raise FileNotFoundError(f"{folder / (c + '.png')}: no background plate for camera {c!r} (classical "
                                        "segmentation needs one per camera: --background DIR, or pass --masks)")
    elif options.segment == "net":
        if options.segment_model is None:
            raise ValueError("segment_model: --segment net needs an ONNX model (--segment-model net.onnx)")
        if not Path(options.segment_model).is_file():
            raise FileNotFoundError(f"{options.segment_model}: no such segmentation model (--segment-model)")
    else:
        raise ValueError(f"segment: expected 'classical' or 'net', got {options.segment!r}")
    fps = options.fps
    if fps is None:
        fps = session.manifest.fps if session.manifest is not None else 110.0
    absent = {k: v for k, v in absent.items() if k not in skipped}
    return PipelineInputs(session=session, rig=rig, template_dir=Path(template_dir), template=template, graph=graph,
                          keypoints=kp, frames=tuple(frames), fps=float(fps), missing=absent, skipped=skipped,
                          scale=working_scale([c.size_wh for c in rig], options.working_width))


def _input_files(session_root: Path, rig_path, template_dir: Path, options: ReconstructOptions) -> list[Path]:
    files = [p for p in (session_root / "manifest.json", TemplateLayout(template_dir).mesh,
                         TemplateLayout(template_dir).graph) if p.is_file()]
    if rig_path is not None:
        files.insert(0, Path(rig_path))
    if options.keypoints is not None:
        files.append(Path(options.keypoints))
    return files


VERSIONED = ("numpy", "scipy", "open3d", "opencv-python-headless", "libigl", "mediapipe", "onnxruntime")


def _versions() -> dict:
    """Installed versions of the numeric dependencies that shape the result (None: not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def _check_manifest(layout: SequenceLayout, prov: dict) -> None:
    """Refuse to resume a SEQ made with another configuration or other inputs (frames may differ)."""
    if not layout.manifest.is_file():
        return
    old = read_json(layout.manifest).get("provenance", {})
    for key in ("config", "inputs"):
        a, b = dict(old.get(key, {})), dict(prov.get(key, {}))
        a.pop("frames", None)
        b.pop("frames", None)
        if a != b:
            diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            raise ValueError(f"{layout.manifest}: {key}: this sequence was made with other {key} (differing: "
                             f"{', '.join(diff[:4])}); write to a new --out or remove the folder")


# ----------------------------------------------------------------------------------------- stages
class _Timer:
    """Per-stage records of one run, written to ``reports/pipeline.json`` after every stage."""

    def __init__(self, layout: SequenceLayout, run: dict) -> None:
        self.path = layout.stage_report("pipeline")
        prior = read_json(self.path) if self.path.is_file() else {}
        self.runs = list(prior.get("runs", [])) if isinstance(prior, dict) else []
        self.run = {**run, "stages": {}, "status": "running"}
        self.runs.append(self.run)

    def record(self, stage: str, seconds: float, frames: int, computed: int, **extra) -> dict:
        rec = {"seconds": round(seconds, 4), "frames": frames, "computed": computed, "kept": frames - computed,
               "seconds_per_frame": round(seconds / computed, 4) if computed else None, **extra}
        self.run["stages"][stage] = rec
        self.write()
        return rec

    def write(self, status: str | None = None) -> None:
        if status is not None:
            self.run["status"] = status
        latest = {}
        for r in self.runs:  # the latest measurement of each stage that computed frames
            for s, rec in r["stages"].items():
                if rec.get("computed"):
                    latest[s] = rec
        write_json(self.path, {"stages": list(STAGES), "latest": latest, "runs": self.runs})


def log_absent_views(stage: str, inputs: PipelineInputs) -> None:
    """One log line for ``stage``: how many views the session lacks in the selected frames, and which frames
    no camera recorded (skipped)."""
    if inputs.missing:
        per_cam: dict[str, int] = {}
        for cams in inputs.missing.values():
            for c in cams:
                per_cam[c] = per_cam.get(c, 0) + 1
        log.info("%s: %d view(s) absent in %d of %d frame(s) (not recorded, per camera: %s)", stage,
                 sum(per_cam.values()), len(inputs.missing), len(inputs.frames),
                 ", ".join(f"{c} {n}" for c, n in per_cam.items()))
    if inputs.skipped:
        log.info("%s: %d frame(s) skipped, recorded by no camera: %s", stage, len(inputs.skipped),
                 list(inputs.skipped)[:10])


def without_absent_views(kp, missing: dict):
    """``kp`` with the views the session did not record (``missing``: {frame: [camera, ...]}) cleared: points
    NaN, confidence 0 (a detection in an image that does not exist is not evidence).

    Parameters
    ----------
    kp : hmdo_geom.hand.kp2d.Keypoints2D
    missing : dict frame -> list of camera names

    Returns
    -------
    (Keypoints2D, int): the keypoints and how many (frame, view, hand) entries held a detection that was cleared
    """
    if not missing:
        return kp, 0
    pts, conf = kp.points.copy(), kp.confidence.copy()
    rows = {int(f): i for i, f in enumerate(kp.frames)}
    cols = {c: j for j, c in enumerate(kp.cameras)}
    cleared = 0
    for k, cams in missing.items():
        for c in cams:
            if k in rows and c in cols:
                i, j = rows[k], cols[c]
                cleared += int(np.count_nonzero((conf[i, j] > 0).any(axis=-1)))
                pts[i, j], conf[i, j] = np.nan, 0.0
    return replace(kp, points=pts, confidence=conf), cleared


def _keypoints_stage(inputs: PipelineInputs, layout: SequenceLayout, options: ReconstructOptions, detect, progress):
    """Keypoints2D in rig order (the given file, a kept ``SEQ/kp2d.json``, or a new detection), without the
    views the session did not record."""
    kp, path, n = _keypoints_source(inputs, layout, options, detect, progress)
    kp, cleared = without_absent_views(kp, inputs.missing)
    if cleared:
        log.warning("%s: %d hand detection(s) in views the session did not record (missing_frames) ignored",
                    path, cleared)
    return kp, path, n


def _keypoints_source(inputs: PipelineInputs, layout: SequenceLayout, options: ReconstructOptions, detect,
                      progress):
    from hmdo_geom.hand.kp2d import read_kp2d, write_kp2d

    names = list(inputs.rig.names)
    if inputs.keypoints is not None:
        return inputs.keypoints, Path(options.keypoints), 0
    path = layout.keypoints
    if path.is_file():
        return read_kp2d(path, camera_names=names), path, 0
    session = inputs.session
    if detect is not None:
        kp = detect(session.root)
    elif options.detector is Detector.MEDIAPIPE:
        from hmdo_geom.hand.detect.multiview import detect_session_multiview

        try:  # tracked crops, multi-view bootstrapping, sides and confidences from the rig's 3D consistency
            kp = detect_session_multiview(session, inputs.rig, frames=list(inputs.frames),
                                          progress=None if progress is None else
                                          (lambda d, n: progress("keypoints", d, n)))
        except ImportError as exc:  # names the extra to install (detect)
            raise ValueError(str(exc).splitlines()[0]) from None
    else:
        raise ValueError(f"detector: {options.detector} needs a detector function (the simulated detector reads "
                         "SESSION/truth; `hmdo reconstruct --detector simulated` supplies it)")
    kp = kp.for_cameras(names)
    write_kp2d(path, kp, provenance=provenance("hmdo reconstruct: keypoints",
                                               config={"detector": str(options.detector)}))
    return kp, path, len(inputs.frames)


def hand_track_options(options: ReconstructOptions, rig):
    """The hand tracker's options of a reconstruction (``hmdo reconstruct``'s hand stage), for a rig.

    RANSAC over views with an inlier threshold of max(4 σ, 1 % of the smallest image diagonal) and the fit's
    detection weights from ``options.noise_px`` and ``options.min_confidence``; the evaluation suite re-tracks
    with the same options on camera subsets.

    Returns
    -------
    hmdo_geom.hand.track.TrackOptions
    """
    from hmdo_geom.hand.fit import FitOptions
    from hmdo_geom.hand.track import TrackOptions
    from hmdo_geom.hand.triangulate import TriangulationOptions

    diag = min(float(np.hypot(*c.size_wh)) for c in rig)
    return TrackOptions(triangulation=TriangulationOptions(min_confidence=options.min_confidence, ransac=True,
                                                           inlier_threshold_px=max(4.0 * options.noise_px,
                                                                                   0.01 * diag)),
                        fit=FitOptions(min_confidence=options.min_confidence, sigma_px=options.noise_px))


def hand_stage(layout: SequenceLayout, options: ReconstructOptions, kp, kp_path, prov: dict,
               progress: Progress | None, *, rig, frames, fps: float) -> tuple[dict, int]:
    """The hand stage of :func:`reconstruct`: every hand of ``kp`` tracked into ``layout`` (resuming).

    Parameters
    ----------
    layout : SequenceLayout of SEQ; kp : Keypoints2D in the rig's camera order; kp_path : its file (messages)
    options : ReconstructOptions (hand model, noise, confidence); prov : provenance of the run
    progress : Progress or None
    rig : Rig, the cameras to track with (a subset in the suite's Table 1)
    frames : sequence of int, the selected frames (those without keypoints are skipped)
    fps : float, Hz

    Returns
    -------
    ({"hands": per-side track results, "frames": frames × hands}, frames computed now)
    """
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.hand.track import track_hands

    selected = {int(k) for k in frames}
    frames = [int(f) for f in kp.frames if int(f) in selected]
    if not frames:
        raise ValueError(f"{kp_path}: frames: no keypoints in the selected frames")
    if not kp.hands:
        raise ValueError(f"{kp_path}: hands: no hand detected in any frame")
    opts = hand_track_options(options, rig)
    model = HandModel.load(options.hand_model) if options.hand_model is not None else None
    res = track_hands(list(rig), kp, layout.root, model=model, frames=frames, fps=fps, options=opts,
                      provenance=prov, progress=None if progress is None else (lambda d, n: progress("hand", d, n)))
    kept = sum(h["resumed"] for h in res.hands.values())
    n = len(frames) * len(res.hands)
    return {"hands": res.hands, "frames": n}, n - kept


def _masks_stage(inputs: PipelineInputs, layout: SequenceLayout, options: ReconstructOptions,
                 progress: Progress | None, images: dict) -> tuple[Path, int, dict | None]:
    """The masks stage: a given folder, or the session segmented into ``SEQ/masks`` at the working resolution;
    the working images of the pose overlays' frames are put into ``images`` ({(camera, frame): image}) for the
    pose stage, which then decodes no image again."""
    if options.masks is not None:
        return Path(options.masks), 0, None
    from hmdo_geom.objpose.track import overlay_frames_of
    from hmdo_geom.segment.session import segment_session

    keep = overlay_frames_of(list(inputs.frames), options.overlay_frames)

    def on_image(cam: str, f: int, image: np.ndarray) -> None:
        if f in keep:
            images[(cam, f)] = image

    out = layout.masks
    rep = segment_session(inputs.session.root, method=options.segment, out=out, model=options.segment_model,
                          frames=list(inputs.frames), background_dir=options.background,
                          template=TemplateLayout(inputs.template_dir).mesh, scale=inputs.scale, on_image=on_image,
                          progress=None if progress is None else (lambda d, n: progress("masks", d, n)))
    views = max(len(inputs.rig.names) * len(inputs.frames) - sum(len(v) for v in inputs.missing.values()), 1)
    return out, int(np.ceil(rep["views_written"] * len(inputs.frames) / views)), rep


def _stage_mean(path: Path, key: str, sub: str | None = None, scale: float = 1.0) -> float | None:
    """Mean of a per-frame timing of a stage report (``frames[i][key][sub]``), times ``scale``."""
    vals = []
    for r in read_json(path).get("frames", []) if path.is_file() else []:
        v = r.get(key)
        v = v.get(sub) if isinstance(v, dict) and sub is not None else v
        if isinstance(v, (int, float)):
            vals.append(float(v) * scale)
    return round(float(np.mean(vals)), 4) if vals else None


def _complete_records(path: Path, key: str = "frames") -> dict[int, str]:
    """{frame: JSON of its record} of a stage file (to tell kept frames from recomputed ones)."""
    if not path.is_file():
        return {}
    try:
        doc = read_json(path)
    except ValueError:
        return {}
    return {int(r["frame"]): json.dumps(r, sort_keys=True, default=str) for r in doc.get(key, [])
            if isinstance(r, dict) and "frame" in r}


def _pose_stage(inputs: PipelineInputs, layout: SequenceLayout, options: ReconstructOptions, masks_dir: Path,
                progress: Progress | None, images: dict | None = None) -> tuple[dict, int]:
    from hmdo_geom.objpose.track import track_object

    before = _complete_records(layout.poses)
    rep = track_object(inputs.session.root, inputs.working_rig, inputs.template, masks_dir, out=layout.root,
                       hands_dir=layout.root, options=options.pose_options(), seed=options.seed,
                       frames=list(inputs.frames), smoothing=options.pose_smoothing,
                       overlay_frames=options.overlay_frames, resample_masks=inputs.scale != 1.0, images=images,
                       progress=None if progress is None else (lambda d, n: progress("object_pose", d, n)),
                       config={"tool": "hmdo reconstruct"})
    after = _complete_records(layout.poses)
    computed = sum(1 for k in inputs.frames if k in after and before.get(k) != after[k])
    return rep, computed


def _deform_stage(inputs: PipelineInputs, layout: SequenceLayout, options: ReconstructOptions, masks_dir: Path,
                  progress: Progress | None) -> tuple[dict, int, int]:
    from hmdo_geom.dataset import read_object_poses
    from hmdo_geom.deform.track import deform_sequence

    report_path = layout.stage_report("deform")
    before = _complete_records(report_path)
    o = options.deform_options()
    posed = sorted(k for k in read_object_poses(layout.poses) if k in set(inputs.frames))
    if not posed:
        raise ValueError(f"{layout.poses}: no frame has an object pose; nothing to deform")
    rep = deform_sequence(inputs.session.root, inputs.working_rig, inputs.template_dir, poses_path=layout.poses,
                          hands_dir=layout.root, out=layout.root, options=replace(o, frames=tuple(posed)),
                          masks_dir=masks_dir, resample_masks=inputs.scale != 1.0,
                          progress=None if progress is None else (lambda d, n: progress("deform", d, n)))
    after = _complete_records(report_path)
    computed = sum(1 for k in posed if k in after and before.get(k) != after[k])
    return rep, len(posed), computed


# ----------------------------------------------------------------------------------------- the driver
def reconstruct(session_root: str | os.PathLike, rig, template_dir: str | os.PathLike, out: str | os.PathLike,
                options: ReconstructOptions, *, progress: Progress | None = None,
                detect: Callable[[Path], object] | None = None, rig_path: str | os.PathLike | None = None,
                config: dict | None = None) -> ReconstructResult:
    """Reconstruct a capture session into a sequence folder (see the module docstring).

    Parameters
    ----------
    session_root : capture session folder
    rig : Rig or path of ``rig.json`` (cam_from_world, at the images' scale)
    template_dir : template folder (``template.ply`` watertight genus 0, ``graph.npz``)
    out : the sequence folder SEQ (complete frames already there are kept)
    options : ReconstructOptions
    progress : callable(stage, done, total), optional, after each unit of work of a stage (an exception it
        raises stops the run; a rerun resumes)
    detect : callable(session_root) -> Keypoints2D, optional; the detector of ``options.detector`` when
        the library has none of its own (the simulated detector)
    rig_path : the rig file, for the input hashes when ``rig`` is a Rig
    config : extra provenance (e.g. the command line)

    Returns
    -------
    ReconstructResult
    """
    session_root, template_dir = Path(session_root), Path(template_dir)
    if not isinstance(rig, (str, os.PathLike)):
        rig_file = rig_path
    else:
        rig_file = Path(rig)
    inputs = check_inputs(session_root, rig, template_dir, options)
    layout = SequenceLayout(Path(out))
    files = _input_files(session_root, rig_file, template_dir, options)
    prov = provenance("hmdo reconstruct", config={**options.to_dict(), "session": str(session_root),
                                                  "template_dir": str(template_dir), **(config or {})},
                      seed=options.seed, inputs=files)
    _check_manifest(layout, prov)
    layout.root.mkdir(parents=True, exist_ok=True)
    frames = list(inputs.frames)
    prov["versions"] = _versions()
    write_json(layout.manifest, {"stage": "reconstruct", "complete": False, "frames": inputs.span,
                                 "provenance": prov})
    timer = _Timer(layout, {"started_utc": prov["created_utc"], "frames": inputs.span})
    reports: dict = {}
    try:
        absent = inputs.views_record()
        t0 = time.perf_counter()
        log_absent_views("keypoints", inputs)
        kp, kp_path, n_kp = _keypoints_stage(inputs, layout, options, detect, progress)
        timer.record("keypoints", time.perf_counter() - t0, len(frames), n_kp, file=str(kp_path),
                     given=options.keypoints is not None, **absent)

        t0 = time.perf_counter()
        log_absent_views("hand", inputs)
        reports["hand"], n = hand_stage(layout, options, kp, kp_path, prov, progress, rig=inputs.rig,
                                        frames=inputs.frames, fps=inputs.fps)
        timer.record("hand", time.perf_counter() - t0, reports["hand"]["frames"], n,
                     mean_fit_seconds=_stage_mean(layout.stage_report("hand"), "timings_ms", "fit", 1e-3),
                     **absent)

        t0 = time.perf_counter()
        log_absent_views("masks", inputs)
        images: dict = {}  # the working images of the overlay frames, from the masks stage to the pose stage
        masks_dir, n, reports["masks"] = _masks_stage(inputs, layout, options, progress, images)
        timer.record("masks", time.perf_counter() - t0, len(frames), n, folder=str(masks_dir),
                     given=options.masks is not None, **absent)

        t0 = time.perf_counter()
        log_absent_views("object_pose", inputs)
        reports["object_pose"], n = _pose_stage(inputs, layout, options, masks_dir, progress, images)
        images.clear()
        rp = reports["object_pose"]
        timer.record("object_pose", time.perf_counter() - t0, len(frames), n, n_ok=rp["n_ok"],
                     miou_mean=rp["miou_mean"], seconds_first_frame=rp["seconds_initial_mean"],
                     seconds_tracking=rp["seconds_tracking_mean"], **absent)

        t0 = time.perf_counter()
        log_absent_views("deform", inputs)
        reports["deform"], n_posed, n = _deform_stage(inputs, layout, options, masks_dir, progress)
        timer.record("deform", time.perf_counter() - t0, n_posed, n,
                     mean_solve_seconds=_stage_mean(layout.stage_report("deform"), "seconds"), **absent)
    except BaseException:
        timer.write("interrupted")
        raise
    timer.write("complete")
    write_json(layout.manifest, {"stage": "reconstruct", "complete": True, "frames": inputs.span,
                                 "masks": str(masks_dir), "keypoints": str(kp_path), "provenance": prov})
    log.info("reconstructed %d frames into %s", len(frames), layout.root)
    return ReconstructResult(out=layout.root, frames=frames, stages=timer.run["stages"], reports=reports)
