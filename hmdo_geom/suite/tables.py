"""The four tables of the paper measured on ONE reconstructed sequence (its pipeline's own results).

Each function returns JSON-ready records of one sequence; :mod:`hmdo_geom.suite.report` pools them over many
sequences. Every record carries ``n`` (the frames or joint samples it averages) so pooling is a weighted mean.

- :func:`table1`: hand joint error with 4/6/8/10 views — the sequence's own 2D keypoints re-tracked by the
  pipeline's hand stage on a spread subset of the rig's cameras (:func:`~hmdo_geom.suite.context.spread_views`);
- :func:`table2`: the initial frames' object pose (the pipeline's, and optional reruns of the first-frame
  search at other population × iterations), scored against the TRUE masks, hand-occluded by the pipeline's hand;
- :func:`table3`: the deformation ablation re-solved on the pipeline's own poses, hands and masks with the
  terms of :class:`~hmdo_geom.deform.solver.DeformOptions` switched on one after another, scored by
  :func:`hmdo_geom.evaluate.evaluate_sequence`;
- :func:`table4`: the non-initial frames' object pose, and optional tracking reruns (raw, unsmoothed).
"""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.fileio import read_json, write_json
from hmdo_geom.suite.context import SequenceContext, spread_views

log = logging.getLogger(__name__)

__all__ = ["ABLATION", "table1", "table2", "table3", "table4", "score_pose"]


def _ablation():
    from hmdo_geom.deform.energy import Term

    c, r, g, t, s = Term.CONTACT, Term.REG, Term.RIGID, Term.TEMPORAL, Term.SILHOUETTE
    return [("Initialization", None), ("E_cont", (c,)), ("+E_reg", (c, r)), ("+E_rigid", (c, r, g)),
            ("+E_temp", (c, r, g, t)), ("+E_silh", (c, r, g, t, s))]


#: Table 3's rows: (label, enabled terms or None for the rigidly posed template), cumulative as in the paper
ABLATION = [name for name, _ in _ablation()]


# ----------------------------------------------------------------------------------------- Table 1
def _truth_hand_frames(truth: Path) -> dict[str, dict[int, dict]]:
    doc = read_json(truth / "truth" / "hand_poses.json")
    return {h["hand"]: {int(f["frame"]): f for f in h.get("frames", [])} for h in doc.get("hands", [])}


def _hand_errors(seq_dir: Path, truth: Path) -> dict:
    """Joint (16) and keypoint (21) errors of a tracked folder against the truth, pooled over frames and sides."""
    from hmdo_geom.hand.track import read_track
    from hmdo_geom.metrics import joint_error_mm

    track, t_hands = read_track(seq_dir), _truth_hand_frames(truth)
    pj, tj, pk, tk = [], [], [], []
    for side, tr in track.items():
        for i, k in enumerate(tr["frames"]):
            f = t_hands.get(side, {}).get(int(k))
            if f is None or not np.isfinite(tr["keypoints"][i]).all():
                continue
            pj.append(tr["joints"][i])
            tj.append(np.asarray(f["joints"], float))
            pk.append(tr["keypoints"][i])
            tk.append(np.asarray(f["keypoints"], float))
    if not pj:
        return {"n": 0}
    j, kp = joint_error_mm(np.stack(pj), np.stack(tj)), joint_error_mm(np.stack(pk), np.stack(tk))
    return {"n": len(pj), "joint_error_mm": j["mean"], "joint_rms_mm": j["rms"], "keypoint_error_mm": kp["mean"],
            "keypoint_rms_mm": kp["rms"]}


