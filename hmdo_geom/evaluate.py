"""Evaluation of a reconstructed sequence against a synthetic session's ground truth (paper §5).

:func:`evaluate_sequence` computes every metric whose inputs are present (a partial ``SEQ`` — only hands,
or hands and poses — is evaluated on what it has), per frame and summarised:

- **hand**: joint error (MPJPE over the 16 joints and over the 21 keypoints, mm) against
  ``truth/hand_poses.json``; jitter of the keypoints (mean acceleration, mm/s²), with the truth's own;
- **object pose**: rotation error (deg) and translation error (mm) of ``SEQ/poses.json`` against
  ``truth/object_poses.json``;
- **object shape**: true vertex error (mm) of ``SEQ/object/<frame>.ply`` against the true deformed
  object (``truth/object/<frame>.ply``, object frame, placed in the world by the true pose), over all
  vertices and over the true contact region (vertices the true deformation moved by more than 1 mm);
  the same for the rigidly posed template (what the deformation stage improves on) when the template
  has the truth's topology, and for the true deformed shape placed by the ESTIMATED pose (the pose bound:
  what a perfect deformation under the pipeline's pose would reach); the frames in which the deformation
  is worse than rigid by more than 0.5 mm; object vertex jitter (mm/s²);
- **masks**: IoU per view of the reconstructed object's visible silhouette (the reconstructed hand
  occluding, :func:`hmdo_geom.metrics.mask_iou`) with ``truth/masks`` — mIoU per view and overall;
- **interaction**: intersection volume (cm³) and penetration depth (mm) of the reconstructed hand and
  object (the truth's, of the true meshes, beside them: the synthetic contact leaves a fraction of a
  millimetre), and the contact ratio (fraction of frames in contact), with the truth's.

The object of a frame is the deformed mesh when ``SEQ/object/`` has it, else the template (from the
manifest's template folder, or ``truth/object.ply``) rigidly posed by ``SEQ/poses.json``.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.fileio import read_json

log = logging.getLogger(__name__)

__all__ = ["EvaluateOptions", "evaluate_sequence", "markdown_table", "rotation_error_deg"]


@dataclass(frozen=True, kw_only=True)
class EvaluateOptions:
    """Options of :func:`evaluate_sequence`.

    Attributes
    ----------
    voxel_mm : float, voxel edge of the intersection volume
    contact_threshold_mm : float, hand–object distance counted as contact (contact ratio)
    region_threshold_mm : float, true displacement above which a vertex is in the contact region
    worse_margin_mm : float, a frame's contact-region error above the rigid template's by more than this counts
        as worse than rigid (``contact_frames_worse_than_rigid``)
    working_width : int or None, pixels: the mask mIoU is measured on views at most this wide (the truth rig
        scaled, the true masks area-averaged, :func:`hmdo_geom.segment.resample.resample_mask`; the pipeline's
        own working resolution, ``ReconstructOptions.working_width``); None: at the truth's full resolution
        (``hmdo evaluate --working-width 0``). 512×384 truth is measured as it is either way.
    """

    voxel_mm: float = 1.0
    contact_threshold_mm: float = 2.0
    region_threshold_mm: float = 1.0
    worse_margin_mm: float = 0.5
    working_width: int | None = 512


def rotation_error_deg(R_pred: np.ndarray, R_true: np.ndarray) -> float:
    """Angle of ``R_pred @ R_true.T``, degrees."""
    c = (np.trace(np.asarray(R_pred) @ np.asarray(R_true).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _finite_mean(values) -> float | None:
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else None


def _truth_hands(truth: Path) -> dict[str, dict[int, dict]]:
    path = truth / "hand_poses.json"
    if not path.is_file():
        return {}
    doc = read_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("hands"), list):
        raise ValueError(f"{path}: hands: expected a list of per-hand frame lists")
    return {h["hand"]: {int(f["frame"]): f for f in h.get("frames", [])} for h in doc["hands"]}


def _truth_poses(truth: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    path = truth / "object_poses.json"
    if not path.is_file():
        return {}
    return {int(f["frame"]): (np.asarray(f["R"], float), np.asarray(f["t"], float)) for f in read_json(path)["frames"]}


def _hand_meshes(folder: Path, frame: int):
    """The hand meshes of a frame merged into one body (None when there is none)."""
    from hmdo_geom.dataset import hand_mesh_paths
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.mesh.trimesh import concatenate

    meshes = [load_mesh(p) for p in hand_mesh_paths(folder, frame)]
    return concatenate(meshes) if meshes else None


def _template(seq_root: Path, truth: Path):
    """The template used by the reconstruction (manifest's template folder) or ``truth/object.ply``."""
    from hmdo_geom.mesh.io import load_mesh

    man = seq_root / "manifest.json"
    if man.is_file():
        tdir = read_json(man).get("provenance", {}).get("config", {}).get("template_dir")
        if tdir and (Path(tdir) / "template.ply").is_file():
            return load_mesh(Path(tdir) / "template.ply")
    p = truth / "object.ply"
    return load_mesh(p) if p.is_file() else None


def _load_masks(truth: Path, cams, frame: int) -> np.ndarray | None:
    from hmdo_geom.fileio import read_image

    out = []
    for c in cams:
        p = truth / "masks" / c.name / f"{frame:06d}.png"
        if not p.is_file():
            return None
        m = read_image(p, unchanged=True)
        out.append((m if m.ndim == 2 else m[..., 0]) > 127)
    return np.stack(out)


def _at_working_resolution(cams: list, masks: np.ndarray, working_width: int | None) -> tuple[list, np.ndarray]:
    """The cameras and (V, H, W) bool masks at the working resolution (themselves when no wider)."""
    from hmdo_geom.segment.resample import resample_mask, working_scale

    scale = working_scale([c.size_wh for c in cams], working_width)
    if scale == 1.0:
        return cams, masks
    cams = [c.scaled(scale) for c in cams]
    return cams, np.stack([resample_mask(m, c.size_wh) for m, c in zip(masks, cams, strict=True)])


def evaluate_sequence(seq: str | os.PathLike, truth_session: str | os.PathLike,
                      options: EvaluateOptions | None = None) -> dict:
    """Every metric of a reconstructed sequence against a synthetic session's ``truth/``.

    Parameters
    ----------
    seq : the sequence folder SEQ (any subset of the stages' outputs)
    truth_session : a synthetic session folder holding ``truth/``
    options : EvaluateOptions

    Returns
    -------
    dict with ``available`` (what the sequence holds), ``summary`` (metric -> value; units in the names)
    and ``frames`` (per-frame metrics).

    Raises
    ------
    FileNotFoundError / ValueError for a missing sequence or truth folder, or a sequence with no output.
    """
    from hmdo_geom.dataset import SequenceLayout

    o = options or EvaluateOptions()
    seq_root, session = Path(seq), Path(truth_session)
    truth = session / "truth"
    if not truth.is_dir():
        raise FileNotFoundError(f"{truth}: no ground truth (--truth expects a synthetic session folder)")
    if not seq_root.is_dir():
        raise FileNotFoundError(f"{seq_root}: no such sequence folder")
    layout = SequenceLayout(seq_root)
    poses, track, frames = _read_sequence(seq_root, layout)
    man = session / "manifest.json"
    fps = float(read_json(man).get("fps", 110.0)) if man.is_file() else 110.0
    ev = _load_inputs(seq_root, layout, truth, poses, track, o)
    available = {"hand": bool(track), "poses": layout.poses.is_file(),
                 "object": layout.object(0).parent.is_dir(), "masks_truth": (truth / "masks").is_dir()}
    series = _Series()
    rows = [_frame_row(ev, k, series) for k in frames]
    summary = _summarise(rows, ev.rig, fps, series.kp_pred, series.kp_true, series.v_pred, series.v_true,
                         series.seq_objects, series.seq_hands, series.true_objects, series.true_hands, o, truth)
    corr = ev.corr
    if corr is not None:
        summary["truth_correspondence"] = {
            "kind": "closest point on the true rest shape (the template's vertices are not the truth's)",
            "mean_mm": float(corr.distance.mean() * 1e3), "max_mm": float(corr.distance.max() * 1e3)}
    if ev.rig is not None:
        from hmdo_geom.segment.resample import working_scale

        summary["masks_measured_at_scale"] = working_scale([c.size_wh for c in ev.rig], o.working_width)
    return {"seq": str(seq_root), "truth": str(session), "fps": fps, "available": available,
            "n_frames": len(rows), "summary": summary, "frames": rows}


@dataclass(frozen=True, kw_only=True, eq=False)
class _Inputs:
    """What every frame's evaluation reads: the sequence's outputs and the truth.

    Attributes
    ----------
    seq_root : Path, the sequence folder; layout : SequenceLayout of it
    truth : Path, the session's ``truth/`` folder
    poses : dict frame -> poses.json entry (with R (3, 3) and t (3,), metres)
    track : dict side -> read_track's arrays (frames, keypoints (F, 21, 3), joints (F, 16, 3) metres, status)
    rig : Rig or None, the truth's rig
    t_hands : dict side -> frame -> truth hand entry; t_poses : dict frame -> (R (3, 3), t (3,) metres)
    template : TriMesh or None, the reconstruction's template (object frame, metres)
    true_rest : TriMesh or None, the true rest shape; corr : its correspondence to the template, or None
    options : EvaluateOptions
    """

    seq_root: Path
    layout: object
    truth: Path
    poses: dict
    track: dict
    rig: object
    t_hands: dict
    t_poses: dict
    template: object
    true_rest: object
    corr: object
    options: EvaluateOptions


@dataclass(frozen=True, eq=False)
class _Series:
    """Per-frame arrays gathered for the sequence-level metrics, in frame order.

    ``kp_pred`` / ``kp_true``: (frame, (21, 3) keypoints, metres) of the first tracked hand;
    ``v_pred`` / ``v_true``: (frame, (N, 3) object vertices, metres); ``seq_objects`` / ``seq_hands`` and
    ``true_objects`` / ``true_hands``: the world-frame meshes of the frames with both a hand and an object.
    """

    kp_pred: list = field(default_factory=list)
    kp_true: list = field(default_factory=list)
    v_pred: list = field(default_factory=list)
    v_true: list = field(default_factory=list)
    seq_objects: list = field(default_factory=list)
    seq_hands: list = field(default_factory=list)
    true_objects: list = field(default_factory=list)
    true_hands: list = field(default_factory=list)


def _read_sequence(seq_root: Path, layout) -> tuple[dict, dict, list[int]]:
    """The sequence's poses (frame -> entry with R and t), hand track and sorted frames.

    Raises
    ------
    ValueError, when the sequence holds no frame
    """
    from hmdo_geom.dataset import read_poses_document

    poses = {}
    if layout.poses.is_file():
        poses = {int(f["frame"]): f for f in read_poses_document(layout.poses)["frames"]
                 if f.get("R") is not None and f.get("t") is not None}
    track = {}
    if layout.hand_track.is_file():
        from hmdo_geom.hand.track import read_track

        track = read_track(seq_root)
    # dataset.Sequence expects a flat track.json ("frames"); track_hands writes one list per hand
    frames = set(poses) | {int(f) for tr in track.values() for f in tr["frames"]}
    for sub in ("hand", "object"):
        if (seq_root / sub).is_dir():
            frames |= {int(p.stem[:6]) for p in (seq_root / sub).glob("*.ply") if p.stem[:6].isdigit()}
    frames = sorted(frames)
    if not frames:
        raise ValueError(f"{seq_root}: the sequence holds no frame (no hand/, poses.json or object/)")
    return poses, track, frames


def _load_inputs(seq_root: Path, layout, truth: Path, poses: dict, track: dict, o: EvaluateOptions) -> _Inputs:
    """Read the truth (rig, hands, poses, rest shape) and the template, and match their vertices."""
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.rig import load_rig

    rig = load_rig(truth / "rig.json") if (truth / "rig.json").is_file() else None
    t_hands = _truth_hands(truth)
    t_poses = _truth_poses(truth)
    template = _template(seq_root, truth)
    true_rest = load_mesh(truth / "object.ply") if (truth / "object.ply").is_file() else None
    return _Inputs(seq_root=seq_root, layout=layout, truth=truth, poses=poses, track=track, rig=rig,
                   t_hands=t_hands, t_poses=t_poses, template=template, true_rest=true_rest,
                   corr=_correspondence(template, true_rest), options=o)


def _frame_row(ev: _Inputs, k: int, series: _Series) -> dict:
    """Frame ``k``'s metrics (hands, object pose, object shape, masks, interaction; each where it can be
    measured); appends what the sequence-level metrics need to ``series``."""
    from hmdo_geom.mesh.io import load_mesh

    row: dict = {"frame": k}
    pose = ev.poses.get(k)
    world_from_object = None if pose is None else (np.asarray(pose["R"], float), np.asarray(pose["t"], float))
    seq_obj = load_mesh(ev.layout.object(k)) if ev.layout.object(k).is_file() else None
    _hand_errors(ev, k, row, series)
    tp = ev.t_poses.get(k)
    if world_from_object is not None and tp is not None:
        R, t = world_from_object
        row["pose"] = {"rotation_error_deg": rotation_error_deg(R, tp[0]),
                       "translation_error_mm": float(np.linalg.norm(t - tp[1]) * 1e3)}
    obj = seq_obj
    if obj is None and world_from_object is not None and ev.template is not None:
        obj = ev.template.transformed(*world_from_object)
        row["object_source"] = "rigid template"
    elif obj is not None:
        row["object_source"] = "deformed"
    t_obj_path = ev.truth / "object" / f"{k:06d}.ply"
    true_world = true_object = None
    if tp is not None and t_obj_path.is_file():
        true_object = load_mesh(t_obj_path)
        true_world = true_object.transformed(*tp)
    true_pts, true_rest_pts = _true_points(obj, true_world, ev.true_rest, tp, ev.corr)
    if true_pts is not None:
        row["shape"] = _shape_errors(ev, obj, seq_obj, world_from_object, true_pts, true_rest_pts, true_object, tp)
        series.v_pred.append((k, obj.vertices))
        series.v_true.append((k, true_pts))
    hand = _hand_meshes(ev.seq_root / "hand", k)
    if obj is not None and ev.rig is not None:
        masks = _load_masks(ev.truth, list(ev.rig), k)
        if masks is not None:
            from hmdo_geom import metrics

            cams, masks = _at_working_resolution(list(ev.rig), masks, ev.options.working_width)
            iou = metrics.mask_iou(obj, cams, masks, occluder=hand)
            row["iou"] = {c.name: (float(v) if np.isfinite(v) else None) for c, v in zip(ev.rig, iou, strict=True)}
    if obj is not None and hand is not None:
        row["interaction"] = _interaction(ev, k, obj, hand, true_world, series)
    return row


def _hand_errors(ev: _Inputs, k: int, row: dict, series: _Series) -> None:
    """Set ``row["hand"][side]``: keypoint and joint errors (mm) and status of each hand tracked at ``k``
    with a finite estimate and a truth; the first hand's keypoints go to ``series`` (jitter, MPJPE)."""
    from hmdo_geom import metrics

    for side, tr in ev.track.items():
        idx = np.flatnonzero(tr["frames"] == k)
        truth_f = ev.t_hands.get(side, {}).get(k)
        if idx.size and truth_f is not None and np.isfinite(tr["keypoints"][idx[0]]).all():
            kp, jt = tr["keypoints"][idx[0]], tr["joints"][idx[0]]
            tk, tj = np.asarray(truth_f["keypoints"], float), np.asarray(truth_f["joints"], float)
            row.setdefault("hand", {})[side] = {
                "keypoint_error_mm": metrics.joint_error_mm(kp, tk)["mean"],
                "joint_error_mm": metrics.joint_error_mm(jt, tj)["mean"], "status": tr["status"][idx[0]]}
            if side == next(iter(ev.track)):
                series.kp_pred.append((k, kp))
                series.kp_true.append((k, tk))


def _shape_errors(ev: _Inputs, obj, seq_obj, world_from_object, true_pts: np.ndarray, true_rest_pts, true_object,
                  tp) -> dict:
    """The object shape's vertex errors (mm): overall, over the contact region (vertices the truth displaces
    by more than ``region_threshold_mm``), and the rigid template's and the posed truth's for comparison.

    ``true_pts`` / ``true_rest_pts``: (N, 3) metres, the truth at ``obj``'s vertices, deformed / at rest.
    """
    from hmdo_geom import metrics

    template = ev.template
    region = None
    if true_rest_pts is not None:
        region = metrics.displaced_region(true_rest_pts, true_pts, threshold_mm=ev.options.region_threshold_mm)
    shape = {"vertex_error_mm": metrics.vertex_error_mm(obj.vertices, true_pts)["mean"]}
    if region is not None and region.size:
        shape["contact_vertex_error_mm"] = metrics.vertex_error_mm(obj.vertices, true_pts, region)["mean"]
        shape["n_contact_vertices"] = int(region.size)
    if (seq_obj is not None and world_from_object is not None and template is not None
            and template.n_vertices == obj.n_vertices):
        rigid = template.transformed(*world_from_object).vertices
        shape["rigid_vertex_error_mm"] = metrics.vertex_error_mm(rigid, true_pts)["mean"]
        if region is not None and region.size:
            shape["rigid_contact_vertex_error_mm"] = metrics.vertex_error_mm(rigid, true_pts, region)["mean"]
    if region is not None and region.size and world_from_object is not None:
        posed = _true_points(obj, true_object.transformed(*world_from_object), ev.true_rest, tp, ev.corr)[0]
        if posed is not None:  # the true shape at the estimated pose: what a perfect deformation reaches
            shape["posed_truth_contact_vertex_error_mm"] = metrics.vertex_error_mm(posed, true_pts, region)["mean"]
    return shape


def _interaction(ev: _Inputs, k: int, obj, hand, true_world, series: _Series) -> dict:
    """Intersection volume (cm³) and penetration depth (mm) of the object and hand meshes at ``k``, and the
    truth's where it has both; the meshes go to ``series``."""
    from hmdo_geom import metrics

    o = ev.options
    out = {"intersection_cm3": metrics.intersection_volume_cm3(obj, hand, voxel_mm=o.voxel_mm),
           "penetration_mm": metrics.penetration_depth_mm(obj, hand)}
    series.seq_objects.append(obj)
    series.seq_hands.append(hand)
    t_hand = _hand_meshes(ev.truth / "hand", k)
    if true_world is not None and t_hand is not None:
        series.true_objects.append(true_world)
        series.true_hands.append(t_hand)
        out.update({
            "intersection_truth_cm3": metrics.intersection_volume_cm3(true_world, t_hand, voxel_mm=o.voxel_mm),
            "penetration_truth_mm": metrics.penetration_depth_mm(true_world, t_hand)})
    return out


def _truth_invalid_frames(truth: Path) -> int | None:
    """Frames of ``truth/contact.json`` whose self-check failed (None without the file or its ``valid`` flags)."""
    path = truth / "contact.json"
    if not path.is_file():
        return None
    flags = [f.get("valid") for f in read_json(path).get("frames", [])]
    return None if not flags or None in flags else sum(1 for v in flags if not v)


def _worse_than_rigid(rows: list[dict], margin_mm: float) -> int | None:
    """Frames whose contact-region vertex error exceeds the rigid template's by more than ``margin_mm``."""
    pairs = [(r["shape"]["contact_vertex_error_mm"], r["shape"]["rigid_contact_vertex_error_mm"]) for r in rows
             if "rigid_contact_vertex_error_mm" in r.get("shape", {}) and "contact_vertex_error_mm" in r["shape"]]
    return sum(1 for d, g in pairs if d > g + margin_mm) if pairs else None


def _correspondence(template, true_rest):
    """Template vertices on the true rest surface when their vertices differ (a template built from a scan).

    The template and ``truth/object.ply`` share the object frame; each template vertex is attached to the
    closest point of the true rest shape (triangle + barycentric), and the truth's deformed meshes (same
    topology as its rest shape) are read there. None when the template is the truth's mesh (same vertex count)
    or either is missing.
    """
    if template is None or true_rest is None or template.n_vertices == true_rest.n_vertices:
        return None
    from hmdo_geom.mesh.closest import closest_surface_points

    return closest_surface_points(true_rest, template.vertices)


def _true_points(obj, true_world, true_rest, tp, corr):
    """(true positions of ``obj``'s vertices, the same on the rigidly posed true rest shape), world, metres.

    Vertex for vertex when ``obj`` has the truth's topology, through ``corr`` when it has the template's;
    (None, None) when neither applies.
    """
    if obj is None or true_world is None:
        return None, None
    rest_ok = true_rest is not None and true_rest.n_vertices == true_world.n_vertices
    if obj.n_vertices == true_world.n_vertices and corr is None:
        return true_world.vertices, (true_rest.transformed(*tp).vertices if rest_ok else None)
    if corr is not None and rest_ok and obj.n_vertices == len(corr.triangles):
        return corr.interpolate(true_world), corr.interpolate(true_rest.transformed(*tp))
    return None, None


def _consecutive(pairs: list[tuple[int, np.ndarray]]) -> list[np.ndarray]:
    """Runs of consecutive frames (≥ 3) of (frame, array) pairs, stacked."""
    runs, cur, last = [], [], None
    for k, a in pairs:
        if last is not None and k != last + 1:
            runs.append(cur)
            cur = []
        cur.append(a)
        last = k
    runs.append(cur)
    return [np.stack(r) for r in runs if len(r) >= 3]


def _jitter(pairs, fps) -> float | None:
    from hmdo_geom.metrics import jitter_acceleration

    runs = _consecutive(pairs)
    if not runs:
        return None
    n = [len(r) - 2 for r in runs]
    return float(np.average([jitter_acceleration(r, fps) for r in runs], weights=n))


def _summarise(rows, rig, fps, kp_pred, kp_true, v_pred, v_true, objs, hands, t_objs, t_hands, o, truth) -> dict:
    from hmdo_geom.metrics import contact_ratio

    def col(path):
        out = []
        for r in rows:
            v = r
            for key in path:
                v = v.get(key) if isinstance(v, dict) else None
            out.append(v)
        return out

    hand_rows = [h for r in rows for h in r.get("hand", {}).values()]
    s: dict = {
        "hand_keypoint_error_mm": _finite_mean(h["keypoint_error_mm"] for h in hand_rows),
        "hand_joint_error_mm": _finite_mean(h["joint_error_mm"] for h in hand_rows),
        "hand_frames": len(hand_rows),
        "hand_jitter_mm_s2": _jitter(kp_pred, fps), "hand_jitter_truth_mm_s2": _jitter(kp_true, fps),
        "pose_rotation_error_deg": _finite_mean(col(("pose", "rotation_error_deg"))),
        "pose_translation_error_mm": _finite_mean(col(("pose", "translation_error_mm"))),
        "vertex_error_mm": _finite_mean(col(("shape", "vertex_error_mm"))),
        "contact_vertex_error_mm": _finite_mean(col(("shape", "contact_vertex_error_mm"))),
        "rigid_vertex_error_mm": _finite_mean(col(("shape", "rigid_vertex_error_mm"))),
        "rigid_contact_vertex_error_mm": _finite_mean(col(("shape", "rigid_contact_vertex_error_mm"))),
        "posed_truth_contact_vertex_error_mm": _finite_mean(col(("shape", "posed_truth_contact_vertex_error_mm"))),
        "contact_frames": sum(1 for r in rows if "contact_vertex_error_mm" in r.get("shape", {})),
        "contact_frames_worse_than_rigid": _worse_than_rigid(rows, o.worse_margin_mm),
        "object_jitter_mm_s2": _jitter(v_pred, fps), "object_jitter_truth_mm_s2": _jitter(v_true, fps),
        "intersection_cm3": _finite_mean(col(("interaction", "intersection_cm3"))),
        "intersection_truth_cm3": _finite_mean(col(("interaction", "intersection_truth_cm3"))),
        "penetration_mm": _finite_mean(col(("interaction", "penetration_mm"))),
        "penetration_truth_mm": _finite_mean(col(("interaction", "penetration_truth_mm"))),
        "penetration_max_mm": max((v for v in col(("interaction", "penetration_mm")) if v is not None),
                                  default=None),
        "contact_ratio": contact_ratio(objs, hands, threshold_mm=o.contact_threshold_mm) if objs else None,
        "contact_ratio_truth": (contact_ratio(t_objs, t_hands, threshold_mm=o.contact_threshold_mm)
                                if t_objs else None),
    }
    s["truth_invalid_frames"] = _truth_invalid_frames(truth)
    if rig is not None:
        per_view = {c.name: _finite_mean(r.get("iou", {}).get(c.name) for r in rows) for c in rig}
        s["miou_per_view"] = per_view
        s["miou"] = _finite_mean(per_view.values())
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in s.items()}


