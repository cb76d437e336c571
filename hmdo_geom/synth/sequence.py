"""Synthetic hand–doll interaction sequences with exact ground truth (``hmdo synth sequence``).

A right hand (the open model of :mod:`hmdo_geom.hand`) approaches one of the procedural dolls and
interacts in one of the forms the paper shows: a one-finger ``poke``, a thumb–index ``pinch``, a
whole-hand ``squeeze``, or holding and ``rotate``-ing the doll (which then turns and lifts rigidly
with the hand). Motion is sampled at 110 fps (the paper's capture rate). Fingertip targets are set on
the doll's surface and the hand pose is solved from them by damped least squares on the model's
analytic keypoint Jacobian, within joint limits.

Ground-truth deformation is independent of the reconstruction's model (no deformation graph, no
geodesic diffusion): per frame, from the rest template (elastic, no plastic memory), doll vertices
inside the posed hand are projected onto the hand's surface and imposed as constraints of an
as-rigid-as-possible solve (libigl ``arap``, spokes-and-rims energy) with the base held on the
table; newly penetrating vertices join the constraints for a few rounds, and a uniform normal offset
of the free vertices restores the rest volume. The residual interpenetration (depth of doll
vertices inside the hand) is measured and recorded per frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import StrEnum

import igl
import numpy as np
import open3d as o3d

from hmdo_geom.hand.model import HandModel
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.transforms import rotvec_to_matrix

logger = logging.getLogger(__name__)

PAPER_FPS = 110.0


class InteractionForm(StrEnum):
    """The interaction forms of a synthetic sequence."""

    POKE = "poke"
    PINCH = "pinch"
    SQUEEZE = "squeeze"
    ROTATE = "rotate"


@dataclass(frozen=True, kw_only=True)
class ContactOptions:
    """Options of :func:`solve_contact_deformation`.

    Attributes
    ----------
    margin : float, metres, constrained vertices are placed this far outside the hand surface
    tolerance : float, metres, a vertex deeper than this inside the hand becomes a constraint
    max_rounds : int, constraint-update rounds
    max_exit_run : float, metres, longest path inside the hand along a vertex's inward normal that is
        used to push it out (longer: projection to the closest point)
    max_push : float, metres, a target farther than this from the vertex's rest position is replaced by
        the closest point on the hand
    arap_iterations : int, local-global iterations per solve
    base_height : float, metres, vertices below this (doll frame) stay fixed on the table
    preserve_volume : bool, restore the rest volume with a normal offset of the free vertices
    """

    margin: float = 0.0002
    tolerance: float = 0.0001
    max_rounds: int = 10
    max_exit_run: float = 0.03
    max_push: float = 0.03
    arap_iterations: int = 10
    base_height: float = 0.004
    preserve_volume: bool = True


@dataclass(frozen=True, kw_only=True, eq=False)
class ContactResult:
    """A deformed doll and how it was found.

    Attributes
    ----------
    vertices : (N, 3) float64, metres, deformed template (doll frame, template topology)
    n_constrained : int, contact vertices imposed in the last round
    max_penetration : float, metres, deepest doll vertex inside the hand after the solve (0 if none)
    max_hand_penetration : float, metres, deepest hand vertex inside the deformed doll (0 if none)
    volume_ratio : float, deformed / rest volume
    rounds : int
    converged : bool, no vertex deeper than ``tolerance`` remained
    """

    vertices: np.ndarray
    n_constrained: int
    max_penetration: float
    max_hand_penetration: float
    volume_ratio: float
    rounds: int
    converged: bool


def _volume(V: np.ndarray, F: np.ndarray) -> float:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


class HandDistance:
    """Signed distance and closest points to one closed surface (the posed hand; an Open3D BVH)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(faces, np.uint32)))

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance ``(N,)`` (negative inside, metres), closest points ``(N, 3)``, their normals."""
        q = o3d.core.Tensor(np.asarray(points, np.float32))
        sd = self.scene.compute_signed_distance(q, nsamples=3).numpy().astype(np.float64)
        cp = self.scene.compute_closest_points(q)
        return sd, cp["points"].numpy().astype(np.float64), cp["primitive_normals"].numpy().astype(np.float64)

    def exit_distance(self, points: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Distance ``(N,)`` (metres, inf when nothing is hit) along unit ``directions`` to the hand's surface."""
        rays = np.concatenate([points, directions], axis=1).astype(np.float32)
        return self.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)


