"""Per-sequence object pose: :func:`track_object` runs :func:`estimate_pose` frame by frame and writes
``SEQ/poses.json``, ``SEQ/reports/object_pose.json`` and mask-versus-silhouette overlays.

The first frame (or the first after a failure) is a global search; later frames start from the
previous raw pose. The written pose is temporally smoothed (causal): a blend of the raw estimate with
the constant-velocity prediction from the two previous written poses (``smoothing`` its weight; 0 off),
kept only when it does not cost more than ``smoothing_tolerance`` of mIoU against the masks, so a fast
motion is never smoothed away. Each frame is appended to ``poses.json`` atomically; a rerun skips the
complete frames already there (resume) when the options are unchanged.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from hmdo_geom.dataset import SequenceLayout, provenance, read_poses_document, read_session, write_poses
from hmdo_geom.fileio import read_image, write_json, write_png
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.objpose.estimate import Pose, PoseSearchOptions, estimate_pose
from hmdo_geom.objpose.silhouette import SilhouetteRenderer
from hmdo_geom.rig import Rig

logger = logging.getLogger(__name__)

__all__ = ["read_masks", "mask_frames", "overlay_frames_of", "smooth_pose", "track_object"]

STAGE = "object_pose"


def mask_frames(masks_dir: Path, cameras: list[str], absent: dict[int, list[str]] | None = None) -> list[int]:
    """Frames with a mask PNG for every camera in ``cameras`` that recorded them (sorted).

    Parameters
    ----------
    masks_dir : MASKS folder (``<camera>/<frame:06d>.png``)
    cameras : camera names
    absent : {frame: cameras that did not record it} (:meth:`hmdo_geom.dataset.Session.missing_views`), optional:
        those views need no mask (a frame still needs one mask)
    """
    masks_dir = Path(masks_dir)
    if not masks_dir.is_dir():
        raise FileNotFoundError(f"{masks_dir}: masks folder not found (expected MASKS/<camera>/<frame:06d>.png)")
    present = sorted(p.name for p in masks_dir.iterdir() if p.is_dir())
    absent = absent or {}
    unrecorded = {c for cams in absent.values() for c in cams}  # a camera that missed frames may have no folder
    missing = [c for c in cameras if c not in present and c not in unrecorded]
    if missing:
        raise ValueError(f"{masks_dir}: rig/mask camera mismatch: no mask folder for rig camera(s) "
                         f"{', '.join(missing[:4])} (mask folders: {', '.join(present[:6]) or 'none'})")
    sets = [{int(p.stem) for p in (masks_dir / c).glob("*.png") if p.stem.isdigit()} for c in cameras]
    if not sets:
        return []
    return sorted(k for k in set.union(*sets)
                  if all(k in have or c in absent.get(k, ()) for c, have in zip(cameras, sets, strict=True)))


def read_masks(masks_dir: Path, rig: Rig, frame: int, absent=(), *, resample: bool = False) -> np.ndarray:
    """(V, H, W) bool masks of one frame in rig order, less the cameras named in ``absent`` (views not recorded).

    A mask whose size differs from its rig camera's raises ValueError (rig/mask camera mismatch), unless
    ``resample``: then a mask of the same view at another resolution (e.g. full-resolution masks for a rig at
    the pipeline's working resolution) is resampled to the camera's size
    (:func:`hmdo_geom.segment.resample.resample_mask`).
    """
    return read_mask_labels(masks_dir, rig, frame, absent, resample=resample)[0]


def read_mask_labels(masks_dir: Path, rig: Rig, frame: int, absent=(), *, resample: bool = False
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(object, occluder) (V, H, W) bool of one frame (:func:`read_masks`; the occluder pixels are the mask's
    :data:`~hmdo_geom.dataset.MASK_OCCLUDER` grey: skin seen in front, all False in a plain 0/255 mask)."""
    from hmdo_geom.dataset import decode_mask
    from hmdo_geom.segment.resample import resample_mask

    obj, occ = [], []
    for cam in (c for c in rig if c.name not in absent):
        path = Path(masks_dir) / cam.name / f"{frame:06d}.png"
        m = read_image(path, unchanged=True)
        if m.ndim == 3:
            m = m[..., 0]
        w, h = cam.size_wh
        if m.shape != (h, w) and not resample:
            raise ValueError(f"{path}: mask is {m.shape[1]}x{m.shape[0]} but rig camera {cam.name!r} is {w}x{h} "
                             "(rig/mask camera mismatch)")
        o, c = decode_mask(m)
        obj.append(resample_mask(o, cam.size_wh, where=f"{path}: rig camera {cam.name!r}"))
        occ.append(resample_mask(c, cam.size_wh, where=f"{path}: rig camera {cam.name!r}"))
    return np.stack(obj), np.stack(occ)


def smooth_pose(raw: Pose, history: list[Pose], weight: float) -> Pose:
    """Blend ``raw`` with the constant-velocity prediction from the last two poses of ``history``."""
    if weight <= 0 or len(history) < 2:
        return raw
    a, b = history[-2], history[-1]
    dR = b.R @ a.R.T
    R_pred = dR @ b.R
    t_pred = b.t + (b.t - a.t)
    rots = Rotation.from_matrix(np.stack([raw.R, R_pred]))
    R = Slerp([0.0, 1.0], rots)([weight]).as_matrix()[0]
    return Pose(R=R, t=(1 - weight) * raw.t + weight * t_pred)


def _overlay(image: np.ndarray | None, mask: np.ndarray, sil: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    base = (np.zeros((h, w, 3), np.uint8) if image is None or image.shape[:2] != (h, w)
            else (image[..., :3] * 0.5).astype(np.uint8))
    out = base.copy()
    out[mask & ~sil] = (0, 200, 0)     # mask only: green
    out[sil & ~mask] = (220, 0, 0)     # silhouette only: red
    out[mask & sil] = (230, 230, 60)   # both: yellow
    return out


def track_object(session_root: str | Path, rig: Rig, template: TriMesh, masks_dir: str | Path, *,
                 out: str | Path, hands_dir: str | Path | None = None, options: PoseSearchOptions | None = None,
                 seed: int = 0, frames: list[int] | None = None, smoothing: float = 0.3,
                 smoothing_tolerance: float = 0.002, overlay_frames: int = 3,
                 progress: Callable[[int, int], None] | None = None, config: dict | None = None,
                 resample_masks: bool = False, images: dict | None = None) -> dict:
    """Object pose for every frame of a session.

    Parameters
    ----------
    session_root : capture session (its images back the overlays; its frame count bounds ``frames``)
    rig : Rig at the masks' resolution, or, with ``resample_masks``, at the resolution to search at (the
        overlays are drawn at it); template : TriMesh, object frame
    masks_dir : MASKS/<camera>/<frame:06d>.png (255 object, 64 occluder, 0; :func:`hmdo_geom.dataset.encode_mask`)
    out : SEQ folder
    hands_dir : folder with ``hand/<frame:06d>.ply`` (world frame), optional; SESSION/truth may stand in
    options : PoseSearchOptions; seed : int (frame k uses seed + k)
    frames : frame indices (default: every frame with masks in all views)
    smoothing : weight of the constant-velocity prediction in the written pose (0: off)
    smoothing_tolerance : largest mIoU loss the smoothing may cost before the raw pose is written
    overlay_frames : how many frames (spread over the sequence) get overlays
    progress : callable(done, total), optional
    config : extra provenance (the command line)
    resample_masks : bool, masks at another resolution of the rig's views are resampled to the rig's
        (:func:`read_masks`; the pipeline's working resolution) instead of refused
    images : {(camera, frame): (h, w, 3) uint8 RGB image at the rig's resolution} or None: the overlays' pictures
        where given (the pipeline's masks stage keeps those of :func:`overlay_frames_of`), else decoded from the
        session

    Returns
    -------
    dict: the report written to ``SEQ/reports/object_pose.json``.
    """
    o = options or PoseSearchOptions()
    session_root, masks_dir, out = Path(session_root), Path(masks_dir), Path(out)
    layout = SequenceLayout(out)
    session = read_session(session_root) if (session_root / "manifest.json").is_file() or \
        (session_root / "cams").is_dir() else None
    absent = session.missing_views(range(session.n_frames), rig.names) if session is not None else {}
    frames = _select_frames(masks_dir, rig.names, session, frames, absent)
    _log_absent(absent, frames, len(rig.names))
    cfg = _track_config(o, smoothing=smoothing, smoothing_tolerance=smoothing_tolerance, seed=seed,
                        hands_dir=hands_dir, masks_dir=masks_dir)
    done = _resumable_records(layout, cfg)
    track = _Tracker(rig=rig, template=template, renderer=SilhouetteRenderer(template), options=o, seed=seed,
                     smoothing=smoothing, smoothing_tolerance=smoothing_tolerance, masks_dir=masks_dir,
                     hands_dir=hands_dir, session=session, out=out,
                     overlay_at=overlay_frames_of(frames, overlay_frames), absent=absent,
                     resample_masks=resample_masks, images=images or {})
    records: list[dict] = []
    history: list[Pose] = []
    previous: Pose | None = None
    t_start = time.perf_counter()
    for n, k in enumerate(frames):
        if k in done:
            rec = done[k]
            records.append(rec)
            if rec.get("ok", False):
                previous = Pose(R=np.array(rec["R_raw"]), t=np.array(rec["t_raw"]))
                history.append(Pose(R=np.array(rec["R"]), t=np.array(rec["t"])))
            if progress:
                progress(n + 1, len(frames))
            continue
        rec, previous, history = _track_frame(track, k, previous, history)
        records.append(rec)
        write_poses(layout.poses, records, cfg)
        if progress:
            progress(n + 1, len(frames))
    write_poses(layout.poses, records, cfg)
    report = _report(records, seconds_total=time.perf_counter() - t_start, hands_dir=hands_dir,
                     provenance_=provenance("hmdo object pose", config={**cfg, **(config or {})}, seed=seed))
    write_json(SequenceLayout(out).stage_report(STAGE), report)
    return report


@dataclass(frozen=True, kw_only=True, eq=False)
class _Tracker:
    """The inputs every frame's pose search shares (see :func:`track_object`'s parameters).

    ``overlay_at`` is the set of frame indices that get overlays; ``session`` the capture session or None;
    ``absent`` {frame: cameras that did not record it}: those views are left out of the frame's search;
    ``resample_masks``: masks at another resolution are resampled to the rig's (:func:`read_masks`);
    ``images``: {(camera, frame): image at the rig's resolution} the overlays use instead of the session's files.
    """

    rig: Rig
    template: TriMesh
    renderer: SilhouetteRenderer
    options: PoseSearchOptions
    seed: int
    smoothing: float
    smoothing_tolerance: float
    masks_dir: Path
    hands_dir: str | Path | None
    session: object
    out: Path
    overlay_at: set
    absent: dict
    resample_masks: bool = False
    images: dict | None = None


def _log_absent(absent: dict, frames: list[int], n_cams: int) -> None:
    """One line: the views left out of the selected frames (not recorded by their camera)."""
    n = sum(len(absent.get(k, ())) for k in frames)
    if n:
        logger.debug("object pose: %d of %d view(s) not recorded (missing_frames), left out of %d frame(s)", n,
                     n_cams * len(frames), sum(1 for k in frames if k in absent))


def _select_frames(masks_dir: Path, names: list[str], session, frames: list[int] | None,
                   absent: dict | None = None) -> list[int]:
    """The frames to process: ``frames``, or every frame with a mask in each view that recorded it (within the
    session's).

    Raises
    ------
    ValueError, no frame with every mask, a requested frame lacking one, or nothing left to process
    """
    available = mask_frames(masks_dir, names, absent)
    if not available:
        raise ValueError(f"{masks_dir}: no frame has a mask for every rig camera")
    if frames is None:
        frames = available
        if session is not None:
            frames = [f for f in frames if f < session.n_frames]
    else:
        gone = sorted(set(frames) - set(available))
        if gone:
            raise ValueError(f"{masks_dir}: frames {gone[:5]} lack a mask in some view")
    if not frames:
        raise ValueError(f"{masks_dir}: no frames to process")
    return frames


def _track_config(o: PoseSearchOptions, *, smoothing: float, smoothing_tolerance: float, seed: int,
                  hands_dir, masks_dir: Path) -> dict:
    """The run's configuration as it reads back from poses.json (tuples become lists): resume matches it."""
    cfg = {"options": {k: str(v) if not isinstance(v, (int, float, type(None), tuple)) else v
                       for k, v in asdict(o).items()},
           "smoothing": smoothing, "smoothing_tolerance": smoothing_tolerance, "seed": seed,
           "hands": None if hands_dir is None else str(hands_dir), "masks": str(masks_dir)}
    return json.loads(json.dumps(cfg))


def _resumable_records(layout: SequenceLayout, cfg: dict) -> dict[int, dict]:
    """frame -> the complete records of an earlier run with the same ``cfg`` (none when the options changed)."""
    done: dict[int, dict] = {}
    if layout.poses.is_file():
        old = read_poses_document(layout.poses)
        if old.get("config") == cfg:
            done = {int(f["frame"]): f for f in old["frames"] if f.get("complete")}
        else:
            logger.info("%s: options changed; recomputing every frame", layout.poses)
    return done


def overlay_frames_of(frames: list[int], overlay_frames: int) -> set:
    """The ``overlay_frames`` frames of ``frames`` (in processing order) that get overlays, spread evenly over
    them (first and last included): the set of frame numbers."""
    overlay_at = set(np.unique(np.linspace(0, len(frames) - 1, max(0, overlay_frames)).round().astype(int))
                     .tolist()) if overlay_frames else set()
    return {frames[i] for i in overlay_at}


def _frame_hand(hands_dir, k: int) -> TriMesh | None:
    """The world-frame hand mesh of frame ``k`` (``hands_dir/hand/<k:06d>.ply``, or ``<k:06d>_<side>.ply`` when the
    tracker wrote several sides: merged), or None (warned when missing)."""
    from hmdo_geom.dataset import hand_mesh_paths
    from hmdo_geom.mesh.trimesh import concatenate

    if hands_dir is None:
        return None
    paths = hand_mesh_paths(Path(hands_dir) / "hand", k)
    if paths:
        return concatenate([load_mesh(p) for p in paths])
    logger.warning("%s: no hand mesh for frame %d; no hand occlusion", Path(hands_dir) / "hand" / f"{k:06d}.ply", k)
    return None


def _track_frame(tr: _Tracker, k: int, previous: Pose | None,
                 history: list[Pose]) -> tuple[dict, Pose | None, list[Pose]]:
    """Search frame ``k``'s pose from ``previous`` (None: globally) and smooth it against ``history``.

    Returns
    -------
    (the frame's record, the raw pose the next frame starts from or None, the smoothed poses so far;
    ``history`` is appended to, or a new empty list after a failure)
    """
    gone = tr.absent.get(k, ())
    masks, occluded = read_mask_labels(tr.masks_dir, tr.rig, k, gone, resample=tr.resample_masks)
    hand = _frame_hand(tr.hands_dir, k)
    cams = [c for c in tr.rig if c.name not in gone]
    hist = list(history)
    smoothing = tr.smoothing

    def smoothed(R, t, hist=hist):
        raw = Pose(R=R, t=t)
        sm = smooth_pose(raw, hist, smoothing)
        return [] if sm is raw else [sm]

    res = estimate_pose(cams, masks, tr.template, hand_mesh=hand, previous=previous, options=tr.options,
                        seed=tr.seed + k, renderer=tr.renderer, also_measure=smoothed,
                        occluded=occluded if occluded.any() else None)
    rec = {"frame": k, "complete": True, "ok": res.ok, "reason": res.reason, "initial": previous is None,
           "n_evaluations": res.n_evaluations, "seconds": res.seconds, "fitness": res.fitness,
           "hand": hand is not None}
    if gone:
        rec["absent_views"] = list(gone)
    if not res.ok:
        if np.isfinite(res.t).all():  # the search ran but did not converge: keep its best, flagged
            rec.update({"R_raw": res.R, "t_raw": res.t, "miou_raw": res.miou})
        logger.warning("frame %d: no pose (%s); the next frame searches globally", k, res.reason)
        return rec, None, []
    raw = res.pose
    sm = smooth_pose(raw, history, smoothing)
    miou_sm = float(np.nanmean(res.extra_ious[0])) if res.extra_ious else res.miou
    if sm is not raw and miou_sm < res.miou - tr.smoothing_tolerance:
        sm, miou_sm = raw, res.miou
    rec.update({"R": sm.R, "t": sm.t, "rotvec": sm.rotvec, "miou": miou_sm, "R_raw": raw.R, "t_raw": raw.t,
                "miou_raw": res.miou, "smoothed": sm is not raw,
                "ious": _view_ious(tr.rig, cams, res.ious)})
    history.append(sm)
    if k in tr.overlay_at:
        _write_overlays(tr, k, sm, hand, masks, cams)
    return rec, raw, history


def _view_ious(rig: Rig, cams: list, ious) -> dict:
    """{camera: IoU or None} in rig order (None: not finite, or a view the frame lacks)."""
    by_name = {c.name: (None if not np.isfinite(v) else float(v)) for c, v in zip(cams, ious, strict=True)}
    return {c.name: by_name.get(c.name) for c in rig}


def _write_overlays(tr: _Tracker, k: int, pose: Pose, hand: TriMesh | None, masks, cams) -> None:
    """``SEQ/overlays/pose/<camera>/<k:06d>.png``: the mask and the template's silhouette at ``pose`` over the
    session image (``masks``: (C, H, W) per camera of ``cams``, the rig's cameras that recorded frame ``k``)."""
    sils = tr.renderer.render_pose(cams, pose.R, pose.t, hand_mesh=hand)  # the projected box alone is cast
    for ci, cam in enumerate(cams):
        write_png(tr.out / "overlays" / "pose" / cam.name / f"{k:06d}.png",
                  _overlay(_overlay_image(tr, cam, k), masks[ci], sils[ci]))


def _overlay_image(tr: _Tracker, cam, k: int) -> np.ndarray | None:
    """The picture under an overlay, at ``cam``'s (working) resolution: ``tr.images``' when it has the view,
    else the session's image area-averaged as decoded (:func:`hmdo_geom.segment.resample.read_working_image`);
    None without a session."""
    img = (tr.images or {}).get((cam.name, k))
    if img is not None and (img.shape[1], img.shape[0]) == tuple(cam.size_wh):
        return img
    if tr.session is None:
        return None
    paths = tr.session.frames.get(cam.name, []) if cam.name not in tr.session.videos else []
    if 0 <= k < len(paths) and tr.session.recorded(cam.name, k):
        return read_image(paths[k], size_wh=cam.size_wh)
    img = tr.session.image(cam.name, k)
    if (img.shape[1], img.shape[0]) != tuple(cam.size_wh):  # the working resolution's picture
        import cv2

        img = cv2.resize(img, cam.size_wh, interpolation=cv2.INTER_AREA)
    return img


def _report(records: list[dict], *, seconds_total: float, hands_dir, provenance_: dict) -> dict:
    """The stage report: counts, mean mIoU (raw and written) and seconds per initial / tracked frame."""
    ok = [r for r in records if r.get("ok")]
    first = [r for r in ok if r["initial"]]
    later = [r for r in ok if not r["initial"]]
    return {
        "stage": STAGE, "n_frames": len(records), "n_ok": len(ok),
        "miou_mean": float(np.mean([r["miou"] for r in ok])) if ok else None,
        "miou_raw_mean": float(np.mean([r["miou_raw"] for r in ok])) if ok else None,
        "seconds_initial_mean": float(np.mean([r["seconds"] for r in first])) if first else None,
        "seconds_tracking_mean": float(np.mean([r["seconds"] for r in later])) if later else None,
        "seconds_total": seconds_total,
        "hands": None if hands_dir is None else str(hands_dir),
        "frames": [{k: r.get(k) for k in ("frame", "ok", "reason", "initial", "miou", "miou_raw", "fitness",
                                          "seconds", "n_evaluations", "smoothed", "hand")}
                   | ({"absent_views": r["absent_views"]} if r.get("absent_views") else {}) for r in records],
        "provenance": provenance_,
    }


def load_template(path: str | Path) -> TriMesh:
    """The template mesh of a template folder (its ``template.ply``) or a mesh file; one-line errors."""
    path = Path(path)
    if path.is_dir():
        path = path / "template.ply"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: template mesh not found")
    try:
        mesh = load_mesh(path)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{path}: template does not load: {str(exc).splitlines()[0]}") from None
    if mesh.n_faces == 0:
        raise ValueError(f"{path}: template has no faces (a mesh is expected, got a point cloud)")
    return mesh