def table1(ctx: SequenceContext, views, workdir: Path) -> dict:
    """Hand errors re-tracked with ``n`` spread views for each ``n`` in ``views`` (``{str(n): record}``).

    The pipeline's own hand stage runs on the sub-rig (same options, keypoint file, hand model and frames),
    so the row with every camera reproduces the pipeline's track. A count above the rig's cameras gets a
    record with ``reason``.
    """
    from hmdo_geom.hand.kp2d import read_kp2d
    from hmdo_geom.pipeline import ReconstructOptions, hand_stage
    from hmdo_geom.rig import Rig

    cfg, rig = ctx.config, ctx.rig
    opts = ReconstructOptions(keypoints=ctx.keypoints, noise_px=float(cfg.get("noise_px", 2.0)),
                              min_confidence=float(cfg.get("min_confidence", 0.6)), hand_model=cfg.get("hand_model"))
    out = {}
    for n in views:
        if n > len(rig):
            out[str(n)] = {"n": 0, "reason": f"the rig has {len(rig)} cameras"}
            continue
        cams = [rig.cameras[i] for i in spread_views(rig, n)]
        sub = Rig(cameras=tuple(cams), name=f"{rig.name}[{n}]")
        kp = read_kp2d(ctx.keypoints, camera_names=rig.names).for_cameras(sub.names)
        folder = workdir / f"views_{n}"
        shutil.rmtree(folder, ignore_errors=True)
        hand_stage(SequenceLayout(folder), opts, kp, ctx.keypoints, {"tool": "hmdo evaluate --suite: Table 1"}, None,
                   rig=sub, frames=ctx.frames, fps=ctx.fps)
        out[str(n)] = {"cameras": list(sub.names), **_hand_errors(folder, ctx.pair.truth)}
    return out


# ----------------------------------------------------------------------------------------- Tables 2 and 4
class _PoseScorer:
    """Scores a pose of a frame: mIoU of the hand-occluded rigid template against the true masks, pose errors."""

    def __init__(self, ctx: SequenceContext) -> None:
        from hmdo_geom.fileio import read_image

        self.ctx = ctx
        self._read = read_image
        tp = read_json(ctx.pair.truth / "truth" / "object_poses.json")["frames"]
        self.true_poses = {int(f["frame"]): (np.asarray(f["R"], float), np.asarray(f["t"], float)) for f in tp}
        self._hands: dict = {}

    def hand(self, k: int):
        from hmdo_geom.deform.track import read_hand

        if k not in self._hands:
            self._hands[k] = read_hand(self.ctx.pair.seq, k)
        return self._hands[k]

    def true_masks(self, k: int) -> np.ndarray:
        root = self.ctx.pair.truth / "truth" / "masks"
        return np.stack([self._read(root / c.name / f"{k:06d}.png", unchanged=True) > 127 for c in self.ctx.rig])

    def __call__(self, k: int, R, t, seconds: float | None) -> dict:
        return score_pose(self.ctx, k, R, t, seconds, self.true_masks(k), self.hand(k), self.true_poses.get(k))


def score_pose(ctx: SequenceContext, k: int, R, t, seconds, true_masks, hand, true_pose) -> dict:
    """``{"frame", "miou", "rotation_error_deg", "translation_error_mm", "seconds"}`` of one pose (None: failed)."""
    from hmdo_geom.evaluate import rotation_error_deg
    from hmdo_geom.metrics import mask_iou

    rec = {"frame": int(k), "seconds": None if seconds is None else float(seconds)}
    if R is None or t is None or not np.isfinite(np.asarray(t, float)).all():
        return {**rec, "miou": 0.0, "rotation_error_deg": None, "translation_error_mm": None, "failed": True}
    R, t = np.asarray(R, float), np.asarray(t, float)
    iou = mask_iou(ctx.template.transformed(R, t), list(ctx.rig), true_masks, occluder=hand)
    rec["miou"] = float(np.nanmean(iou)) if np.isfinite(iou).any() else 0.0
    if true_pose is not None:
        rec["rotation_error_deg"] = rotation_error_deg(R, true_pose[0])
        rec["translation_error_mm"] = float(np.linalg.norm(t - true_pose[1]) * 1e3)
    return rec


def _summary(recs: list[dict]) -> dict:
    def m(key):
        v = [r[key] for r in recs if r.get(key) is not None]
        return float(np.mean(v)) if v else None

    return {"n": len(recs), "miou": m("miou"), "rotation_error_deg": m("rotation_error_deg"),
            "translation_error_mm": m("translation_error_mm"), "seconds": m("seconds"),
            "failed": sum(bool(r.get("failed")) for r in recs), "frames": recs}


def _pose_records(ctx: SequenceContext) -> list[dict]:
    return [r for r in read_json(SequenceLayout(ctx.pair.seq).poses)["frames"] if int(r["frame"]) in set(ctx.frames)]


def _pose_of(rec: dict, raw: bool = False):
    R, t = (rec.get("R_raw"), rec.get("t_raw")) if raw or not rec.get("ok") else (rec.get("R"), rec.get("t"))
    return R, t


