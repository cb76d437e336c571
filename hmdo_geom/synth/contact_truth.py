"""The synthetic world's soft-body stand-in: how a plush doll gives way under a hand (ground truth of §4.3).

This is the **synthetic truth** the deformation stage is scored against, not the paper's method. The
doll is a thin elastic shell on an elastic foundation (its stuffing), in small displacements ``D`` from
the rest shape, pressed by a rigid, frictionless hand:

    minimise  ∫ |Δ D|² dA + ℓ⁻⁴ ∫ |D|² dA          (bending + foundation; ℓ = ``falloff_length``)
    such that no doll vertex lies inside the hand and no hand vertex inside the doll.

The bending term makes a dent smooth, the foundation keeps it local: a point load's dent decays over a few
ℓ. The energy is a quadratic form ``Dᵀ Q D``, ``Q = Lᵀ M⁻¹ L + ℓ⁻⁴ M`` (cotangent Laplacian ``L``, lumped
mass ``M``, millimetres), the same for x, y and z; the base below ``base_height`` stays on the table.
Contacts are one-sided linear constraints ``A D ≥ c``, linearised at the current shape: a doll vertex near
or inside the hand (within ``contact_band``) must lie on the far side of the tangent plane at its closest
hand point (``margin`` out); a hand vertex inside the doll (or one that pushed in the last solve) must lie
outside the tangent plane of its closest doll face. The constrained problem is solved exactly through its
dual, the contact forces ``λ ≥ 0``: ``D = Q⁻¹ Aᵀ λ`` with ``min_{λ≥0} ½ λᵀ (A Q⁻¹ Aᵀ) λ − cᵀ λ`` — a small
dense problem (one row per contact point) over the columns of ``Q⁻¹`` at the contact vertices, which are
solved once with one sparse factorisation of ``Q`` and kept for the whole sequence. A constraint that would
pull gets no force (the hand does not stick); the surface slides along the hand without friction. Rounds
relinearise until no point lies deeper than ``tolerance`` inside the other surface.

The hand moves through **quasi-static sub-steps** (hand vertices interpolated from the previous frame, at
most ``max_step`` per sub-step), so the linearisation always meets a hand that has moved a little: a
vertex touched by a fingertip stays under it instead of being projected out through the finger's far
side. The doll has no plastic memory (the energy is of the displacement from rest: a released doll is back
at rest exactly), but which side of a finger a vertex ends on depends on the path, so
:class:`ContactSimulator` holds the state over a sequence (one call per frame, in order);
:func:`solve_contact_deformation` is the one-shot form (the hand approaches from outside along the mean
outward normal of the vertices it reaches). The output (not the state) gets a uniform normal offset of the
vertices out of contact that restores the rest volume. Units: metres outside, millimetres inside the energy.

Cost: a few hundred ``Q⁻¹`` columns over a sequence, one closest-point and parity query each way per round
(only the points within ``contact_band`` of the other surface's bounding box), and none while the doll is
at rest and the hand farther than an edge away (those sub-steps are skipped by the gap they leave); the
pipeline benchmark's 10-frame squeeze of the 10,127-vertex tiger simulates and renders in ~24 s on 2 cores.
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
import open3d as o3d
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from hmdo_geom.mesh.trimesh import TriMesh

__all__ = ["ContactOptions", "ContactResult", "ContactSimulator", "HandDistance", "solve_contact_deformation",
           "flipped_faces", "edge_stretch"]


@dataclass(frozen=True, kw_only=True)
class ContactOptions:
    """Options of the synthetic soft-body contact (:class:`ContactSimulator`).

    Attributes
    ----------
    falloff_length : float, metres, ℓ of the foundation term: how far a dent spreads around the contact
    margin : float, metres, constrained points are placed this far outside the other surface
    tolerance : float, metres, a point deeper than this inside the other surface becomes a constraint
    max_step : float, metres, largest hand-vertex motion per quasi-static sub-step
    max_rounds : int, active-set rounds per sub-step
    contact_band : float, metres, points closer than this to the other surface (or inside it) carry a
        one-sided constraint in the next solve (inactive unless needed); at least ``max_step``, so a vertex in
        contact is still in the band after the hand moved one sub-step away (with a narrower band a dent that
        the hand leaves hangs on the tangent planes of its last contacts, its vertices slid along them: the
        ox poked 12 mm stayed dented 6.9 mm with the finger 1.7 mm away, the dog poked 25 mm stretched 3.6×)
    base_height : float, metres, vertices below this (doll frame) stay fixed on the table
    hand_constraints : bool, also keep the hand's vertices out of the doll
    max_rows : int, a round needing more contact rows than this stops the frame unconverged (a hand driven
        through the doll, not a contact: the dense dual would take minutes and the truth would be invalid)
    preserve_volume : bool, restore the rest volume with a normal offset of the vertices out of contact (the
        output only; the contact state is not offset)
    """

    falloff_length: float = 0.006
    margin: float = 0.0002
    tolerance: float = 0.0001
    max_step: float = 0.0015
    max_rounds: int = 12
    contact_band: float = 0.002
    base_height: float = 0.004
    hand_constraints: bool = True
    max_rows: int = 2500
    preserve_volume: bool = True

    def __post_init__(self) -> None:
        for name in ("falloff_length", "max_step", "contact_band"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ContactOptions.{name}: expected > 0 (metres), got {getattr(self, name)}")
        if self.contact_band < self.max_step:
            raise ValueError(f"ContactOptions.contact_band: expected >= max_step ({self.max_step} m), got "
                             f"{self.contact_band}")
        if self.max_rows < 1:
            raise ValueError(f"ContactOptions.max_rows: expected >= 1, got {self.max_rows}")
        if self.max_rounds < 1:
            raise ValueError(f"ContactOptions.max_rounds: expected >= 1, got {self.max_rounds}")


@dataclass(frozen=True, kw_only=True, eq=False)
class ContactResult:
    """A deformed doll and how it was found.

    Attributes
    ----------
    vertices : (N, 3) float64, metres, deformed template (doll frame, template topology)
    n_constrained : int, doll vertices held outside the hand at the end
    n_hand_constrained : int, hand vertices held outside the doll at the end
    max_penetration : float, metres, deepest doll vertex inside the hand after the solve (0 if none)
    max_hand_penetration : float, metres, deepest hand vertex inside the deformed doll (0 if none)
    volume_ratio : float, deformed / rest volume
    rounds : int, active-set rounds of the frame (all sub-steps)
    substeps : int
    converged : bool, no point deeper than ``tolerance`` inside the other surface remained
    n_flipped_faces : int, faces whose normal turned by more than 90° from the rest shape
    max_edge_stretch : float, largest deformed / rest edge-length ratio
    """

    vertices: np.ndarray
    n_constrained: int
    n_hand_constrained: int
    max_penetration: float
    max_hand_penetration: float
    volume_ratio: float
    rounds: int
    substeps: int
    converged: bool
    n_flipped_faces: int
    max_edge_stretch: float


def _volume(V: np.ndarray, F: np.ndarray) -> float:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def flipped_faces(rest: np.ndarray, deformed: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Ids of the faces whose normal turned by more than 90° between ``rest`` and ``deformed`` (N, 3)."""
    F = np.asarray(faces, dtype=np.int64)
    dots = (_face_normals(np.asarray(rest, float), F) * _face_normals(np.asarray(deformed, float), F)).sum(axis=1)
    return np.flatnonzero(dots < 0.0)


