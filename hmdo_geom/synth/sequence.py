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
from hmdo_geom.synth.arm import ForearmOptions, ForearmPose
from hmdo_geom.synth.contact_truth import (  # noqa: F401  (re-exported: the truth's options live in the sequence's)
    ContactOptions,
    ContactResult,
    ContactSimulator,
    HandDistance,
    solve_contact_deformation,
)
from hmdo_geom.transforms import matrix_to_rotvec, rotvec_to_matrix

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
    """Planned motion: hand pose θ (anatomical, world) and ``world_from_object`` per frame; ``layout`` is the
    contact layout used (an index into :data:`_GRASP_VARIANTS` or :data:`_POKE_VARIANTS`)."""

    theta: np.ndarray
    object_R: np.ndarray
    object_t: np.ndarray
    contact_tips: tuple[int, ...]
    press: np.ndarray = field(default_factory=lambda: np.zeros(0))
    free: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    layout: int = 0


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


#: grasp layouts tried in turn when a doll's ears, horns or tail leave no clear way in or out: the height of
#: the grasp section (m, relative to the head's median) for grasps, the poke's height (fraction of the doll's)
#: and side for pokes
_GRASP_VARIANTS = (0.0, -0.015, 0.012, -0.03)
_POKE_VARIANTS = ((0.33, 0.0), (0.45, 0.0), (0.33, np.pi), (0.25, 0.0), (0.33, np.pi / 2), (0.33, -np.pi / 2))


def _contacts(form: InteractionForm, doll: TriMesh,
              variant: int = 0) -> tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]:
    """Fingertip keypoints in contact, their rest contact points, outward normals, and the approach direction
    (layout ``variant`` of :data:`_GRASP_VARIANTS` or :data:`_POKE_VARIANTS`)."""
    V = doll.vertices
    lo, hi = V.min(axis=0), V.max(axis=0)
    h = hi[2] - lo[2]
    if form is InteractionForm.POKE:
        frac, az = _POKE_VARIANTS[variant]
        d = np.array([[-np.cos(az), -np.sin(az), 0.0]])
        reach = 0.5 * float(np.linalg.norm(hi[:2] - lo[:2])) + 0.05
        o = np.array([[-d[0, 0] * reach, -d[0, 1] * reach, frac * h]])
        p, n = _first_hit(doll, o, d)
        return (8,), p, n, n[0]
    # head sides: the widest section in the upper part
    top = V[V[:, 2] > 0.6 * h]
    zc = float(np.median(top[:, 2])) + _GRASP_VARIANTS[variant]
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

def _vertex_jacobian(model: HandModel, theta: np.ndarray, idx: np.ndarray, V: np.ndarray,
                     eps: float = 1e-6) -> np.ndarray:
    """(len(idx), 3, P) derivative of the skinned vertices ``idx`` (at θ: ``V``, (len(idx), 3)) with respect to θ
    (forward differences)."""
    J = np.empty((len(idx), 3, len(theta)))
    for p in range(len(theta)):
        th = theta.copy()
        th[p] += eps
        J[:, :, p] = (model.skin(th)[idx] - V) / eps
    return J


