"""Validity of the synthetic interaction truth, frame by frame (the checks ``hmdo synth check`` reports).

The soft-body stand-in (:mod:`hmdo_geom.synth.contact_truth`) is only a truth where it stays within the
model it claims to be: a smooth elastic surface pressed by a rigid hand. :func:`check_truth_frame` measures a
frame from its meshes alone (it trusts no figure the simulator reported, except whether its solve converged)
and names every check that fails:

- ``converged``: the contact solve ended with no point deeper than its tolerance in the other surface;
- ``folded``: no face turned by more than 90° from the rest shape;
- ``stretch``: no edge longer than ``max_edge_stretch`` × its rest length. 1.6× by default: the
  elongation at which knitted plush fabric (the dolls' skin) is taut, and where a surface drawn around a
  fingertip by a dent of its own depth is already 1.5× longer (π/2); beyond that the linear shell model is
  no longer a plausible stand-in;
- ``penetration``: neither surface deeper than ``max_penetration`` (0.1 mm) inside the other;
- ``untouched``: a doll the hand does not touch (farther than ``touch_distance``) is at rest
  (displacement ≤ ``rest_tolerance``, 0.5 mm);
- ``free``: in a frame the motion planner keeps free of contact (approach, retreat) the doll is at rest
  too: a hand that drags the doll on its way in or out fails here even if it touches.

Pure functions; the sequence writer calls :func:`check_truth_frame` before writing a frame, and
:func:`check_truth_session` re-measures a written session from its files.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.synth.contact_truth import HandDistance, edge_stretch, flipped_faces

__all__ = ["TruthLimits", "FrameCheck", "check_truth_frame", "check_truth_session", "CHECKS"]

#: the checks, in the order they are reported
CHECKS = ("converged", "folded", "stretch", "penetration", "untouched", "free")


@dataclass(frozen=True, kw_only=True)
class TruthLimits:
    """Bounds a valid truth frame stays within (see the module docstring for why these).

    Attributes
    ----------
    max_edge_stretch : float, deformed / rest edge length
    max_penetration : float, metres, either surface inside the other
    rest_tolerance : float, metres, largest displacement of a doll that nothing touches
    touch_distance : float, metres, a hand farther than this from the deformed doll does not touch it
    """

    max_edge_stretch: float = 1.6
    max_penetration: float = 1e-4
    rest_tolerance: float = 5e-4
    touch_distance: float = 1e-3

    def __post_init__(self) -> None:
        if not self.max_edge_stretch > 1.0:
            raise ValueError(f"TruthLimits.max_edge_stretch: expected > 1, got {self.max_edge_stretch}")
        for name in ("max_penetration", "rest_tolerance", "touch_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TruthLimits.{name}: expected > 0 (metres), got {getattr(self, name)}")


@dataclass(frozen=True, kw_only=True)
class FrameCheck:
    """One frame's measured validity.

    Attributes
    ----------
    frame : int
    free : bool, the frame was planned free of contact
    converged : bool or None (None: not known, e.g. a session written before the flag was recorded)
    n_flipped_faces : int
    max_edge_stretch : float
    max_penetration_mm : float, doll inside the hand
    max_hand_penetration_mm : float, hand inside the doll
    max_displacement_mm : float, largest vertex displacement from rest
    hand_gap_mm : float, smallest hand–doll distance (0 when they touch or overlap)
    problems : tuple of str, one ``"check: what"`` line per failed check (:data:`CHECKS` names)
    """

    frame: int
    free: bool
    converged: bool | None
    n_flipped_faces: int
    max_edge_stretch: float
    max_penetration_mm: float
    max_hand_penetration_mm: float
    max_displacement_mm: float
    hand_gap_mm: float
    problems: tuple = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict:
        d = asdict(self)
        d["problems"] = list(self.problems)
        d["ok"] = self.ok
        return d


def check_truth_frame(rest: TriMesh, deformed: np.ndarray, hand_vertices: np.ndarray, hand_faces: np.ndarray, *,
                      frame: int, free: bool, converged: bool | None = None,
                      limits: TruthLimits | None = None) -> FrameCheck:
    """Measure one truth frame and name the checks it fails.

    Parameters
    ----------
    rest : TriMesh, the doll at rest (doll frame, metres)
    deformed : (N, 3) float64, metres, the frame's doll (doll frame, rest topology)
    hand_vertices : (M, 3) float64, metres, the frame's hand in the doll frame
    hand_faces : (K, 3) int64
    frame : int, for the report
    free : bool, the motion planner keeps this frame free of contact
    converged : bool, optional, the contact solve's own verdict
    limits : TruthLimits, optional

    Returns
    -------
    FrameCheck
    """
    lim = limits or TruthLimits()
    V0 = np.asarray(rest.vertices, dtype=np.float64)
    F = np.asarray(rest.faces, dtype=np.int64)
    U = np.asarray(deformed, dtype=np.float64)
    H = np.asarray(hand_vertices, dtype=np.float64)
    if U.shape != V0.shape:
        raise ValueError(f"deformed: expected the rest shape {V0.shape}, got {U.shape}")
    sd_doll, _, _ = HandDistance(H, hand_faces).query(U)  # doll vertices against the hand
    sd_hand, _, _ = HandDistance(U, F).query(H)  # hand vertices against the doll
    pen = float(max(0.0, -sd_doll.min()))
    hpen = float(max(0.0, -sd_hand.min()))
    gap = float(max(0.0, min(sd_doll.min(), sd_hand.min())))
    disp = float(np.linalg.norm(U - V0, axis=1).max())
    n_flip = int(flipped_faces(V0, U, F).size)
    stretch = float(edge_stretch(V0, U, F).max())
    problems = []
    if converged is False:
        problems.append("converged: the contact solve stopped above its tolerance")
    if n_flip:
        problems.append(f"folded: {n_flip} faces turned by more than 90°")
    if stretch > lim.max_edge_stretch:
        problems.append(f"stretch: an edge at {stretch:.2f}× its rest length (limit {lim.max_edge_stretch:.2f}×)")
    if max(pen, hpen) > lim.max_penetration:
        problems.append(f"penetration: doll {pen * 1e3:.2f} mm inside the hand, hand {hpen * 1e3:.2f} mm inside the "
                        f"doll (limit {lim.max_penetration * 1e3:.2f} mm)")
    if gap > lim.touch_distance and disp > lim.rest_tolerance:
        problems.append(f"untouched: the doll moved {disp * 1e3:.1f} mm while the hand is {gap * 1e3:.1f} mm away "
                        f"(limit {lim.rest_tolerance * 1e3:.1f} mm)")
    if free and disp > lim.rest_tolerance:
        problems.append(f"free: the doll moved {disp * 1e3:.1f} mm in a frame planned free of contact "
                        f"(limit {lim.rest_tolerance * 1e3:.1f} mm)")
    return FrameCheck(frame=frame, free=bool(free), converged=converged, n_flipped_faces=n_flip,
                      max_edge_stretch=stretch, max_penetration_mm=pen * 1e3, max_hand_penetration_mm=hpen * 1e3,
                      max_displacement_mm=disp * 1e3, hand_gap_mm=gap * 1e3, problems=tuple(problems))


def check_truth_session(session, *, limits: TruthLimits | None = None, progress=None) -> list[FrameCheck]:
    """Re-measure every frame of a written interaction truth (``session/truth/``) from its files.

    Parameters
    ----------
    session : folder of ``hmdo synth sequence``
    limits : TruthLimits, optional
    progress : callable(done, total), optional

    Returns
    -------
    list of FrameCheck, one per frame, in order
    """
    from hmdo_geom.dataset import SessionLayout
    from hmdo_geom.mesh.io import load_mesh

    truth = SessionLayout(Path(session)).truth
    contact_path = truth / "contact.json"
    if not contact_path.is_file():
        raise FileNotFoundError(f"{contact_path}: no interaction truth here (written by `hmdo synth sequence`)")
    try:
        frames = json.loads(contact_path.read_text(encoding="utf-8"))["frames"]
        poses = {int(f["frame"]): f for f in
                 json.loads((truth / "object_poses.json").read_text(encoding="utf-8"))["frames"]}
    except (KeyError, TypeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{contact_path}: expected {{'frames': [...]}} beside object_poses.json ({exc})") from None
    rest = load_mesh(truth / "object.ply")
    out = []
    for i, rec in enumerate(frames):
        k = int(rec["frame"])
        hand = load_mesh(truth / "hand" / f"{k:06d}.ply")
        R, t = np.asarray(poses[k]["R"], dtype=np.float64), np.asarray(poses[k]["t"], dtype=np.float64)
        doll = load_mesh(truth / "object" / f"{k:06d}.ply").vertices
        out.append(check_truth_frame(rest, doll, (hand.vertices - t) @ R, hand.faces, frame=k,
                                     free=bool(rec.get("hand_free", False)), converged=rec.get("converged"),
                                     limits=limits))
        if progress is not None:
            progress(i + 1, len(frames))
    return out