def edge_stretch(rest: np.ndarray, deformed: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Deformed / rest length of every edge (each face's three edges; shared edges appear twice)."""
    F = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    r = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    d = np.linalg.norm(deformed[e[:, 0]] - deformed[e[:, 1]], axis=1)
    return d / np.maximum(r, 1e-300)


class HandDistance:
    """Signed distance and closest points to one closed surface (the posed hand; an Open3D BVH)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(faces, np.uint32)))
        V = np.asarray(vertices, dtype=np.float64)
        self.lo, self.hi = V.min(axis=0), V.max(axis=0)

    def query(self, points: np.ndarray, reach: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance ``(N,)`` (negative inside, metres), closest points ``(N, 3)``, their normals.

        With ``reach`` (metres), only points within the surface's bounding box grown by it are queried; the
        others get ``+inf``, NaN points and zero normals (they are farther than ``reach`` from it).
        """
        P = np.asarray(points, dtype=np.float64)
        sd = np.full(len(P), np.inf)
        cp = np.full((len(P), 3), np.nan)
        cn = np.zeros((len(P), 3))
        sel = np.arange(len(P)) if reach is None else np.flatnonzero(
            np.all((P >= self.lo - reach) & (P <= self.hi + reach), axis=1))
        if sel.size:
            q = o3d.core.Tensor(P[sel].astype(np.float32))
            hit = self.scene.compute_closest_points(q)
            cp[sel] = hit["points"].numpy().astype(np.float64)
            cn[sel] = hit["primitive_normals"].numpy().astype(np.float64)
            inside = self.scene.compute_occupancy(q, nsamples=3).numpy() > 0.5
            d = np.linalg.norm(P[sel] - cp[sel], axis=1)
            sd[sel] = np.where(inside, -d, d)
        return sd, cp, cn

    def closest_faces(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest face id ``(N,)`` and its barycentric weights ``(N, 3)`` (corners 0, 1, 2)."""
        cp = self.scene.compute_closest_points(o3d.core.Tensor(np.asarray(points, np.float32)))
        uv = cp["primitive_uvs"].numpy().astype(np.float64)
        return cp["primitive_ids"].numpy().astype(np.int64), np.column_stack([1.0 - uv.sum(axis=1), uv])

    def exit_distance(self, points: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Distance ``(N,)`` (metres, inf when nothing is hit) along unit ``directions`` to the hand's surface."""
        rays = np.concatenate([points, directions], axis=1).astype(np.float32)
        return self.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)


class ContactSimulator:
    """Quasi-static soft-body contact of one doll with a moving hand (the module's model), frame after frame.

    Stateful like potpourri3d's solvers: it keeps the factorised ``Q`` and the ``Q⁻¹`` columns solved so far
    (they depend on the doll alone) and the doll's current shape and hand.

    Parameters
    ----------
    rest : TriMesh, the doll in its own frame (metres), watertight
    hand_faces : (K, 3) int64, the hand's triangles (its vertices change per call)
    options : ContactOptions, optional

    Call :meth:`step` with the hand of each frame in order (doll frame); the state is the deformed doll and
    the hand of the last call.
    """

    def __init__(self, rest: TriMesh, hand_faces: np.ndarray, options: ContactOptions | None = None) -> None:
        self.options = o = options or ContactOptions()
        self.V0 = np.asarray(rest.vertices, dtype=np.float64)
        self.F = np.asarray(rest.faces, dtype=np.int64)
        self.hand_faces = np.asarray(hand_faces, dtype=np.int64)
        self.vol0 = _volume(self.V0, self.F)
        Vmm = self.V0 * 1e3
        L = igl.cotmatrix(Vmm, self.F)
        M = igl.massmatrix(Vmm, self.F, igl.MASSMATRIX_TYPE_VORONOI)
        m = np.asarray(M.diagonal(), dtype=np.float64)
        Minv = sp.diags(1.0 / np.maximum(m, 1e-12 * m.max()))
        ell = o.falloff_length * 1e3
        Q = (L.T @ Minv @ L + sp.diags(m / ell**4)).tocsc()
        self._movable = self.V0[:, 2] >= o.base_height
        self._free = np.flatnonzero(self._movable)
        self._local = np.full(len(self.V0), -1, dtype=np.int64)
        self._local[self._free] = np.arange(self._free.size)
        self._lu = spla.splu(Q[self._free][:, self._free].tocsc())
        self._columns: dict[int, np.ndarray] = {}
        self._hand_active = np.zeros(0, dtype=np.int64)  # hand vertices that pushed in the last solve
        self._doll_active = np.zeros(0, dtype=np.int64)  # doll vertices that were pushed in the last solve
        e = np.concatenate([self.F[:, [0, 1]], self.F[:, [1, 2]], self.F[:, [2, 0]]])
        self._edge = float(np.linalg.norm(self.V0[e[:, 0]] - self.V0[e[:, 1]], axis=1).max())  # longest edge
        self.U = self.V0.copy()
        self.hand: np.ndarray | None = None
        self._overflow = False
        self._max_rounds = o.max_rounds

    # -- one frame -----------------------------------------------------------------------------

    def state(self) -> tuple:
        """The simulator's state after the last :meth:`step` (for :meth:`restore`: re-solve a frame)."""
        return (self.U.copy(), None if self.hand is None else self.hand.copy(), self._hand_active.copy(),
                self._doll_active.copy())

    def restore(self, state: tuple) -> None:
        """Go back to a :meth:`state` (the memoised ``Q⁻¹`` columns are kept: they depend on the doll only)."""
        U, hand, ha, da = state
        self.U, self.hand = U.copy(), None if hand is None else hand.copy()
        self._hand_active, self._doll_active = ha.copy(), da.copy()

    def step(self, hand_vertices: np.ndarray, max_step: float | None = None,
             max_rounds: int | None = None) -> ContactResult:
        """Move the hand to ``hand_vertices`` (M, 3, metres, doll frame) in sub-steps; the deformed doll there.

        ``max_step`` (metres) and ``max_rounds`` override the options for this frame (a re-solve in finer
        sub-steps with more active-set rounds).
        """
        o = self.options
        max_step = o.max_step if max_step is None else float(max_step)
        self._max_rounds = o.max_rounds if max_rounds is None else int(max_rounds)
        H = np.asarray(hand_vertices, dtype=np.float64)
        if H.ndim != 2 or H.shape[1] != 3 or len(H) <= int(self.hand_faces.max()):
            raise ValueError(f"hand_vertices: expected (M, 3) with M > {int(self.hand_faces.max())}, got {H.shape}")
        if self.hand is None:
            self.hand = self._approach_start(H)
        start = self.hand
        n_sub = max(1, int(np.ceil(np.linalg.norm(H - start, axis=1).max() / max_step)))
        rounds = 0
        self._overflow = False
        step_len = float(np.linalg.norm(H - start, axis=1).max()) / n_sub  # no hand point moves more per sub-step
        s = 1
        while s <= n_sub:
            self.hand = start + (H - start) * (s / n_sub)
            if self._at_rest:
                # a doll at rest and a hand farther than an edge (+ band) away: nothing touches for as many
                # sub-steps as the gap lasts (the gap shrinks by at most ``step_len`` per sub-step)
                free = self._gap(self.hand) - self._edge - o.contact_band
                if free > step_len:
                    s += int(free // step_len) if step_len > 0 else n_sub
                    continue
            rounds += self._settle(self.hand)
            if self._overflow:
                break
            s += 1
        self.hand = H
        return self._result(rounds, n_sub)

    @property
    def _at_rest(self) -> bool:
        return bool(np.array_equal(self.U, self.V0))

    def _gap(self, H: np.ndarray) -> float:
        """Smallest distance (metres) between the doll's vertices at rest and the hand's surface."""
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.asarray(H, np.float32)),
                            o3d.core.Tensor(np.asarray(self.hand_faces, np.uint32)))
        return float(scene.compute_distance(o3d.core.Tensor(self.V0.astype(np.float32))).numpy().min())

    def _approach_start(self, H: np.ndarray) -> np.ndarray:
        """Where the first hand comes from: moved out along the mean outward normal of the vertices it reaches."""
        hd = HandDistance(H, self.hand_faces)
        sd, _, _ = hd.query(self.V0)
        inside = sd < 0
        if not inside.any():
            return H
        N = igl.per_vertex_normals(self.V0, self.F)
        d = N[inside].mean(axis=0)
        d = d / max(np.linalg.norm(d), 1e-12)
        depth = -sd[inside].min()
        for k in range(1, 64):
            moved = H + d * (depth + 0.002) * k
            if not (HandDistance(moved, self.hand_faces).query(self.V0)[0] < 0).any():
                return moved
        raise ValueError("hand_vertices: the first hand cannot be withdrawn from the doll along its normals")

    def _compliance(self, verts: np.ndarray) -> np.ndarray:
        """Columns ``Q⁻¹ e_j`` (free vertices × len(verts), mm per unit force) of the doll vertices ``verts``
        (movable ones), memoised for the whole sequence (``Q`` never changes)."""
        new = [int(v) for v in verts if int(v) not in self._columns]
        if new:
            E = np.zeros((len(self._free), len(new)))
            E[self._local[new], np.arange(len(new))] = 1.0
            Z = self._lu.solve(E)
            for j, v in enumerate(new):
                self._columns[v] = Z[:, j]
        return np.stack([self._columns[int(v)] for v in verts], axis=1)

    def _settle(self, H: np.ndarray) -> int:
        """Contact rounds for one hand position; updates ``self.U``. Returns the rounds used (0: no contact)."""
        o = self.options
        hd = HandDistance(H, self.hand_faces)
        rounds = 0
        for rounds in range(1, self._max_rounds + 1):
            U = self.U
            sd, cp, cn = hd.query(U, reach=o.contact_band)
            doll = np.flatnonzero((sd < o.contact_band) & self._movable)
            hand = np.zeros(0, dtype=np.int64)
            sdh = np.zeros(0)
            if o.hand_constraints:
                dd = HandDistance(U, self.F)
                sdh_all, _, _ = dd.query(H, reach=o.contact_band)
                # the hand is as dense as the doll: only its vertices inside the doll, and those that carried
                # a force in the last solve, get a row (the band would give thousands of idle rows)
                hand = np.union1d(np.flatnonzero(sdh_all < 0.0), self._hand_active)
                hand = hand[sdh_all[hand] < o.contact_band]
                sdh = sdh_all[hand]
            deep = max(float(-sd[doll].min()) if doll.size else 0.0, float(-sdh.min()) if sdh.size else 0.0)
            # a vertex still pushed although the hand has left its band hangs on a stale tangent plane (the hand
            # withdrew or it slid): relinearise, so a released dent follows the hand back out
            stale = bool(np.any(sd[self._doll_active] > o.contact_band)) if self._doll_active.size else False
            if rounds > 1 and deep <= o.tolerance and not stale:
                return rounds - 1
            if doll.size == 0 and hand.size == 0:
                if np.array_equal(U, self.V0):
                    return 0
                self.U = self.V0.copy()  # released: the elastic doll returns to rest
                self._hand_active = np.zeros(0, dtype=np.int64)
                self._doll_active = np.zeros(0, dtype=np.int64)
                continue
            # constraint rows r: Σ_j W[r, j] N_r · D_j ≥ c_r (mm), over the doll vertices ``verts``
            rows_w, rows_v, normals, c = [], [], [], []
            if doll.size:
                rows_w.append(np.ones((doll.size, 1)))
                rows_v.append(doll[:, None])
                normals.append(cn[doll])
                c.append(((cp[doll] - self.V0[doll]) * cn[doll]).sum(axis=1) + o.margin)
            if hand.size:
                faces, bary = dd.closest_faces(H[hand])
                fn = _face_normals(U, self.F)[faces]
                corners = self.F[faces]
                s0 = (bary[:, :, None] * self.V0[corners]).sum(axis=1)
                rows_w.append(bary * self._movable[corners])
                rows_v.append(corners)
                normals.append(-fn)
                c.append(o.margin - ((H[hand] - s0) * fn).sum(axis=1))
            Wr = np.concatenate([np.pad(w, ((0, 0), (0, 3 - w.shape[1]))) for w in rows_w])
            Vr = np.concatenate([np.pad(v, ((0, 0), (0, 3 - v.shape[1])), mode="edge") for v in rows_v])
            Nr = np.concatenate(normals)
            cr = np.concatenate(c) * 1e3
            verts = np.unique(Vr[self._movable[Vr]])
            if verts.size == 0:
                return rounds
            m = len(Wr)
            if m > o.max_rows:
                self._overflow = True
                return rounds
            pos = np.full(len(self.V0), -1, dtype=np.int64)
            pos[verts] = np.arange(len(verts))
            Wm = sp.csr_matrix((Wr.ravel(), (np.repeat(np.arange(m), 3), np.maximum(pos[Vr.ravel()], 0))),
                               shape=(m, len(verts)))
            Z = self._compliance(verts)  # (free, J)
            ZJ = Z[self._local[verts]]  # (J, J): Q⁻¹ among the constrained vertices
            S = (Wm @ (Wm @ ZJ).T).T * (Nr @ Nr.T)
            S = 0.5 * (S + S.T)
            guess = np.concatenate([np.isin(doll, self._doll_active), np.isin(hand, self._hand_active)])
            lam = _lcp(S, cr, guess)
            self._doll_active = doll[lam[:doll.size] > 0]
            self._hand_active = hand[lam[doll.size:] > 0]
            D = Z @ (Wm.T @ (lam[:, None] * Nr))  # (free, 3) mm
            U = self.V0.copy()
            U[self._free] += D * 1e-3
            self.U = U
        return rounds

    def _result(self, rounds: int, n_sub: int) -> ContactResult:
        o = self.options
        U = self.U
        H = self.hand
        hd = HandDistance(H, self.hand_faces)
        sd, _, _ = hd.query(U)
        touching = sd < 2.0 * o.margin + o.tolerance
        depth = float(max(0.0, -sd.min()))
        sdh, _, _ = HandDistance(U, self.F).query(H)
        hand_depth = float(max(0.0, -sdh.min()))
        out = U.copy()
        if o.preserve_volume:
            free = self._movable & (sd > 0.002)
            N = igl.per_vertex_normals(U, self.F)
            A = np.asarray(igl.massmatrix(U, self.F, igl.MASSMATRIX_TYPE_VORONOI).diagonal())
            area = float(A[free].sum())
            if area > 0:
                out[free] += ((self.vol0 - _volume(U, self.F)) / area) * N[free]
        return ContactResult(
            vertices=out, n_constrained=int(touching.sum()), n_hand_constrained=int((sdh < o.margin).sum()),
            max_penetration=depth, max_hand_penetration=hand_depth, volume_ratio=_volume(out, self.F) / self.vol0,
            rounds=rounds, substeps=n_sub,
            converged=not self._overflow and max(depth, hand_depth) <= o.tolerance + 1e-6,
            n_flipped_faces=int(flipped_faces(self.V0, out, self.F).size),
            max_edge_stretch=float(edge_stretch(self.V0, out, self.F).max()))


def _lcp(S: np.ndarray, c: np.ndarray, guess: np.ndarray | None = None, max_pivots: int = 30) -> np.ndarray:
    """``λ ≥ 0`` with ``S λ ≥ c`` and ``λ·(S λ − c) = 0`` (the contact forces; ``S`` symmetric PSD, (m, m)).

    The dual of ``min ½ Dᵀ Q D`` s.t. ``A D ≥ c`` with ``S = A Q⁻¹ Aᵀ``: ``min_{λ≥0} ½ λᵀ S λ − cᵀ λ`` (a hair
    of ridge for the duplicate rows two surfaces in contact give, so the solution is unique). Block principal
    pivoting from ``guess`` (bool (m,), the rows expected to push: the last sub-step's): solve the pushing
    rows' equalities, drop those that would pull, add those violated, until neither is left — usually in a
    pivot or two, as the contact set changes little between sub-steps; after ``max_pivots`` (a cycle),
    non-negative least squares on the Cholesky factor of ``S`` decides."""
    from scipy.linalg import LinAlgError, cho_factor, cho_solve
    from scipy.optimize import nnls

    m = len(c)
    ridge = 1e-9 * max(float(np.trace(S)) / max(m, 1), 1e-300)
    Sr = S + ridge * np.eye(m)
    tol = 1e-9 * max(1.0, float(np.abs(c).max()))
    push = np.zeros(m, dtype=bool) if guess is None else np.asarray(guess, dtype=bool).copy()
    for _ in range(max_pivots):
        lam = np.zeros(m)
        idx = np.flatnonzero(push)
        if idx.size:
            try:
                lam[idx] = cho_solve(cho_factor(Sr[np.ix_(idx, idx)]), c[idx])
            except LinAlgError:
                break
            pulling = push & (lam < 0.0)
            if pulling.any():
                push &= ~pulling
                continue
        violated = ~push & (Sr @ lam - c < -tol)
        if not violated.any():
            return lam
        push |= violated
    R = np.linalg.cholesky(Sr).T
    lam, _ = nnls(R, np.linalg.solve(R.T, c), maxiter=50 * max(m, 1))
    return lam


def solve_contact_deformation(rest: TriMesh, hand_vertices: np.ndarray, hand_faces: np.ndarray,
                              options: ContactOptions | None = None) -> ContactResult:
    """One hand pose pressed into the doll from outside (one-shot :class:`ContactSimulator`).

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
    sim = ContactSimulator(rest, hand_faces, options)
    return sim.step(hand_vertices)
