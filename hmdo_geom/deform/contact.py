"""Contact targets of the object under the hand, with geodesic diffusion (paper §4.3, Eq. 9–11).

After the rigid pose (§4.2), object vertices that lie **inside the hand** are the penetrating
vertices ``p̂_o``. From each one a ray is cast and its first hit on the hand surface ``p̂_h`` becomes
the vertex's target (Eq. 9: the penetrating vertices are pulled onto the hand). The depth
``d(p̂_o) = |p̂_h − p̂_o|`` then spreads the deformation to the other vertices (Eq. 10, 11)::

    v_target = v̂ − (1/N(v̂)) Σ_i I(v̂, p̂_i) n(v̂),      I(v̂, p̂_i) = d(p̂_i) · exp(−λ_c · G(v̂, p̂_i))

Reading of the equations (the paper leaves these open; all are options):

- **Ray direction.** A penetrating vertex lies inside the (closed) hand, so any ray from it leaves the
  hand through its surface. The ray goes along the **inward** object normal ``−n(p̂_o)``: the object
  gives way into itself, which is also the direction Eq. 10 moves the other vertices (``−n``). The
  first hit is where the ray leaves the hand. When that ray misses (an open hand would cause it) or
  runs longer than :attr:`ContactOptions.max_depth` (a vertex deep inside a finger, the ray running
  along it), the closest point of the hand surface is taken instead (``RayDirection.CLOSEST`` always
  does so).
- **n.** The paper: "the unit normal vector of vertex v̂_o", i.e. the outward vertex normal of the
  current (posed) mesh at ``v̂``; subtracting ``I·n`` pushes the vertex inwards. ``DiffusionDirection.
  PENETRATION`` instead uses, per contact i, the unit penetration direction ``(p̂_h − p̂_o)/d`` (the
  displacement then reads ``+ (1/N) Σ I_i u_i``).
- **N** is the number of penetrating vertices that **affect** ``v̂``, i.e. with ``I(v̂, p̂_i) ≥ cutoff``
  (the paper's 0.02). So the displacement is the *mean* influence of the contacts within reach, not a
  sum, and contacts below the cut-off are ignored altogether. Many weak far contacts thus dilute a
  strong near one; ``Reduction.MAX`` (beyond the paper, the default) takes the strongest contact instead.
- **Units.** ``d`` and ``G`` enter Eq. 11 in millimetres by default (``units_mm``), so ``λ_c`` is per
  millimetre: at the default 0.1 a 5 mm dent reaches ``ln(5 / 0.02) / 0.1 ≈ 55 mm`` along the surface (the
  paper's 0.2, whose unit it does not state, would be 28 mm; see :attr:`ContactOptions.lambda_c`). With
  ``units_mm=False`` both are in metres. The targets are always returned in metres.
- Penetrating vertices keep their ray hit as target (Eq. 10 applies to "the remaining vertices").
- ``G`` is the geodesic distance on the **template** (object frame; a rigid pose does not change it).
- The solver re-detects contacts every iteration; by default it does so through
  :class:`~hmdo_geom.deform.anchored.AnchoredContacts`, which keeps Eq. 9–11 on the
  rigidly posed template and lets the re-detection only add contact sources. :meth:`ContactDiffuser.targets`
  measures everything on the vertices it is given.

Geodesics. The heat method (Crane et al. 2013) needs one pair of sparse solves per source. ``G`` lives on
the template, so a source's distances do not depend on the frame: :class:`ContactDiffuser` factorises the
two heat-method systems of the **whole template** once (``M + t K`` with ``t = h²``, libigl's default,
``h`` the template's mean edge, and ``K``; Eigen's sparse Cholesky through ``igl.min_quad_with_fixed``) and
keeps every source's distance field, truncated at the largest reach a contact can use
(:attr:`ContactOptions.geodesic_radius`; the cut-off bounds the reach of contact i to
``R_i = ln(d_i / cutoff) / λ_c``), for every later iteration and frame (:class:`~hmdo_geom.deform.
patch_geodesics.GeodesicMemo`, least recently used first out past :attr:`ContactOptions.geodesic_cache_mb`).
A field is always solved alone by the same operations, and the truncation drops only entries beyond the
reach asked for, so a memoised field equals a fresh one bit for bit and the targets never depend on the
calls before (a resumed sequence gives the same outputs). Components of the template are separate: a
contact never influences another component.

Cost (2-core machine shared with other jobs): ~2 ms per new source on a 10,127-vertex template (two
back-substitutions, two sparse products); the pipeline benchmark's squeeze has ~700 penetrating vertices
per frame, of which ~50 per frame after the first are new. Before (a patch around the frame's sources,
factorised per frame, its fields dropped at each frame): ~0.8 s per frame on that sequence.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import scipy.sparse as sp

from hmdo_geom.deform.patch_geodesics import GeodesicMemo, PatchSystem, TemplateGeometry, face_terms
from hmdo_geom.mesh.rays import RayCaster
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = [
    "RayDirection",
    "DiffusionDirection",
    "Reduction",
    "ContactOptions",
    "ContactTargets",
    "ContactDiffuser",
    "HandQuery",
    "diffused_targets",
    "vertex_normals",
    "contact_targets",
    "check_watertight",
    "reach_mm",
]


class RayDirection(enum.StrEnum):
    """How the target on the hand is found for a penetrating vertex."""

    INWARD_NORMAL = "inward_normal"  #: first hit of the ray along −n(p̂_o) (closest point as fallback)
    CLOSEST = "closest"  #: closest point of the hand surface


class DiffusionDirection(enum.StrEnum):
    """The direction ``n`` of Eq. 10."""

    VERTEX_NORMAL = "vertex_normal"  #: the paper: the outward unit normal of the vertex being moved
    PENETRATION = "penetration"  #: per contact, the unit direction from p̂_o to its hit p̂_h


class Reduction(enum.StrEnum):
    """How the influences of several contacts on one vertex combine into its displacement."""

    MEAN = "mean"  #: the paper, Eq. 10: (1/N) Σ_i I_i over the N contacts with I_i ≥ cutoff
    MAX = "max"  #: the strongest contact alone, max_i I_i (beyond the paper; far contacts do not dilute it)


@dataclass(frozen=True, kw_only=True)
class ContactOptions:
    """Options of the contact targets (Eq. 9–11).

    Attributes
    ----------
    lambda_c : float
        Decay rate λ_c of Eq. 11, per unit of geodesic distance (per millimetre with ``units_mm``): a softness of
        the object. 0.1/mm (a 10 mm decay length), not the paper's 0.2 read per millimetre: on plush dolls a dent
        spreads wider than 5 mm (``benchmarks/deformation_e2e.py``, tracked hands, estimated poses and masks,
        deformed / rigid error over the truly moved vertices of four plush draws: 0.83 / 0.54 / 0.95 / 0.90 at
        0.2 with vertex normals, 0.73 / 0.48 / 0.93 / 0.89 at 0.1 with penetration directions, 0.66 / 0.43 /
        0.94 / 0.89 at 0.07), while on three stiff draws 0.1 ties 0.2 (0.48 / 0.53 / 1.01 against 0.47 / 0.54 /
        1.04) and 0.07 starts to spread too far (0.53 on a poke).
    cutoff : float
        Influence I below which a contact does not affect a vertex (same unit as ``d``).
    units_mm : bool
        ``d`` and ``G`` in millimetres in Eq. 11 (default) or metres.
    ray_direction : RayDirection
        How a penetrating vertex finds its target on the hand.
    diffusion_direction : DiffusionDirection
        What ``n`` is in Eq. 10. ``PENETRATION`` by default: the material around a contact goes where the hand
        pushes it. The paper's vertex normal moves both faces of a thin part (an ear, a horn, a tail) inwards
        under a pinch, where the part bends as a whole (measured with true hands and poses on a plush ox pinch:
        0.77 of the rigid template's moved-vertex error with normals, 0.58 with penetration directions at
        λ_c = 0.1/mm).
    reduction : Reduction
        ``MEAN`` is Eq. 10; ``MAX`` (the default) moves a vertex by its strongest contact's influence instead
        (with ``PENETRATION`` directions: along the influence-weighted mean direction). Eq. 10's mean over every
        contact within reach lets the many weak far contacts of a deep press dilute the near one, so the dent
        comes out shallower and narrower than the press (measured with ``benchmarks/deformation_e2e.py``,
        tracked hands, estimated poses and masks, mean moved-vertex error, mean → max: tuning draws dog pinch
        2.14 → 1.57, goat squeeze 3.18 → 3.12, ox pinch 2.42 → 1.87, snake rotate 8.01 → 7.81 mm; with the
        true hand and pose 1.65 → 0.99, 2.23 → 2.07, 1.89 → 1.34, 2.02 → 1.46 mm; on 11 held-aside suite
        sequences lower in 8, equal in 1, higher by ≤ 0.13 mm in 2). The max does not depend on how many
        template vertices a press covers; the mean does. On the ``stiff`` material's narrow dents the mean's
        dilution is closer to the truth: three stiff draws 1.27 / 3.78 / 1.49 → 1.42 / 3.92 / 1.54 mm.
    max_depth : float, metres
        A ray hit farther than this from its vertex is replaced by the closest hand point.
    geodesic_radius : float or None, metres
        Distance up to which each source's geodesic field is kept (a contact needing more has its field
        solved again and kept that far). None: the reach of a contact ``2 · max_depth`` deep (85 mm
        at the defaults), more than any ray target gives.
    geodesic_cache_mb : float
        Memory budget of the kept geodesic fields (~6 kB per source at the defaults on a 10k-vertex
        template; least recently used first out). Values never depend on it, only the time.
    inside_samples : int
        Odd number of ray-parity votes of the inside test.
    target_margin : float, metres
        Anchored contacts (:mod:`hmdo_geom.deform.anchored`) place a source's target this far beyond the
        hand surface, along the way out, so that a solve stopping short of it (the regularisers pull back)
        leaves no vertex inside the hand. Measured on ``benchmarks/deformation.py`` (whose synthetic truth
        keeps 0.2 mm apart), full model: 0 → 0.5 → 1 mm gave contact-region error 0.76 → 0.56 → 0.51 mm
        and intersection 0.052 → 0.013 → 0.003 cm³.
    """

    lambda_c: float = 0.1
    cutoff: float = 0.02
    units_mm: bool = True
    ray_direction: RayDirection = RayDirection.INWARD_NORMAL
    diffusion_direction: DiffusionDirection = DiffusionDirection.PENETRATION
    reduction: Reduction = Reduction.MAX
    max_depth: float = 0.05
    geodesic_radius: float | None = None
    geodesic_cache_mb: float = 256.0
    inside_samples: int = 3
    target_margin: float = 0.001

    def __post_init__(self) -> None:
        for name in ("lambda_c", "cutoff", "max_depth"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ContactOptions.{name}: expected a positive number, got {value}")
        if not (np.isfinite(self.target_margin) and self.target_margin >= 0):
            raise ValueError(f"ContactOptions.target_margin: expected >= 0 metres, got {self.target_margin}")
        if self.geodesic_radius is not None and not (np.isfinite(self.geodesic_radius) and self.geodesic_radius > 0):
            raise ValueError(f"ContactOptions.geodesic_radius: expected None or a positive distance in metres, got "
                             f"{self.geodesic_radius}")
        if not (np.isfinite(self.geodesic_cache_mb) and self.geodesic_cache_mb >= 0):
            raise ValueError(f"ContactOptions.geodesic_cache_mb: expected >= 0, got {self.geodesic_cache_mb}")
        if self.inside_samples < 1 or self.inside_samples % 2 != 1:
            raise ValueError(f"ContactOptions.inside_samples: expected an odd integer >= 1, got {self.inside_samples}")
        object.__setattr__(self, "ray_direction", RayDirection(self.ray_direction))
        object.__setattr__(self, "diffusion_direction", DiffusionDirection(self.diffusion_direction))
        object.__setattr__(self, "reduction", Reduction(self.reduction))

    @property
    def unit_scale(self) -> float:
        """Factor from metres to the unit of ``d`` and ``G`` in Eq. 11."""
        return 1000.0 if self.units_mm else 1.0

    def reach(self, depth: np.ndarray) -> np.ndarray:
        """(M,) float64 metres: geodesic radius within which a contact of ``depth`` (metres) has I ≥ cutoff."""
        d_u = np.asarray(depth, dtype=np.float64) * self.unit_scale
        with np.errstate(divide="ignore"):
            r_u = np.log(np.maximum(d_u, 1e-300) / self.cutoff) / self.lambda_c
        return np.maximum(r_u, 0.0) / self.unit_scale


@dataclass(frozen=True, kw_only=True, eq=False)
class ContactTargets:
    """Targets of Eq. 9–11 for one object state against one hand.

    Attributes
    ----------
    penetrating : (M,) int64
        Sorted ids of the object vertices inside the hand.
    hits : (M, 3) float64, metres, world frame
        Target on the hand of each penetrating vertex (first ray hit, or closest point; see module doc).
    depth : (M,) float64, metres
        Distance from each penetrating vertex to its hit.
    targets : (N, 3) float64, metres, world frame
        ``v_target`` of every vertex: the hit for penetrating vertices, Eq. 10 for affected ones, the
        vertex itself elsewhere.
    affected : (P,) int64
        Sorted ids of the contact region: penetrating vertices and those with at least one contact of
        influence ≥ cutoff.
    influence : (N,) float64, unit of ``d`` (mm by default)
        Summed influence ``Σ_i I(v̂, p̂_i)`` over the contacts with ``I ≥ cutoff`` (0 elsewhere).
    n_affecting : (N,) int64
        ``N(v̂)`` of Eq. 10: how many contacts affect each vertex.
    """

    penetrating: np.ndarray
    hits: np.ndarray
    depth: np.ndarray
    targets: np.ndarray
    affected: np.ndarray
    influence: np.ndarray
    n_affecting: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def in_contact(self) -> bool:
        """Whether any object vertex penetrates the hand."""
        return bool(len(self.penetrating))

    def summary(self) -> dict:
        """JSON-ready counts and depths (metres and millimetres) for reports."""
        return {
            "n_penetrating": int(len(self.penetrating)),
            "n_affected": int(len(self.affected)),
            "max_depth_mm": float(self.depth.max() * 1000.0) if len(self.depth) else 0.0,
            "mean_depth_mm": float(self.depth.mean() * 1000.0) if len(self.depth) else 0.0,
        }


def check_watertight(mesh: TriMesh, what: str = "hand") -> None:
    """Raise one ValueError unless every undirected edge of ``mesh`` has exactly two faces.

    Ray-parity inside tests are only meaningful for closed meshes.
    """
    if not isinstance(mesh, TriMesh):
        raise ValueError(f"{what}: expected a TriMesh, got {type(mesh).__name__}")
    if mesh.n_faces == 0:
        raise ValueError(f"{what}: expected a watertight mesh, got one with no faces")
    e = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * np.int64(mesh.n_vertices) + e[:, 1]
    _, counts = np.unique(key, return_counts=True)
    n_boundary = int((counts == 1).sum())
    n_nonmanifold = int((counts > 2).sum())
    if n_boundary or n_nonmanifold:
        raise ValueError(
            f"{what}: expected a watertight mesh (every edge in two faces) for the inside test, got "
            f"{n_boundary} boundary and {n_nonmanifold} non-manifold edges"
        )


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, incidence: sp.csr_matrix) -> np.ndarray:
    """Area-weighted outward unit vertex normals (as TriMesh.compute_vertex_normals).

    Parameters
    ----------
    vertices : (N, 3) float64, metres
    faces : (F, 3) int64, counter-clockwise from outside
    incidence : (N, F) sparse, the vertex–face incidence matrix (ones)

    Returns
    -------
    (N, 3) float64, unit normals (zero for a vertex whose faces have no area)
    """
    tri = vertices[faces]
    vn = incidence @ np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(norm > 0, norm, 1.0)


class HandQuery:
    """Inside tests, rays and closest points against one hand mesh (one Embree scene each, cached)."""

    def __init__(self, hand: TriMesh, options: ContactOptions) -> None:
        check_watertight(hand, "hand")
        self.hand = hand
        self._caster = RayCaster(hand)
        self._bounds = hand.bounds()
        tri = hand.vertices[hand.faces]
        volume = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0
        self._outward = 1.0 if volume >= 0 else -1.0  # +1: counter-clockwise faces (outward normals)
        self._scene: o3d.t.geometry.RaycastingScene | None = None
        self._options = options

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool; only points within the hand's bounding box are ray-tested."""
        lo, hi = self._bounds
        cand = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
        out = np.zeros(len(points), dtype=bool)
        if cand.size:
            out[cand] = self._caster.occupancy(points[cand], nsamples=self._options.inside_samples)
        return out

    def cast(self, origins: np.ndarray, directions: np.ndarray):
        """First hits of rays (M, 3) from ``origins`` along unit ``directions`` (:meth:`RayCaster.cast`)."""
        return self._caster.cast(origins, directions)

    def closest(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) float64, metres: the hand point closest to each of ``points`` (M, 3)."""
        if self._scene is None:
            from hmdo_geom.mesh.rays import build_scene

            self._scene = build_scene([self.hand])
        q = o3d.core.Tensor.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
        return self._scene.compute_closest_points(q)["points"].numpy().astype(np.float64)

    def targets(self, points: np.ndarray, inward: np.ndarray) -> np.ndarray:
        """(M, 3) target of each point inside the hand (ray along ``inward``, closest point as fallback)."""
        if len(points) == 0:
            return np.zeros((0, 3))
        if self._options.ray_direction == RayDirection.CLOSEST:
            return self.closest(points)
        hits = self._caster.cast(points, inward)
        # leaving a closed body, the first hit is on the back of a face; a front-face hit means the
        # exit at t ≈ 0 was lost to float32 rounding (a vertex on the surface) and the ray re-entered
        leaving = self._outward * (hits.normals * inward).sum(axis=1) > 0
        t = np.where(hits.hit & leaving, hits.t_hit, np.inf)
        out = points + np.where(np.isfinite(t), t, 0.0)[:, None] * inward
        bad = ~(t <= self._options.max_depth)
        if bad.any():
            logger.debug("contact: %d of %d rays missed, re-entered or ran past max_depth; closest points used",
                         int(bad.sum()), len(points))
            out[bad] = self.closest(points[bad])
        return out


class ContactDiffuser:
    """Contact targets (Eq. 9–11) for one template, with its geodesic operators precomputed.

    Parameters
    ----------
    template : TriMesh
        The object template (object frame, metres); its faces give the topology of ``vertices`` in
        :meth:`targets`, its vertices the geodesic distances. Every vertex must be used by a face.
    options : ContactOptions, optional

    Notes
    -----
    Setup computes the template's per-face areas, cotangents and gradients (milliseconds); the first call
    with a contact factorises the whole template's heat-method systems (~0.1 s at 10k vertices), and each
    source's geodesic field is kept for every later call (see the module doc). The hand's BVH is rebuilt
    only when a different hand object is passed, so repeated calls within one frame (the solver
    re-detecting contacts every iteration) reuse it.
    """

    def __init__(self, template: TriMesh, options: ContactOptions | None = None) -> None:
        if not isinstance(template, TriMesh):
            raise ValueError(f"template: expected a TriMesh, got {type(template).__name__}")
        if template.n_faces == 0:
            raise ValueError(f"template: expected faces of shape (F, 3) with F > 0, got {template.faces.shape}")
        used = np.bincount(template.faces.ravel(), minlength=template.n_vertices)
        if (used == 0).any():
            raise ValueError(
                f"template: {int((used == 0).sum())} of {template.n_vertices} vertices are referenced by no "
                "face; geodesics need every vertex in a face"
            )
        self.template = template
        self.options = options or ContactOptions()
        V, F = template.vertices, template.faces
        self._V, self._F = V, F
        # mean edge length over face sides (each edge of a closed mesh counted twice: the same mean)
        self._h = float(np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2).mean())
        self._t = self._h**2  # libigl's default heat time
        self._area, self._cot, self._grad = face_terms(V, F)
        self._geometry = TemplateGeometry(V=V, F=F, area=self._area, cot=self._cot, grad=self._grad,
                                          heat_time=self._t, mean_edge=self._h)
        # vertex -> incident faces (CSR), for cutting patches out
        self._incidence = sp.csr_matrix((np.ones(F.size), (F.ravel(), np.repeat(np.arange(len(F)), 3))),
                                        shape=(template.n_vertices, len(F)))
        self._hand: HandQuery | None = None
        self._memo: GeodesicMemo | None = None

    @property
    def n_vertices(self) -> int:
        return self.template.n_vertices

    @property
    def mean_edge_length(self) -> float:
        """Mean template edge length ``h``, metres (the heat time is ``h²``)."""
        return self._h

    # -- hand --------------------------------------------------------------------------------

    def hand_query(self, hand: TriMesh) -> HandQuery:
        """The inside tests and rays against ``hand`` (watertight, world frame), kept until another hand comes."""
        if self._hand is None or self._hand.hand is not hand:
            self._hand = HandQuery(hand, self.options)
        return self._hand

    def vertex_normals(self, vertices: np.ndarray) -> np.ndarray:
        """(N, 3) unit outward normals of the template's faces placed at ``vertices`` (N, 3) (template order)."""
        return vertex_normals(vertices, self._F, self._incidence)

    # -- geodesics ---------------------------------------------------------------------------

    @property
    def geodesics(self) -> GeodesicMemo:
        """The memoised whole-template geodesic fields (built, factorised, on first use)."""
        if self._memo is None:
            o = self.options
            radius = o.geodesic_radius
            if radius is None:
                radius = float(o.reach(np.array([2.0 * o.max_depth]))[0])
            self._memo = GeodesicMemo(PatchSystem(self._geometry), radius=max(radius, 3.0 * self._h),
                                      max_bytes=int(o.geodesic_cache_mb * 2**20))
        return self._memo

    def geodesic_columns(self, sources: np.ndarray, reach: np.ndarray | None = None):
        """Heat-method geodesic distances on the whole template from each source, within its reach.

        Parameters
        ----------
        sources : (S,) int
            Template vertex ids.
        reach : (S,) float64, metres, optional
            Distances beyond which a source's values are not needed (default: the whole template).

        Returns
        -------
        patch : (P,) int64
            Template vertex ids of the rows: those within some source's reach (every vertex without reach).
        distance : (P, S) float64, metres
            ``inf`` beyond the distance a source's field is kept to, and in other connected components.
        """
        src = np.asarray(sources, dtype=np.int64).ravel()
        if src.size == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
        if src.min() < 0 or src.max() >= self.n_vertices:
            raise ValueError(f"sources: expected vertex ids in [0, {self.n_vertices}), got [{src.min()}, {src.max()}]")
        system = self.geodesics.system
        if reach is None:
            return np.arange(self.n_vertices), np.stack([system.distances(int(v)) for v in src], axis=1)
        r = np.broadcast_to(np.asarray(reach, dtype=np.float64).ravel(), src.shape)
        rows, dist, col = self.geodesics.columns(src, r)
        patch = np.unique(rows[dist <= r[col]])
        pos = np.searchsorted(patch, rows)
        found = (pos < len(patch)) & (patch[np.minimum(pos, len(patch) - 1)] == rows)
        out = np.full((len(patch), len(src)), np.inf)
        out[pos[found], col[found]] = dist[found]
        return patch, out

    def clear_cache(self) -> None:
        """Forget the hand's BVH (the solver calls it per frame). The geodesic fields are kept: they depend on
        the template alone (:meth:`clear_geodesics` drops them)."""
        self._hand = None

    def clear_geodesics(self) -> None:
        """Drop the factorised heat-method systems and every kept geodesic field."""
        self._memo = None

    def spread(self, sources: np.ndarray, depth: np.ndarray, directions: np.ndarray | None = None):
        """Eq. 11 with the cut-off, summed per template vertex over the contacts (the core of Eq. 10).

        Parameters
        ----------
        sources : (M,) int64, template ids of the contacts (any order; the sums run in this order)
        depth : (M,) float64, metres, their depths ``d``
        directions : (M, 3) float64, unit penetration directions, optional (``Σ I u`` only with them)

        Returns
        -------
        influence : (N,) ``Σ_i I_i`` over the contacts with ``I_i ≥ cutoff`` (unit of ``d``)
        strongest : (N,) ``max_i I_i`` over them
        count : (N,) int64, ``N(v̂)``: how many contacts affect the vertex
        push : (N, 3) ``Σ_i I_i u_i`` (zeros without ``directions``)
        """
        o = self.options
        n = self.n_vertices
        scale = o.unit_scale
        src = np.asarray(sources, dtype=np.int64).ravel()
        depth = np.asarray(depth, dtype=np.float64).ravel()
        influence, strongest = np.zeros(n), np.zeros(n)
        count = np.zeros(n, dtype=np.int64)
        push = np.zeros((n, 3))
        reach = o.reach(depth)
        active = np.flatnonzero(reach > 0)  # d > cutoff: reaches at least its own vertex
        if active.size == 0:
            return influence, strongest, count, push
        # a hair more than the reach: no entry whose rounded I passes the cut-off is left out
        rows, G, col = self.geodesics.columns(src[active], reach[active] * (1.0 + 1e-6) + 1e-9)
        with np.errstate(over="ignore", invalid="ignore"):
            I = (depth[active] * scale)[col] * np.exp(-o.lambda_c * G * scale)
        ok = I >= o.cutoff
        rows, col, I = rows[ok], col[ok], I[ok]
        influence = np.bincount(rows, weights=I, minlength=n)
        count = np.bincount(rows, minlength=n).astype(np.int64)
        np.maximum.at(strongest, rows, I)
        if directions is not None:
            u = np.asarray(directions, dtype=np.float64)[active][col]
            for c in range(3):
                push[:, c] = np.bincount(rows, weights=I * u[:, c], minlength=n)
        return influence, strongest, count, push

    # -- targets -----------------------------------------------------------------------------

    def targets(self, vertices: np.ndarray, hand: TriMesh) -> ContactTargets:
        """Contact targets of the object at ``vertices`` against ``hand`` (Eq. 9–11).

        Parameters
        ----------
        vertices : (N, 3) float64, metres, world frame
            Current object vertices (the rigidly posed template, or its current deformation), in
            template order.
        hand : TriMesh, metres, world frame
            Watertight hand mesh (several closed hands in one mesh are fine).

        Returns
        -------
        ContactTargets
            With no penetration: ``targets`` equal to ``vertices`` and empty id arrays.

        Raises
        ------
        ValueError
            ``vertices`` not (N, 3) with the template's N, or a hand that is not watertight.
        """
        v = np.asarray(vertices, dtype=np.float64)
        if v.shape != (self.n_vertices, 3):
            raise ValueError(f"vertices: expected shape ({self.n_vertices}, 3) (the template's), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices: contains NaN or inf")
        opts = self.options
        hq = self.hand_query(hand)
        n = self.n_vertices
        empty_i = np.zeros(0, dtype=np.int64)
        inside = hq.inside(v)
        pen = np.flatnonzero(inside).astype(np.int64)
        if pen.size == 0:
            return ContactTargets(penetrating=empty_i, hits=np.zeros((0, 3)), depth=np.zeros(0), targets=v.copy(),
                                  affected=empty_i, influence=np.zeros(n), n_affecting=np.zeros(n, dtype=np.int64))
        normals = self.vertex_normals(v)
        hits = hq.targets(v[pen], -normals[pen])
        delta = hits - v[pen]
        depth = np.linalg.norm(delta, axis=1)
        u_pen = delta / np.where(depth > 0, depth, 1.0)[:, None]

        influence, strongest, count, push = self.spread(
            pen, depth, u_pen if opts.diffusion_direction == DiffusionDirection.PENETRATION else None)
        targets, moved = diffused_targets(v, normals, influence=influence, strongest=strongest, count=count,
                                          push=push, options=opts)
        targets[pen] = hits
        moved[pen] = True
        logger.debug("contact: %d penetrating, %d affected, max depth %.2f mm",
                     pen.size, int(moved.sum()), 1000 * float(depth.max()))
        return ContactTargets(penetrating=pen, hits=hits, depth=depth, targets=targets,
                              affected=np.flatnonzero(moved).astype(np.int64), influence=influence,
                              n_affecting=count)