def solve_contact_deformation(rest: TriMesh, hand_vertices: np.ndarray, hand_faces: np.ndarray,
                              options: ContactOptions | None = None) -> ContactResult:
    """Deform the doll so that no vertex lies inside the hand (ARAP with collision constraints).

    Parameters
    ----------
    rest : TriMesh, the doll template in its own frame
    hand_vertices : (M, 3) float64, metres, the posed hand in the doll frame
    hand_faces : (K, 3) int64
    options : ContactOptions, optional

    Returns
    -------
    ContactResult
    """
    o = options or ContactOptions()
    V0 = np.asarray(rest.vertices, dtype=np.float64)
    F = np.asarray(rest.faces, dtype=np.int64)
    hand = HandDistance(hand_vertices, hand_faces)
    base = np.flatnonzero(V0[:, 2] < o.base_height)
    # only vertices near the hand can be touched: the rest keep their rest position unless ARAP moves them
    lo, hi = hand_vertices.min(axis=0) - 0.01, hand_vertices.max(axis=0) + 0.01
    near = np.flatnonzero(np.all((V0 >= lo) & (V0 <= hi), axis=1))
    vol0 = _volume(V0, F)
    normals = igl.per_vertex_normals(V0, F)
    U = V0.copy()
    targets: dict[int, np.ndarray] = {}
    rounds = 0
    for rounds in range(1, o.max_rounds + 1):
        sd, cp, n = hand.query(U[near])
        deep = sd < -o.tolerance
        if not deep.any():
            rounds -= 1
            break
        # push each penetrating vertex inwards along its rest normal, out through the far side of the
        # hand part it meets (closest-point projection would move vertices deep inside a fingertip out
        # through its back, and folds the surface around it)
        idx = near[deep]
        inward = -normals[idx]
        start = V0[idx].copy()
        outside = hand.query(start)[0] >= 0
        if outside.any():  # dragged in by the solve: skip to where the ray enters the hand
            t_in = hand.exit_distance(start[outside], inward[outside])
            start[outside] += np.where(np.isfinite(t_in), t_in + 1e-5, 0.0)[:, None] * inward[outside]
        run = hand.exit_distance(start, inward)
        ok = run < o.max_exit_run
        for i, s0, te, p, nn, d, good in zip(idx, start, run, cp[deep], n[deep], inward, ok, strict=True):
            # a long run inside the hand means the normal grazes it (a finger lying along the surface):
            # the closest point is the better exit there
            tgt = s0 + (te + o.margin) * d if good else p + o.margin * nn
            if np.linalg.norm(tgt - V0[i]) > o.max_push:  # a ray through the hand's far side: project instead
                tgt = p + o.margin * nn
            targets[int(i)] = tgt
        if not ok.all():
            logger.debug("contact: %d penetrating vertices projected to the closest point", int((~ok).sum()))
        # a constraint already placed follows the hand's surface where the solve left it
        b = np.array(sorted(set(targets) - set(base.tolist())), dtype=np.int64)
        allb = np.concatenate([base, b]).astype(np.int32)
        bc = np.concatenate([V0[base], np.array([targets[int(i)] for i in b]).reshape(-1, 3)])
        data = igl.ARAPData()
        data.max_iter = o.arap_iterations
        igl.arap_precomputation(V0, F, 3, allb, data)
        U0 = U.copy()
        U0[allb] = bc
        U = np.asarray(igl.arap_solve(bc, data, U0), dtype=np.float64)
        if o.preserve_volume:
            free = np.ones(len(U), bool)
            free[allb] = False
            N = igl.per_vertex_normals(U, F)
            A = np.asarray(igl.massmatrix(U, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal())
            dv = vol0 - _volume(U, F)
            area = float(A[free].sum())
            if area > 0:
                U[free] += (dv / area) * N[free]
    sd, _, _ = hand.query(U[near])
    depth = float(max(0.0, -sd.min())) if len(sd) else 0.0
    hand_depth = 0.0
    if targets:  # the other way round: hand vertices inside the deformed doll
        doll = HandDistance(U, F)
        sdh, _, _ = doll.query(np.asarray(hand_vertices, dtype=np.float64))
        hand_depth = float(max(0.0, -sdh.min()))
    return ContactResult(vertices=U, n_constrained=len(targets), max_penetration=depth,
                         max_hand_penetration=hand_depth,
                         volume_ratio=_volume(U, F) / vol0, rounds=rounds, converged=depth <= o.tolerance + 1e-6)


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


#: keypoints kept clear of the doll by the planner (wrist, palm knuckles, thumb base) and their clearance (m)
_CLEAR_KEYPOINTS = [0, 1, 2, 5, 9, 13, 17]
_CLEARANCE = 0.016


def _ik(model: HandModel, theta0: np.ndarray, tips: tuple[int, ...], targets: np.ndarray, preset: np.ndarray,
        iterations: int, reg: float = 3e-4, doll: HandDistance | None = None) -> np.ndarray:
    """Damped least squares on fingertip targets, regularised towards ``preset``, within joint limits.

    With ``doll`` (its distance field), the palm keypoints are also pushed to stay ``_CLEARANCE`` outside it
    (a one-sided penalty), so the palm wraps the doll instead of sinking into it.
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
            if viol.any():
                r = np.concatenate([r, (sd - _CLEARANCE)[viol]])
                Jr = np.concatenate([Jr, np.einsum("ka,kap->kp", g[viol], J[_CLEAR_KEYPOINTS][viol])])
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
    report, hand_frames, kp_frames = [], [], []
    for k in range(o.n_frames):
        th = motion.theta[k]
        R, t = motion.object_R[k], motion.object_t[k]
        fk = model.forward(th)
        Vh = model.skin(fk)
        obj_path = truth / "object" / f"{k:06d}.ply"
        images = [layout.image(c.name, k) for c in renderer.cameras]
        if obj_path.is_file() and all(p.is_file() for p in images):
            Vd = load_mesh(obj_path).vertices
            res = None
        else:
            res = solve_contact_deformation(doll, (Vh - t) @ R, model.faces, o.contact)
            Vd = res.vertices
        deformed = doll.copy_with(vertices=Vd, vertex_normals=None)
        hand_mesh = model.posed_mesh(fk)
        if res is not None:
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
                       **({} if res is None else {"n_constrained": res.n_constrained, "rounds": res.rounds,
                                                  "max_penetration_mm": res.max_penetration * 1e3,
                                                  "max_hand_penetration_mm": res.max_hand_penetration * 1e3,
                                                  "volume_ratio": res.volume_ratio, "converged": res.converged,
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
