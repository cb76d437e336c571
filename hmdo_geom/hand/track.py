"""The hand-tracking driver (§4.1): triangulate → fit → smooth → skin, per frame and per hand.

For every hand side present in the keypoints (top-down: each side is tracked on its own):

1. Triangulate all frames at once (Eq. 1, :func:`~hmdo_geom.hand.triangulate.triangulate`: views with
   confidence ≥ 0.6, confidence-weighted DLT, RANSAC over views).
2. Per frame, check the evidence: ``hidden`` when fewer than ``min_views`` views see the hand (a view
   sees it with ≥ ``min_view_keypoints`` confident keypoints), ``missing_keypoints`` when fewer than
   ``min_keypoints`` keypoints were triangulated, ``nan`` when non-finite values reach the fit.
3. Fit θ (Eq. 2–3, :func:`~hmdo_geom.hand.fit.fit_hand`) from the previous frame's fit, or by palm
   alignment on the first frame and after ``reinit_after`` frames without one; a warm start whose
   reprojection error is high is retried from the palm. ``fit_failed`` or ``high_reprojection``
   (median over views of the mean error relative to the hand's projected box) flag the frame.
4. Smooth θ with a One-Euro filter (:mod:`~hmdo_geom.hand.smooth`) and skin the mesh (Eq. 4).

A flagged frame never yields a silent zero hand: it holds the previous pose (``status = "held"``) or,
with no previous pose, is skipped (``status = "skipped"``, no mesh); its flags say why.

Outputs (``SEQ`` = :class:`~hmdo_geom.dataset.SequenceLayout`): ``SEQ/hand/<frame:06d>.ply`` (world
frame; ``<frame:06d>_<side>.ply`` when several hands are tracked), ``SEQ/hand/track.json`` (per frame θ,
joints (16, 3), keypoints (21, 3), triangulated keypoints, errors, flags, timings, the filter state;
per hand the model side and shape), ``SEQ/reports/hand.json`` (per-frame metrics and a summary) and
``SEQ/hand/manifest.json`` (provenance). Reruns keep the frames already written (mesh and entry) when
the configuration and the frame's detections are unchanged, and continue from the filter state stored
with the last kept frame (frames after the first recomputed one are recomputed too).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.fileio import read_json, write_json
from hmdo_geom.hand.fit import FitOptions, HandFit, fit_hand
from hmdo_geom.hand.keypoint_definition import DEFINITIONS, definition_for_detector
from hmdo_geom.hand.kp2d import Keypoints2D
from hmdo_geom.hand.model import HandModel
from hmdo_geom.hand.triangulate import Triangulation, TriangulationOptions, triangulate

logger = logging.getLogger(__name__)

TRACK_SCHEMA_VERSION = 1
#: flags that stop a frame from being fitted or accepted (the frame holds the previous pose)
FLAGS = ("hidden", "missing_keypoints", "nan", "fit_failed", "high_reprojection")


@dataclass(frozen=True, kw_only=True)
class TrackOptions:
    """Options of :func:`track_hands`.

    Attributes
    ----------
    triangulation : TriangulationOptions (Eq. 1; confidence threshold 0.6, RANSAC on)
    fit : FitOptions (Eq. 2–3)
    smoothing : OneEuroOptions of the filter (:mod:`hmdo_geom.hand.smooth`), None: :func:`default_smoothing`
    smooth : bool, apply the temporal filter (False: the raw per-frame fit)
    min_views : int, fewer views seeing the hand flags the frame ``hidden``
    min_view_keypoints : int, a view sees the hand with at least this many confident keypoints
    min_keypoints : int, fewer triangulated keypoints flags the frame ``missing_keypoints``
    max_reprojection_rel : float, median over views of the mean reprojection error (less 3 σ of the fit's
        ``sigma_px``) divided by the diagonal of the hand's projected keypoint box, above which a frame is
        flagged ``high_reprojection``
    reinit_after : int, frames without an accepted fit after which the fit restarts from the palm
    checkpoint_every : int, frames between rewrites of ``track.json``
    write_meshes : bool
    sides_from_3d : bool, first give every view's detection the side of the 3D hand it fits
        (:func:`hmdo_geom.hand.detect.multiview.relabel_by_3d`): a detector that labels each image on its own
        swaps left and right in some views (MediaPipe: 11 % of the views of a rendered session,
        ``benchmarks/detector_statistics.py``); such a view would start a hand of the other side
    keypoint_definition : str, what the detections' keypoints are (:mod:`hmdo_geom.hand.keypoint_definition`):
        ``"auto"`` (from the keypoints' backend and model:
        :func:`~hmdo_geom.hand.keypoint_definition.definition_for_detector`; MediaPipe's, and the honest
        simulated detector's which imitates it, are ``"mediapipe"``, anything else ``"model"``), ``"model"`` or
        ``"mediapipe"``; it replaces ``fit.keypoint_definition``
    """

    triangulation: TriangulationOptions = field(default_factory=TriangulationOptions)
    fit: FitOptions = field(default_factory=FitOptions)
    smoothing: object | None = None
    smooth: bool = True
    min_views: int = 2
    min_view_keypoints: int = 6
    min_keypoints: int = 8
    max_reprojection_rel: float = 0.1
    reinit_after: int = 5
    checkpoint_every: int = 10
    write_meshes: bool = True
    sides_from_3d: bool = True
    keypoint_definition: str = "auto"

    def __post_init__(self) -> None:
        if self.keypoint_definition != "auto" and self.keypoint_definition not in DEFINITIONS:
            raise ValueError(f"TrackOptions.keypoint_definition: expected auto or one of {', '.join(DEFINITIONS)}, "
                             f"got {self.keypoint_definition!r}")
        if self.min_views < 2:
            raise ValueError(f"TrackOptions.min_views: expected at least 2, got {self.min_views}")
        if self.min_keypoints < 3 or self.min_view_keypoints < 1:
            raise ValueError("TrackOptions: min_keypoints must be ≥ 3 and min_view_keypoints ≥ 1")
        if self.max_reprojection_rel <= 0 or self.checkpoint_every < 1 or self.reinit_after < 0:
            raise ValueError("TrackOptions: max_reprojection_rel, checkpoint_every must be positive")


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackSummary:
    """What :func:`track_hands` did, per hand side: ``{side: {"tracked", "held", "skipped", "resumed", ...}}``."""

    hands: dict
    track_path: Path
    report_path: Path


# ----------------------------------------------------------------------------------------- helpers
def _jsonable(a) -> list | float | None:
    """Arrays as nested lists with None for non-finite values (strict JSON)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0:
        return float(a) if np.isfinite(a) else None
    return [_jsonable(x) for x in a] if a.ndim > 1 else [float(x) if np.isfinite(x) else None for x in a]


def _array(x, shape=None) -> np.ndarray:
    a = np.array([[np.nan if v is None else v for v in row] for row in x] if x and isinstance(x[0], list)
                 else [np.nan if v is None else v for v in x], dtype=np.float64)
    return a.reshape(shape) if shape is not None else a


def default_smoothing():
    """The tracker's One-Euro options for θ: responsive (interactions move fingertips up to ~3 m/s).

    ``min_cutoff_hz = 3`` (at rest and 110 fps α = 0.15: jitter / 3.5, lag 53 ms), ``beta`` 10 per rad/s
    for angles and 100 per m/s for the translation, and ``d_cutoff_hz = 50`` so the speed estimate (hence
    the cutoff) follows a fast press within a frame or two. B1's :meth:`OneEuroOptions.for_hand_pose`
    defaults (1 Hz speed cutoff) lag a 12-frame squeeze by ~15 mm; these by ~1 mm (measured on
    ``/tmp/fixtures/squeeze_tiger``, raw fit 1.0 mm).
    """
    from hmdo_geom.hand.smooth import OneEuroOptions

    return OneEuroOptions.for_hand_pose(HandModel.n_params(), min_cutoff_hz=3.0, beta_angle=10.0,
                                        beta_translation=100.0, d_cutoff_hz=50.0)


def _new_filter(options, fps: float):
    """A One-Euro filter of θ (options: :func:`default_smoothing` when None)."""
    from hmdo_geom.hand.smooth import OneEuroFilter

    return OneEuroFilter(options if options is not None else default_smoothing(), fps)


def _filter_from_state(state):
    from hmdo_geom.hand.smooth import OneEuroFilter

    return OneEuroFilter.from_state(state)


def _config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _input_hash(points: np.ndarray, confidence: np.ndarray) -> str:
    """Hash of one frame's detections: a kept frame must have been made from the same keypoints."""
    return hashlib.sha1(np.ascontiguousarray(points).tobytes() + np.ascontiguousarray(confidence).tobytes()
                        ).hexdigest()[:16]


def _hand_box_px(cameras: Sequence[Camera], keypoints: np.ndarray) -> np.ndarray:
    """(V,) diagonal of each view's box around the projected keypoints, pixels."""
    out = np.empty(len(cameras))
    for v, cam in enumerate(cameras):
        uv, _ = cam.project(keypoints)
        out[v] = float(np.hypot(*np.ptp(uv, axis=0)))
    return out


def relative_reprojection(cameras: Sequence[Camera], fit: HandFit, sigma_px: float = 0.0) -> float:
    """Median over views (with detections) of the mean reprojection error over the hand-box diagonal.

    With ``sigma_px`` (the detector noise) the error is first reduced by ``3 σ`` (never below 0), so a
    noisy but consistent frame is not mistaken for a bad fit.
    """
    e = fit.reprojection_error_px
    ok = np.isfinite(e)
    if not ok.any():
        return float("nan")
    box = _hand_box_px(cameras, fit.keypoints)
    return float(np.median(np.maximum(e[ok] - 3.0 * sigma_px, 0.0) / np.maximum(box[ok], 1e-9)))


# ----------------------------------------------------------------------------------------- one hand
class _HandTracker:
    """Per-side state: the last accepted fit, the filter and the frames written."""

    def __init__(self, side: str, model: HandModel, shape, cameras, fps: float, o: TrackOptions) -> None:
        self.side, self.model, self.shape, self.cameras, self.fps, self.o = side, model, shape, cameras, fps, o
        self.filter = None
        self.last_raw: np.ndarray | None = None
        self.last_out: np.ndarray | None = None
        self.since_fit = 0

    def restore(self, entry: dict) -> None:
        if entry.get("theta_raw") is not None and entry.get("status") == "tracked":
            self.last_raw = _array(entry["theta_raw"])
            self.since_fit = 0
        elif self.last_raw is not None:
            self.since_fit += 1
        if entry.get("theta") is not None:
            self.last_out = _array(entry["theta"])
        if self.o.smooth and entry.get("filter_state") is not None:
            self.filter = _filter_from_state(entry["filter_state"])

    def _fit(self, pts, conf, kp3d, used, theta0) -> HandFit:
        return fit_hand(self.model, self.cameras, pts, conf, kp3d, theta0=theta0, shape=self.shape,
                        view_mask=used, options=self.o.fit)

    def step(self, frame: int, pts: np.ndarray, conf: np.ndarray, tri: Triangulation, fi: int) -> dict:
        o = self.o
        t0 = time.perf_counter()
        flags: list[str] = []
        thr = o.fit.min_confidence
        valid = np.isfinite(pts).all(axis=2) & (conf >= thr)
        n_seeing = int(np.sum(valid.sum(axis=1) >= o.min_view_keypoints))
        kp3d = tri.points[fi]
        ok3 = tri.ok[fi]
        n_tri = int(ok3.sum())
        if n_seeing < o.min_views:
            flags.append("hidden")
        elif n_tri < o.min_keypoints:
            flags.append("missing_keypoints")
        if np.any(~np.isfinite(kp3d[ok3])):
            flags.append("nan")
        # detections of triangulated keypoints: their inlier views; of the others: any confident view
        mask = np.where(ok3[None, :], tri.used[fi], True)
        fit = None
        retried = False
        if not flags:
            theta0 = self.last_raw if (self.last_raw is not None and self.since_fit <= o.reinit_after) else None
            fit = self._fit(pts, conf, kp3d, mask, theta0)
            rel = relative_reprojection(self.cameras, fit, o.fit.sigma_px) if fit.n_iterations else float("inf")
            if theta0 is not None and not rel <= o.max_reprojection_rel:
                alt = self._fit(pts, conf, kp3d, mask, None)
                rel_alt = relative_reprojection(self.cameras, alt, o.fit.sigma_px) if alt.n_iterations else float("inf")
                retried = True
                if rel_alt < rel:
                    fit, rel = alt, rel_alt
            if not np.all(np.isfinite(fit.theta)) or not np.all(np.isfinite(fit.keypoints)):
                flags.append("nan")
            elif fit.n_iterations == 0:
                flags.append("fit_failed")
            elif not rel <= o.max_reprojection_rel:
                flags.append("high_reprojection")
        t_fit = time.perf_counter() - t0
        t1 = time.perf_counter()
        state = None
        if not flags:
            theta_raw = fit.theta
            if o.smooth:
                if self.filter is None:
                    self.filter = _new_filter(o.smoothing, self.fps)
                theta = np.asarray(self.filter.step(theta_raw, frame / self.fps), dtype=np.float64)
                theta = self.model.clamp(theta)
                state = self.filter.state()
            else:
                theta = theta_raw
            self.last_raw, self.last_out, self.since_fit = theta_raw, theta, 0
            status = "tracked"
        else:
            self.since_fit += 1
            theta_raw = fit.theta if fit is not None else None
            theta = self.last_out
            status = "held" if theta is not None else "skipped"
            state = self.filter.state() if (o.smooth and self.filter is not None) else None
            logger.info("frame %d (%s hand): %s -> %s", frame, self.side, ", ".join(flags), status)
        t_smooth = time.perf_counter() - t1
        entry = {"frame": int(frame), "status": status, "flags": flags, "n_views_seeing": n_seeing,
                 "n_triangulated": n_tri,
                 "keypoints_triangulated": _jsonable(kp3d), "triangulated_views": tri.n_views[fi].tolist(),
                 "triangulation_error_px": _jsonable(tri.reprojection_error_px[fi]),
                 "theta": None, "theta_raw": None if theta_raw is None else _jsonable(theta_raw),
                 "joints": None, "keypoints": None, "filter_state": state}
        if fit is not None:
            entry["fit"] = {"init": fit.init, "iterations": fit.n_iterations, "converged": fit.converged,
                            "reason": fit.reason, "retried_from_palm": retried, "n_observations": fit.n_observations,
                            "reprojection_error_px": _jsonable(fit.reprojection_error_px),
                            "mean_reprojection_px": _jsonable(fit.mean_reprojection_px),
                            "keypoint_error_mm": _jsonable(fit.keypoint_error_m * 1e3)}
        t2 = time.perf_counter()
        mesh = None
        if theta is not None:
            fk = self.model.forward(theta, shape=self.shape)
            entry.update(theta=_jsonable(theta), joints=_jsonable(fk.joints), keypoints=_jsonable(fk.keypoints))
            if o.write_meshes:
                mesh = self.model.posed_mesh(fk)
        entry["timings_ms"] = {"fit": 1e3 * t_fit, "smooth": 1e3 * t_smooth, "mesh": 1e3 * (time.perf_counter() - t2)}
        entry["_mesh"] = mesh
        return entry


# ----------------------------------------------------------------------------------------- the driver
def _load_previous(path: Path, cfg_hash: str) -> dict[str, list[dict]]:
    if not path.is_file():
        return {}
    try:
        doc = read_json(path)
    except ValueError as exc:
        logger.warning("%s unreadable (%s): tracking from scratch", path, exc)
        return {}
    if doc.get("config_hash") != cfg_hash:
        logger.info("%s was made with another configuration: tracking from scratch", path)
        return {}
    return {h["hand"]: h.get("frames", []) for h in doc.get("hands", [])}


def resolve_keypoint_definition(options: TrackOptions, keypoints: Keypoints2D) -> TrackOptions:
    """``options`` with the fit's keypoint definition set from ``options.keypoint_definition`` (``"auto"``:
    from the keypoints' backend and model name)."""
    name = options.keypoint_definition
    if name == "auto":
        name = definition_for_detector(keypoints.backend, keypoints.model)
        logger.info("keypoint definition %r (detections from %s%s)", name, keypoints.backend,
                    f", {keypoints.model}" if keypoints.model else "")
    return replace(options, fit=replace(options.fit, keypoint_definition=name))


def track_hands(cameras: Sequence[Camera], keypoints: Keypoints2D, out: str | Path, *,
                model: HandModel | None = None, shapes: dict | None = None, sides: Sequence[str] | None = None,
                frames: Sequence[int] | None = None, fps: float = 110.0, options: TrackOptions | None = None,
                provenance: dict | None = None, progress: Callable[[int, int], None] | None = None) -> TrackSummary:
    """Track every hand of ``keypoints`` through the frames and write the sequence's hand outputs.

    Parameters
    ----------
    cameras : V cameras (the rig, at the keypoint images' scale) in the order of ``keypoints.cameras``
    keypoints : Keypoints2D (see :mod:`hmdo_geom.hand.kp2d`); :meth:`Keypoints2D.for_cameras` orders them
    out : the sequence folder SEQ
    model : HandModel of either side (mirrored for the other); default :meth:`HandModel.build`
    shapes : ``{side: (16,) shape}``, the subjects' personalised shapes (None: the model's own)
    sides : hand sides to track (default: all present in ``keypoints``)
    frames : frame numbers to track (default: all of ``keypoints``)
    fps : float, frame rate of the capture (the filter's time base), Hz
    options : TrackOptions
    provenance : dict written to ``SEQ/hand/manifest.json``
    progress : callable(done, total), optional

    Returns
    -------
    TrackSummary
    """
    o = options or TrackOptions()
    o = resolve_keypoint_definition(o, keypoints)
    cams = list(cameras)
    if [c.name for c in cams] != list(keypoints.cameras):
        raise ValueError(f"track_hands: rig/keypoint camera mismatch: rig cameras {[c.name for c in cams]}, "
                         f"keypoint cameras {list(keypoints.cameras)} (use Keypoints2D.for_cameras)")
    if o.sides_from_3d:
        from hmdo_geom.hand.detect.multiview import relabel_by_3d

        keypoints, changed = relabel_by_3d(keypoints, cams)
        if changed:
            logger.info("%d view detection(s) took the side of the 3D hand they fit, or fit none and were left out",
                        changed)
        if sides is not None and any(s not in keypoints.hands for s in sides):
            logger.info("sides %s: %s not seen by two views in any frame", list(sides),
                        [s for s in sides if s not in keypoints.hands])
            sides = [s for s in sides if s in keypoints.hands]
    sides = list(keypoints.hands if sides is None else sides)
    for s in sides:
        keypoints.hand_index(s)
    if not sides:
        raise ValueError("track_hands: the keypoints hold no hand")
    kp = keypoints if frames is None else keypoints.for_frames(frames)
    layout = SequenceLayout(Path(out))
    hand_dir = layout.hand_track.parent
    hand_dir.mkdir(parents=True, exist_ok=True)
    track_path = layout.hand_track
    report_path = layout.stage_report("hand")
    base = model if model is not None else HandModel.build("right")
    models = {s: (base if base.side == s else base.mirrored()) for s in sides}
    shapes = dict(shapes or {})
    cfg = {"track": asdict(o), "fps": fps, "cameras": [(c.name, c.K.tolist(), c.R.tolist(), c.t.tolist())
                                                        for c in cams],
           "shapes": {s: None if shapes.get(s) is None else np.asarray(shapes[s]).tolist() for s in sides},
           "model": {s: (len(models[s].vertices), float(np.sum(models[s].joints))) for s in sides}}
    cfg_hash = _config_hash(cfg)
    previous = _load_previous(track_path, cfg_hash)
    results: dict[str, list[dict]] = {}
    summary: dict[str, dict] = {}
    run = _TrackRun(cams=cams, kp=kp, layout=layout, models=models, shapes=shapes, fps=fps, options=o,
                    multi=len(sides) > 1, progress=progress, total=len(kp.frames) * len(sides),
                    write_track=partial(_write_track, track_path, cfg, cfg_hash, fps, cams, models, sides, results))
    done = 0
    for s in sides:
        summary[s], done = _track_side(run, s, previous.get(s, []), results, done)
    run.write_track(final=True)
    _write_report(report_path, results, summary)
    write_json(hand_dir / "manifest.json", {"stage": "hand", "config_hash": cfg_hash,
                                            "provenance": provenance or {}})
    return TrackSummary(hands=summary, track_path=track_path, report_path=report_path)


@dataclass(frozen=True, kw_only=True, eq=False)
class _TrackRun:
    """What tracking each hand side shares (see :func:`track_hands`' parameters).

    ``multi``: more than one side (hand meshes are named by side); ``total``: frames × sides, for
    ``progress``; ``write_track(final=False)``: rewrites ``SEQ/hand/track.json`` from the results so far.
    """

    cams: list
    kp: Keypoints2D
    layout: SequenceLayout
    models: dict
    shapes: dict
    fps: float
    options: TrackOptions
    multi: bool
    progress: Callable[[int, int], None] | None
    total: int
    write_track: Callable[..., None]


def _write_track(track_path: Path, cfg: dict, cfg_hash: str, fps: float, cams: list, models: dict,
                 sides: list[str], results: dict[str, list[dict]], final: bool = False) -> None:
    """Write ``track.json``: every side's model, shape and frame entries so far (``complete``: ``final``)."""
    doc = {"schema_version": TRACK_SCHEMA_VERSION, "units": "metres", "mode": "anatomical",
           "parameterisation": "theta[0:3] global rotvec about the rest wrist, theta[3:6] translation (m), "
                               "theta[6:] anatomical angles (rad), see hmdo_geom.hand.model",
           "frame": "world", "fps": fps, "config_hash": cfg_hash, "cameras": [c.name for c in cams],
           "complete": final,
           "hands": [{"hand": s, "model": {"side": models[s].side, "n_vertices": len(models[s].vertices),
                                            "source": (models[s].metadata or {}).get("source")},
                      "shape": cfg["shapes"][s], "frames": results.get(s, [])} for s in sides]}
    write_json(track_path, doc)


def _track_side(run: _TrackRun, s: str, previous: list[dict], results: dict[str, list[dict]],
                done: int) -> tuple[dict, int]:
    """Triangulate and track hand side ``s`` through the frames, resuming the leading frames of an earlier run
    whose inputs are unchanged; writes its meshes and sets ``results[s]``.

    Parameters
    ----------
    run : _TrackRun
    s : str, the side
    previous : list of dict, the side's entries of an earlier run with the same configuration
    results : dict side -> frame entries, updated in place
    done : int, frames done so far over every side (for ``run.progress``)

    Returns
    -------
    (the side's summary: counts per status, frames, triangulation, flags; the updated ``done``)
    """
    from hmdo_geom.mesh.io import save_mesh

    o, kp, cams, shapes = run.options, run.kp, run.cams, run.shapes
    hi = kp.hand_index(s)
    pts_all, conf_all = kp.points[:, :, hi], kp.confidence[:, :, hi]
    t0 = time.perf_counter()
    tri = triangulate(cams, pts_all, conf_all, o.triangulation)
    t_tri = (time.perf_counter() - t0) / max(len(kp.frames), 1)
    trk = _HandTracker(s, run.models[s], None if shapes.get(s) is None else np.asarray(shapes[s], float), cams,
                       run.fps, o)
    old = {int(e["frame"]): e for e in previous}
    results[s] = []
    counts = {"tracked": 0, "held": 0, "skipped": 0, "resumed": 0}
    resuming = True
    for fi, frame in enumerate(kp.frames):
        frame = int(frame)
        ply = run.layout.hand(frame, s if run.multi else "")
        e = old.get(frame)
        h_in = _input_hash(pts_all[fi], conf_all[fi])
        if resuming and e is not None and e.get("input_hash") == h_in and (e.get("status") == "skipped"
                                                                              or ply.is_file()):
            trk.restore(e)
            results[s].append(e)
            counts["resumed"] += 1
            counts[e["status"]] += 1
        else:
            resuming = False
            entry = trk.step(frame, pts_all[fi], conf_all[fi], tri, fi)
            entry["timings_ms"]["triangulate"] = 1e3 * t_tri
            entry["input_hash"] = h_in
            mesh = entry.pop("_mesh")
            if mesh is not None:
                save_mesh(ply, mesh)
            elif ply.is_file():
                ply.unlink()
            results[s].append(entry)
            counts[entry["status"]] += 1
            # checkpoints every `checkpoint_every` frames, spaced out on long runs (the file is rewritten whole)
            if len(results[s]) % max(o.checkpoint_every, len(results[s]) // 10) == 0:
                run.write_track()
        done += 1
        if run.progress is not None:
            run.progress(done, run.total)
    summary = {**counts, "frames": len(kp.frames), "triangulation": tri.summary(),
               "flags": {f: sum(f in e["flags"] for e in results[s]) for f in FLAGS}}
    # frames of an earlier run (same configuration) outside this run's selection stay in track.json
    this = {int(f) for f in kp.frames}
    kept = [e for f, e in old.items() if f not in this]
    if kept:
        results[s] = sorted(results[s] + kept, key=lambda e: int(e["frame"]))
    return summary, done


def _write_report(path: Path, results: dict[str, list[dict]], summary: dict) -> None:
    rows = []
    for s, entries in results.items():
        for e in entries:
            f = e.get("fit") or {}
            rows.append({"frame": e["frame"], "hand": s, "status": e["status"], "flags": e["flags"],
                         "n_views_seeing": e["n_views_seeing"], "n_triangulated": e["n_triangulated"],
                         "mean_reprojection_px": f.get("mean_reprojection_px"),
                         "keypoint_error_mm": f.get("keypoint_error_mm"), "fit_iterations": f.get("iterations"),
                         "timings_ms": e.get("timings_ms")})
    fit_ms = [r["timings_ms"]["fit"] for r in rows if r["timings_ms"] and r["status"] == "tracked"]
    rep = [r["mean_reprojection_px"] for r in rows if r["mean_reprojection_px"] is not None]
    write_json(path, {"stage": "hand", "frames": rows, "summary": {
        "hands": summary, "mean_fit_ms": float(np.mean(fit_ms)) if fit_ms else None,
        "mean_reprojection_px": float(np.mean(rep)) if rep else None}})


def read_track(path: str | Path) -> dict:
    """Read ``SEQ/hand/track.json``: ``{side: {"frames" (F,), "theta" (F, 28), "joints" (F, 16, 3),
    "keypoints" (F, 21, 3), "status" [str], "flags" [[str]]}}`` (NaN where a frame was skipped)."""
    path = Path(path)
    if path.is_dir():
        path = SequenceLayout(path).hand_track
    doc = read_json(path)
    if not isinstance(doc, dict) or doc.get("schema_version") != TRACK_SCHEMA_VERSION or "hands" not in doc:
        raise ValueError(f"{path}: expected a hand track (schema_version {TRACK_SCHEMA_VERSION} with hands)")
    out = {}
    for h in doc["hands"]:
        fr = h["frames"]
        n = len(fr)

        def stack(key, shape, fr=fr, n=n):
            a = np.full((n, *shape), np.nan)
            for i, e in enumerate(fr):
                if e.get(key) is not None:
                    a[i] = _array(e[key], shape)
            return a

        out[h["hand"]] = {"frames": np.array([e["frame"] for e in fr], dtype=np.int64),
                          "theta": stack("theta", (HandModel.n_params(),)), "joints": stack("joints", (16, 3)),
                          "keypoints": stack("keypoints", (21, 3)), "status": [e["status"] for e in fr],
                          "flags": [e["flags"] for e in fr], "shape": h.get("shape")}
    return out


__all__ = ["FLAGS", "TrackOptions", "TrackSummary", "default_smoothing", "read_track", "relative_reprojection",
           "track_hands"]