def diffused_targets(vertices: np.ndarray, normals: np.ndarray, *, influence: np.ndarray, strongest: np.ndarray,
                     count: np.ndarray, push: np.ndarray, options: ContactOptions) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 10: every vertex a contact reaches moves by the diffused contact displacement.

    The sums come from :meth:`ContactDiffuser.spread`. With ``Reduction.MEAN`` and penetration directions
    the displacement is ``(1/N) Σ_i I_i u_i``; with ``Reduction.MAX`` it is the strongest influence along the
    influence-weighted mean direction; with ``DiffusionDirection.VERTEX_NORMAL`` the amount (mean or
    strongest ``I``) goes along ``−n(v̂)``. The contacts' own targets are the caller's to set.

    Parameters
    ----------
    vertices : (N, 3) float64, metres, the positions ``v̂`` the displacements start from
    normals : (N, 3) float64, unit outward vertex normals at ``vertices``
    influence, strongest : (N,) float64, ``Σ_i I_i`` and ``max_i I_i`` (unit of ``options.unit_scale``)
    count : (N,) int64, ``N(v̂)``, contacts affecting each vertex
    push : (N, 3) float64, ``Σ_i I_i u_i`` (unused with vertex-normal directions)
    options : ContactOptions

    Returns
    -------
    targets : (N, 3) float64, metres, ``vertices`` moved (a new array; unreached vertices unchanged)
    moved : (N,) bool, the vertices some contact reaches (``count > 0``)
    """
    targets = np.array(vertices, dtype=np.float64, copy=True)
    moved = np.asarray(count) > 0
    scale = options.unit_scale
    amount = np.zeros(len(targets))  # metres
    if options.reduction == Reduction.MEAN:
        amount[moved] = influence[moved] / count[moved] / scale
    else:
        amount[moved] = strongest[moved] / scale
    if options.diffusion_direction == DiffusionDirection.VERTEX_NORMAL:
        targets[moved] -= amount[moved, None] * normals[moved]
    elif options.reduction == Reduction.MEAN:
        targets[moved] += push[moved] / count[moved, None] / scale
    else:
        w = push[moved]
        targets[moved] += amount[moved, None] * w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
    return targets, moved


def contact_targets(template: TriMesh, vertices: np.ndarray, hand: TriMesh,
                    options: ContactOptions | None = None) -> ContactTargets:
    """One-shot :meth:`ContactDiffuser.targets` (builds and discards the template's precompute).

    Parameters
    ----------
    template : TriMesh, object frame, metres
    vertices : (N, 3) float64, metres, world frame, template order
    hand : TriMesh, watertight, metres, world frame
    options : ContactOptions, optional

    Returns
    -------
    ContactTargets
    """
    return ContactDiffuser(template, options).targets(vertices, hand)


def reach_mm(depth_mm: float, options: ContactOptions | None = None) -> float:
    """Geodesic reach (mm) of a contact of ``depth_mm``: where its influence falls to the cut-off."""
    o = options or ContactOptions()
    return float(o.reach(np.array([depth_mm / 1000.0]))[0] * 1000.0) if math.isfinite(depth_mm) else math.inf