ROWS = [  # (key, label, unit, format)
    ("hand_joint_error_mm", "hand joint error (16 joints, MPJPE)", "mm", "{:.2f}"),
    ("hand_keypoint_error_mm", "hand keypoint error (21 keypoints)", "mm", "{:.2f}"),
    ("hand_jitter_mm_s2", "hand keypoint jitter (acceleration)", "mm/s²", "{:.0f}"),
    ("hand_jitter_truth_mm_s2", "  truth", "mm/s²", "{:.0f}"),
    ("pose_rotation_error_deg", "object rotation error", "deg", "{:.2f}"),
    ("pose_translation_error_mm", "object translation error", "mm", "{:.2f}"),
    ("miou", "mask mIoU (hand-occluded)", "%", "{:.2f}"),
    ("vertex_error_mm", "true vertex error", "mm", "{:.2f}"),
    ("contact_vertex_error_mm", "true vertex error, contact region", "mm", "{:.2f}"),
    ("rigid_vertex_error_mm", "  rigid template (no deformation)", "mm", "{:.2f}"),
    ("rigid_contact_vertex_error_mm", "  rigid template, contact region", "mm", "{:.2f}"),
    ("posed_truth_contact_vertex_error_mm", "  true shape at the estimated pose, contact region", "mm", "{:.2f}"),
    ("contact_frames_worse_than_rigid", "frames worse than rigid by > 0.5 mm (contact region)", "frames", "{:d}"),
    ("truth_invalid_frames", "truth frames failing their check (truth/contact.json)", "frames", "{:d}"),
    ("object_jitter_mm_s2", "object vertex jitter (acceleration)", "mm/s²", "{:.0f}"),
    ("object_jitter_truth_mm_s2", "  truth", "mm/s²", "{:.0f}"),
    ("intersection_cm3", "hand-object intersection volume", "cm³", "{:.3f}"),
    ("intersection_truth_cm3", "  truth", "cm³", "{:.3f}"),
    ("penetration_mm", "penetration depth (mean)", "mm", "{:.2f}"),
    ("penetration_truth_mm", "  truth", "mm", "{:.2f}"),
    ("penetration_max_mm", "penetration depth (max)", "mm", "{:.2f}"),
    ("contact_ratio", "contact ratio", "%", "{:.1f}"),
    ("contact_ratio_truth", "  truth", "%", "{:.1f}"),
]


def markdown_table(result: dict) -> str:
    """The summary of :func:`evaluate_sequence` as a markdown table (metrics absent from the sequence: '–')."""
    s = result["summary"]
    lines = [f"Evaluation of {result['seq']} against {result['truth']} ({result['n_frames']} frames)", "",
             "| metric | value | unit |", "|---|---:|---|"]
    for key, label, unit, fmt in ROWS:
        v = s.get(key)
        if v is not None and unit == "%":
            v = 100.0 * v
        lines.append(f"| {label} | {fmt.format(v) if v is not None else '–'} | {unit} |")
    corr = s.get("truth_correspondence")
    if corr:
        lines += ["", f"The template's vertices are not the truth's: true positions are read at each template vertex's "
                      f"closest point on the true rest shape ({corr['mean_mm']:.2f} mm away on average, "
                      f"{corr['max_mm']:.2f} mm at most), so vertex errors include the template's own shape error."]
    per_view = s.get("miou_per_view") or {}
    if per_view:
        lines += ["", "| view | mIoU % |", "|---|---:|"]
        lines += [f"| {c} | {100 * v:.2f} |" if v is not None else f"| {c} | – |" for c, v in per_view.items()]
    return "\n".join(lines)
