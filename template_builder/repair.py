"""Repair a mesh into a valid template: one piece, watertight, 2-manifold, genus 0, outward, remeshed.

Steps of :func:`repair_mesh` (each timed and logged in :attr:`RepairResult.steps`):

1. *clean*: merge coincident vertices, drop duplicate, degenerate (zero-area) faces and unreferenced
   vertices (pymeshlab);
1b. *parts* (``RepairOptions.parts``, CLI ``--parts``): when at least two shells touch or overlap
   (``"auto"``) or always (``"union"``), steps 2–4 are replaced by the *union* pass: the joined shells,
   oriented outward, voxelised at a size set by the thinnest part, closed to genus 0 as in step 4, and
   extracted on the distance to the union's outer faces (:mod:`template_builder.union`); ``"largest"``
   keeps the largest shell only (the behaviour before multi-part support);
2. *largest piece*: keep the edge-connected component of largest area, repair non-manifold edges
   (remove faces) and vertices (split), keep the largest piece again;
3. *fill holes*: close every boundary loop (pymeshlab ``meshing_close_holes`` with no size limit,
   first refusing self-intersecting fills, then allowing them);
4. *genus 0*: when the surface still is not a closed genus-0 surface (handles, left-over holes,
   non-manifold fills), a volumetric pass: generalised winding number on a voxel grid (libigl
   ``fast_winding_number``), largest solid component with cavities filled, morphological closing of
   increasing radius until the solid has no tunnel (Euler characteristic of the voxel complex),
   pruning of the closing's fill-ins that are not needed to keep genus 0, marching cubes of the
   solid's signed distance, then vertices away from the fill-ins projected back onto the input;
5. *orient* faces coherently and outward (positive volume);
6. *remesh* isotropically to a target vertex count or edge length (pymeshlab explicit remeshing),
   re-checked; colours are carried over from the input by closest point;
7. *check* (:func:`check_template`): one component, 2-manifold, no boundary, genus 0, outward, no
   self-intersecting faces.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from hmdo_geom.mesh.topology import TopologyReport, topology_report
from hmdo_geom.mesh.trimesh import TriMesh

log = logging.getLogger(__name__)


PARTS_MODES = ("auto", "union", "largest")


@dataclass(frozen=True, kw_only=True)
class RepairOptions:
    """Settings of :func:`repair_mesh`.

    Attributes
    ----------
    target_vertices : int
        Vertex count aimed at by isotropic remeshing (the paper's templates: 6,000–13,000).
    target_edge_length : float or None, metres
        Edge length for remeshing; overrides ``target_vertices`` when given.
    remesh : bool
        Remesh at all (False keeps the repaired connectivity).
    remesh_iterations : int
        Iterations of pymeshlab's isotropic explicit remeshing per pass.
    max_faces : int
        Upper bound on the output face count (the paper: 25,000).
    voxel_resolution : int
        Voxels along the longest bounding-box side in the volumetric pass (the union pass: at least).
    max_closing_radius : int
        Largest closing radius tried, voxels.
    force_volumetric : bool
        Run the volumetric pass even when hole filling already gave a genus-0 surface.
    project_back : bool
        In the volumetric pass, project vertices away from the fill-ins back onto the input surface.
    parts : {"auto", "union", "largest"}
        Multi-part inputs: ``"union"`` fuses every shell touching or overlapping the largest one into the
        boundary of their union (:mod:`template_builder.union`); ``"largest"`` keeps the largest shell
        only; ``"auto"`` takes the union when at least two shells touch or overlap.
    contact_tolerance : float
        Two shells touch when they come this close, as a fraction of the bounding-box diagonal.
    min_part_area_fraction : float
        Shells with less than this share of the surface area are never joined (specks, fusion noise).
    voxels_per_thickness : float
        Union pass: voxels across the thinnest part aimed at (the voxel is at most thickness / this).
    max_voxels : int
        Union pass: largest grid allowed (memory budget; ~1 byte per voxel in the masks, 8 in the
        distance transforms); the voxel grows beyond ``thickness / voxels_per_thickness`` to fit.
    """

    target_vertices: int = 9000
    target_edge_length: float | None = None
    remesh: bool = True
    remesh_iterations: int = 6
    max_faces: int = 25000
    voxel_resolution: int = 128
    max_closing_radius: int = 24
    force_volumetric: bool = False
    project_back: bool = True
    parts: str = "auto"
    contact_tolerance: float = 0.002
    min_part_area_fraction: float = 0.01
    voxels_per_thickness: float = 3.0
    max_voxels: int = 12_000_000

    def __post_init__(self) -> None:
        if self.target_vertices < 100:
            raise ValueError(f"RepairOptions.target_vertices: got {self.target_vertices}, expected >= 100")
        if self.target_edge_length is not None and not self.target_edge_length > 0:
            raise ValueError(f"RepairOptions.target_edge_length: got {self.target_edge_length}, expected > 0")
        if self.voxel_resolution < 16:
            raise ValueError(f"RepairOptions.voxel_resolution: got {self.voxel_resolution}, expected >= 16")
        if self.parts not in PARTS_MODES:
            raise ValueError(f"RepairOptions.parts: got {self.parts!r}, expected one of {PARTS_MODES}")
        if not self.voxels_per_thickness > 0 or self.max_voxels < 16 ** 3:
            raise ValueError(f"RepairOptions: voxels_per_thickness {self.voxels_per_thickness} (expected > 0), "
                             f"max_voxels {self.max_voxels} (expected >= 4096)")


@dataclass(kw_only=True)
class CheckResult:
    """Validity of a template (see :func:`check_template`).

    Attributes
    ----------
    report : TopologyReport
    n_self_intersecting_faces : int
    problems : list of str
        Empty when the mesh is a valid template.
    """

    report: TopologyReport
    n_self_intersecting_faces: int
    problems: list[str]

    @property
    def valid(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict:
        return {"valid": self.valid, "problems": list(self.problems),
                "n_self_intersecting_faces": self.n_self_intersecting_faces, **self.report.to_dict()}


@dataclass(kw_only=True)
class RepairResult:
    """Outcome of :func:`repair_mesh`.

    Attributes
    ----------
    mesh : TriMesh
        The repaired (and remeshed) surface.
    input_report, output_report : TopologyReport
    check : CheckResult
        Final validity check of ``mesh``.
    steps : list of dict
        ``{"step", "seconds", ...}`` per step, in order, with what each changed.
    volumetric : dict or None
        When the volumetric pass ran: voxel size (m), closing radius (voxels), voxels added, and how
        far the surface moved there (``moved_mean``, ``moved_max``, metres, input → result).
    """

    mesh: TriMesh
    input_report: TopologyReport
    output_report: TopologyReport
    check: CheckResult
    steps: list[dict] = field(default_factory=list)
    volumetric: dict | None = None

    @property
    def valid(self) -> bool:
        return self.check.valid


# -- pymeshlab bridge --------------------------------------------------------------------------------
def _ml():
    try:
        import pymeshlab
    except ImportError as exc:  # pragma: no cover - pymeshlab is a core dependency here
        raise ImportError("template repair needs pymeshlab (pip install 'hmdo-geom[template]')") from exc
    return pymeshlab


def _to_ms(v: np.ndarray, f: np.ndarray):
    ml = _ml()
    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=np.ascontiguousarray(v, dtype=np.float64),
                        face_matrix=np.ascontiguousarray(f, dtype=np.int32)))
    return ms


def _from_ms(ms) -> tuple[np.ndarray, np.ndarray]:
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64).copy(), np.asarray(m.face_matrix(), dtype=np.int64).copy()


def compact_vertices(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices (renumbering faces; the kept vertices keep their order).

    Parameters
    ----------
    v : (N, 3) float64, metres
    f : (F, 3) int64, indices into ``v``

    Returns
    -------
    v : (M, 3) float64, the referenced vertices
    f : (F, 3) int64, indices into the new ``v``
    """
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    new = np.cumsum(used) - 1
    return v[used], new[f].astype(np.int64)


def _face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    from template_builder.union import face_areas

    return face_areas(v, f)


def largest_component_faces(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The faces of the edge-connected component of largest area.

    Parameters
    ----------
    v : (N, 3) float64, metres
    f : (F, 3) int64

    Returns
    -------
    (F,) bool, True for the faces of that component (all True for a connected mesh)
    """
    from template_builder.union import face_components

    return face_components(v, f) == 0


def _largest_piece(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Keep the edge-connected face component of largest area; returns (v, f, number of faces dropped)."""
    keep = largest_component_faces(v, f)
    if keep.all():
        return v, f, 0
    v2, f2 = compact_vertices(v, f[keep])
    return v2, f2, int((~keep).sum())


def _clean(v: np.ndarray, f: np.ndarray, diag: float) -> tuple[np.ndarray, np.ndarray]:
    ml = _ml()
    ms = _to_ms(v, f)
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_merge_close_vertices(threshold=ml.PureValue(max(diag, 1e-12) * 1e-7))
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    return _from_ms(ms)


def _fix_nonmanifold(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ms = _to_ms(v, f)
    for _ in range(3):
        ms.meshing_repair_non_manifold_edges(method="Remove Faces")
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_remove_unreferenced_vertices()
        t = ms.get_topological_measures()
        if t.get("non_two_manifold_edges", 0) == 0 and t.get("non_two_manifold_vertices", 0) == 0:
            break
    return _from_ms(ms)


def _close_holes(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ml = _ml()
    ms = _to_ms(v, f)
    big = max(10 * len(f), 1000)
    for allow_self_intersection in (False, True):
        try:
            ms.meshing_close_holes(maxholesize=big, selfintersection=not allow_self_intersection,
                                   newfaceselected=False)
        except ml.PyMeshLabException as exc:  # pragma: no cover - depends on the mesh
            log.debug("close holes failed: %s", exc)
        if ms.get_topological_measures().get("boundary_edges", 0) == 0:
            break
    return _from_ms(ms)


def _orient_outward(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    ms = _to_ms(v, f)
    try:
        ms.meshing_re_orient_faces_coherently()
    except _ml().PyMeshLabException:  # pragma: no cover - non-orientable input
        return f
    v2, f2 = _from_ms(ms)
    if len(v2) != len(v):  # re-orientation must not touch vertices; keep the original if it did
        return f
    rep = topology_report(TriMesh(vertices=v, faces=f2))
    return f2[:, ::-1].copy() if rep.volume < 0 else f2


def count_self_intersections(mesh: TriMesh) -> int:
    """Number of faces intersecting another face (pymeshlab's self-intersection selection)."""
    if len(mesh.faces) == 0:
        return 0
    ms = _to_ms(mesh.vertices, mesh.faces)
    ms.compute_selection_by_self_intersections_per_face()
    return int(ms.current_mesh().selected_face_number())


def check_template(mesh: TriMesh, *, max_faces: int | None = None) -> CheckResult:
    """Check that ``mesh`` is a valid template.

    Valid means: one component, 2-manifold (edges and vertices), no boundary, genus 0, consistently
    oriented with positive volume (outward), no unreferenced vertex, duplicate or degenerate face,
    no self-intersecting face, and (when ``max_faces`` is given) at most that many faces.
    """
    rep = topology_report(mesh)
    problems = rep.problems()
    n_si = count_self_intersections(mesh) if rep.n_faces else 0
    if n_si:
        problems.append(f"{n_si} self-intersecting faces (expected none)")
    if max_faces is not None and rep.n_faces > max_faces:
        problems.append(f"{rep.n_faces} faces (expected at most {max_faces})")
    return CheckResult(report=rep, n_self_intersecting_faces=n_si, problems=problems)


# -- volumetric genus-0 pass -------------------------------------------------------------------------
def _euler_solid(s: np.ndarray) -> int:
    """Euler characteristic of the union of closed unit cubes at the True voxels of ``s`` (padded)."""
    p = np.pad(s, 1)
    c = int(p.sum())
    # faces normal to each axis: present where either neighbour along that axis is solid
    fx = p[1:, :, :] | p[:-1, :, :]
    fy = p[:, 1:, :] | p[:, :-1, :]
    fz = p[:, :, 1:] | p[:, :, :-1]
    nf = int(fx.sum() + fy.sum() + fz.sum())
    # edges along x: present where any of the 4 voxels around it is solid (in y, z)
    ex = p[:, 1:, 1:] | p[:, :-1, 1:] | p[:, 1:, :-1] | p[:, :-1, :-1]
    ey = p[1:, :, 1:] | p[:-1, :, 1:] | p[1:, :, :-1] | p[:-1, :, :-1]
    ez = p[1:, 1:, :] | p[:-1, 1:, :] | p[1:, :-1, :] | p[:-1, :-1, :]
    ne = int(ex.sum() + ey.sum() + ez.sum())
    vt = (p[1:, 1:, 1:] | p[:-1, 1:, 1:] | p[1:, :-1, 1:] | p[1:, 1:, :-1]
          | p[:-1, :-1, 1:] | p[:-1, 1:, :-1] | p[1:, :-1, :-1] | p[:-1, :-1, :-1])
    return int(vt.sum()) - ne + nf - c


def _solid_genus(s: np.ndarray) -> int:
    """Genus of the boundary of a connected, cavity-free solid: ``g = 1 - chi``."""
    return 1 - _euler_solid(s)



def _solidify(s: np.ndarray) -> np.ndarray:
    """Largest 26-connected component with cavities filled."""
    from scipy import ndimage

    lab, n = ndimage.label(s, structure=np.ones((3, 3, 3), dtype=bool))
    if n > 1:
        sizes = np.bincount(lab.reshape(-1))
        sizes[0] = 0
        s = lab == int(np.argmax(sizes))
    return ndimage.binary_fill_holes(s)


def _close_to_genus0(s: np.ndarray, max_radius: int) -> tuple[np.ndarray, int]:
    """Morphological closing of increasing radius until the solid's genus is 0; prunes fill-ins."""
    from scipy import ndimage

    if _solid_genus(s) == 0:
        return s, 0
    pad = max_radius + 2
    sp = np.pad(s, pad)
    # Work on the bounding box of the solid grown by the radius (cheaper distance transforms).
    nz = np.nonzero(sp)
    lo = np.maximum(np.array([a.min() for a in nz]) - max_radius - 2, 0)
    hi = np.minimum(np.array([a.max() for a in nz]) + max_radius + 3, sp.shape)
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    spb = sp[box]
    tried: dict[int, np.ndarray | None] = {}
    cache: dict[str, object] = {}
    # The solid's bounding box inside ``spb``; a closing of radius r only changes voxels within r of it,
    # so each attempt works on that box grown by r + 2 (its border stays outside the dilation: exact).
    nzb = np.nonzero(spb)
    blo = np.array([a.min() for a in nzb])
    bhi = np.array([a.max() for a in nzb]) + 1

    def sub_for(r: int) -> tuple[slice, ...]:
        return tuple(slice(max(a - r - 2, 0), min(b + r + 2, m)) for a, b, m in zip(blo, bhi, spb.shape, strict=True))

    def out_dist(r: int) -> np.ndarray:
        """Distance to the solid on ``sub_for(r)`` (exact there: every solid voxel lies inside)."""
        if cache.get("r", -1) < r:
            rr = max(r, 2 * int(cache.get("r", 0)))
            cache["r"], cache["od"] = rr, ndimage.distance_transform_edt(~spb[sub_for(rr)])
        big, small = sub_for(int(cache["r"])), sub_for(r)
        return cache["od"][tuple(slice(b.start - a.start, b.stop - a.start) for a, b in zip(big, small, strict=True))]

    def attempt(r: int) -> np.ndarray | None:
        if r not in tried:
            sub = sub_for(r)
            c = _solidify((ndimage.distance_transform_edt(out_dist(r) <= r) > r) | spb[sub])
            if _solid_genus(c) == 0:
                full = np.zeros_like(spb)
                full[sub] = c
                tried[r] = full
            else:
                tried[r] = None
        return tried[r]

    # Doubling, then bisection for the smallest radius that removes every tunnel.
    r_hi = 1
    while r_hi < max_radius and attempt(r_hi) is None:
        r_hi = min(2 * r_hi, max_radius)
    if attempt(r_hi) is None:
        raise ValueError(f"volumetric pass: genus still > 0 after closing with radius {max_radius} voxels "
                         "(raise RepairOptions.max_closing_radius)")
    r_lo = r_hi // 2  # known (or assumed) to fail
    while r_hi - r_lo > 1:
        mid = (r_lo + r_hi) // 2
        if attempt(mid) is None:
            r_lo = mid
        else:
            r_hi = mid
    radius = r_hi
    closed = sp.copy()
    closed[box] = tried[radius]
    # Prune: drop fill-in components (largest first) whose removal keeps genus 0; the Euler
    # characteristic changes only in cells next to the removed voxels, so it is evaluated in a window.
    added = closed & ~sp
    lab, n = ndimage.label(added, structure=np.ones((3, 3, 3), dtype=bool))
    boxes = ndimage.find_objects(lab)
    sizes = np.bincount(lab.reshape(-1))[1:]
    current = closed.copy()
    for i in np.argsort(-sizes)[:500]:
        sl = tuple(slice(max(b.start - 2, 0), b.stop + 2) for b in boxes[i])
        win = current[sl]
        trial = win & ~(lab[sl] == i + 1)
        if _euler_solid(win) == _euler_solid(trial):
            current[sl] = trial
    return current[pad:-pad, pad:-pad, pad:-pad], radius


def _surface_cells(v: np.ndarray, f: np.ndarray, lo: np.ndarray, cell: float, shape: np.ndarray) -> np.ndarray:
    """(shape) bool: grid cells ``lo + cell * [i, i + 1)`` that the surface may cross.

    Each triangle is sampled on a barycentric lattice with spacing at most half a cell; the cells holding
    a sample are marked and grown by one cell (a crossing is within half a cell of a sample).
    """
    from scipy import ndimage

    tri = v[f]
    e = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], tri[:, 2] - tri[:, 1]], axis=1)
    m = np.maximum(np.ceil(np.linalg.norm(e, axis=2).max(axis=1) / (0.5 * cell)), 1).astype(np.int64)
    mark = np.zeros(tuple(shape), dtype=bool)
    hi = np.asarray(shape) - 1
    for mi in np.unique(m):
        ij = np.array([(i, j) for i in range(mi + 1) for j in range(mi + 1 - i)], dtype=np.float64) / mi
        t = tri[m == mi]
        for c0 in range(0, len(ij), max(1, 200000 // max(len(t), 1))):
            c = ij[c0:c0 + max(1, 200000 // max(len(t), 1))]
            p = (t[:, None, 0] + c[None, :, :1] * (t[:, None, 1] - t[:, None, 0])
                 + c[None, :, 1:] * (t[:, None, 2] - t[:, None, 0])).reshape(-1, 3)
            k = np.clip(np.floor((p - lo) / cell).astype(np.int64), 0, hi)
            mark[k[:, 0], k[:, 1], k[:, 2]] = True
    return ndimage.binary_dilation(mark, structure=np.ones((3, 3, 3), dtype=bool))


def _inside_by_winding_number(v: np.ndarray, f: np.ndarray, lo: np.ndarray, h: float, n: np.ndarray
                              ) -> np.ndarray:
    """(n0, n1, n2) bool: voxel centres ``lo + h * (i, j, k)`` with generalised winding number > 0.5.

    Narrow band: the winding number is classified on the stride-2 coarse grid (recursively, down to a
    small grid evaluated in full), and evaluated exactly only at the
    voxels of coarse cells that the surface may cross (:func:`_surface_cells`) or whose corners
    disagree; elsewhere the field is smooth (harmonic, no
    surface in the cell) and the voxels take the corners' common value. ``n`` must be odd.
    """
    import igl

    vv, ff = np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)
    if int(np.prod(n)) <= 60000 or n.min() < 5:  # small grid: every voxel exactly
        idx = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), axis=-1).reshape(-1, 3)
        return (np.abs(igl.fast_winding_number(vv, ff, lo + h * idx)) > 0.5).reshape(tuple(n))
    nc = (n - 1) // 2 + 1
    inc = _inside_by_winding_number(vv, ff, lo, 2.0 * h, nc + (nc % 2 == 0))[:nc[0], :nc[1], :nc[2]]
    corners = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]

    def corner(arr: np.ndarray, a: int, b: int, c: int) -> np.ndarray:
        return arr[a:arr.shape[0] - 1 + a, b:arr.shape[1] - 1 + b, c:arr.shape[2] - 1 + c]

    n_in = sum(corner(inc, *k).astype(np.int8) for k in corners)
    uniform = ((n_in == 0) | (n_in == 8)) & ~_surface_cells(vv, ff, lo, 2.0 * h, nc - 1)
    cell = [np.minimum(np.arange(m) // 2, mc - 2) for m, mc in zip(n, nc, strict=True)]
    ix = np.ix_(*cell)
    s = (n_in == 8)[ix]
    todo = ~uniform[ix]
    todo[::2, ::2, ::2] = False
    s[::2, ::2, ::2] = inc
    idx = np.argwhere(todo)
    if len(idx):
        w = igl.fast_winding_number(vv, ff, lo + h * idx)
        s[idx[:, 0], idx[:, 1], idx[:, 2]] = np.abs(w) > 0.5
    log.debug("winding number: %d band queries for %d voxels", len(idx), int(np.prod(n)))
    return s


def _level_set_field(closed: np.ndarray, lo: np.ndarray, h: float, level_set) -> np.ndarray:
    """Signed field for marching cubes: ``-`` inside ``closed``, ``+`` outside, metres.

    Without ``level_set``, the constant ``∓ h/2``: marching cubes only reads it on edges joining an
    inside and an outside voxel, where the distance to the voxel boundary is exactly ``h/2``. With
    ``level_set = (vertices, faces)``, the distance to that surface at the voxels next to a sign change,
    clipped to ``[0.02 h, h]`` (farther means a fill-in of the closing: its voxel boundary is kept), so
    the surface lies on the input between voxels. The signs, hence the topology, are the same.
    """
    sdf = np.where(closed, -0.5 * h, 0.5 * h)
    if level_set is None:
        return sdf
    import igl

    band = np.zeros_like(closed)
    for ax in range(3):
        d = np.diff(closed.astype(np.int8), axis=ax) != 0
        lo_sl = [slice(None)] * 3
        hi_sl = [slice(None)] * 3
        lo_sl[ax], hi_sl[ax] = slice(0, -1), slice(1, None)
        band[tuple(lo_sl)] |= d
        band[tuple(hi_sl)] |= d
    idx = np.argwhere(band)
    lv, lf = (np.ascontiguousarray(a) for a in level_set)
    d2, _, _ = igl.point_mesh_squared_distance(lo + h * idx.astype(np.float64), lv.astype(np.float64),
                                               lf.astype(np.int64))
    d = np.clip(np.sqrt(np.maximum(np.asarray(d2), 0.0)), 0.02 * h, h)
    sdf[idx[:, 0], idx[:, 1], idx[:, 2]] = np.where(closed[idx[:, 0], idx[:, 1], idx[:, 2]], -d, d)
    return sdf


def _marching_cubes(sdf: np.ndarray, lo: np.ndarray, h: float, diag: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of ``sdf`` sampled at ``lo + h * (i, j, k)``: cleaned, largest piece."""
    import igl

    n = sdf.shape
    q = (lo + h * np.indices(n, dtype=np.float64).reshape(3, -1).T.reshape(n + (3,))
         ).transpose(2, 1, 0, 3).reshape(-1, 3)  # x fastest (Fortran order), as igl expects
    mv, mf, _ = igl.marching_cubes(sdf.ravel(order="F"), q, int(n[0]), int(n[1]), int(n[2]), 0.0)
    del q
    mv, mf = _clean(np.asarray(mv), np.asarray(mf, dtype=np.int64), diag)
    mv, mf, _ = _largest_piece(mv, mf)
    return mv, mf


def volumetric_genus0(v: np.ndarray, f: np.ndarray, options: RepairOptions, *, voxel_size: float | None = None,
                      level_set: tuple[np.ndarray, np.ndarray] | None = None
                      ) -> tuple[np.ndarray, np.ndarray, dict]:
    """Winding-number voxelisation → closing to genus 0 → marching cubes (see the module docstring).

    Parameters
    ----------
    v : (N, 3) float64, metres
    f : (F, 3) int64
    options : RepairOptions
    voxel_size : float, optional, metres
        Default: the longest bounding-box side / ``options.voxel_resolution``.
    level_set : ((M, 3) float64, (G, 3) int64), optional
        Surface whose distance places the output between voxels (see :func:`_level_set_field`);
        default: the voxel boundary.

    Returns
    -------
    vertices : (N, 3) float64, metres
    faces : (F, 3) int64
    info : dict
        ``voxel_size`` (m), ``grid`` (voxels per axis), ``closing_radius_voxels``, ``voxels_added``,
        ``solid_genus_before``.
    """
    from scipy import ndimage

    lo, hi = v.min(axis=0), v.max(axis=0)
    h = float(voxel_size) if voxel_size else float((hi - lo).max()) / options.voxel_resolution
    pad = 3  # _close_to_genus0 pads for the closing itself
    lo = lo - pad * h
    n = np.ceil((hi + pad * h - lo) / h).astype(int) + 1
    n += n % 2 == 0  # odd sizes: the stride-2 coarse grid of the winding number ends on the last voxel
    s = _inside_by_winding_number(v, f, lo, h, n)
    if not s.any():
        raise ValueError("volumetric pass: the winding number encloses no voxel (mesh too thin or open)")
    s = _solidify(s)
    g0 = _solid_genus(s)
    closed, radius = _close_to_genus0(s, options.max_closing_radius)
    added = closed & ~s
    del s
    mv, mf = _marching_cubes(_level_set_field(closed, lo, h, level_set), lo, h, float(np.linalg.norm(hi - lo)))
    info = {"voxel_size": h, "grid": [int(x) for x in n], "closing_radius_voxels": int(radius),
            "voxels_added": int(added.sum()), "solid_genus_before": int(g0)}
    if added.any():  # distance to the nearest fill-in voxel, exact within 4 voxels (only "> 3 voxels" is used)
        nz = np.nonzero(added)
        sub = tuple(slice(max(int(a.min()) - 5, 0), min(int(a.max()) + 6, m)) for a, m in zip(nz, added.shape,
                                                                                               strict=True))
        near = np.full(added.shape, np.inf, dtype=np.float32)
        near[sub] = ndimage.distance_transform_edt(~added[sub]) * h
        info["_near_fill"] = (near, lo, h)
    return mv, mf, info


def _project_away_from_fill(v: np.ndarray, src_v: np.ndarray, src_f: np.ndarray, near_fill, h: float
                            ) -> np.ndarray:
    """Move vertices farther than 3 voxels from any fill-in to their closest point on the input."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(src_v.astype(np.float32), src_f.astype(np.uint32))
    cp = scene.compute_closest_points(o3d.core.Tensor(v.astype(np.float32)))["points"].numpy().astype(np.float64)
    if near_fill is None:
        far = np.ones(len(v), dtype=bool)
    else:
        near, lo, hv = near_fill
        idx = np.clip(np.round((v - lo) / hv).astype(int), 0, np.array(near.shape) - 1)
        far = near[idx[:, 0], idx[:, 1], idx[:, 2]] > 3 * hv
    d = np.linalg.norm(cp - v, axis=1)
    far &= d < 2.0 * h  # only small moves: the voxel surface is within a voxel of the input there
    out = v.copy()
    out[far] = cp[far]
    return out


def _drop_degenerate(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tri = v[f]
    cross = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    longest2 = np.max([((tri[:, (k + 1) % 3] - tri[:, k]) ** 2).sum(axis=1) for k in range(3)], axis=0)
    bad = (cross <= 1e-10 * longest2) | (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    return compact_vertices(v, f[~bad]) if bad.any() else (v, f)


def _remove_self_intersections(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Delete self-intersecting faces and their one-ring (the holes are refilled by the caller)."""
    ms = _to_ms(v, f)
    ms.compute_selection_by_self_intersections_per_face()
    n = int(ms.current_mesh().selected_face_number())
    if n:
        ms.apply_selection_dilatation()
        ms.meshing_remove_selected_faces()
        ms.meshing_remove_unreferenced_vertices()
    v2, f2 = _from_ms(ms)
    return v2, f2, n


def _fill_and_untangle(v: np.ndarray, f: np.ndarray, diag: float, rounds: int = 6
                       ) -> tuple[np.ndarray, np.ndarray, int]:
    """Fill holes; then repeatedly cut out self-intersecting or degenerate faces and refill (MeshFix-like)."""
    for i in range(1, rounds + 1):
        v_in, f_in = v, f
        v, f = _close_holes(v, f)
        v, f = _drop_degenerate(*_clean(v, f, diag))
        v, f = _fix_nonmanifold(v, f)
        v, f, _ = _largest_piece(v, f)
        rep = topology_report(TriMesh(vertices=v, faces=f))
        v2, f2, n_si = _remove_self_intersections(v, f)
        if n_si == 0 and not [p for p in rep.problems() if "negative volume" not in p]:
            return v, f, i
        if n_si == 0 and len(v) == len(v_in) and len(f) == len(f_in) and np.array_equal(v, v_in) \
                and np.array_equal(f, f_in):
            return v, f, i  # a fixed point: further rounds (and the final pass) would repeat this one
        if n_si:
            v, f, _ = _largest_piece(v2, f2)
    v, f = _close_holes(v, f)
    v, f = _fix_nonmanifold(*_drop_degenerate(*_clean(v, f, diag)))
    v, f, _ = _largest_piece(v, f)
    return v, f, rounds


def _project_with_revert(v: np.ndarray, f: np.ndarray, src_v: np.ndarray, src_f: np.ndarray, near_fill,
                         h: float, rounds: int = 4) -> tuple[np.ndarray | None, int]:
    """Project onto the input, then undo the projection around faces that came out self-intersecting."""
    v3 = _project_away_from_fill(v, src_v, src_f, near_fill, h)
    moved = np.any(v3 != v, axis=1)
    for _ in range(rounds):
        ms = _to_ms(v3, f)
        ms.compute_selection_by_self_intersections_per_face()
        if ms.current_mesh().selected_face_number() == 0:
            if _valid_surface(v3, f):
                return v3, int((~moved).sum())
            break
        ms.apply_selection_dilatation()
        ms.apply_selection_dilatation()
        sel = np.asarray(ms.current_mesh().face_selection_array(), dtype=bool)
        back = np.unique(f[sel].reshape(-1))
        v3[back] = v[back]
        moved[back] = False
    return None, 0


# -- remeshing ---------------------------------------------------------------------------------------
def _remesh(v: np.ndarray, f: np.ndarray, options: RepairOptions) -> tuple[np.ndarray, np.ndarray, float]:
    ml = _ml()
    area = float(_face_areas(v, f).sum())
    target_v = min(options.target_vertices, options.max_faces // 2 + 1)
    length = options.target_edge_length or float(np.sqrt(2.0 * area / (np.sqrt(3.0) * target_v)))
    if len(f) > 4 * target_v:  # cheap pre-decimation: remeshing cost grows with the input size
        ms = _to_ms(v, f)
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(4 * target_v), preservetopology=True,
                                                    preservenormal=True, qualitythr=0.3)
        v1, f1 = compact_vertices(*_from_ms(ms))
        if _valid_surface(v1, f1):
            v, f = v1, f1
    for _ in range(3):
        ms = _to_ms(v, f)
        ms.meshing_isotropic_explicit_remeshing(iterations=options.remesh_iterations,
                                                targetlen=ml.PureValue(length), featuredeg=180.0,
                                                maxsurfdist=ml.PureValue(length))
        v2, f2 = _from_ms(ms)
        v2, f2 = compact_vertices(v2, f2)
        if options.target_edge_length is not None or abs(len(v2) / target_v - 1.0) < 0.12:
            if len(f2) <= options.max_faces:
                break
        length *= float(np.sqrt(len(v2) / target_v))
    return v2, f2, length


def _valid_surface(v: np.ndarray, f: np.ndarray) -> bool:
    return not topology_report(TriMesh(vertices=v, faces=f)).problems()


def _transfer_colors(v: np.ndarray, src: TriMesh) -> np.ndarray | None:
    if src.vertex_colors is None or len(src.faces) == 0:
        return None
    import igl

    v0, f0 = compact_vertices(src.vertices, src.faces)
    used = np.zeros(len(src.vertices), dtype=bool)
    used[src.faces.reshape(-1)] = True
    col = src.vertex_colors[used].astype(np.float64)
    _, tid, cp = igl.point_mesh_squared_distance(np.ascontiguousarray(v, dtype=np.float64), v0, f0)
    tid = np.asarray(tid, dtype=np.int64)
    tri = v0[f0[tid]]
    w = np.asarray(igl.barycentric_coordinates(np.ascontiguousarray(cp), np.ascontiguousarray(tri[:, 0]),
                                               np.ascontiguousarray(tri[:, 1]), np.ascontiguousarray(tri[:, 2])))
    w = np.clip(np.nan_to_num(w, nan=1.0 / 3.0), 0.0, 1.0)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    c = np.einsum("nk,nkc->nc", w, col[f0[tid]])
    return np.clip(np.round(c), 0, 255).astype(np.uint8)


# -- the pipeline ------------------------------------------------------------------------------------
class _Steps(list):
    """``RepairResult.steps``: one dict per step, with its duration."""

    def add(self, name: str, t0: float, **kw) -> None:
        self.append({"step": name, "seconds": round(time.perf_counter() - t0, 4), **kw})
        log.debug("repair %s: %s", name, self[-1])


def _surface_path(v: np.ndarray, f: np.ndarray, diag: float, steps: _Steps) -> tuple[np.ndarray, np.ndarray, bool]:
    """Largest piece, non-manifold repair, hole filling; returns (v, f, whether the volumetric pass is needed)."""
    t = time.perf_counter()
    v, f, dropped = _largest_piece(v, f)
    v, f = _fix_nonmanifold(v, f)
    v, f, dropped2 = _largest_piece(v, f)
    steps.add("largest_piece", t, faces_dropped=dropped + dropped2, vertices=len(v), faces=len(f))
    t = time.perf_counter()
    v, f, rounds = _fill_and_untangle(v, f, diag)
    rep = topology_report(TriMesh(vertices=v, faces=f))
    n_si = count_self_intersections(TriMesh(vertices=v, faces=f))
    steps.add("fill_holes", t, rounds=rounds, boundary_loops_left=rep.n_boundary_loops, genus=rep.genus,
              self_intersecting_faces=n_si)
    left = [p for p in rep.problems() if "negative volume" not in p]
    return v, f, bool(left) or n_si > 0


def _find_parts(v: np.ndarray, f: np.ndarray, opts: RepairOptions, diag: float, steps: _Steps):
    """The input's shells (:func:`template_builder.union.find_parts`) and whether to take their union."""
    from template_builder.union import find_parts

    if opts.parts == "largest":
        return None, False
    t = time.perf_counter()
    parts = find_parts(v, f, contact_tolerance=opts.contact_tolerance * diag,
                       min_area_fraction=opts.min_part_area_fraction)
    union = opts.parts == "union" or parts.is_multipart
    steps.add("parts", t, parts=parts.n_parts, joined=parts.n_joined, union=union)
    return parts, union


def _union_input(v: np.ndarray, f: np.ndarray, parts, opts: RepairOptions) -> tuple[np.ndarray, np.ndarray, dict]:
    """The joined parts, oriented outward, their outer faces and the voxel size from the thinnest part.

    Returns
    -------
    v, f : the joined parts (outward), metres
    info : dict
        ``parts_joined``, ``thickness_min`` (m), ``thickness`` (m, per joined part), ``voxel_size`` (m),
        ``voxel_budget_capped``, ``buried_area_fraction``, and ``_outer`` ((v, f) of the outer faces).
    """
    from template_builder.union import orient_parts_outward, outer_faces, part_thickness, union_voxel_size

    keep = parts.joined[parts.labels]
    vj, fj = compact_vertices(v, f[keep])
    lab = parts.labels[keep]
    fj = orient_parts_outward(vj, fj, lab)
    ids = [int(i) for i in np.nonzero(parts.joined)[0]]
    thick = part_thickness(vj, fj, lab, ids)
    h, capped = union_voxel_size(vj.min(axis=0), vj.max(axis=0), float(thick.min()),
                                 voxel_resolution=opts.voxel_resolution, voxels_per_thickness=opts.voxels_per_thickness,
                                 max_voxels=opts.max_voxels, pad_voxels=opts.max_closing_radius + 5)
    outer = outer_faces(vj, fj, 0.25 * h)
    area = _face_areas(vj, fj)
    info = {"parts_joined": len(ids), "thickness_min": float(thick.min()), "thickness": [float(x) for x in thick],
            "voxel_size": h, "voxel_budget_capped": capped,
            "buried_area_fraction": float(area[~outer].sum() / max(area.sum(), 1e-30)),
            "_outer": compact_vertices(vj, fj[outer]) if outer.any() else (vj, fj)}
    return vj, fj, info


def _volumetric(mesh: TriMesh, v: np.ndarray, f: np.ndarray, parts, union: bool, opts: RepairOptions,
                diag: float, steps: _Steps):
    """The volumetric pass, on the whole input or (``union``) on the union of the joined parts.

    Returns
    -------
    (v, f, info, near_fill, projection target (v, f)), or None when the pass failed (logged in ``steps``).
    """
    t = time.perf_counter()
    src_v, src_f = compact_vertices(*_clean(mesh.vertices, mesh.faces, diag))
    extra, level_set, h = {}, None, None
    if union:
        src_v, src_f, extra = _union_input(v, f, parts, opts)
        level_set = extra.pop("_outer")
        h = extra["voxel_size"]
    try:
        mv, mf, info = volumetric_genus0(src_v, src_f, opts, voxel_size=h, level_set=level_set)
    except ValueError as exc:  # a failed pass is reported in the result, not raised
        log.warning("repair: %s", exc)
        steps.add("union" if union else "volumetric_genus0", t, failed=str(exc))
        return None
    near_fill = info.pop("_near_fill", None)
    info = {"path": "union" if union else "volumetric", **extra, **info}
    steps.add("union" if union else "volumetric_genus0", t, **info, vertices=len(mv), faces=len(mf))
    return mv, mf, info, near_fill, level_set if union else (src_v, src_f)


def _remesh_step(v: np.ndarray, f: np.ndarray, opts: RepairOptions, vol, diag: float, steps: _Steps
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Remesh; after a volumetric pass, project back onto the input (or the union's outer faces)."""
    t = time.perf_counter()
    v2, f2, length = _remesh(v, f, opts)
    if vol is not None and opts.project_back:
        info, near_fill, (src_v, src_f) = vol
        v3, n_rev = _project_with_revert(v2, f2, src_v, src_f, near_fill, info["voxel_size"])
        info["projected_back"] = v3 is not None
        info["reverted_vertices"] = n_rev
        if v3 is not None:
            v2 = v3
    if count_self_intersections(TriMesh(vertices=v2, faces=f2)):
        v2, f2, _ = _fill_and_untangle(v2, f2, diag)
    f2 = _orient_outward(v2, f2)
    ok = _valid_surface(v2, f2) and count_self_intersections(TriMesh(vertices=v2, faces=f2)) == 0
    steps.add("remesh", t, edge_length=length, vertices=len(v2), faces=len(f2), accepted=ok)
    return (v2, f2) if ok else (v, f)


def repair_mesh(mesh: TriMesh, options: RepairOptions | None = None) -> RepairResult:
    """Repair ``mesh`` into a valid template (see the module docstring for the steps).

    Parameters
    ----------
    mesh : TriMesh
        Any triangle mesh, metres; not modified.
    options : RepairOptions, optional

    Returns
    -------
    RepairResult
        Always returned; ``result.valid`` / ``result.check.problems`` say whether it succeeded.
    """
    opts = options or RepairOptions()
    if len(mesh.faces) == 0:
        raise ValueError("repair_mesh: mesh.faces: got 0 faces, expected a triangle mesh")
    steps = _Steps()
    rep_in = topology_report(mesh)
    diag = rep_in.bbox_diagonal
    t = time.perf_counter()
    v, f = _clean(mesh.vertices, mesh.faces, diag)
    steps.add("clean", t, vertices=len(v), faces=len(f))
    parts, union = _find_parts(v, f, opts, diag, steps)
    need_volume = True
    if not union:
        v, f, need_volume = _surface_path(v, f, diag, steps)
    vol = None
    if union or need_volume or opts.force_volumetric:
        out = _volumetric(mesh, v, f, parts, union, opts, diag, steps)
        if out is not None:
            v, f, info, near_fill, target = out
            vol = (info, near_fill, target)
    t = time.perf_counter()
    f = _orient_outward(v, f)
    steps.add("orient", t)
    if opts.remesh:
        v, f = _remesh_step(v, f, opts, vol, diag, steps)
    return _finish(mesh, v, f, opts, rep_in, steps, None if vol is None else vol[0])


def _finish(mesh: TriMesh, v: np.ndarray, f: np.ndarray, opts: RepairOptions, rep_in: TopologyReport,
            steps: _Steps, volumetric: dict | None) -> RepairResult:
    """Colours, the final check (retrying through the volumetric pass when the surface path failed)."""
    colors = _transfer_colors(v, mesh)
    out = TriMesh(vertices=v, faces=f, vertex_colors=colors,
                  metadata={**dict(mesh.metadata or {}), "generator": "template_builder.repair"})
    t = time.perf_counter()
    chk = check_template(out, max_faces=opts.max_faces)
    steps.add("check", t, valid=chk.valid)
    if not chk.valid and not opts.force_volumetric and volumetric is None:
        log.info("repair: surface path left %s; retrying through the volumetric pass", chk.problems)
        from dataclasses import replace

        again = repair_mesh(mesh, replace(opts, force_volumetric=True))
        again.steps[:0] = steps
        return again
    if volumetric is not None:
        from template_builder.report import surface_distances

        d = surface_distances(out, mesh, n_samples=20000, seed=0)
        volumetric["moved_mean"], volumetric["moved_max"] = d["mean"], d["max"]
        if volumetric.get("path") == "union":  # the parts' buried faces excluded
            from template_builder.union import visible_surface_distances

            dv = visible_surface_distances(out, mesh, n_samples=20000, seed=0)
            volumetric["visible_mean"], volumetric["visible_max"] = dv["mean"], dv["max"]
    return RepairResult(mesh=out, input_report=rep_in, output_report=chk.report, check=chk, steps=list(steps),
                        volumetric=volumetric)