def _label(pop: int, iters: int, init: str, method: str) -> str:
    return f"size={pop}, iter={iters}, {'U' if str(init) == 'uniform' else 'O'}, {method}"


def table2(ctx: SequenceContext, settings=()) -> dict:
    """Initial frames' object pose: the pipeline's row, and a rerun per (population, iterations, init).

    Returns ``{label: record}``; the pipeline's row is labelled with its own setting and carries
    ``"pipeline": True``. Reruns search the pipeline's masks with the pipeline's hand and seed
    (``seed + frame``), every other option the pipeline's.
    """
    from hmdo_geom.objpose.estimate import estimate_pose
    from hmdo_geom.objpose.silhouette import SilhouetteRenderer
    from hmdo_geom.objpose.track import read_mask_labels

    score = _PoseScorer(ctx)
    base = ctx.pose_options()
    first = [r for r in _pose_records(ctx) if r.get("initial")]
    own = "pipeline: " + _label(base.population, base.iterations, base.init, base.method)
    out = {own: {"pipeline": True, "population": base.population, "iterations": base.iterations,
                 "init": str(base.init), "method": str(base.method),
                 **_summary([score(int(r["frame"]), *_pose_of(r), r.get("seconds")) for r in first])}}
    renderer = SilhouetteRenderer(ctx.template) if settings else None
    for pop, iters, init in settings:
        o = replace(base, population=int(pop), iterations=int(iters), init=init)
        recs = []
        for r in first:
            k = int(r["frame"])
            masks, occluded = read_mask_labels(ctx.masks_dir, ctx.rig, k, resample=True)
            res = estimate_pose(list(ctx.rig), masks, ctx.template, hand_mesh=score.hand(k), options=o,
                                seed=ctx.seed() + k, renderer=renderer, occluded=occluded)
            recs.append(score(k, res.R, res.t, res.seconds))
        out["rerun: " + _label(pop, iters, o.init, o.method)] = {"pipeline": False, "population": int(pop),
                                                     "iterations": int(iters), "init": str(o.init),
                                                     "method": str(o.method), **_summary(recs)}
    return out


def table4(ctx: SequenceContext, settings=()) -> dict:
    """Non-initial frames' object pose: the pipeline's written (smoothed) poses, its raw estimates, and a
    tracking rerun per (population, iterations) chained from the pipeline's initial frames (raw, unsmoothed)."""
    from hmdo_geom.objpose.estimate import Pose, estimate_pose
    from hmdo_geom.objpose.silhouette import SilhouetteRenderer
    from hmdo_geom.objpose.track import read_mask_labels

    score = _PoseScorer(ctx)
    base = ctx.pose_options()
    recs = _pose_records(ctx)
    later = [r for r in recs if not r.get("initial")]
    own = _label(base.tracking_population, base.tracking_iterations, "uniform", base.method)
    out = {"pipeline: " + own: {"pipeline": True, "population": base.tracking_population,
                                "iterations": base.tracking_iterations, "method": str(base.method),
                 **_summary([score(int(r["frame"]), *_pose_of(r), r.get("seconds")) for r in later])},
           "pipeline raw: " + own: {"pipeline": True, "raw": True, "population": base.tracking_population,
                            "iterations": base.tracking_iterations, "method": str(base.method),
                            **_summary([score(int(r["frame"]), *_pose_of(r, raw=True), r.get("seconds"))
                                        for r in later])}}
    renderer = SilhouetteRenderer(ctx.template) if settings else None
    for pop, iters in settings:
        o = replace(base, tracking_population=int(pop), tracking_iterations=int(iters))
        rows, previous, last = [], None, None
        for r in sorted(recs, key=lambda r: int(r["frame"])):
            k = int(r["frame"])
            if r.get("initial") or previous is None or last != k - 1:
                R, t = _pose_of(r, raw=True)
                previous = Pose(R=np.asarray(R, float), t=np.asarray(t, float)) if r.get("ok") else None
                last = k
                continue
            masks, occluded = read_mask_labels(ctx.masks_dir, ctx.rig, k, resample=True)
            res = estimate_pose(list(ctx.rig), masks, ctx.template, hand_mesh=score.hand(k), previous=previous,
                                options=o, seed=ctx.seed() + k, renderer=renderer, occluded=occluded)
            rows.append(score(k, res.R, res.t, res.seconds))
            previous, last = (res.pose if res.ok else None), k
        out["rerun raw: " + _label(pop, iters, "uniform", o.method)] = {
            "pipeline": False, "raw": True, "population": int(pop), "iterations": int(iters),
            "method": str(o.method), **_summary(rows)}
    return out


