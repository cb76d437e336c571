"""Per-sequence driver of the object deformation (paper §4.3): frames in order, outputs, report, resume.

Inputs are files only (a reconstruction stage never reads ``truth/`` on its own): the rig, a template
folder (``template.ply``, ``graph.npz``), the object poses ``SEQ/poses.json`` (§4.2), the hand meshes
``SEQ/hand/<frame:06d>.ply`` (§4.1; ``<frame:06d>_<side>.ply`` when several, merged into one body) and
optionally object masks ``MASKS/<camera>/<frame:06d>.png`` for the silhouette term.

Outputs under ``OUT`` (:class:`~hmdo_geom.dataset.SequenceLayout`):

* ``object/<frame:06d>.ply`` — the deformed object, template topology, world frame;
* ``contact/<frame:06d>.npz|.ply|.png`` — the contact-deformation map (displacement from the rigidly
  posed template, mm), by :func:`hmdo_geom.deform.contact_map.write_contact_map`;
* ``reports/deform.json`` — per frame: energies per term, iterations, seconds (the solve; ``seconds_outputs``
  and ``cpu_seconds_outputs``: everything after it but the report), reason, contact counts, the
  penetration depth after the deformation (``metrics``) and, with ``intersection``, the intersection
  volume and penetration depth before and after; the configuration and provenance;
* ``deform/<frame:06d>.npz`` — the solver state the next frame starts from: the ED parameters
  ``params`` (M, 12), the object-frame vertices ``vertices_object`` (N, 3) (E_temp's ``v̂_last``) and
  ``n_iterations`` (:func:`save_state` / :func:`load_state`; written before the mesh).

A frame is complete when its mesh, its three contact-map files and its report record exist; a rerun
skips complete frames. The first frame solved after a resume reads the previous frame's state back
(its warm start and temporal term), so an interrupted and restarted run gives the same outputs as an
uninterrupted one. Without a state file (outputs of an older version) the previous frame's mesh stands
in for E_temp and the solve starts from the identity.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.deform.solver import DeformOptions, DeformResult, FrameDeformer
from hmdo_geom.mesh.trimesh import TriMesh

log = logging.getLogger(__name__)

__all__ = ["SequenceDeformOptions", "deform_sequence", "bound_by_evidence",
           "load_template_and_graph", "read_hand",
           "read_masks", "state_path", "save_state", "load_state"]

STAGE = "deform"  #: the report is SEQ/reports/deform.json


@dataclass(kw_only=True, frozen=True)
class SequenceDeformOptions:
    """Options of :func:`deform_sequence`.

    Attributes
    ----------
    deform : DeformOptions
    contact : hmdo_geom.deform.contact.ContactOptions or None (defaults)
    metrics : bool, the per-frame penetration depth after the deformation in the report
        (``metrics.penetration_mm``, read by the quality flags of :mod:`hmdo_geom.report`; ~0.05 s per
        10k-vertex frame)
    intersection : bool, also the voxelised intersection volumes and the penetration depth of the rigidly
        posed template (``intersection_cm3``, ``intersection_cm3_rigid``, ``penetration_mm_rigid``);
        off by default: ~0.4 CPU s per 10k-vertex frame, about the solve's own time (``hmdo evaluate``
        and ``benchmarks/deformation.py`` measure them against the truth anyway)
    voxel_mm : float, voxel edge of the intersection volume
    frames : tuple of int or None, only these frames (default every frame of poses.json)
    evidence_margin_mm : float or None, mm: the deformation may move no vertex farther from the rigidly posed
        template than the tracked hand reaches into it plus this margin (its measured uncertainty: the tracked
        hand is 2–5 mm off the truth); a frame that would is scaled back towards the rigid template and
        flagged (``evidence.clamped``). None: no bound
    """

    deform: DeformOptions = field(default_factory=DeformOptions)
    contact: object = None
    metrics: bool = True
    intersection: bool = False
    voxel_mm: float = 1.0
    frames: tuple | None = None
    evidence_margin_mm: float | None = 5.0

    def to_dict(self) -> dict:
        """JSON-ready record of the options (``config`` of ``deform.json``; the pipeline's manifest holds it too).

        Records ``deform`` (terms as strings), ``contact`` (the defaults written out when None, so that a
        changed default is a changed configuration), ``metrics``, ``intersection``, ``voxel_mm`` and
        ``evidence_margin_mm``; ``frames`` is not part of it (a rerun on other frames keeps the solved ones).
        """
        from hmdo_geom.deform.contact import ContactOptions

        d = asdict(self.deform)
        d["terms"] = [str(t) for t in self.deform.terms]
        contact = {k: (str(v) if isinstance(v, str) else v)
                   for k, v in asdict(self.contact if self.contact is not None else ContactOptions()).items()}
        return {"deform": d, "contact": contact, "metrics": self.metrics, "intersection": self.intersection,
                "voxel_mm": self.voxel_mm, "evidence_margin_mm": self.evidence_margin_mm}


def load_template_and_graph(template_dir: str | os.PathLike):
    """(template TriMesh, DeformationGraph) of a template folder; no graph is ever built here.

    Raises
    ------
    FileNotFoundError
        Without ``template.ply`` or ``graph.npz`` (build it with ``hmdo template graph``).
    ValueError
        A template that is not watertight genus 0, or a graph of another topology.
    """
    from hmdo_geom.dataset import TemplateLayout, read_template
    from hmdo_geom.deform.graph import DeformationGraph, check_graph

    layout = TemplateLayout(Path(template_dir))
    mesh, _ = read_template(layout.root)
    if not layout.graph.is_file():
        raise FileNotFoundError(f"{layout.graph}: no deformation graph (build it with "
                                f"`hmdo template graph --template {layout.root}`)")
    graph = DeformationGraph.from_npz(layout.graph)
    check_graph(mesh, graph, source=str(layout.graph))
    return mesh, graph


def read_hand(hands_dir: str | os.PathLike, frame: int) -> TriMesh | None:
    """The hand mesh of a frame (world frame), several hands merged; None when there is none.

    Raises ValueError naming the file when a hand mesh is not watertight (the inside test needs it).
    """
    from hmdo_geom.dataset import hand_mesh_paths
    from hmdo_geom.deform.contact import check_watertight
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.mesh.trimesh import concatenate

    meshes = []
    for p in hand_mesh_paths(Path(hands_dir) / "hand", frame):
        m = load_mesh(p)
        check_watertight(m, str(p))
        meshes.append(m)
    return concatenate(meshes) if meshes else None


def read_masks(masks_dir: str | os.PathLike | None, camera_names, frame: int, *,
               sizes_wh=None) -> list[np.ndarray | None] | None:
    """Object masks of a frame, one per camera (None where a file is missing); None without a folder.

    ``sizes_wh`` (one (w, h) per camera, optional): each mask resampled to it when its file holds the same view
    at another resolution (:func:`hmdo_geom.segment.resample.resample_mask`).
    """
    from hmdo_geom.fileio import read_image
    from hmdo_geom.segment.resample import resample_mask

    if masks_dir is None:
        return None
    out = []
    for name in camera_names:
        p = Path(masks_dir) / name / f"{frame:06d}.png"
        if not p.is_file():
            out.append(None)
            continue
        m = read_image(p, unchanged=True)
        m = (m if m.ndim == 2 else m[..., 0]) > 127
        out.append(m if sizes_wh is None else resample_mask(m, sizes_wh[len(out)], where=str(p)))
    return out


def state_path(out: str | os.PathLike, frame: int) -> Path:
    """``OUT/deform/<frame:06d>.npz``: the solver state of a frame (see :func:`save_state`)."""
    return Path(out) / "deform" / f"{frame:06d}.npz"


def save_state(out: str | os.PathLike, frame: int, result: DeformResult) -> Path:
    """Write what the next frame needs of ``result`` atomically: params, object-frame vertices, iterations.

    Returns the path (:func:`state_path`).
    """
    from hmdo_geom.fileio import atomic_path

    path = state_path(out, frame)
    with atomic_path(path) as tmp:
        np.savez(tmp, params=np.asarray(result.params, dtype=np.float64),
                 vertices_object=np.asarray(result.vertices_object, dtype=np.float64),
                 n_iterations=np.int64(result.n_iterations), reason=np.str_(result.reason))
    return path


def load_state(out: str | os.PathLike, frame: int, world_from_object, *, n_nodes: int,
               n_vertices: int) -> DeformResult | None:
    """The :class:`DeformResult` stand-in of a solved frame from its state file (None when there is none).

    Only what :meth:`FrameDeformer.deform` reads of ``previous`` is restored (``params``,
    ``vertices_object``, ``n_iterations``; ``vertices`` from the pose); energies are empty.

    Raises
    ------
    ValueError
        A state of another template or graph (shapes differ), naming the file.
    """
    path = state_path(out, frame)
    if not path.is_file():
        return None
    with np.load(path) as z:
        try:
            params = np.asarray(z["params"], dtype=np.float64)
            V = np.asarray(z["vertices_object"], dtype=np.float64)
            its = int(z["n_iterations"])
            reason = str(z["reason"])
        except KeyError as e:
            raise ValueError(f"{path}: missing {e.args[0]!r}, expected params, vertices_object, n_iterations, "
                             "reason (delete it to recompute the frame)") from None
    if params.shape != (n_nodes, 12) or V.shape != (n_vertices, 3):
        raise ValueError(f"{path}: params {params.shape} / vertices_object {V.shape}, expected ({n_nodes}, 12) / "
                         f"({n_vertices}, 3): a state of another template or graph (delete the output folder)")
    R, t = world_from_object
    return DeformResult(vertices=V @ np.asarray(R).T + np.asarray(t), vertices_object=V, params=params,
                        energies={}, energies_initial={}, n_iterations=its, seconds=0.0, reason=reason)


def _solve_config(config: dict) -> dict:
    """The part of a ``deform.json`` config that changes the solved meshes (not which metrics are reported)."""
    return {k: config.get(k) for k in ("deform", "contact", "evidence_margin_mm")}


def _frame_complete(layout, frame: int, done: dict) -> bool:
    return frame in done and layout.object(frame).is_file() and all(
        layout.contact(frame, e).is_file() for e in (".npz", ".ply", ".png"))


def bound_by_evidence(result: DeformResult, rigid: np.ndarray, world_from_object, reach_mm: float,
                      margin_mm: float) -> tuple[DeformResult, dict]:
    """Scale a frame's deformation back to what the contact evidence supports.

    No vertex may move farther from the rigidly posed template than the hand reaches into it (``reach_mm``,
    the deepest penetration of the tracked hand into the rigid template) plus ``margin_mm`` (the tracked
    hand's uncertainty): a deformation pushed beyond that by an inconsistent hand or pose is not evidence.
    An overshooting displacement field is scaled uniformly (its shape, smooth and with fixed topology, kept).
    The graph map is affine in its parameters and the identity is the rest shape, so scaling the parameters'
    departure from the identity by the same factor gives exactly the scaled vertices: the bounded parameters
    are what the next frame warm-starts from and what the state file keeps (a runaway solve, e.g. a thin ear
    swung round by its base's rotation, no longer comes back in every later frame).

    Parameters
    ----------
    result : DeformResult of the frame
    rigid : (N, 3) float64, metres, the rigidly posed template (world frame)
    world_from_object : (R (3, 3), t (3,))
    reach_mm, margin_mm : float, millimetres

    Returns
    -------
    (DeformResult, dict) : the bounded result (vertices and parameters) and the record ``{"reach_mm",
        "allowed_mm", "max_displacement_mm", "clamped", "scale"}``
    """
    from dataclasses import replace

    D = np.asarray(result.vertices, dtype=np.float64) - rigid
    moved_mm = float(np.linalg.norm(D, axis=1).max() * 1e3) if len(D) else 0.0
    allowed = float(reach_mm) + float(margin_mm)
    scale = 1.0 if moved_mm <= allowed else allowed / moved_mm
    rec = {"reach_mm": float(reach_mm), "allowed_mm": allowed, "max_displacement_mm": moved_mm,
           "clamped": scale < 1.0, "scale": scale}
    if scale == 1.0:
        return result, rec
    from hmdo_geom.deform.graph import identity_params

    R, t = world_from_object
    V = rigid + scale * D
    x = np.asarray(result.params, dtype=np.float64)
    x0 = identity_params(len(x))
    return replace(result, vertices=V, vertices_object=(V - t) @ R, params=x0 + scale * (x - x0)), rec


def deform_sequence(session_root, rig, template_dir, poses_path, hands_dir, out, *,
                    options: SequenceDeformOptions | None = None, masks_dir=None, progress=None,
                    resample_masks: bool = False) -> dict:
    """Deform the template frame after frame and write meshes, contact maps and the report.

    Parameters
    ----------
    session_root : capture session folder (its frame count bounds the frames)
    rig : Rig or path of rig.json (cam_from_world at the masks' resolution)
    template_dir : template folder with template.ply and graph.npz
    poses_path : SEQ folder or its poses.json (world_from_object per frame)
    hands_dir : SEQ folder holding hand/<frame:06d>.ply (world frame)
    out : SEQ folder to write
    options : SequenceDeformOptions, optional
    masks_dir : MASKS folder (<camera>/<frame:06d>.png), optional (silhouette term off without it)
    progress : callable(done, total), optional
    resample_masks : bool, masks at another resolution of the rig's views are resampled to the rig cameras' size
        (:func:`read_masks`; the pipeline's working resolution); otherwise they are used as they are

    Returns
    -------
    dict, the report (also written to OUT/reports/deform.json)
    """
    from hmdo_geom.dataset import SequenceLayout, provenance, read_object_poses, read_session
    from hmdo_geom.deform.contact import ContactDiffuser
    from hmdo_geom.deform.contact_map import write_contact_map
    from hmdo_geom.fileio import read_json, write_json
    from hmdo_geom.mesh.io import load_mesh, save_mesh
    from hmdo_geom.metrics import intersection_volume_cm3, penetration_depth_mm
    from hmdo_geom.rig import Rig, load_rig

    o = options or SequenceDeformOptions()
    rig = rig if isinstance(rig, Rig) else load_rig(rig)
    session = read_session(session_root)
    template, graph = load_template_and_graph(template_dir)
    poses = read_object_poses(poses_path)
    frames = sorted(f for f in poses if f < session.n_frames and (o.frames is None or f in o.frames))
    if not frames:
        raise ValueError(f"{poses_path}: no posed frame within the session's {session.n_frames} frames")
    layout = SequenceLayout(Path(out))
    report_path = layout.stage_report(STAGE)
    prior = read_json(report_path) if report_path.is_file() else {}
    done = {int(r["frame"]): r for r in prior.get("frames", [])}
    if done and _solve_config(prior.get("config") or {}) != _solve_config(json.loads(json.dumps(o.to_dict()))):
        log.info("%s: solved with other options; every frame is solved again", report_path)
        done = {}
    deformer = FrameDeformer(template, graph, o.deform, source=str(Path(template_dir) / "graph.npz"))
    diffuser = ContactDiffuser(template, o.contact)
    report = {"stage": "deform", "units": {"energies": "λ·Σ|r|², residuals in mm / px", "seconds": "s"},
              "config": o.to_dict(),
              "provenance": provenance("hmdo object deform", config=o.to_dict(),
                                       inputs=[p for p in (Path(template_dir) / "template.ply",
                                                           Path(template_dir) / "graph.npz") if p.is_file()]),
              "inputs": {"session": str(session_root), "template": str(template_dir), "poses": str(poses_path),
                         "hands": str(hands_dir), "masks": None if masks_dir is None else str(masks_dir)},
              "frames": []}
    records = dict(done)
    previous = None
    prev_frame = None
    for i, k in enumerate(frames):
        R, t = poses[k]
        if _frame_complete(layout, k, done):
            previous, prev_frame = None, k
            if progress is not None:
                progress(i + 1, len(frames))
            continue
        if previous is None and prev_frame is not None and prev_frame == k - 1:
            previous = load_state(layout.root, prev_frame, poses[prev_frame], n_nodes=deformer.model.n_nodes,
                                  n_vertices=template.n_vertices)
            if previous is None and layout.object(prev_frame).is_file():  # an older output without a state
                Rp, tp = poses[prev_frame]
                previous = (load_mesh(layout.object(prev_frame)).vertices - tp) @ Rp  # back to the object frame
        if prev_frame is not None and prev_frame != k - 1:
            previous = None
        hand = read_hand(hands_dir, k)
        masks = read_masks(masks_dir, rig.names, k, sizes_wh=[c.size_wh for c in rig] if resample_masks else None)
        if masks is not None:  # a view the session did not record has no mask, whatever the masks folder holds
            masks = [m if session.recorded(c, k) else None for c, m in zip(rig.names, masks, strict=True)]
        t0 = time.perf_counter()
        res: DeformResult = deformer.deform((R, t), hand, cameras=list(rig), masks=masks, previous=previous,
                                            diffuser=diffuser)
        t1, c1 = time.perf_counter(), time.process_time()
        rigid = template.vertices @ R.T + t
        rest_posed = template.copy_with(vertices=rigid, vertex_normals=None)
        reach_mm = None  # the tracked hand's deepest penetration of the rigid template, measured once
        evidence = None
        if hand is not None and o.evidence_margin_mm is not None:
            reach_mm = penetration_depth_mm(rest_posed, hand)
            res, evidence = bound_by_evidence(res, rigid, (R, t), reach_mm, o.evidence_margin_mm)
        deformed = template.copy_with(vertices=res.vertices, vertex_normals=None)
        cmap = write_contact_map(layout, k, template, rigid, res.vertices, cameras=list(rig))
        rec = {"frame": k, **res.summary(), "contact_map": {kk: cmap[kk] for kk in ("max_mm", "mean_mm",
                                                                                     "n_displaced")}}
        if evidence is not None:
            rec["evidence"] = evidence
        if (o.metrics or o.intersection) and hand is not None:
            rec["metrics"] = {"penetration_mm": penetration_depth_mm(deformed, hand)}
            if o.intersection:
                rec["metrics"].update({
                    "intersection_cm3_rigid": intersection_volume_cm3(rest_posed, hand, voxel_mm=o.voxel_mm),
                    "intersection_cm3": intersection_volume_cm3(deformed, hand, voxel_mm=o.voxel_mm),
                    "penetration_mm_rigid": penetration_depth_mm(rest_posed, hand) if reach_mm is None else reach_mm})
        save_state(layout.root, k, res)
        save_mesh(layout.object(k), deformed)  # last: marks the frame complete (with the report record)
        rec["seconds_total"] = time.perf_counter() - t0
        rec["seconds_outputs"] = time.perf_counter() - t1  # contact map, metrics, state and mesh (not the report)
        rec["cpu_seconds_outputs"] = time.process_time() - c1
        records[k] = rec
        report["frames"] = [records[f] for f in sorted(records)]
        write_json(report_path, report)
        log.info("frame %d: %s, %d iterations, %.2f s, max displacement %.1f mm", k, res.reason, res.n_iterations,
                 res.seconds, cmap["max_mm"])
        previous, prev_frame = res, k
        if progress is not None:
            progress(i + 1, len(frames))
    report["frames"] = [records[f] for f in sorted(records)]
    write_json(report_path, report)
    return report