def _ik(model: HandModel, theta0: np.ndarray, tips: tuple[int, ...], targets: np.ndarray, preset: np.ndarray,
        iterations: int, reg: float = 3e-4, doll: HandDistance | None = None,
        surface_clearance: float | None = None, exempt: np.ndarray | None = None) -> np.ndarray:
    """Damped least squares on fingertip targets, regularised towards ``preset``, within joint limits.

    With ``doll`` (its distance field), the palm and finger-joint keypoints are also pushed to stay
    ``_CLEARANCE`` outside it (a one-sided penalty), so the hand wraps the doll instead of sinking into it;
    with ``surface_clearance`` (metres) too, every vertex of the hand's surface is kept that far outside (but
    those of the bool mask ``exempt`` (M,): the fingers that press).
    """
    idx = list(tips)
    W = np.full(len(theta0), reg)
    W[:6] = 1e-6

    def residuals(th: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        X, J = model.keypoint_jacobian(th) if jacobian else (model.keypoints(th), None)
        r = [(X[idx] - targets).reshape(-1)]
        Jr = [J[idx].reshape(-1, len(th))] if jacobian else []
        if doll is not None:  # one-sided: only the points closer than their clearance pull
            sd, cp, _ = doll.query(X[_CLEAR_KEYPOINTS])
            viol = np.flatnonzero(sd < _CLEARANCE)
            r.append(_CLEAR_WEIGHT * (sd - _CLEARANCE)[viol])
            if jacobian:
                Jr.append(_CLEAR_WEIGHT * np.einsum("ka,kap->kp", _outward(X[_CLEAR_KEYPOINTS][viol], cp[viol],
                                                                          sd[viol]), J[_CLEAR_KEYPOINTS][viol]))
        if doll is not None and surface_clearance is not None:
            V = model.skin(th)
            sd, cp, _ = doll.query(V)
            near = np.flatnonzero((sd < surface_clearance) if exempt is None else (sd < surface_clearance) & ~exempt)
            r.append(_CLEAR_WEIGHT * (sd[near] - surface_clearance))
            if jacobian and near.size:
                Jr.append(_CLEAR_WEIGHT * np.einsum("ka,kap->kp", _outward(V[near], cp[near], sd[near]),
                                                    _vertex_jacobian(model, th, near, V[near])))
        r.append(np.sqrt(W) * (th - np.concatenate([th[:6], preset])))
        if jacobian:
            Jr.append(np.diag(np.sqrt(W)))
        return np.concatenate(r), (np.concatenate(Jr) if jacobian else None)

    th = theta0.copy()
    r, Jr = residuals(th, True)
    cost = float(r @ r)
    mu = 1e-6
    for _ in range(iterations):
        g = Jr.T @ r
        H = Jr.T @ Jr
        for _ in range(8):  # Levenberg–Marquardt: the one-sided rows switch on and off, so steps are checked
            step = np.linalg.solve(H + mu * (np.diag(np.diag(H)) + np.eye(len(th))), g)
            trial = HandModel.clamp(th - step)
            rt, _ = residuals(trial, False)
            if float(rt @ rt) < cost:
                mu = max(mu / 3.0, 1e-9)
                break
            mu *= 10.0
        else:
            break
        th = trial
        r, Jr = residuals(th, True)
        cost = float(r @ r)
        if np.abs(step).max() < 1e-7:
            break
    return th


#: the joint whose segment presses in each contact fingertip's finger (tip keypoint → joint name: the distal
#: segment, the fingertip pad)
_PRESSING_JOINTS = {4: "thumb_ip", 8: "index_dip", 12: "middle_dip", 16: "ring_dip", 20: "little_dip"}
#: in press frames, the rest of the hand (palm, knuckles, the other fingers) stays this far off the rest doll
_PRESS_CLEARANCE = 0.001


def _pressing_vertices(model: HandModel, tips: tuple[int, ...]) -> np.ndarray:
    """(M,) bool: hand vertices carried mostly by the distal segments of the contact fingers."""
    from hmdo_geom.hand.skeleton import JOINT_NAMES

    joints = [JOINT_NAMES.index(_PRESSING_JOINTS[t]) for t in tips]
    return np.isin(np.asarray(model.weights).argmax(axis=1), joints)


def _outward(points: np.ndarray, closest: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """(K, 3) unit gradients of the doll's signed distance at ``points`` (from their closest points)."""
    g = (points - closest) * np.sign(sd)[:, None]
    return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)


class PlanError(RuntimeError):
    """The planner found no hand path that keeps clear of the doll where it must (one line: what and where)."""


#: the whole hand surface stays this far from the doll in the frames planned free of contact (approach,
#: retreat); a contact row such a frame carries (the simulator's band is 2 mm) holds at rest and pushes nothing
FREE_CLEARANCE = 0.001
#: the pre-grasp IK keeps the hand's surface this far off the doll, leaving room for the way out
_PREGRASP_CLEARANCE = 0.005
#: pre-grasp gaps tried (m) between each contact fingertip and its contact point, smallest first
_PREGRASP_GAPS = (0.004, 0.007, 0.010, 0.015, 0.020, 0.030)


def motion_phases(n_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sequence time ``s`` (n,), press fraction (n,) and retreat fraction (n,) of :func:`plan_motion`.

    Approach (retreat 1 → 0) over 0–35 %, press 35–55 %, hold 55–75 %, release 75–90 %, retreat 90–100 %; the
    press and the retreat never overlap, so every frame is either pressing or planned free of contact.
    """
    s = np.arange(n_frames) / max(n_frames - 1, 1)
    if n_frames == 1:
        s = np.array([0.5])
    press = _smooth((s - 0.35) / 0.2) * (1.0 - _smooth((s - 0.75) / 0.15))
    away = np.clip(1.0 - _smooth(s / 0.35) + _smooth((s - 0.9) / 0.1), 0.0, 1.0)
    return s, press, away


def _targets(form: InteractionForm, cp: np.ndarray, cn: np.ndarray, o: MotionOptions, gap: float,
             press: float) -> np.ndarray:
    """Fingertip targets (T, 3) of a press fraction: ``gap`` off the surface at 0, ``press_depth`` in at 1."""
    pad = 0.0 if form is InteractionForm.POKE else o.pad_offset  # grasps: the pads, not the tip poles, touch
    return cp + cn * (pad + gap * (1.0 - press) - o.press_depth * press)


def _hand_gap(model: HandModel, theta: np.ndarray, doll: HandDistance) -> float:
    """Smallest signed distance (m, negative inside) of the posed hand's vertices to the doll."""
    return float(doll.query(model.skin(theta))[0].min())


def _pregrasp(model: HandModel, form: InteractionForm, th0: np.ndarray, tips: tuple[int, ...], cp: np.ndarray,
              cn: np.ndarray, preset: np.ndarray, o: MotionOptions, doll: HandDistance) -> tuple[np.ndarray, float]:
    """The hand just before contact, θ (28,), whose whole surface is ``FREE_CLEARANCE`` clear, and its tip gap."""
    best = (-np.inf, None, None)
    for gap in _PREGRASP_GAPS:
        targets = _targets(form, cp, cn, o, gap, 0.0)
        th = _ik(model, th0, tips, targets, preset, 30)  # reach the targets first, then keep the palm clear
        th = _ik(model, th, tips, targets, preset, 30, doll=doll, surface_clearance=_PREGRASP_CLEARANCE)
        g = _hand_gap(model, th, doll)
        if g >= FREE_CLEARANCE:
            return th, gap
        if g > best[0]:
            best = (g, th, gap)
    raise PlanError(f"no pre-grasp pose keeps the hand {FREE_CLEARANCE * 1e3:.1f} mm clear of the doll (closest "
                    f"{best[0] * 1e3:.1f} mm with fingertips {best[2] * 1e3:.0f} mm off their contacts)")


def _sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _retreat_pose(th_pre: np.ndarray, u: np.ndarray, distance: float, opened: np.ndarray | None,
                  a: float, lag: float = 0.0) -> np.ndarray:
    """θ (28,) at retreat fraction ``a`` ∈ [0, 1]: moved along ``u`` by up to ``distance``, starting once ``a``
    passes ``lag``; with ``opened`` (22 anatomical angles) the fingers open towards it over the first 40 %."""
    th = th_pre.copy()
    th[3:6] += u * (distance * float(np.clip((a - lag) / (1.0 - lag), 0.0, 1.0)))
    if opened is not None:
        w = _smooth(np.asarray(a) / 0.4)
        th[6:] = (1.0 - w) * th_pre[6:] + w * opened
    return th


def _path_clear(model: HandModel, doll: HandDistance, poses) -> bool:
    """Every hand pose of ``poses`` keeps its whole surface ``FREE_CLEARANCE`` off the doll and above the table."""
    for th in poses:
        V = model.skin(th)
        if V[:, 2].min() < 0.002 or doll.query(V)[0].min() < FREE_CLEARANCE:
            return False
    return True


def _retreat_path(model: HandModel, th_pre: np.ndarray, doll: HandDistance, preferred: np.ndarray,
                  distance: float, form: InteractionForm) -> tuple[np.ndarray, np.ndarray | None, float]:
    """How the pre-grasp hand leaves the doll: direction ``u`` (3,), the finger angles it opens to (or None)
    and the lag of its move behind the opening (:func:`_retreat_pose`).

    The candidate nearest to ``preferred`` (400 directions over the sphere) whose path keeps the whole hand
    ``FREE_CLEARANCE`` off the doll and above the table at 1 mm steps: moving rigidly, opening the fingers as
    it goes, or opening them first (a grasp unwraps the doll instead of dragging it along).
    """
    pref = preferred / np.linalg.norm(preferred)
    cand = _sphere_directions(400)
    cand = cand[np.argsort(-(cand @ pref))]
    opened = np.clip(np.zeros(len(th_pre) - 6), *(lim[6:] for lim in HandModel.limits()))
    modes = ((None, 0.0), (opened, 0.0), (opened, 0.3))
    fine = np.linspace(0.0, 1.0, int(np.ceil(distance / 0.001)) + 1)
    for u in cand:
        for op, lag in modes:
            coarse = [_retreat_pose(th_pre, u, distance, op, a, lag) for a in (0.02, 0.1, 0.25, 0.5, 1.0)]
            if _path_clear(model, doll, coarse) and \
                    _path_clear(model, doll, [_retreat_pose(th_pre, u, distance, op, a, lag) for a in fine]):
                return u, op, lag
    raise PlanError(f"no {form} retreat path takes the pre-grasp hand {distance * 1e3:.0f} mm away from the doll "
                    "without touching it")


def n_layouts(form: InteractionForm | str) -> int:
    """How many contact layouts :func:`plan_motion` can try for ``form``."""
    return len(_POKE_VARIANTS if InteractionForm(form) is InteractionForm.POKE else _GRASP_VARIANTS)


def plan_motion(model: HandModel, doll: TriMesh, form: InteractionForm | str, *, n_frames: int,
                fps: float = PAPER_FPS, options: MotionOptions | None = None, seed: int = 0,
                first_layout: int = 0) -> Motion:
    """Hand and object motion of one interaction.

    Phases (:func:`motion_phases`): approach (0–35 %), press (35–55 %), hold (55–75 %; a ``rotate`` turns and
    lifts the doll from 35 to 85 %), release (75–90 %), retreat (90–100 %). The doll stands at the world
    origin with a seeded yaw; fingertip targets are fixed in its frame, so the hand moves with it.

    Contact happens only in the press phases. The pre-grasp hand (fingertips a few mm off their contacts) is
    placed with its whole surface ``FREE_CLEARANCE`` off the doll, and approaches and retreats along a straight
    line checked clear of the doll (ears, horns and tails included), rigidly or opening its fingers
    (:func:`_retreat_path`); when no layout of the contacts allows that, the next one is tried. The frames of
    those phases are marked ``free`` and their truth must be the doll at rest (``first_layout`` skips the layouts
    before it: :func:`plan_and_simulate` re-plans so when a truth fails its checks). In the press frames only
    the distal segments of the contact fingers may enter the rest doll; the rest of the hand keeps
    ``_PRESS_CLEARANCE`` off it (without that, the rat squeeze of seed 302 failed its checks: the hand
    stayed 0.4–0.5 mm inside the doll through the hold, the solve unconverged).

    Raises
    ------
    PlanError
        When no clear pre-grasp pose or retreat path exists for this doll and form.

    Returns
    -------
    Motion with θ ``(n_frames, 28)`` (world), object rotations ``(n_frames, 3, 3)`` and translations.
    """
    form = InteractionForm(form)
    o = options or MotionOptions()
    rng = np.random.default_rng([seed, 3])
    yaw0 = rng.uniform(-np.pi, np.pi)
    preset = _preset(form)
    clear = HandDistance(doll.vertices, doll.faces)
    s, press, away = motion_phases(n_frames)
    n_variants = n_layouts(form)
    if not 0 <= first_layout < n_variants:
        raise PlanError(f"{form}: no contact layout {first_layout} (there are {n_variants})")
    for variant in range(first_layout, n_variants):  # the first contact layout with a clear way in and out
        tips, cp, cn, approach = _contacts(form, doll, variant)
        try:
            th_pre, gap = _pregrasp(model, form, _initial_global(model, form, approach, cp, preset, tips), tips,
                                    cp, cn, preset, o, clear)
            u, opened, lag = _retreat_path(model, th_pre, clear, approach, o.approach, form)
            break
        except PlanError as exc:
            logger.info("%s layout %d: %s", form, variant, exc)
            if variant == n_variants - 1:
                raise
    pressing = _pressing_vertices(model, tips)
    thetas, Rs, ts = [], [], []
    R0 = rotvec_to_matrix(np.array([0.0, 0.0, yaw0]))
    j0 = model.joints[0]
    th_doll = th_pre
    for k in range(n_frames):
        if press[k] <= 0.0:  # planned free: the pre-grasp hand, moved away along the clear path
            th_doll = _retreat_pose(th_pre, u, o.approach, opened, away[k], lag)
        else:  # warm-started from the last frame; only the contact fingers press, the rest keeps clear
            th_doll = _ik(model, th_doll, tips, _targets(form, cp, cn, o, gap, press[k]), preset, 30,
                          doll=clear, surface_clearance=_PRESS_CLEARANCE, exempt=pressing)
        if form is InteractionForm.ROTATE:
            rot = _smooth((s[k] - 0.35) / 0.5)
            Ro = R0 @ rotvec_to_matrix(np.array([0.0, 0.0, np.deg2rad(o.rotate_deg) * rot]))
            to = np.array([0.0, 0.0, o.lift * rot])
        else:
            Ro, to = R0, np.zeros(3)
        # world hand = world_from_object ∘ hand in the doll frame (rotation about the rest wrist)
        th = th_doll.copy()
        th[:3] = matrix_to_rotvec(Ro @ rotvec_to_matrix(th_doll[:3]))
        th[3:6] = Ro @ (j0 + th_doll[3:6]) + to - j0
        thetas.append(th)
        Rs.append(Ro)
        ts.append(to)
    return Motion(theta=np.array(thetas), object_R=np.array(Rs), object_t=np.array(ts), contact_tips=tips,
                  press=press, free=press <= 0.0, layout=variant)


# --------------------------------------------------------------------------- the session writer


class TruthInvalid(RuntimeError):
    """A truth frame failed its checks even after a re-solve: ``str()`` names the frame and the check."""


#: re-solves of a frame that failed its checks: finer quasi-static sub-steps (fractions of ``max_step``) with
#: more active-set rounds (multiples of ``max_rounds``: a hold whose contact set cycles needs more, measured on
#: the rat pinch of seed 301, valid with 48 rounds where 12 left the hand 0.46 mm inside)
_RESOLVE = ((0.5, 4), (0.25, 8))


def simulate_truth(doll: TriMesh, model: HandModel, motion: Motion, options: ContactOptions | None = None,
                   limits=None, progress=None) -> tuple[list[ContactResult], list]:
    """The soft-body truth of every frame of ``motion``, each checked before the next is solved.

    A frame that fails :func:`hmdo_geom.synth.truth_check.check_truth_frame` is re-solved from the previous
    frame's state in finer sub-steps with more rounds (``max_step`` × 0.5 and ``max_rounds`` × 4, then × 0.25
    and × 8); one that still fails raises.

    Parameters
    ----------
    doll : TriMesh, rest shape (doll frame)
    model : HandModel
    motion : Motion, from :func:`plan_motion`
    options : ContactOptions, optional
    limits : hmdo_geom.synth.truth_check.TruthLimits, optional
    progress : callable(done, total), optional

    Returns
    -------
    (results, checks) : ContactResult and FrameCheck per frame

    Raises
    ------
    TruthInvalid
        ``"frame K: check: what"`` for the first frame that no re-solve makes valid.
    """
    from hmdo_geom.synth.truth_check import check_truth_frame

    o = options or ContactOptions()
    sim = ContactSimulator(doll, model.faces, o)
    n = len(motion.theta)
    free = motion.free if len(motion.free) == n else np.zeros(n, dtype=bool)
    results, checks = [], []
    for k in range(n):
        R, t = motion.object_R[k], motion.object_t[k]
        H = (model.skin(motion.theta[k]) - t) @ R
        before = sim.state()
        for attempt, (frac, more) in enumerate(((1.0, 1), *_RESOLVE)):
            if attempt:
                sim.restore(before)
            r = sim.step(H, max_step=o.max_step * frac, max_rounds=o.max_rounds * more)
            chk = check_truth_frame(doll, r.vertices, H, model.faces, frame=k, free=bool(free[k]),
                                    converged=r.converged, limits=limits)
            if chk.ok:
                break
            logger.info("truth frame %d: %s; re-solving in finer sub-steps", k, chk.problems[0])
        else:
            raise TruthInvalid(f"frame {k}: {chk.problems[0]}")
        logger.info("truth frame %d/%d: %d substeps, %d rounds, penetration %.2f / %.2f mm, stretch %.2f, "
                    "displacement %.1f mm", k + 1, n, r.substeps, r.rounds, chk.max_penetration_mm,
                    chk.max_hand_penetration_mm, chk.max_edge_stretch, chk.max_displacement_mm)
        results.append(r)
        checks.append(chk)
        if progress is not None:
            progress(k + 1, n)
    return results, checks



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
    limits : hmdo_geom.synth.truth_check.TruthLimits or None (defaults): what every truth frame must meet
    forearm : bool, render a forearm attached at the wrist (:mod:`hmdo_geom.synth.arm`; part of the hand's
        instance, not of the hand model's truth); False renders the hand model alone (the world before it)
    forearm_options : ForearmOptions, its shape and placement
    skin : bool, shade the hand as skin (:func:`hmdo_geom.synth.render.hand_skin_colors`: texture, palm/back
        contrast, nails; wrap lighting); False: one flat skin colour, plain Lambert

    :func:`sequence_options` fills ``motion`` and ``contact`` from a :class:`Material` preset.
    """

    form: InteractionForm = InteractionForm.SQUEEZE
    n_frames: int = 60
    fps: float = PAPER_FPS
    render: object = None
    motion: MotionOptions = field(default_factory=MotionOptions)
    contact: ContactOptions = field(default_factory=ContactOptions)
    detector: object = None
    limits: object = None
    forearm: bool = True
    forearm_options: ForearmOptions = field(default_factory=ForearmOptions)
    skin: bool = True

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"n_frames: expected at least 1, got {self.n_frames}")
        if self.fps <= 0:
            raise ValueError(f"fps: expected a positive rate, got {self.fps}")
        InteractionForm(self.form)


class Material(StrEnum):
    """Material presets of the synthetic dolls (:data:`MATERIALS`)."""

    PLUSH = "plush"
    STIFF = "stiff"


#: motion and contact options per material: ``plush`` (the suite's default) is pressed 25 mm deep and gives way
#: over a 12 mm falloff, as the paper's stuffed dolls do (dents of 20 mm and more); ``stiff`` is the earlier firm
#: doll (8 mm presses, 6 mm falloff)
MATERIALS = {
    Material.PLUSH: (MotionOptions(press_depth=0.025), ContactOptions(falloff_length=0.012)),
    Material.STIFF: (MotionOptions(), ContactOptions()),
}


def sequence_options(material: Material | str = Material.PLUSH, **fields) -> SequenceOptions:
    """:class:`SequenceOptions` with ``motion`` and ``contact`` from a material preset (``fields`` override)."""
    motion, contact = MATERIALS[Material(material)]
    fields.setdefault("motion", motion)
    fields.setdefault("contact", contact)
    return SequenceOptions(**fields)


#: a re-plan after an over-stretched frame presses this much less deep (once per layout): the plush preset's 25 mm
#: presses sit at the 1.6× stretch limit on small heads (measured on the 48-sequence suite, seeds 7000+: tiger
#: pinch and rotate, ox squeeze failed at 1.60–1.61×)
SHALLOWER = 0.8
#: at most this many simulations per sequence (each failing one costs up to a whole truth)
MAX_TRUTH_ATTEMPTS = 4


def plan_and_simulate(model: HandModel, doll: TriMesh, options: SequenceOptions, seed: int = 0):
    """Plan the motion and simulate its checked truth, re-planning while a frame's truth fails its checks.

    An over-stretched frame is re-planned with the same contact layout pressing :data:`SHALLOWER` as deep;
    any other failure (a fold, an unconverged solve) with the next layout (a pinch whose fingers fold a thin
    ear may be valid one layout lower), at most :data:`MAX_TRUTH_ATTEMPTS` simulations in all.

    Returns
    -------
    (Motion, results, checks, motion_options) : the first plan whose every frame is valid, and the
        :class:`MotionOptions` it was planned with

    Raises
    ------
    PlanError
        No layout has a clear way in and out.
    TruthInvalid
        Every plan tried has an invalid frame; the message names the first plan's frame and check.
    """
    from dataclasses import replace

    o = options
    first, mo, failures = 0, o.motion, []
    while len(failures) < MAX_TRUTH_ATTEMPTS:
        try:
            motion = plan_motion(model, doll, o.form, n_frames=o.n_frames, fps=o.fps, options=mo, seed=seed,
                                 first_layout=first)
        except PlanError:
            if not failures:
                raise
            break
        try:
            results, checks = simulate_truth(doll, model, motion, o.contact, o.limits)
            return motion, results, checks, mo
        except TruthInvalid as exc:
            failures.append(str(exc))
            stretched = ": stretch: " in str(exc) and mo.press_depth == o.motion.press_depth
            logger.warning("%s truth invalid with contact layout %d, %.1f mm press (%s); re-planning %s", o.form,
                           motion.layout, 1e3 * mo.press_depth, exc,
                           "shallower" if stretched else "with the next layout")
        if stretched:
            mo = replace(mo, press_depth=o.motion.press_depth * SHALLOWER)
            first = motion.layout
        else:
            mo, first = o.motion, motion.layout + 1
            if first >= n_layouts(o.form):
                break
    raise TruthInvalid(failures[0] + (f" (and in the {len(failures) - 1} re-planned motions)" if len(failures) > 1
                                      else ""))


def _written_plan(contact_json, motion: MotionOptions) -> tuple[int, MotionOptions]:
    """The contact layout and press depth a written truth used (``truth/contact.json``; layout 0 and the options'
    own depth for sessions written before they were recorded)."""
    from dataclasses import replace

    from hmdo_geom.fileio import read_json

    try:
        doc = read_json(contact_json)
        return int(doc.get("layout", 0)), replace(motion, press_depth=float(doc.get("press_depth",
                                                                                   motion.press_depth)))
    except (FileNotFoundError, ValueError, TypeError, AttributeError):
        return 0, motion


def write_interaction_sequence(out, rig, doll: TriMesh, *, options: SequenceOptions | None = None,
                               hand: HandModel | None = None, seed: int = 0, doll_name: str = "doll",
                               progress=None) -> dict:
    """Render a hand–doll interaction into a capture session with ground truth under ``truth/``.

    The steps, one function each: the fixed truth (:func:`_write_fixed_truth`), the plan and its simulated truth
    (:func:`_plan_or_replay`), the frames (:func:`_write_frame`, :func:`_frame_keypoints`, :func:`_frame_report`),
    the per-sequence truth files (:func:`_write_sequence_truth`), timestamps and manifest
    (:func:`_write_timing_and_manifest`).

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

    from hmdo_geom.dataset import SessionLayout
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions
    from hmdo_geom.synth.render import RenderOptions, RigRenderer

    o = options or SequenceOptions()
    ropts = o.render if o.render is not None else RenderOptions(seed=seed)
    dopts = o.detector if o.detector is not None else SimulatedDetectorOptions()
    model = hand if hand is not None else HandModel.build("right")
    layout = SessionLayout(Path(out))
    layout.root.mkdir(parents=True, exist_ok=True)
    renderer = RigRenderer(rig, ropts)
    _write_fixed_truth(layout, renderer, doll, model)
    done = _complete_frames(layout, renderer, o.n_frames)
    motion, results, checks, planned = _plan_or_replay(model, doll, o, seed, layout.truth / "contact.json",
                                                       replay=all(done))
    look = hand_look(model, np.stack([model.keypoints(th) for th in motion.theta]),
                     [doll.vertices @ R.T + t for R, t in zip(motion.object_R, motion.object_t, strict=True)],
                     workspace_center(rig), o)
    rng_det = np.random.default_rng([seed, 11])
    report, hand_frames, kp_frames, det_raw = [], [], [], None
    for k in range(o.n_frames):
        fk = model.forward(motion.theta[k])
        deformed = _write_frame(layout, renderer, doll, model, motion, fk, k, results[k], done[k], look)
        kp_frame, hand_frame, det_raw = _frame_keypoints(renderer, model, motion, fk, deformed, k, rng_det, dopts,
                                                         det_raw)
        kp_frames.append(kp_frame)
        hand_frames.append(hand_frame)
        report.append(_frame_report(motion, k, results[k], checks[k]))
        if progress is not None:
            progress(k + 1, o.n_frames)
    _write_sequence_truth(layout, model, motion, planned, hand_frames, kp_frames, report, dopts, seed)
    _write_timing_and_manifest(layout, rig, renderer, o, ropts, planned, seed, doll_name, look)
    return {"frames": report}


@dataclass(frozen=True, kw_only=True, eq=False)
class HandLook:
    """How the hand is rendered in a sequence (not its truth).

    Attributes
    ----------
    colors : (N, 3) uint8 or None, the hand model's vertex albedo (None: the model's flat skin colour)
    wrap : float, wrap lighting of the skin (:attr:`hmdo_geom.synth.render.SceneBody.wrap`)
    forearm : ForearmPose or None, the forearm relative to the hand (None: no forearm)
    forearm_options : ForearmOptions
    """

    colors: np.ndarray | None = None
    wrap: float = 0.0
    forearm: ForearmPose | None = None
    forearm_options: ForearmOptions = field(default_factory=ForearmOptions)

    def bodies(self, model: HandModel, hand_mesh: TriMesh, keypoints: np.ndarray, instance_id: int = 2) -> list:
        """The hand's scene bodies of one frame: the (coloured) hand mesh, and the forearm when there is one,
        both with the hand's instance id (the forearm occludes as the hand does)."""
        from hmdo_geom.synth.arm import forearm_mesh
        from hmdo_geom.synth.render import SceneBody

        mesh = hand_mesh if self.colors is None else hand_mesh.copy_with(vertex_colors=self.colors)
        out = [SceneBody(mesh=mesh, instance_id=instance_id, wrap=self.wrap)]
        if self.forearm is not None:
            out.append(SceneBody(mesh=forearm_mesh(keypoints, self.forearm, side=model.side,
                                                   options=self.forearm_options, colored=self.colors is not None),
                                 instance_id=instance_id, wrap=self.wrap))
        return out


def workspace_center(rig) -> np.ndarray:
    """(3,) metres: the rig's workspace centre (its metadata from :func:`hmdo_geom.synth.rig.make_rig`, else that
    function's default)."""
    from hmdo_geom.synth.rig import SynthRigOptions

    meta = getattr(rig, "metadata", None) or {}
    centre = (meta.get("options") or {}).get("workspace_center", SynthRigOptions().workspace_center)
    return np.asarray(centre, dtype=np.float64)


def hand_look(model: HandModel, keypoints: np.ndarray, doll_world: list[np.ndarray], center,
              o: SequenceOptions) -> HandLook:
    """How a sequence's hand is rendered: its skin colours (``o.skin``) and its forearm (``o.forearm``: one wrist
    bend for every frame, clear of the doll as it moves, :func:`hmdo_geom.synth.arm.plan_forearm`).

    Parameters
    ----------
    model : HandModel
    keypoints : (K, 21, 3) metres, world, the hand's keypoints per frame
    doll_world : K arrays (N, 3), metres, the (rest) doll's vertices in the world per frame
    center : (3,) metres, the workspace centre (:func:`workspace_center`)
    o : SequenceOptions
    """
    from hmdo_geom.synth.arm import plan_forearm
    from hmdo_geom.synth.render import SKIN_WRAP, hand_skin_colors

    arm = None
    if o.forearm:
        arm = plan_forearm(keypoints, doll_world, side=model.side, workspace_center=center, options=o.forearm_options)
    if not o.skin:
        return HandLook(forearm=arm, forearm_options=o.forearm_options)
    return HandLook(colors=hand_skin_colors(model), wrap=SKIN_WRAP, forearm=arm, forearm_options=o.forearm_options)


def _write_fixed_truth(layout, renderer, doll: TriMesh, model: HandModel) -> None:
    """What every frame shares: the rig at image scale, the rest doll, the hand model, the background plates."""
    from hmdo_geom.fileio import write_png
    from hmdo_geom.mesh.io import save_mesh
    from hmdo_geom.rig import save_rig

    truth = layout.truth
    save_rig(truth / "rig.json", renderer.rig)
    save_mesh(truth / "object.ply", doll)
    model.save(truth / "hand_model.npz")
    for cam, plate in zip(renderer.cameras, renderer.background_plates(), strict=True):
        if not layout.background(cam.name).is_file():
            write_png(layout.background(cam.name), plate)


def _object_path(layout, k: int):
    """The frame's deformed doll (``truth/object/<frame>.ply``), written last: it marks the frame complete."""
    return layout.truth / "object" / f"{k:06d}.ply"


def _complete_frames(layout, renderer, n_frames: int) -> list[bool]:
    """Per frame: its deformed doll and every camera's image exist (kept on resume)."""
    return [_object_path(layout, k).is_file() and all(layout.image(c.name, k).is_file() for c in renderer.cameras)
            for k in range(n_frames)]


def _plan_or_replay(model: HandModel, doll: TriMesh, o: SequenceOptions, seed: int, contact_json, *, replay: bool):
    """The motion, its per-frame truth (results and checks; None per frame when replayed) and its options.

    The doll's state carries over frames (quasi-static contact): a resumed run replays the whole chain
    (deterministic) rather than restart the simulator from a saved frame. With ``replay`` (every frame complete)
    nothing is simulated: the motion of the plan the truth was written with (``truth/contact.json``).
    """
    if replay:
        first, planned = _written_plan(contact_json, o.motion)
        motion = plan_motion(model, doll, o.form, n_frames=o.n_frames, fps=o.fps, options=planned, seed=seed,
                             first_layout=first)
        return motion, [None] * o.n_frames, [None] * o.n_frames, planned
    return plan_and_simulate(model, doll, o, seed)


def _write_frame(layout, renderer, doll: TriMesh, model: HandModel, motion: Motion, fk, k: int, res,
                 done: bool, look: HandLook | None = None) -> TriMesh:
    """Frame ``k``'s deformed doll; unless ``done``, render and write its images, hand masks and truth meshes.

    The forearm of ``look`` is rendered with the hand's instance id (in ``hand_masks``, not in the object's visible
    ``masks``, in ``depth`` and ``instance``) and written to ``truth/arm/<frame>.ply`` (world frame); ``truth/hand``
    holds the hand model's mesh alone."""
    from hmdo_geom.fileio import write_png
    from hmdo_geom.mesh.io import load_mesh, save_mesh
    from hmdo_geom.synth.render import SceneBody
    from hmdo_geom.synth.session import write_view

    truth = layout.truth
    obj_path = _object_path(layout, k)
    Vd = load_mesh(obj_path).vertices if done else res.vertices
    deformed = doll.copy_with(vertices=Vd, vertex_normals=None)
    if done:
        return deformed
    hand_mesh = model.posed_mesh(fk)
    hand_bodies = (look or HandLook()).bodies(model, hand_mesh, fk.keypoints)
    views = renderer.render([SceneBody(mesh=deformed, instance_id=1, world_from_body=(motion.object_R[k],
                                                                                      motion.object_t[k])),
                             *hand_bodies], frame=k)
    for v in views:
        write_view(layout, v, k)
        write_png(layout.truth_image("hand_masks", v.camera, k), v.hand_mask.astype(np.uint8) * 255)
    save_mesh(truth / "hand" / f"{k:06d}.ply", hand_mesh)
    if len(hand_bodies) > 1:
        save_mesh(truth / "arm" / f"{k:06d}.ply", hand_bodies[1].mesh)
    (truth / "contact").mkdir(parents=True, exist_ok=True)
    np.savez_compressed(truth / "contact" / f"{k:06d}.npz", displacement_mm=(Vd - doll.vertices) * 1e3)
    save_mesh(obj_path, deformed)  # last: marks the frame complete
    return deformed


def _frame_keypoints(renderer, model: HandModel, motion: Motion, fk, deformed: TriMesh, k: int, rng, dopts,
                     previous=None):
    """Frame ``k``'s simulated 2D detections (the doll occludes), its hand truth record, and the detector's raw
    output (``previous`` is the last frame's: the honest detector's noise is correlated in time)."""
    from hmdo_geom.synth.keypoints import definition_keypoints, detect_frame

    world_doll = deformed.transformed(motion.object_R[k], motion.object_t[k])
    # the honest model centres on the true pose's MediaPipe keypoints (its 3D keypoint definition)
    views_kp, raw = detect_frame(renderer.cameras, [{"hand": model.side, "keypoints": fk.keypoints,
                                                        "detector_keypoints": definition_keypoints(
                                                            model, motion.theta[k], dopts),
                                                        "occluders": [world_doll]}], rng, dopts,
                                   previous=previous)
    hand_frame = {"frame": k, "theta": motion.theta[k], "joints": fk.joints, "keypoints": fk.keypoints,
                  "keypoints_2d": {c: raw[c][0].true_points for c in raw},
                  "occluded": {c: raw[c][0].occluded.tolist() for c in raw}}
    return {"frame": k, "views": views_kp}, hand_frame, raw


def _frame_report(motion: Motion, k: int, res, chk) -> dict:
    """Frame ``k``'s line of ``truth/contact.json`` (the solve's and the checks' figures when it was simulated)."""
    rec = {"frame": k, "press": float(motion.press[k]), "hand_free": bool(motion.free[k])}
    if res is None:  # every frame was complete: nothing simulated, no figures to report
        return rec
    return {**rec, "n_constrained": res.n_constrained, "n_hand_constrained": res.n_hand_constrained,
            "rounds": res.rounds, "substeps": res.substeps, "max_penetration_mm": chk.max_penetration_mm,
            "max_hand_penetration_mm": chk.max_hand_penetration_mm, "volume_ratio": res.volume_ratio,
            "converged": res.converged, "n_flipped_faces": chk.n_flipped_faces,
            "max_edge_stretch": chk.max_edge_stretch, "max_displacement_mm": chk.max_displacement_mm,
            "hand_gap_mm": chk.hand_gap_mm, "valid": chk.ok}


def _write_sequence_truth(layout, model: HandModel, motion: Motion, planned: MotionOptions, hand_frames: list,
                          kp_frames: list, report: list, dopts, seed: int) -> None:
    """The per-sequence truth: object and hand poses, the contact report, and the simulated detector's kp2d.json."""
    from hmdo_geom.fileio import write_json
    from hmdo_geom.synth.keypoints import write_kp2d

    truth = layout.truth
    write_json(truth / "object_poses.json", {
        "frame_of": "world_from_object", "units": "metres",
        "frames": [{"frame": k, "R": motion.object_R[k], "t": motion.object_t[k]} for k in range(len(report))]})
    write_json(truth / "hand_poses.json", {
        "hands": [{"hand": model.side, "instance_id": 2, "mode": "anatomical",
                   "parameterisation": "theta[0:3] global rotvec about the rest wrist, theta[3:6] translation "
                                       "(m), theta[6:] anatomical angles (rad), see hmdo_geom.hand.model",
                   "shape": None, "frames": hand_frames}]})
    write_json(truth / "contact.json", {"layout": motion.layout, "press_depth": planned.press_depth, "frames": report})
    write_kp2d(layout.keypoints, kp_frames, options=dopts, seed=seed)


def _write_timing_and_manifest(layout, rig, renderer, o: SequenceOptions, ropts, planned: MotionOptions, seed: int,
                               doll_name: str, look: HandLook | None = None) -> None:
    """``timestamps.csv`` (k / fps and a seeded per-camera offset of ~20 µs) and the session manifest."""
    from dataclasses import asdict

    from hmdo_geom.dataset import SessionManifest, provenance, write_session_manifest, write_timestamps
    from hmdo_geom.synth.session import DEPTH_SCALE

    rng = np.random.default_rng([seed, 7])
    offsets = rng.normal(0.0, 20e-6, len(rig))
    write_timestamps(layout.root, [(k, cam.name, k / o.fps + offsets[i])
                                   for k in range(o.n_frames) for i, cam in enumerate(renderer.cameras)])
    cfg = {"form": str(InteractionForm(o.form)), "n_frames": o.n_frames, "fps": o.fps, "doll": doll_name,
           "limits": asdict(o.limits) if o.limits is not None else None,
           "render": asdict(ropts), "motion": asdict(planned), "contact": asdict(o.contact),
           "forearm": asdict(look.forearm) if look is not None and look.forearm is not None else None,
           "skin": bool(o.skin)}
    write_session_manifest(layout.root, SessionManifest(
        rig_name=rig.name, fps=o.fps, n_frames=o.n_frames,
        cameras=[{"name": c.name, "serial": c.serial} for c in renderer.cameras], synthetic=True,
        provenance=provenance("hmdo synth sequence", config=cfg, seed=seed),
        extra={"image_size_wh": list(renderer.cameras[0].size_wh), "truth_depth_scale": DEPTH_SCALE,
               "interaction": str(InteractionForm(o.form))}))
