"""Synthetic hand–doll interaction sequences with exact ground truth (``hmdo synth sequence``).

A right hand (the open model of :mod:`hmdo_geom.hand`) approaches one of the procedural dolls and
interacts in one of the forms the paper shows: a one-finger ``poke``, a thumb–index ``pinch``, a
whole-hand ``squeeze``, or holding and ``rotate``-ing the doll (which then turns and lifts rigidly
with the hand). Motion is sampled at 110 fps (the paper's capture rate). Fingertip targets are set on
the doll's surface and the hand pose is solved from them by damped least squares on the model's
analytic keypoint Jacobian, within joint limits.

Ground-truth deformation is independent of the reconstruction's model (no deformation graph, no
geodesic diffusion, no ray targets): the soft-body stand-in of :mod:`hmdo_geom.synth.contact_truth`
(an elastic shell on an elastic foundation pressed by a rigid, frictionless hand, quasi-static
sub-steps through the whole sequence, in frame order, base held on the table). Per frame the residual
interpenetration both ways, folded faces and the largest edge stretch are recorded in
``truth/contact.json``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from hmdo_geom.hand.model import HandModel
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.synth.contact_truth import (  # noqa: F401  (re-exported: the truth's options live in the sequence's)
    ContactOptions,
    ContactResult,
    ContactSimulator,
    HandDistance,
    solve_contact_deformation,
)
from hmdo_geom.transforms import rotvec_to_matrix

logger = logging.getLogger(__name__)

PAPER_FPS = 110.0


class InteractionForm(StrEnum):
    """The interaction forms of a synthetic sequence."""

    POKE = "poke"
    PINCH = "pinch"
    SQUEEZE = "squeeze"
    ROTATE = "rotate"


# --------------------------------------------------------------------------- motion planning


@dataclass(frozen=True, kw_only=True)
class MotionOptions:
    """Options of :func:`plan_motion`.

    Attributes
    ----------
    press_depth : float, metres, how far fingertip targets go below the rest surface at full press
    approach : float, metres, distance of the fingertips from their contacts at the first frame
    rotate_deg : float, degrees, object yaw during a ``rotate`` interaction
    lift : float, metres, object lift during a ``rotate`` interaction
    pad_offset : float, metres, grasp targets of the tip keypoints lie this far outside the surface (a
        fingertip's radius: the pad touches first when fingers wrap around)
    """

    press_depth: float = 0.008
    approach: float = 0.05
    rotate_deg: float = 35.0
    lift: float = 0.03
    pad_offset: float = 0.007


@dataclass(frozen=True, kw_only=True, eq=False)
class Motion:
    """Planned motion: hand pose θ (anatomical, world) and ``world_from_object`` per frame."""

    theta: np.ndarray
    object_R: np.ndarray
    object_t: np.ndarray
    contact_tips: tuple[int, ...]
    press: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _smooth(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _first_hit(mesh: TriMesh, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from hmdo_geom.mesh.rays import cast_rays

    hits = cast_rays(mesh, origins, dirs)
    p, n = hits.points(origins, dirs), np.array(hits.normals, dtype=np.float64)
    if not np.all(hits.hit):  # a thin or oddly shaped doll: take the vertex nearest to the missed ray
        normals = mesh.vertex_normals if mesh.vertex_normals is not None else mesh.compute_vertex_normals()
        for i in np.flatnonzero(~hits.hit):
            d = dirs[i] / np.linalg.norm(dirs[i])
            rel = mesh.vertices - origins[i]
            along = rel @ d
            off = np.linalg.norm(rel - along[:, None] * d, axis=1) + np.where(along > 0, 0.0, np.inf)
            j = int(np.argmin(off))
            p[i], n[i] = mesh.vertices[j], normals[j]
    return p, n


def _contacts(form: InteractionForm, doll: TriMesh) -> tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]:
    """Fingertip keypoints in contact, their rest contact points, outward normals, and the approach direction."""
    V = doll.vertices
    lo, hi = V.min(axis=0), V.max(axis=0)
    h = hi[2] - lo[2]
    if form is InteractionForm.POKE:
        o = np.array([[hi[0] + 0.05, 0.0, 0.33 * h]])
        p, n = _first_hit(doll, o, np.array([[-1.0, 0.0, 0.0]]))
        return (8,), p, n, n[0]
    # head sides: the widest section in the upper part
    top = V[V[:, 2] > 0.6 * h]
    zc = float(np.median(top[:, 2]))
    xc = float(np.median(top[:, 0]))
    if form is InteractionForm.PINCH:
        tips = (4, 8)
        o = np.array([[xc, hi[1] + 0.05, zc + 0.01], [xc, lo[1] - 0.05, zc + 0.01]])
        d = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
        approach = np.array([0.0, 0.0, 1.0])
    else:
        tips = (4, 8, 12, 16, 20)
        o = np.array([[xc, hi[1] + 0.05, zc], [xc + 0.03, lo[1] - 0.05, zc + 0.015],
                      [xc + 0.01, lo[1] - 0.05, zc + 0.005], [xc - 0.01, lo[1] - 0.05, zc - 0.005],
                      [xc - 0.03, lo[1] - 0.05, zc - 0.015]])
        d = np.array([[0.0, -1.0, 0.0]] + [[0.0, 1.0, 0.0]] * 4)
        approach = np.array([0.0, 0.0, 1.0])
    p, n = _first_hit(doll, o, d)
    return tips, p, n, approach


def _preset(form: InteractionForm) -> np.ndarray:
    """Anatomical joint angles (22,) of the hand shape each form starts from."""
    from hmdo_geom.hand.skeleton import JOINT_NAMES, anatomical_dofs

    joint, axis, lo, hi = anatomical_dofs()
    a = np.zeros(len(joint))
    for d, (j, c) in enumerate(zip(joint, axis, strict=True)):
        name = JOINT_NAMES[j]
        finger, part = name.split("_")
        if c != 0:
            a[d] = np.deg2rad(25.0) if (finger == "thumb" and part == "cmc" and c == 1) else 0.0
            continue
        curl = {"mcp": 35.0, "pip": 45.0, "dip": 25.0, "cmc": 20.0, "ip": 25.0}[part]
        if form in (InteractionForm.SQUEEZE, InteractionForm.ROTATE) and finger == "thumb" and part in ("mcp", "ip"):
            curl = 5.0  # a straight thumb: its pad, not its bent joint, meets the doll
        if form is InteractionForm.POKE:
            curl = 0.0 if finger == "index" else {"mcp": 80.0, "pip": 95.0, "dip": 60.0, "cmc": 25, "ip": 40}[part]
        elif form is InteractionForm.PINCH and finger not in ("thumb", "index"):
            curl = {"mcp": 60.0, "pip": 80.0, "dip": 50.0}[part]
        a[d] = np.deg2rad(curl)
    return np.clip(a, lo, hi)


def _initial_global(model: HandModel, form: InteractionForm, approach: np.ndarray, contacts: np.ndarray,
                    preset: np.ndarray, tips: tuple[int, ...]) -> np.ndarray:
    """θ whose fingers point against ``approach`` with the contact tips near their contacts."""
    fwd = -approach / np.linalg.norm(approach)
    if form is InteractionForm.POKE:
        back = np.array([0.0, 0.0, 1.0]) - fwd[2] * fwd
    else:
        back = np.array([1.0, 0.0, 0.0]) - fwd[0] * fwd  # palm towards the doll's back, thumb to +y side
    back /= np.linalg.norm(back)
    side = np.cross(back, fwd)
    R = np.stack([fwd, side, back], axis=1)  # hand x (fingers), y (thumb side), z (back of hand)
    if form is not InteractionForm.POKE:
        R = R @ rotvec_to_matrix(np.array([np.pi / 2, 0.0, 0.0]))  # palm faces the grasped part's side
    from hmdo_geom.transforms import matrix_to_rotvec

    th = HandModel.zero_pose()
    th[:3] = matrix_to_rotvec(R)
    th[6:] = preset
    kp = model.keypoints(th)
    th[3:6] = contacts.mean(axis=0) + approach * 0.05 - kp[list(tips)].mean(axis=0)
    return th


#: keypoints kept clear of the doll by the planner and their clearance (m): the wrist, palm knuckles and thumb
#: base by a palm's thickness; the finger joints (thumb IP, PIP, DIP) by about a finger's radius, so a finger
#: wraps the doll with its pad instead of slicing into it with its side
_CLEAR_KEYPOINTS = [0, 1, 2, 5, 9, 13, 17, 3, 6, 7, 10, 11, 14, 15, 18, 19]
_CLEARANCE = np.array([0.016] * 7 + [0.008] * 9)
_CLEAR_WEIGHT = 1.0

def _ik(model: HandModel, theta0: np.ndarray, tips: tuple[int, ...], targets: np.ndarray, preset: np.ndarray,
        iterations: int, reg: float = 3e-4, doll: HandDistance | None = None) -> np.ndarray:
    """Damped least squares on fingertip targets, regularised towards ``preset``, within joint limits.

    With ``doll`` (its distance field), the palm and finger-joint keypoints are also pushed to stay
    ``_CLEARANCE`` outside it (a one-sided penalty), so the hand wraps the doll instead of sinking into it.
    """
    th = theta0.copy()
    idx = list(tips)
    W = np.full(len(th), reg)
    W[:6] = 1e-6
    for _ in range(iterations):
        X, J = model.keypoint_jacobian(th)
        r = (X[idx] - targets).reshape(-1)
        Jr = J[idx].reshape(-1, len(th))
        if doll is not None:
            sd, cp, _ = doll.query(X[_CLEAR_KEYPOINTS])
            g = X[_CLEAR_KEYPOINTS] - cp
            g *= np.sign(sd)[:, None] / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
            viol = sd < _CLEARANCE
            if viol.any():  # weighted above the tip targets: the hand keeps clear, the tips come as close as they can
                r = np.concatenate([r, _CLEAR_WEIGHT * (sd - _CLEARANCE)[viol]])
                Jr = np.concatenate([Jr, _CLEAR_WEIGHT * np.einsum("ka,kap->kp", g[viol], J[_CLEAR_KEYPOINTS][viol])])
        prior = th - np.concatenate([th[:6], preset])
        H = Jr.T @ Jr + np.diag(W) + 1e-6 * np.eye(len(th))
        g = Jr.T @ r + W * prior
        step = np.linalg.solve(H, g)
        th = HandModel.clamp(th - step)
        if np.abs(step).max() < 1e-7:
            break
    return th


def plan_motion(model: HandModel, doll: TriMesh, form: InteractionForm | str, *, n_frames: int,
                fps: float = PAPER_FPS, options: MotionOptions | None = None, seed: int = 0) -> Motion:
    """Hand and object motion of one interaction.

    Phases over the sequence: approach (0–35 %), press (35–55 %), hold (55–75 %; a ``rotate`` turns and
    lifts the doll from 35 to 85 %), release (75–100 %). The doll stands at the world origin with a
    seeded yaw; fingertip targets are fixed in its frame, so the hand moves with it.

    Returns
    -------
    Motion with θ ``(n_frames, 28)`` (world), object rotations ``(n_frames, 3, 3)`` and translations.
    """
    form = InteractionForm(form)
    o = options or MotionOptions()
    rng = np.random.default_rng([seed, 3])
    yaw0 = rng.uniform(-np.pi, np.pi)
    tips, cp, cn, approach = _contacts(form, doll)
    preset = _preset(form)
    th_doll = _initial_global(model, form, approach, cp, preset, tips)
    clear = HandDistance(doll.vertices, doll.faces)
    s = np.arange(n_frames) / max(n_frames - 1, 1)
    if n_frames == 1:
        s = np.array([0.5])
    press = _smooth((s - 0.35) / 0.2) * (1.0 - _smooth((s - 0.75) / 0.2))
    away = 1.0 - _smooth(s / 0.35) + _smooth((s - 0.8) / 0.2)
    away = np.clip(away, 0.0, 1.0)
    thetas, Rs, ts = [], [], []
    R0 = rotvec_to_matrix(np.array([0.0, 0.0, yaw0]))
    j0 = model.joints[0]
    for k in range(n_frames):
        targets = cp + cn * (0.4 * o.approach * away[k] + 0.004 * (1 - press[k]) - o.press_depth * press[k])
        if form is not InteractionForm.POKE:
            # grasps come from above; the finger pads, not the tip poles, meet the surface
            targets = targets + approach * o.approach * away[k] + cn * o.pad_offset
        if k == 0:  # reach the targets first, then keep the palm clear
            th_doll = _ik(model, th_doll, tips, targets, preset, 30)
        th_doll = _ik(model, th_doll, tips, targets, preset, 30 if k == 0 else 8,
                      doll=None if form is InteractionForm.POKE else clear)
        if form is InteractionForm.ROTATE:
            rot = _smooth((s[k] - 0.35) / 0.5)
            Ro = R0 @ rotvec_to_matrix(np.array([0.0, 0.0, np.deg2rad(o.rotate_deg) * rot]))
            to = np.array([0.0, 0.0, o.lift * rot])
        else:
            Ro, to = R0, np.zeros(3)
        # world hand = world_from_object ∘ hand in the doll frame (rotation about the rest wrist)
        th = th_doll.copy()
        from hmdo_geom.transforms import matrix_to_rotvec

        th[:3] = matrix_to_rotvec(Ro @ rotvec_to_matrix(th_doll[:3]))
        th[3:6] = Ro @ (j0 + th_doll[3:6]) + to - j0
        thetas.append(th)
        Rs.append(Ro)
        ts.append(to)
    return Motion(theta=np.array(thetas), object_R=np.array(Rs), object_t=np.array(ts), contact_tips=tips,
                  press=press)


# --------------------------------------------------------------------------- the session writer


@dataclass(frozen=True, kw_only=True)
class SequenceOptions:
    """Options of :func:`write_interaction_sequence`.

    Attributes
    ----------
    form : InteractionForm
    n_frames : int
    fps : float, Hz (110: the paper's capture)
    render : RenderOptions
    motion : MotionOptions
    contact : ContactOptions
    detector : SimulatedDetectorOptions
    """

    form: InteractionForm = InteractionForm.SQUEEZE
    n_frames: int = 60
    fps: float = PAPER_FPS
    render: object = None
    motion: MotionOptions = field(default_factory=MotionOptions)
    contact: ContactOptions = field(default_factory=ContactOptions)
    detector: object = None

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"n_frames: expected at least 1, got {self.n_frames}")
        if self.fps <= 0:
            raise ValueError(f"fps: expected a positive rate, got {self.fps}")
        InteractionForm(self.form)


def write_interaction_sequence(out, rig, doll: TriMesh, *, options: SequenceOptions | None = None,
                               hand: HandModel | None = None, seed: int = 0, doll_name: str = "doll",
                               progress=None) -> dict:
    """Render a hand–doll interaction into a capture session with ground truth under ``truth/``.

    Parameters
    ----------
    out : folder (created); frames whose deformed mesh and images exist are kept (resume)
    rig : Rig at full resolution (images at ``options.render.scale``)
    doll : TriMesh, the template in its own frame (base at the origin)
    hand : HandModel, optional (default: the open right hand, built here)
    seed : int, motion, rendering-noise and detector seed
    progress : callable(done, total), optional

    Returns
    -------
    dict, the per-frame report also written to ``truth/contact.json``
    """
    from pathlib import Path

    from hmdo_geom.dataset import SessionLayout, SessionManifest, provenance, write_session_manifest, write_timestamps
    from hmdo_geom.fileio import write_json, write_png
    from hmdo_geom.mesh.io import load_mesh, save_mesh
    from hmdo_geom.rig import save_rig
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions, detect_frame, write_kp2d
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.session import DEPTH_SCALE, write_view

    o = options or SequenceOptions()
    ropts = o.render if o.render is not None else RenderOptions(seed=seed)
    dopts = o.detector if o.detector is not None else SimulatedDetectorOptions()
    model = hand if hand is not None else HandModel.build("right")
    layout = SessionLayout(Path(out))
    layout.root.mkdir(parents=True, exist_ok=True)
    truth = layout.truth
    renderer = RigRenderer(rig, ropts)
    motion = plan_motion(model, doll, o.form, n_frames=o.n_frames, fps=o.fps, options=o.motion, seed=seed)
    save_rig(truth / "rig.json", renderer.rig)
    save_mesh(truth / "object.ply", doll)
    model.save(truth / "hand_model.npz")
    for cam, plate in zip(renderer.cameras, renderer.background_plates(), strict=True):
        if not layout.background(cam.name).is_file():
            write_png(layout.background(cam.name), plate)
    rng_det = np.random.default_rng([seed, 11])
    fks = [model.forward(motion.theta[k]) for k in range(o.n_frames)]
    obj_paths = [truth / "object" / f"{k:06d}.ply" for k in range(o.n_frames)]
    done = [p.is_file() and all(layout.image(c.name, k).is_file() for c in renderer.cameras)
            for k, p in enumerate(obj_paths)]
    # the doll's state carries over frames (quasi-static contact): a resumed run replays the whole chain
    # (deterministic) rather than restart the simulator from a saved frame
    results: list = [None] * o.n_frames
    if not all(done):
        sim = ContactSimulator(doll, model.faces, o.contact)
        for k in range(o.n_frames):
            R, t = motion.object_R[k], motion.object_t[k]
            results[k] = sim.step((model.skin(fks[k]) - t) @ R)
            r = results[k]
            logger.info("truth frame %d/%d: %d substeps, %d rounds, penetration %.2f / %.2f mm, %d folded faces, "
                        "stretch %.2f", k + 1, o.n_frames, r.substeps, r.rounds, r.max_penetration * 1e3,
                        r.max_hand_penetration * 1e3, r.n_flipped_faces, r.max_edge_stretch)
    report, hand_frames, kp_frames = [], [], []
    for k in range(o.n_frames):
        th = motion.theta[k]
        R, t = motion.object_R[k], motion.object_t[k]
        fk = fks[k]
        obj_path = obj_paths[k]
        res = results[k]  # None: every frame was complete (nothing simulated, no figures to report)
        Vd = load_mesh(obj_path).vertices if done[k] else res.vertices
        deformed = doll.copy_with(vertices=Vd, vertex_normals=None)
        hand_mesh = model.posed_mesh(fk)
        if not done[k]:
            views = renderer.render([SceneBody(mesh=deformed, instance_id=1, world_from_body=(R, t)),
                                     SceneBody(mesh=hand_mesh, instance_id=2)], frame=k)
            for v in views:
                write_view(layout, v, k)
                write_png(layout.truth_image("hand_masks", v.camera, k), v.hand_mask.astype(np.uint8) * 255)
            save_mesh(truth / "hand" / f"{k:06d}.ply", hand_mesh)
            (truth / "contact").mkdir(parents=True, exist_ok=True)
            np.savez_compressed(truth / "contact" / f"{k:06d}.npz", displacement_mm=(Vd - doll.vertices) * 1e3)
            save_mesh(obj_path, deformed)  # last: marks the frame complete
        world_doll = deformed.transformed(R, t)
        views_kp, raw = detect_frame(renderer.cameras, [{"hand": model.side, "keypoints": fk.keypoints,
                                                            "occluders": [world_doll]}], rng_det, dopts)
        kp_frames.append({"frame": k, "views": views_kp})
        hand_frames.append({
            "frame": k, "theta": th, "joints": fk.joints, "keypoints": fk.keypoints,
            "keypoints_2d": {c: raw[c][0].true_points for c in raw},
            "occluded": {c: raw[c][0].occluded.tolist() for c in raw}})
        report.append({"frame": k, "press": float(motion.press[k]),
                       **({} if res is None else {"n_constrained": res.n_constrained,
                                                  "n_hand_constrained": res.n_hand_constrained,
                                                  "rounds": res.rounds, "substeps": res.substeps,
                                                  "max_penetration_mm": res.max_penetration * 1e3,
                                                  "max_hand_penetration_mm": res.max_hand_penetration * 1e3,
                                                  "volume_ratio": res.volume_ratio, "converged": res.converged,
                                                  "n_flipped_faces": res.n_flipped_faces,
                                                  "max_edge_stretch": res.max_edge_stretch,
                                                  "max_displacement_mm": float(np.linalg.norm(
                                                      Vd - doll.vertices, axis=1).max() * 1e3)})})
        if progress is not None:
            progress(k + 1, o.n_frames)
    write_json(truth / "object_poses.json", {
        "frame_of": "world_from_object", "units": "metres",
        "frames": [{"frame": k, "R": motion.object_R[k], "t": motion.object_t[k]} for k in range(o.n_frames)]})
    write_json(truth / "hand_poses.json", {
        "hands": [{"hand": model.side, "instance_id": 2, "mode": "anatomical",
                   "parameterisation": "theta[0:3] global rotvec about the rest wrist, theta[3:6] translation "
                                       "(m), theta[6:] anatomical angles (rad), see hmdo_geom.hand.model",
                   "shape": None, "frames": hand_frames}]})
    write_json(truth / "contact.json", {"frames": report})
    write_kp2d(layout.root / "kp2d.json", kp_frames, options=dopts, seed=seed)
    rng = np.random.default_rng([seed, 7])
    offsets = rng.normal(0.0, 20e-6, len(rig))
    write_timestamps(layout.root, [(k, cam.name, k / o.fps + offsets[i])
                                   for k in range(o.n_frames) for i, cam in enumerate(renderer.cameras)])
    from dataclasses import asdict

    cfg = {"form": str(InteractionForm(o.form)), "n_frames": o.n_frames, "fps": o.fps, "doll": doll_name,
           "render": asdict(ropts), "motion": asdict(o.motion), "contact": asdict(o.contact)}
    write_session_manifest(layout.root, SessionManifest(
        rig_name=rig.name, fps=o.fps, n_frames=o.n_frames,
        cameras=[{"name": c.name, "serial": c.serial} for c in renderer.cameras], synthetic=True,
        provenance=provenance("hmdo synth sequence", config=cfg, seed=seed),
        extra={"image_size_wh": list(renderer.cameras[0].size_wh), "truth_depth_scale": DEPTH_SCALE,
               "interaction": str(InteractionForm(o.form))}))
    return {"frames": report}
