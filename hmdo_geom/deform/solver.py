"""Levenberg–Marquardt solve of Eq. 8 for one frame, with the analytic sparse Jacobian (paper §4.3).

Per iteration, as the paper does: the contact targets are re-detected on the current deformed mesh
(a :class:`~hmdo_geom.deform.contact.ContactDiffuser`), the silhouette correspondences re-found (every
``DeformOptions.contour_interval`` iterations, default 3), one damped Gauss–Newton step
``(Σ λ JᵀJ + μ D) δ = −Σ λ Jᵀr`` solved and the mesh updated (the paper used Ceres). The linear terms
(contact over all vertices, temporal, regularisation) have a constant ``JᵀJ`` per template, built once
per :class:`FrameDeformer`; it acts on each output coordinate through the same 4M unknowns, so one
sparse Cholesky factorisation (Eigen's, through libigl) of that 4M × 4M block preconditions conjugate
gradients on the whole 12M system, in which the changing terms (rigidity, silhouette) stay
matrix-free; the silhouette's products go through the ED Jacobian's rows of the contour vertices only.
CG stops at a relative residual of ``DeformOptions.cg_tolerance`` (3e-3: an inexact Gauss–Newton step;
the contacts and contours are re-found after it anyway). On the pipeline benchmark's squeeze
(benchmarks/pipeline.py: 10 frames, 10,127 vertices, 600 nodes, its reconstructed poses and masks)
1e-7, 1e-3 and 3e-3 end equally far from the synthetic truth's deformation (3.210 / 3.804, 3.210 / 3.803
and 3.210 / 3.803 mm mean error over all vertices / those the truth displaces by more than 1 mm), with
the same mean penetration depth (16.13, 16.14, 16.13 mm) and within 0.04 % of each other's final energy;
single vertices differ by up to ~1.5 mm between any two of them (1e-3 and 1e-7 included), where the weight
escalation decides differently. 3e-3 takes 44 CG steps per later frame, 1e-3 55; 1e-2 (34) began to
cost accuracy (3.211 / 3.805 mm, 16.19 mm). Dense BLAS is
avoided on purpose: with Open3D's worker threads alive, OpenBLAS calls on vectors of this size were
measured ~1000× slower on the project's shared 2-core machine.

Contact targets are re-detected every iteration and **anchored** on the rigidly posed template
(``TargetUpdate.ANCHORED``, :mod:`hmdo_geom.deform.anchored`): a re-detection adds the vertices found
inside the hand to the contact sources; every target is Eq. 9–11 measured on the posed template, so
the targets do not move with the solution (measured on the current mesh they wound up and drifted:
on the synthetic squeeze the contact region ended 10 mm from the truth after 6 iterations and 12.5 mm
after 20, against 3.7 mm anchored). The regulariser holds a penetrating vertex short of its target, so
a vertex still inside the hand at a re-detection has its contact weight multiplied by 4 (up to ×64: a
penalty continuation, ``DeformOptions.escalation``), which drives it onto the hand surface without
moving its target past it. A vertex never reached keeps its rigidly posed position as its target
(Eq. 9 sums over every vertex). A hand that does not penetrate the rigidly posed template leaves it
undeformed exactly: the solve is skipped and the identity returned. The diffuser reuses its
geodesics within the frame; :meth:`FrameDeformer.deform` clears them at the start of each frame, so a
frame's result never depends on earlier calls.

Cost (benchmarks/deformation.py, 10,127-vertex tiger, 300 nodes, deepest squeeze frame, 6 iterations):
0.83 → 0.50 CPU s per frame with the changes above (contour rows, Cholesky preconditioner, batched
visibility rays, reused geodesics, CG at 1e-3, contours every 2 iterations), measured side by side.
The anchored targets with the ×4 / ×64 escalation need more CG steps (+9 %); finding the contours every
3 iterations instead of 2 pays for it (same mIoU on the benchmark): 0.485 against 0.484 CPU s for the
previous defaults, side by side. Stationary targets converge in fewer iterations (4 by default), which
leaves room for a 600-node graph (0.45 CPU s; 300 nodes: 0.33 s), whose finer node spacing the finger
dents need (contact-region error 3.0 / 0.84 mm against 3.6 / 1.24 mm with 300 nodes).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from hmdo_geom.deform.anchored import AnchoredContacts
from hmdo_geom.deform.contact import ContactDiffuser
from hmdo_geom.deform.energy import (
    TERM_ORDER,
    EnergyWeights,
    MaskContours,
    SilhouetteOptions,
    Term,
    contact_residuals,
    contour_correspondences,
    edge_faces,
    hand_zones,
    position_rows,
    reg_jacobian,
    rigid_residuals,
    silhouette_residuals,
)
from hmdo_geom.deform.graph import EmbeddedDeformation
from hmdo_geom.mesh.trimesh import TriMesh

log = logging.getLogger(__name__)

__all__ = ["TargetUpdate", "DeformOptions", "DeformResult", "FrameDeformer", "deform_frame"]


class TargetUpdate(StrEnum):
    """How contact targets re-detected on the current mesh update the previous ones (see DeformOptions)."""

    ANCHORED = "anchored"
    ESCALATE = "escalate"
    KEEP = "keep"
    INTEGRATE = "integrate"
    REPLACE = "replace"


@dataclass(kw_only=True, frozen=True)
class DeformOptions:
    """Options of the deformation solve.

    Attributes
    ----------
    weights : EnergyWeights, λ1…λ5 of Eq. 8 (contact, silhouette, temporal, rigid, reg)
    terms : tuple of Term, the enabled terms (the ablation switches them off)
    max_iterations : int, outer iterations (each: re-detect contacts and contours, one LM step); 4: the
        anchored targets stay put, and the benchmark's contact error at 4 equals that at 6 (3.60 / 1.24
        against 3.57 / 1.24 mm on squeeze / poke, 300 nodes)
    length_unit : float, metres per residual unit of the position terms (1e-3: millimetres)
    rigid_scale : float or None, the length (residual units) multiplying E_rigid's residuals; None: the
        graph's mean node spacing
    contact_all_vertices : bool, E_cont over every vertex (untouched ones held at their rigid
        position), as Eq. 9 writes it; False: only over vertices the diffuser ever reached
    damping : float, initial LM damping μ (relative to diag(JᵀJ))
    step_tolerance : float, metres, stop when no vertex moved more than this in an iteration
    target_update : TargetUpdate, how contacts re-detected on the current mesh update the solve.
        ``anchored`` (default; :mod:`hmdo_geom.deform.anchored`): the targets are Eq. 9–11 on the rigidly
        posed template; a re-detection only adds the vertices found inside the hand to the contact
        sources, so the targets stay put and the solve converges onto them; the contact weight of a
        vertex still inside the hand escalates as with ``escalate``. It needs a ContactDiffuser:
        :meth:`FrameDeformer.deform` raises a ValueError naming this field for a diffuser that is not one
        (a stand-in with only ``targets`` must choose one of the other modes). The other modes re-detect on the
        current mesh: the regulariser holds a penetrating vertex short of its target; re-issuing the
        same target (``replace``) stalls there. ``escalate`` replaces the targets and multiplies the
        contact weight of each vertex still inside the hand by ``escalation`` (up to ``max_escalation``),
        a penalty continuation that drives it onto the hand surface without moving the target past it.
        ``keep`` escalates the same way but keeps each vertex's first target (found on the rigidly posed
        or warm-started mesh); only vertices without one take new targets. ``integrate`` adds what is
        still missing to the target (``target += gain · (v_target(current) − v_current)``, integral
        action); it winds up (overshoots) where two fingers squeeze a thin part from both sides
    escalation : float, weight factor per re-detection for vertices still inside the hand (``anchored``,
        ``escalate``, ``keep``)
    max_escalation : float, cap of that factor
    integral_gain : float, the gain of the ``integrate`` update
    contour_interval : int, re-find the silhouette correspondences every this many iterations (1: every
        iteration; in between, the last correspondences are kept and their residuals re-evaluated on the
        current mesh)
    cg_tolerance : float, relative residual at which conjugate gradients stop on each LM step (an inexact
        Gauss–Newton step; the contacts and contours are re-found after it anyway); 3e-3: as accurate as
        1e-3 or 1e-7 on the pipeline benchmark (see the module docstring) in 20 % fewer CG steps than 1e-3
    warm_start : bool, start from the previous frame's parameters (when it was deformed) instead of the
        identity; the contact targets of the first iteration are then measured on that mesh
    silhouette : SilhouetteOptions
    """

    weights: EnergyWeights = field(default_factory=EnergyWeights)
    terms: tuple = TERM_ORDER
    max_iterations: int = 4
    length_unit: float = 1e-3
    rigid_scale: float | None = None
    contact_all_vertices: bool = True
    damping: float = 1e-4
    step_tolerance: float = 5e-5
    target_update: str = "anchored"
    escalation: float = 4.0
    max_escalation: float = 64.0
    integral_gain: float = 0.5
    contour_interval: int = 3
    cg_tolerance: float = 3e-3
    warm_start: bool = True
    silhouette: SilhouetteOptions = field(default_factory=SilhouetteOptions)

    def __post_init__(self) -> None:
        object.__setattr__(self, "terms", tuple(Term(t) for t in self.terms))
        object.__setattr__(self, "target_update", TargetUpdate(self.target_update))
        if self.max_iterations < 1:
            raise ValueError(f"DeformOptions.max_iterations: got {self.max_iterations}, expected >= 1")
        if not 0 < self.integral_gain <= 1:
            raise ValueError(f"DeformOptions.integral_gain: got {self.integral_gain}, expected in (0, 1]")
        if not (self.escalation >= 1 and self.max_escalation >= 1):
            raise ValueError(f"DeformOptions.escalation / max_escalation: got {self.escalation} / "
                             f"{self.max_escalation}, expected >= 1")
        if self.contour_interval < 1:
            raise ValueError(f"DeformOptions.contour_interval: got {self.contour_interval}, expected >= 1")
        if not 0 < self.cg_tolerance < 1:
            raise ValueError(f"DeformOptions.cg_tolerance: got {self.cg_tolerance}, expected in (0, 1)")
        if not self.length_unit > 0:
            raise ValueError(f"DeformOptions.length_unit: got {self.length_unit}, expected > 0 metres")

    def on(self, term: Term | str) -> bool:
        return Term(term) in self.terms and self.weights.of(term) > 0


@dataclass(kw_only=True, eq=False)
class DeformResult:
    """One frame's deformation.

    Attributes
    ----------
    vertices : (N, 3) float64, metres, deformed template, world frame (template topology)
    vertices_object : (N, 3) float64, metres, the same in the object frame
    params : (M, 12) float64, node parameters (A row-major, t) of the object-frame ED map
    energies : dict term → weighted energy λ·Σ|r|² at the end (enabled terms only)
    energies_initial : dict, the same at the first iteration
    n_iterations : int
    seconds : float, wall time of the solve
    reason : str, "no hand", "no contact", "converged", "max iterations" or "no decrease"
    n_penetrating : int, object vertices inside the hand at the rigid pose
    n_affected : int, vertices with a contact target (penetrating or diffused) at the end
    n_contour : int, silhouette correspondences in the last iteration
    """

    vertices: np.ndarray
    vertices_object: np.ndarray
    params: np.ndarray
    energies: dict
    energies_initial: dict
    n_iterations: int
    seconds: float
    reason: str
    n_penetrating: int = 0
    n_affected: int = 0
    n_contour: int = 0

    def summary(self) -> dict:
        """JSON-ready per-frame record (no arrays)."""
        return {"energies": self.energies, "energies_initial": self.energies_initial,
                "n_iterations": self.n_iterations, "seconds": self.seconds, "reason": self.reason,
                "n_penetrating": self.n_penetrating, "n_affected": self.n_affected, "n_contour": self.n_contour}


class FrameDeformer:
    """Solves Eq. 8 frame after frame for one template (caches the ED Jacobian and the constant JᵀJ).

    Parameters
    ----------
    template : TriMesh, the template in its own (object) frame, metres
    graph : template_builder.graph.DeformationGraph of that template
    options : DeformOptions, optional (default for :meth:`deform`)
    source : str, names the graph's file in error messages
    """

    def __init__(self, template: TriMesh, graph, options: DeformOptions | None = None, *,
                 source: str = "graph") -> None:
        self.template = template
        self.options = options or DeformOptions()
        self.model = EmbeddedDeformation.from_graph(template, graph, source=source)
        self.faces = np.asarray(template.faces, dtype=np.int64)
        self._edges4 = edge_faces(self.faces)
        self._cache: dict = {}
        self.mean_node_spacing = float(np.mean(graph.node_radius)) if len(graph.node_radius) else 0.0

    # -- constant parts ----------------------------------------------------------------------------
    def _vtv(self, unit: float):
        key = ("vtv", unit)
        if key not in self._cache:
            J = self._jv(unit)
            self._cache[key] = (J.T @ J).tocsr()
        return self._cache[key]

    def _jv(self, unit: float):
        key = ("jv", unit)
        if key not in self._cache:
            self._cache[key] = (self.model.jacobian * (1.0 / unit)).tocsr()
        return self._cache[key]

    def _reg(self, unit: float):
        key = ("reg", unit)
        if key not in self._cache:
            J = reg_jacobian(self.model, unit=unit)
            self._cache[key] = (J, (J.T @ J).tocsr())
        return self._cache[key]

    # -- one frame ---------------------------------------------------------------------------------
    def deform(self, world_from_object, hand: TriMesh | None, *, cameras=None, masks=None,
               previous: DeformResult | np.ndarray | None = None, diffuser=None,
               options: DeformOptions | None = None) -> DeformResult:
        """Deform the rigidly posed template towards the hand contact (and the masks).

        Parameters
        ----------
        world_from_object : (R (3, 3), t (3,)) the object pose, metres
        hand : TriMesh or None, the hand mesh, world frame
        cameras : sequence of Camera (cam_from_world) or Rig, optional (for E_silh)
        masks : sequence of (H, W) bool/uint8 or None per camera, optional (for E_silh)
        previous : DeformResult of the previous frame or its (N, 3) object-frame vertices, optional
            (for E_temp)
        diffuser : ContactDiffuser (``targets(vertices_world, hand) -> ContactTargets``); required
            unless ``hand`` is None. A stand-in with only ``targets`` needs a ``target_update`` other
            than ``anchored``.
        options : DeformOptions, optional (default: the constructor's)

        Raises
        ------
        ValueError
            no diffuser for a frame with a hand; ``DeformOptions.target_update`` ``anchored`` with a
            diffuser that is not a ContactDiffuser; ``previous`` or ``masks`` of the wrong shape
        """
        o = options or self.options
        t0 = time.perf_counter()
        R = np.asarray(world_from_object[0], dtype=np.float64).reshape(3, 3)
        t = np.asarray(world_from_object[1], dtype=np.float64).reshape(3)
        pose = _Pose(R=R, t=t, t0=t0)
        m = self.model
        x = m.identity()
        rest = m.rest
        if hand is None:
            return pose.result(x, rest.copy(), "no hand", 0, {}, {})
        if diffuser is None:
            raise ValueError("deform: diffuser: got None, expected a ContactDiffuser for a frame with a hand")
        _check_target_update(o.target_update, diffuser)
        if hasattr(diffuser, "clear_cache"):  # reuse within this frame only: a frame never depends on earlier calls
            diffuser.clear_cache()
        prev = _previous_vertices(previous, rest.shape)
        p = self._problem(o, prev)
        pre = self._preconditioner(o, p.rigid_scale)
        V = rest.copy()
        n_pen = 0
        warm = o.warm_start and isinstance(previous, DeformResult) and previous.n_iterations > 0
        if warm:  # the rule "no contact -> identity" is decided on the rigidly posed template
            from hmdo_geom.mesh.rays import RayCaster

            n_pen = int(RayCaster(hand).occupancy(rest @ R.T + t).sum())
            if n_pen == 0:
                return pose.result(x, rest.copy(), "no contact", 0, {}, {})
            x = np.asarray(previous.params, dtype=np.float64).copy()
            V = m.apply_linear(x)
        anchored = None
        if o.target_update == TargetUpdate.ANCHORED:
            anchored = AnchoredContacts(diffuser, rest @ R.T + t, hand)
        detect = anchored.update if anchored is not None else (lambda v_world: diffuser.targets(v_world, hand))
        out = self._iterate(p, pose, x, V, detect, hand, cameras, masks, pre, n_pen=n_pen if warm else None)
        if out is None:
            return pose.result(x, rest.copy(), "no contact", 0, {}, {})
        return out

    def _problem(self, o: DeformOptions, prev: np.ndarray | None) -> _Problem:
        """The frame's constant blocks and fresh target arrays (rest-position targets, unit weights)."""
        m = self.model
        unit = o.length_unit
        rest = m.rest
        rigid_scale = o.rigid_scale if o.rigid_scale is not None else self.mean_node_spacing / unit
        Jv = self._jv(unit)
        reg_J, _ = self._reg(unit)
        return _Problem(model=m, options=o, unit=unit, prev=prev, use_temp=o.on(Term.TEMPORAL) and prev is not None,
                        rigid_scale=rigid_scale, Jv=Jv, reg_J=reg_J, targets=rest.copy(),
                        boost=np.ones(len(rest)), reached=np.zeros(len(rest), bool))

    def _iterate(self, p: _Problem, pose: _Pose, x: np.ndarray, V: np.ndarray, detect, hand: TriMesh, cameras,
                 masks, pre, *, n_pen: int | None) -> DeformResult | None:
        """The outer iterations: re-detect the contacts (and contours), take one LM step, until converged.

        Parameters
        ----------
        p : _Problem, updated in place (targets, weights, reached vertices)
        pose : _Pose
        x : (M, 12) float64, the starting node parameters; V : (N, 3) float64, metres, their object-frame mesh
        detect : callable((N, 3) world vertices, metres) -> ContactTargets, the contact re-detection
        hand, cameras, masks, pre : as in :meth:`deform` / the preconditioner
        n_pen : int, the penetrating count found by a warm start; None: count it at the first detection

        Returns
        -------
        DeformResult, or None when the first detection finds no penetrating vertex ("no contact")
        """
        o, R, t = p.options, pose.R, pose.t
        cams_obj = contours = zones = occluder = None
        mu = o.damping
        e0: dict = {}
        n_con = 0
        reason = "max iterations"
        final = None
        it = 0
        sil = None
        cids = None
        for it in range(1, o.max_iterations + 1):
            ct = detect(V @ R.T + t)
            pen = np.asarray(ct.penetrating, dtype=np.int64)
            if it == 1:
                if n_pen is None:
                    n_pen = len(pen)
                    if n_pen == 0:
                        return None
                cams_obj, contours, zones, occluder = self._silhouette_setup(o, R, t, hand, cameras, masks)
            _update_targets(p, ct, pen, it, V, pose)
            if contours is not None and (it - 1) % o.contour_interval == 0:
                sil = contour_correspondences(V, self.faces, self._edges4, cams_obj, contours, zones, occluder,
                                              o.silhouette)
                n_con = len(sil[0])
            cids = None if o.contact_all_vertices else np.flatnonzero(p.reached)
            view = _View(cids=cids, sil=sil, cams_obj=cams_obj)
            terms = _residuals(p, view, x, True)
            energies = _weighted(o, terms)
            if it == 1:
                e0 = dict(energies)
            E = sum(energies.values())
            step = _damped_step(p, view, self._normal_equations(terms, o, cids), x, E, mu, pre, it)
            if step is None:
                reason = "no decrease"
                final = None
                break
            x_new, final, mu = step  # final: the energies at x_new for this iteration's targets and correspondences
            V_new = p.model.apply_linear(x_new)
            moved = float(np.abs(V_new - V).max())
            x, V = x_new, V_new
            if moved < o.step_tolerance:
                reason = "converged"
                break
        if final is None:
            final = _weighted(o, _residuals(p, _View(cids=cids, sil=sil, cams_obj=cams_obj), x, False))
        log.debug("deform: %d iterations, %s, E %.4g -> %.4g", it, reason, sum(e0.values()), sum(final.values()))
        return pose.result(x, V, reason, it, final, e0, n_pen, int(p.reached.sum()), n_con)

    def _normal_equations(self, terms, o: DeformOptions, cids):
        """The Gauss–Newton system as ``(H_const, variable, g, diag(H_const))``: ``H = H_const + Σ λ JᵀJ`` over
        ``variable``.

        ``H_const`` (contact over all vertices, temporal, regularisation) is cached per term set; the
        terms whose Jacobian changes (rigidity, silhouette, a contact subset) stay matrix-free,
        ``[(λ, J)]`` with J sparse or a factored pair ``(S, J_v)``; ``g = Σ λ Jᵀ r``.
        """
        unit = o.length_unit
        g = np.zeros(self.model.n_params)
        const = []
        variable = []
        for k, (r, J) in terms.items():
            lam = o.weights.of(_term_of(k))
            g += lam * _rmatvec(J, r)
            if k == Term.REG or k == Term.TEMPORAL or (k == Term.CONTACT and cids is None):
                const.append(k)
            else:
                variable.append((lam, J))
        key = ("H", unit, tuple(const), o.weights)
        if key not in self._cache:
            H = None
            for k in const:
                Hk = self._reg(unit)[1] if k == Term.REG else self._vtv(unit)
                H = o.weights.of(k) * Hk if H is None else H + o.weights.of(k) * Hk
            H = H.tocsr() if H is not None else None
            self._cache[key] = (H, H.diagonal() if H is not None else np.zeros(self.model.n_params))
        H0, d0 = self._cache[key]
        return H0, variable, g, d0

    def _preconditioner(self, o: DeformOptions, rigid_scale: float):
        """Factorised per-coordinate block of the linear terms (+ E_rigid's mean diagonal at A = I).

        The contact (all vertices), temporal and regularisation terms act on each output coordinate r
        through the same unknowns ``(A[r, :], t_r)`` of every node with the same matrix K (4M × 4M), so
        ``H_linear = blockdiag(K, K, K)`` after a permutation; its factorisation preconditions CG.
        """
        unit = o.length_unit
        key = ("pre", unit, rigid_scale, o.terms, o.weights)
        if key in self._cache:
            return self._cache[key]
        from scipy.sparse import diags

        from hmdo_geom.deform.patch_geodesics import SPDSolver

        M = self.model.n_nodes
        H = self._reg(unit)[1] * (o.weights.reg if o.on(Term.REG) else 0.0)
        lam_v = (o.weights.contact if o.on(Term.CONTACT) else 0.0) + (o.weights.temporal if o.on(Term.TEMPORAL)
                                                                         else 0.0)
        H = H + lam_v * self._vtv(unit)
        idx = np.stack([(12 * np.arange(M)[:, None] + np.array([3 * r, 3 * r + 1, 3 * r + 2, 9 + r])).ravel()
                        for r in range(3)])  # (3, 4M)
        K = H[idx[0]][:, idx[0]].tocsc()
        add = np.zeros(4 * M)
        if o.on(Term.RIGID):
            add[np.arange(4 * M) % 4 != 3] = 2.0 * o.weights.rigid * rigid_scale**2
        d = K.diagonal() + add
        K = (K + diags(add + 1e-4 * d + 1e-8 * max(float(d.max()), 1.0))).tocsc()
        self._cache[key] = (idx, SPDSolver(K))  # Eigen's sparse Cholesky: 3 columns at once
        return self._cache[key]

    def _silhouette_setup(self, o: DeformOptions, R, t, hand: TriMesh, cameras, masks):
        if not o.on(Term.SILHOUETTE) or cameras is None or masks is None:
            return None, None, None, None
        from hmdo_geom.mesh.rays import RayCaster

        cams = list(cameras)
        masks = list(masks)
        if len(masks) != len(cams):
            raise ValueError(f"deform: masks: got {len(masks)} views, expected one per camera ({len(cams)})")
        cams_obj = [c.with_pose(c.R @ R, c.R @ t + c.t) for c in cams]
        hand_obj = hand.vertices @ R - t @ R  # (x - t) R  == R^T (x - t) row-wise
        contours = MaskContours(masks, o.silhouette)
        zones = hand_zones(cams_obj, hand_obj, [c.size_wh for c in cams], o.silhouette.hand_margin_px)
        occluder = RayCaster(hand.copy_with(vertices=hand_obj, vertex_normals=None))
        return cams_obj, contours, zones, occluder


@dataclass(frozen=True, kw_only=True, eq=False)
class _Pose:
    """The rigid pose of one frame and the start of its solve.

    Attributes
    ----------
    R : (3, 3) float64, world_from_object rotation
    t : (3,) float64, metres, world_from_object translation
    t0 : float, ``time.perf_counter()`` seconds at the start of :meth:`FrameDeformer.deform`
    """

    R: np.ndarray
    t: np.ndarray
    t0: float

    def result(self, x, V, reason, it, e, e0, n_pen=0, n_aff=0, n_con=0) -> DeformResult:
        """The DeformResult of parameters ``x`` (M, 12) and object-frame vertices ``V`` (N, 3), metres."""
        return DeformResult(vertices=V @ self.R.T + self.t, vertices_object=V, params=x, energies=e,
                            energies_initial=e0, n_iterations=it, seconds=time.perf_counter() - self.t0,
                            reason=reason, n_penetrating=n_pen, n_affected=n_aff, n_contour=n_con)


@dataclass(frozen=True, kw_only=True, eq=False)
class _Problem:
    """One frame's least-squares problem: its constant blocks and the per-vertex targets updated in place.

    Attributes
    ----------
    model : EmbeddedDeformation
    options : DeformOptions
    unit : float, metres per residual unit of the position terms
    prev : (N, 3) float64 or None, metres, the previous frame's object-frame vertices
    use_temp : bool, E_temp is on and ``prev`` given
    rigid_scale : float, residual units multiplying E_rigid's residuals
    Jv : (3N, 12M) sparse, the ED Jacobian over ``unit``
    reg_J : sparse, E_reg's constant Jacobian
    targets : (N, 3) float64, metres, object-frame contact targets (rest position until reached)
    boost : (N,) float64, contact weight factor per vertex (the escalation)
    reached : (N,) bool, vertices that ever had a contact target
    """

    model: EmbeddedDeformation
    options: DeformOptions
    unit: float
    prev: np.ndarray | None
    use_temp: bool
    rigid_scale: float
    Jv: object
    reg_J: object
    targets: np.ndarray
    boost: np.ndarray
    reached: np.ndarray


@dataclass(frozen=True, kw_only=True, eq=False)
class _View:
    """What one iteration's residuals see besides the parameters.

    Attributes
    ----------
    cids : (K,) int64 or None, the vertices E_cont runs over (None: every vertex)
    sil : (ids (S,), pixels (S, 2), camera index (S,)) or None, the silhouette correspondences
    cams_obj : list of Camera (cam_from_object) or None
    """

    cids: np.ndarray | None
    sil: tuple | None
    cams_obj: list | None


def _check_target_update(mode: TargetUpdate, diffuser) -> None:
    """Refuse a ``DeformOptions.target_update`` the diffuser cannot run (no silent fallback).

    ``anchored`` builds an :class:`~hmdo_geom.deform.anchored.AnchoredContacts` on the diffuser, which
    needs a :class:`~hmdo_geom.deform.contact.ContactDiffuser`; every other mode only calls ``targets``.

    Raises
    ------
    ValueError, naming the field, the diffuser's type and the values it allows
    """
    if mode == TargetUpdate.ANCHORED and not isinstance(diffuser, ContactDiffuser):
        allowed = ", ".join(repr(str(u)) for u in TargetUpdate if u != TargetUpdate.ANCHORED)
        raise ValueError(f"DeformOptions.target_update: got 'anchored', which needs a ContactDiffuser; the diffuser "
                         f"{type(diffuser).__name__} only has targets(), expected one of {allowed}")


def _previous_vertices(previous, shape: tuple) -> np.ndarray | None:
    """The previous frame's (N, 3) float64 object-frame vertices (metres) of ``previous``, or None.

    Raises
    ------
    ValueError, when their shape is not ``shape``
    """
    prev = previous.vertices_object if isinstance(previous, DeformResult) else previous
    if prev is not None:
        prev = np.asarray(prev, dtype=np.float64)
        if prev.shape != shape:
            raise ValueError(f"deform: previous: got shape {prev.shape}, expected {shape}")
    return prev


def _update_targets(p: _Problem, ct, pen: np.ndarray, it: int, V: np.ndarray, pose: _Pose) -> None:
    """Merge iteration ``it``'s re-detected contacts into ``p.targets`` / ``p.boost`` / ``p.reached``.

    Parameters
    ----------
    p : _Problem, updated in place as ``p.options.target_update`` says
    ct : ContactTargets, world frame, metres
    pen : (P,) int64, its penetrating vertices
    it : int, the iteration, from 1 (the first detection always replaces)
    V : (N, 3) float64, metres, the current object-frame mesh
    pose : _Pose
    """
    o, mode = p.options, p.options.target_update
    aff = np.union1d(pen, np.asarray(ct.affected, dtype=np.int64))
    if not len(aff):
        return
    new = (np.asarray(ct.targets, dtype=np.float64)[aff] - pose.t) @ pose.R
    if it > 1 and mode == TargetUpdate.INTEGRATE:  # push on by what is missing
        p.targets[aff] += o.integral_gain * (new - V[aff])
    elif it > 1 and mode == TargetUpdate.KEEP:  # only vertices without a target yet
        fresh = ~p.reached[aff]
        p.targets[aff[fresh]] = new[fresh]
    else:
        p.targets[aff] = new
    if it > 1 and mode in (TargetUpdate.ANCHORED, TargetUpdate.ESCALATE, TargetUpdate.KEEP) and len(pen):
        p.boost[pen] = np.minimum(p.boost[pen] * o.escalation, o.max_escalation)
    p.reached[aff] = True


def _residuals(p: _Problem, view: _View, x: np.ndarray, jac: bool) -> dict:
    """term -> (r, J or None) for the current targets and correspondences.

    Parameters
    ----------
    p : _Problem
    view : _View
    x : (M, 12) float64, node parameters
    jac : bool, also the Jacobians (else None)

    Returns
    -------
    dict Term (or the escalated contact block's key) -> (residuals (K,), residual units; J (K, 12M) or None)
    """
    o, m, unit = p.options, p.model, p.unit
    out = {}
    Vx = m.apply_linear(x)
    if o.on(Term.CONTACT):
        out.update(_contact_blocks(p, view.cids, Vx, x, jac))
    sil = view.sil
    if sil is not None and len(sil[0]):
        if jac:
            out[Term.SILHOUETTE] = silhouette_residuals(m, x, sil[0], sil[1], view.cams_obj, sil[2], factored=True)
        else:
            out[Term.SILHOUETTE] = (_project(view.cams_obj, Vx, sil) - sil[1].ravel(), None)
    if p.use_temp:
        out[Term.TEMPORAL] = ((Vx - p.prev).ravel() / unit, p.Jv if jac else None)
    if o.on(Term.RIGID):
        out[Term.RIGID] = rigid_residuals(x, scale=p.rigid_scale) if jac else (_rigid_values(x) * p.rigid_scale, None)
    if o.on(Term.REG):
        out[Term.REG] = (m.node_predictions(x).ravel() / unit, p.reg_J if jac else None)
    return out


def _contact_blocks(p: _Problem, cids: np.ndarray | None, Vx: np.ndarray, x: np.ndarray, jac: bool) -> dict:
    """E_cont's block and, for escalated vertices, its extra block (weights ``sqrt(boost − 1)``).

    ``Vx`` is the (N, 3) object-frame mesh of ``x``, metres; residuals are in ``p.unit``.
    """
    m, unit, targets, boost = p.model, p.unit, p.targets, p.boost
    out = {}
    if cids is None:
        out[Term.CONTACT] = ((Vx - targets).ravel() / unit, p.Jv if jac else None)
    elif jac:
        out[Term.CONTACT] = contact_residuals(m, x, targets, cids, unit=unit)
    else:
        out[Term.CONTACT] = ((Vx[cids] - targets[cids]).ravel() / unit, None)
    up = np.flatnonzero(boost > 1)
    if len(up):  # the escalated part of the weights: sqrt(boost − 1) on top of the base term
        sw = np.repeat(np.sqrt(boost[up] - 1.0), 3)
        r_up = sw * (Vx[up] - targets[up]).ravel() / unit
        J_up = None
        if jac:
            from scipy.sparse import diags

            J_up = (diags(sw / unit) @ position_rows(m, up)[0]).tocsr()
        out[_CONTACT_BOOST] = (r_up, J_up)
    return out


def _weighted(o: DeformOptions, terms: dict) -> dict:
    """str term -> weighted energy λ·Σ|r|² of ``terms`` (the escalated contact block added to E_cont's)."""
    e = {str(k): o.weights.of(_term_of(k)) * _dot(r, r) for k, (r, _) in terms.items()}
    if _CONTACT_BOOST in e:
        e[str(Term.CONTACT)] = e.get(str(Term.CONTACT), 0.0) + e.pop(_CONTACT_BOOST)
    return e


def _damped_step(p: _Problem, view: _View, system, x: np.ndarray, E: float, mu: float, pre,
                 it: int) -> tuple[np.ndarray, dict, float] | None:
    """One Levenberg–Marquardt step: up to 6 solves, the damping ×8 after each that does not lower ``E``.

    Parameters
    ----------
    p, view : the residuals' problem and view
    system : the normal equations of :meth:`FrameDeformer._normal_equations` at ``x`` (M, 12)
    E : float, the weighted energy at ``x``
    mu : float, the current damping
    pre : the preconditioner
    it : int, the iteration (logs)

    Returns
    -------
    (x_new (M, 12), its weighted energies, the next damping ÷3, at least 1e-9), or None when no trial
    lowered the energy
    """
    g = system[2]
    for _ in range(6):
        dx = _solve(system, g, mu, pre, p.options.cg_tolerance)
        x_new = x + dx.reshape(x.shape)
        trial = _weighted(p.options, _residuals(p, view, x_new, False))
        E_new = sum(trial.values())
        log.debug("deform: iteration %d, mu %.1e, E %.6g -> %.6g", it, mu, E, E_new)
        if E_new <= E:
            return x_new, trial, max(mu / 3.0, 1e-9)
        mu *= 8.0
    return None


_CONTACT_BOOST = "contact_escalated"


def _term_of(key) -> Term:
    """The Term whose weight a residual block carries (the escalated contact block is E_cont's)."""
    return Term.CONTACT if key == _CONTACT_BOOST else Term(key)


def _matvec(J, p: np.ndarray) -> np.ndarray:
    return J[0] @ (J[1] @ p) if isinstance(J, tuple) else J @ p


def _rmatvec(J, r: np.ndarray) -> np.ndarray:
    return J[1].T @ (J[0].T @ r) if isinstance(J, tuple) else J.T @ r


def _normal_op(J):
    """``p -> JᵀJ p`` for one variable block; a factored pair ``(S, J_v)`` goes through the vertex-space
    block-diagonal ``SᵀS`` (3U × 3U) and the transpose of ``J_v`` (three sparse products)."""
    if isinstance(J, tuple):
        S, Jv = J
        StS = (S.T @ S).tocsr()
        Jv = Jv.tocsr()
        JvT = Jv.T.tocsr()
        return lambda p: JvT @ (StS @ (Jv @ p))
    Jc = J.tocsr()
    JT = Jc.T.tocsr()
    return lambda p: JT @ (Jc @ p)


def _col_sq(J) -> np.ndarray:
    """Diagonal of JᵀJ (0 for a factored pair: it does not enter the damping scale)."""
    if isinstance(J, tuple):
        return np.zeros(J[1].shape[1])
    return np.asarray(J.multiply(J).sum(axis=0)).ravel()


def _solve(system, g: np.ndarray, mu: float, pre, rtol: float = 1e-7) -> np.ndarray:
    """Solve ``(H + μ (diag H + ε)) δ = −g`` by conjugate gradients (matrix-free for the variable terms),
    preconditioned with the factorised linear-term block (:meth:`FrameDeformer._preconditioner`)."""
    H0, variable, _, d = system
    for lam, J in variable:
        d = d + lam * _col_sq(J)
    eps = 1e-8 * max(float(d.max()), 1.0)
    damp = mu * (d + eps) + eps
    idx, lu = pre

    ops = [(lam, _normal_op(J)) for lam, J in variable]

    def A(p):
        out = damp * p
        if H0 is not None:
            out += H0 @ p
        for lam, op in ops:
            out += lam * op(p)
        return out

    def apply(v):
        z = np.empty_like(v)
        z[idx.T] = lu.solve(np.ascontiguousarray(v[idx.T]))
        return z

    return _pcg(A, -g, apply, rtol=rtol, maxiter=300)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # einsum, not BLAS: with Open3D's worker threads alive, OpenBLAS dots on this scale were measured
    # ~1000x slower on the project's 2-core machine
    return float(np.einsum("i,i->", a, b))


def _pcg(A, b: np.ndarray, precondition, *, rtol: float, maxiter: int) -> np.ndarray:
    """Preconditioned conjugate gradients for the SPD operator ``A`` (a function), from x = 0."""
    x = np.zeros_like(b)
    r = b.copy()
    z = precondition(r)
    p = z.copy()
    rz = _dot(r, z)
    stop = rtol * np.sqrt(_dot(b, b))
    for _ in range(maxiter):
        if np.sqrt(_dot(r, r)) <= stop:
            break
        Ap = A(p)
        alpha = rz / _dot(p, Ap)
        x += alpha * p
        r -= alpha * Ap
        z = precondition(r)
        rz_new = _dot(r, z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    else:
        log.debug("deform: CG stopped after %d iterations before reaching rtol %.1e", maxiter, rtol)
    return x


def _project(cameras, V: np.ndarray, sil) -> np.ndarray:
    """(2C,) projections of the correspondence vertices (pixels), camera by camera."""
    ids, _, cam = sil
    uv = np.empty((len(ids), 2))
    for ci in np.unique(cam):
        sel = np.flatnonzero(cam == ci)
        uv[sel] = cameras[int(ci)].project(V[ids[sel]])[0]
    return uv.ravel()


def _rigid_values(x: np.ndarray) -> np.ndarray:
    """E_rigid's residuals (6M,) without the Jacobian."""
    A = x[:, :9].reshape(-1, 3, 3)
    G = np.einsum("mri,mrj->mij", A, A)  # column Gram matrices
    return np.stack([G[:, 0, 1], G[:, 0, 2], G[:, 1, 2], 1 - G[:, 0, 0], 1 - G[:, 1, 1], 1 - G[:, 2, 2]],
                    axis=1).ravel()


def deform_frame(template: TriMesh, graph, world_from_object, hand: TriMesh | None, *, cameras=None, masks=None,
                 previous=None, diffuser=None, options: DeformOptions | None = None) -> DeformResult:
    """One-shot :meth:`FrameDeformer.deform` (builds the Jacobian and discards it; keep a FrameDeformer
    to solve many frames)."""
    return FrameDeformer(template, graph, options).deform(world_from_object, hand, cameras=cameras, masks=masks,
                                                          previous=previous, diffuser=diffuser)