# ----------------------------------------------------------------------------------------- Table 3
T3_KEYS = ("miou", "intersection_cm3", "penetration_mm", "vertex_error_mm", "contact_vertex_error_mm",
           "rigid_contact_vertex_error_mm", "posed_truth_contact_vertex_error_mm", "contact_frames",
           "contact_frames_worse_than_rigid", "truth_invalid_frames")


def _t3_record(ev: dict, source: str) -> dict:
    s = ev["summary"]
    n = sum(1 for r in ev["frames"] if "interaction" in r or "iou" in r)
    return {"n": n, "source": source, **{k: s.get(k) for k in T3_KEYS}}


def _mean_seconds(report: Path) -> float | None:
    """Mean solve seconds per frame of a deform report."""
    v = [r["seconds"] for r in read_json(report).get("frames", []) if isinstance(r.get("seconds"), (int, float))] \
        if report.is_file() else []
    return float(np.mean(v)) if v else None


def _shadow_seq(seq: Path, folder: Path) -> Path:
    """A sequence folder with the pipeline's poses, hands and manifest but no deformed object (of its own)."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    src, dst = SequenceLayout(seq), SequenceLayout(folder)
    shutil.copy2(src.poses, dst.poses)
    shutil.copy2(src.manifest, dst.manifest)
    os.symlink((seq / "hand").resolve(), folder / "hand", target_is_directory=True)
    return folder


def table3(ctx: SequenceContext, workdir: Path, *, evaluate_options=None, full_evaluation: dict | None = None,
           resolve_full: bool = False, rows=None) -> dict:
    """The deformation ablation on the pipeline's poses, hands and masks: ``{row label: record}``.

    Each row deforms every posed frame in order with the pipeline's :class:`DeformOptions` restricted to the
    row's terms (:func:`hmdo_geom.deform.track.deform_sequence` into ``workdir``) and is scored by
    :func:`hmdo_geom.evaluate.evaluate_sequence`; "Initialization" is the rigidly posed template. When the
    pipeline ran with every term and ``resolve_full`` is False, the "+E_silh" row is the pipeline's own
    output (scored by ``full_evaluation``, its evaluation, when given) rather than a re-solve of it. ``rows``:
    only these labels (default all of :data:`ABLATION`).
    """
    from hmdo_geom.dataset import read_object_poses
    from hmdo_geom.deform.track import SequenceDeformOptions, deform_sequence
    from hmdo_geom.evaluate import evaluate_sequence

    deform, contact, voxel_mm = ctx.deform_options()
    posed = tuple(sorted(k for k in read_object_poses(ctx.pair.seq) if k in set(ctx.frames)))
    out = {}
    for i, (name, terms) in enumerate(_ablation()):
        if rows is not None and name not in rows:
            continue
        if terms is not None and set(terms) == set(deform.terms) and not resolve_full:
            ev = full_evaluation or evaluate_sequence(ctx.pair.seq, ctx.pair.truth, evaluate_options)
            out[name] = _t3_record(ev, "pipeline")
            out[name]["seconds"] = _mean_seconds(SequenceLayout(ctx.pair.seq).stage_report("deform"))
            continue
        folder = _shadow_seq(ctx.pair.seq, workdir / f"ablation_{i}")
        if terms is not None:
            o = SequenceDeformOptions(deform=replace(deform, terms=terms), contact=contact, metrics=False,
                                      voxel_mm=voxel_mm, frames=posed)
            deform_sequence(ctx.session, ctx.rig, ctx.template_dir, poses_path=ctx.pair.seq, hands_dir=ctx.pair.seq,
                            out=folder, options=o, masks_dir=ctx.masks_dir, resample_masks=True)
        ev = evaluate_sequence(folder, ctx.pair.truth, evaluate_options)
        out[name] = _t3_record(ev, "rigid template" if terms is None else "re-solved")
        if terms is not None:
            out[name]["seconds"] = _mean_seconds(SequenceLayout(folder).stage_report("deform"))
        write_json(SequenceLayout(folder).evaluation, ev)
    return out
