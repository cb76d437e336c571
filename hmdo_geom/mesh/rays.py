"""Ray casting against rigid triangle meshes (Open3D ``RaycastingScene``, i.e. Embree BVHs).

A :class:`RayCaster` builds one BVH per body once and serves every pose of that body by moving the
rays into the body's frame instead of moving the mesh: for ``world_from_body = (R, t)`` the ray
``o + s d`` becomes ``o' = Rᵀ(o − t)``, ``d' = Rᵀ d``. A rigid motion keeps ``|d'| = |d|``, so the ray
parameter of a hit is the same in both frames. :func:`cast_rays` is the one-shot form.

Embree works in float32: hit points carry an error of about 1e-7 of the scene's scale (below 1e-6 m
for objects of tens of centimetres), larger for rays grazing a face (up to ~3e-6 m measured at
incidence cos < 0.1).

Throughput, 2M rays against a 14k-triangle sphere on the project's 2-core machine: Open3D's
``cast_rays`` on a ready float32 (N, 6) tensor ~10 Mrays/s; the same with the tensor built from
float64 origins and directions by ``np.concatenate`` ~8.1 Mrays/s; :meth:`RayCaster.cast` without
poses ~8.1 Mrays/s (the packing and the float64 outputs are its only extra work). One posed body
costs the three 3×3 row transforms on top (origins, directions, normals); several posed bodies, one
Embree call each plus a blend.

Examples
--------
>>> caster = RayCaster([hand_mesh, object_mesh])                        # doctest: +SKIP
>>> hits = caster.cast(origins, directions,
...                    world_from_body={1: (R_obj, t_obj)})              # doctest: +SKIP
>>> points = hits.points(origins, directions)[hits.hit]                 # doctest: +SKIP
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = ["RayHits", "RayCaster", "cast_rays", "build_scene"]

Pose = tuple[np.ndarray, np.ndarray]


@dataclass(kw_only=True, eq=False)
class RayHits:
    """First hits of a batch of rays; every field has the rays' leading shape ``S`` (e.g. ``(N,)``).

    Attributes
    ----------
    t_hit : S float64, units of the direction's length
        Ray parameter of the hit, ``point = origin + t_hit * direction``; ``inf`` on a miss.
        With unit directions it is metres; with unnormalised pinhole directions ``K⁻¹ [u, v, 1]``
        (camera frame, z = 1) it is the z-depth.
    geometry_id : S int64
        Index of the mesh hit (position in the ``meshes`` given to :class:`RayCaster`); -1 on a miss.
    triangle_id : S int64
        Row of that mesh's ``faces``; -1 on a miss.
    barycentric_uv : S + (2,) float64
        Open3D's ``primitive_uvs``: ``(u, v)`` are the weights of the triangle's vertices 1 and 2, so the
        hit point is ``(1 − u − v) V[f[0]] + u V[f[1]] + v V[f[2]]``; zero on a miss.
    normals : S + (3,) float64, unit vectors, world frame
        Geometric normal of the triangle hit (right-hand rule on its vertex order, i.e. outward for a
        counter-clockwise mesh), **not** flipped towards the ray: ``dot(normal, direction) > 0`` means
        the ray hit the back of the face (it started inside a closed body). Zero on a miss.
    """

    t_hit: np.ndarray
    geometry_id: np.ndarray
    triangle_id: np.ndarray
    barycentric_uv: np.ndarray
    normals: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """S bool: True where the ray hit something."""
        return self.geometry_id >= 0

    @property
    def shape(self) -> tuple[int, ...]:
        """The rays' leading shape ``S``."""
        return self.t_hit.shape

    def barycentric_weights(self) -> np.ndarray:
        """S + (3,) float64 weights of the triangle's vertices 0, 1, 2 (all zero on a miss)."""
        u, v = self.barycentric_uv[..., 0], self.barycentric_uv[..., 1]
        w = np.stack([1.0 - u - v, u, v], axis=-1)
        w[~self.hit] = 0.0
        return w

    def points(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Hit points ``origin + t_hit * direction``.

        Parameters
        ----------
        origins, directions : broadcastable to S + (3,), world frame
            The rays that were cast.

        Returns
        -------
        points : S + (3,) float64, world frame, units of the origins (metres); NaN on a miss.
        """
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        t = np.where(self.hit, self.t_hit, np.nan)[..., None]
        return o + t * d


def build_scene(meshes: Sequence[TriMesh], *, nthreads: int = 0) -> o3d.t.geometry.RaycastingScene:
    """An Open3D ``RaycastingScene`` holding ``meshes`` (geometry id i is ``meshes[i]``).

    The BVH itself is built by Embree on the scene's first query.
    """
    return _scene_from_arrays([_float32_arrays(m) for m in meshes], nthreads=nthreads)


def _float32_arrays(mesh: TriMesh) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float32 vertices and (F, 3) uint32 faces, the layout Open3D's scene takes."""
    return (
        np.ascontiguousarray(mesh.vertices, dtype=np.float32),
        np.ascontiguousarray(mesh.faces, dtype=np.uint32),
    )


def _scene_from_arrays(
    arrays: Sequence[tuple[np.ndarray, np.ndarray]], *, nthreads: int = 0
) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
    for i, (v, f) in enumerate(arrays):
        gid = scene.add_triangles(o3d.core.Tensor.from_numpy(v), o3d.core.Tensor.from_numpy(f))
        if gid != i:  # Open3D numbers geometries in insertion order; the id mapping relies on it
            raise RuntimeError(f"Open3D gave geometry id {gid} to mesh {i}")
    return scene


def _as_ray_array(name: str, a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim == 0 or a.shape[-1] != 3 or a.dtype.kind not in "fiu":
        raise ValueError(
            f"{name}: expected a real array of shape (..., 3), got shape {a.shape} dtype {a.dtype}"
        )
    return a


def _leading_shape(origins: np.ndarray, directions: np.ndarray) -> tuple[int, ...]:
    try:
        shape = np.broadcast_shapes(origins.shape, directions.shape)
    except ValueError:
        raise ValueError(
            "origins, directions: expected broadcastable shapes (..., 3), "
            f"got {origins.shape} and {directions.shape}"
        ) from None
    return shape[:-1]


def _check_pose(name: str, pose: Pose) -> Pose:
    try:
        R, t = pose
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a pair (R (3, 3), t (3,)), got {type(pose).__name__}") from None
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"{name}: R expected shape (3, 3), got {R.shape}")
    if t.shape not in ((3,), (3, 1)):
        raise ValueError(f"{name}: t expected shape (3,), got {t.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) <= 0:
        raise ValueError(f"{name}: R must be a rotation (orthonormal, det +1)")
    return R, t.reshape(3)


class RayCaster:
    """Ray casting against several rigid bodies, one cached BVH per body.

    Parameters
    ----------
    meshes : sequence of TriMesh (or one TriMesh)
        Body ``i`` is ``meshes[i]``, in its own frame (vertices in metres). The meshes are copied to
        float32 once; later changes to them are not seen.
    nthreads : int
        Threads Open3D may use (0: all).

    Notes
    -----
    Scenes are built lazily and kept: one per body (used when poses or a subset of bodies are
    given), and one holding every body (the fast path: no poses, all bodies, a single Embree call).
    Posed bodies are handled by transforming the rays into each body's frame, so one BVH serves
    every pose; the nearest hit over bodies wins (ties go to the lower id). When a call carries more
    than ``rebuild_factor`` rays per triangle of a posed body (whole images against a doll), moving
    the mesh and building a throw-away BVH is cheaper than moving the rays, and is done instead; the
    results agree to float32 rounding.
    """

    #: Rays per triangle above which a posed body is served by a BVH of the moved mesh (see _posed_scene).
    rebuild_factor = 16

    def __init__(self, meshes: Sequence[TriMesh] | TriMesh, *, nthreads: int = 0) -> None:
        if isinstance(meshes, TriMesh):
            meshes = [meshes]
        meshes = list(meshes)
        if not meshes:
            raise ValueError("meshes: expected at least one TriMesh, got an empty sequence")
        for i, m in enumerate(meshes):
            if not isinstance(m, TriMesh):
                raise ValueError(f"meshes[{i}]: expected a TriMesh, got {type(m).__name__}")
        # Float32/uint32 copies shared by every scene built later (the inputs are never modified).
        self._arrays = [_float32_arrays(m) for m in meshes]
        self._nthreads = int(nthreads)
        self._body_scenes: list[o3d.t.geometry.RaycastingScene | None] = [None] * len(meshes)
        self._all_scene: o3d.t.geometry.RaycastingScene | None = None

    @property
    def n_bodies(self) -> int:
        return len(self._arrays)

    # -- scenes ---------------------------------------------------------------------------------

    def _scene(self, ids: Sequence[int] | None) -> o3d.t.geometry.RaycastingScene:
        """The scene of body ``ids[0]`` (one id) or of all bodies (``ids`` None)."""
        if ids is None and self.n_bodies == 1:
            ids = [0]
        if ids is None:
            if self._all_scene is None:
                self._all_scene = self._build(self._arrays, "all bodies")
            return self._all_scene
        (i,) = ids
        if self._body_scenes[i] is None:
            self._body_scenes[i] = self._build([self._arrays[i]], f"body {i}")
        return self._body_scenes[i]

    def _build(
        self, arrays: list[tuple[np.ndarray, np.ndarray]], what: str
    ) -> o3d.t.geometry.RaycastingScene:
        t0 = time.perf_counter()
        scene = _scene_from_arrays(arrays, nthreads=self._nthreads)
        logger.debug(
            "RaycastingScene for %s: %d triangles in %.3f s",
            what,
            sum(len(f) for _, f in arrays),
            time.perf_counter() - t0,
        )
        return scene

    def _posed_scene(self, i: int, pose: Pose | None, n_rays: int
                     ) -> tuple[o3d.t.geometry.RaycastingScene, Pose | None]:
        """The scene serving body ``i`` at ``pose`` for ``n_rays`` rays, and the pose left to apply to the rays.

        Moving the rays costs ~50 ns each, a new BVH ~0.6 µs per triangle (measured on 2 cores), so
        when there are more than :attr:`rebuild_factor` rays per triangle the mesh is moved into the
        world and a BVH is built for this call instead; otherwise the cached body-frame BVH serves
        the pose through transformed rays.
        """
        if pose is None or n_rays <= self.rebuild_factor * len(self._arrays[i][1]):
            return self._scene([i]), pose
        R, t = pose
        v, f = self._arrays[i]
        moved = (v @ R.T.astype(np.float32) + t.astype(np.float32)).astype(np.float32)
        return _scene_from_arrays([(np.ascontiguousarray(moved), f)], nthreads=self._nthreads), None

    # -- argument checks ------------------------------------------------------------------------

    def _check_ids(self, geometry_ids: Sequence[int] | int | None) -> list[int]:
        if geometry_ids is None:
            return list(range(self.n_bodies))
        ids = np.atleast_1d(np.asarray(geometry_ids))
        if ids.ndim != 1 or ids.size == 0 or ids.dtype.kind not in "iu":
            raise ValueError(
                "geometry_ids: expected a non-empty sequence of ints, "
                f"got shape {ids.shape} dtype {ids.dtype}"
            )
        if ids.min() < 0 or ids.max() >= self.n_bodies:
            raise ValueError(f"geometry_ids: expected values in [0, {self.n_bodies}), got {ids.tolist()}")
        return sorted(set(int(i) for i in ids))

    def _check_poses(self, world_from_body: Mapping[int, Pose] | None) -> dict[int, Pose]:
        """Validated poses, exact identities dropped (so they keep the fast path)."""
        if not world_from_body:
            return {}
        if not isinstance(world_from_body, Mapping):
            raise ValueError(
                "world_from_body: expected a mapping {geometry_id: (R, t)}, "
                f"got {type(world_from_body).__name__}"
            )
        poses = {}
        for key, pose in world_from_body.items():
            i = int(key) if isinstance(key, (int, np.integer)) else -1
            if not 0 <= i < self.n_bodies:
                raise ValueError(f"world_from_body: key {key!r} is not a geometry id in [0, {self.n_bodies})")
            R, t = _check_pose(f"world_from_body[{key!r}]", pose)
            if not (np.array_equal(R, np.eye(3)) and not t.any()):
                poses[i] = (R, t)
        return poses

    # -- queries --------------------------------------------------------------------------------

    def cast(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        *,
        world_from_body: Mapping[int, Pose] | None = None,
        geometry_ids: Sequence[int] | None = None,
    ) -> RayHits:
        """First hit of each ray over the chosen bodies.

        Parameters
        ----------
        origins : (..., 3) float32 or float64, metres, world frame
        directions : (..., 3) float32 or float64, world frame
            Broadcast against ``origins`` (e.g. one (3,) camera centre with (H, W, 3) pixel rays).
            Need not be unit: ``t_hit`` is measured in units of their length.
        world_from_body : mapping {geometry_id: (R (3, 3), t (3,))}, optional
            Rigid pose of each body, ``x_world = R @ x_body + t``; a body left out stays at identity.
        geometry_ids : sequence of int, optional
            Bodies to cast against (default all); the others are ignored.

        Returns
        -------
        RayHits
            Fields with the broadcast leading shape of the rays.
        """
        o = _as_ray_array("origins", origins)
        d = _as_ray_array("directions", directions)
        lead = _leading_shape(o, d)
        ids = self._check_ids(geometry_ids)
        poses = self._check_poses(world_from_body)
        n = math.prod(lead)

        rays = np.empty(lead + (6,), dtype=np.float32)
        if len(ids) == 1 or (not poses and len(ids) == self.n_bodies):
            # One Embree call: the one body asked for, or the scene holding all (unposed) bodies.
            body = ids[0] if len(ids) == 1 else None
            if body is None:
                scene, pose = self._scene(None), None
            else:
                scene, pose = self._posed_scene(body, poses.get(body), n)
            _pack_rays(rays, o, d, pose)
            res = scene.cast_rays(o3d.core.Tensor.from_numpy(rays.reshape(n, 6)), nthreads=self._nthreads)
            gid = res["geometry_ids"].numpy().view(np.int32).astype(np.int64)  # INVALID_ID -> -1
            if body is not None and body != 0:
                gid[gid >= 0] = body
            normals = _world_normals(res["primitive_normals"].numpy(), gid >= 0, None if pose is None else pose[0])
            return RayHits(
                t_hit=res["t_hit"].numpy().astype(np.float64).reshape(lead),
                geometry_id=gid.reshape(lead),
                triangle_id=res["primitive_ids"].numpy().view(np.int32).astype(np.int64).reshape(lead),
                barycentric_uv=res["primitive_uvs"].numpy().astype(np.float64).reshape(lead + (2,)),
                normals=normals.reshape(lead + (3,)),
            )

        # Several bodies, some posed: one cast per body in its own frame, keep the nearest hit.
        best_t = np.full(n, np.inf, dtype=np.float32)
        gid = np.full(n, -1, dtype=np.int64)
        tri = np.full(n, -1, dtype=np.int64)
        uv = np.zeros((n, 2), dtype=np.float64)
        normals = np.zeros((n, 3), dtype=np.float64)
        packed_identity = False
        for i in ids:
            scene, pose = self._posed_scene(i, poses.get(i), n)
            if pose is not None or not packed_identity:
                _pack_rays(rays, o, d, pose)
                packed_identity = pose is None
            res = scene.cast_rays(
                o3d.core.Tensor.from_numpy(rays.reshape(n, 6)), nthreads=self._nthreads
            )
            t_i = res["t_hit"].numpy()
            better = t_i < best_t
            if not better.any():
                continue
            # copyto(where=) blends in place, cheaper than boolean gathers and scatters
            np.copyto(best_t, t_i, where=better)
            np.copyto(gid, i, where=better)
            np.copyto(tri, res["primitive_ids"].numpy().view(np.int32), where=better)
            better3 = better[:, None]
            np.copyto(uv, res["primitive_uvs"].numpy(), where=better3)
            n_i = _world_normals(res["primitive_normals"].numpy(), better, None if pose is None else pose[0])
            np.copyto(normals, n_i, where=better3)
        return RayHits(
            t_hit=best_t.astype(np.float64).reshape(lead),
            geometry_id=gid.reshape(lead),
            triangle_id=tri.reshape(lead),
            barycentric_uv=uv.reshape(lead + (2,)),
            normals=normals.reshape(lead + (3,)),
        )

    def count_intersections(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        geometry_id: int | None = None,
        *,
        world_from_body: Mapping[int, Pose] | None = None,
    ) -> np.ndarray:
        """Number of surface crossings along each ray (the whole half-line ``s >= 0``).

        Parameters
        ----------
        origins, directions : (..., 3), broadcastable, metres, world frame
        geometry_id : int, optional
            Count crossings of this body only; default: summed over all bodies.
        world_from_body : mapping {geometry_id: (R, t)}, optional
            As in :meth:`cast`.

        Returns
        -------
        counts : (...) int64
            Crossings at a shared edge or vertex count once (Open3D merges hits at equal distance).
        """
        o = _as_ray_array("origins", origins)
        d = _as_ray_array("directions", directions)
        lead = _leading_shape(o, d)
        ids = self._check_ids(None if geometry_id is None else [geometry_id])
        poses = self._check_poses(world_from_body)
        n = math.prod(lead)
        rays = np.empty(lead + (6,), dtype=np.float32)
        if not poses and len(ids) == self.n_bodies:
            groups: list[list[int] | None] = [None]
        else:
            groups = [[i] for i in ids]
        counts = np.zeros(n, dtype=np.int64)
        for group in groups:
            pose = poses.get(group[0]) if group is not None else None
            _pack_rays(rays, o, d, pose)
            c = self._scene(group).count_intersections(
                o3d.core.Tensor.from_numpy(rays.reshape(n, 6)), nthreads=self._nthreads
            )
            counts += c.numpy()
        return counts.reshape(lead)

    def occupancy(
        self,
        points: np.ndarray,
        geometry_id: int | None = None,
        *,
        world_from_body: Mapping[int, Pose] | None = None,
        nsamples: int = 3,
    ) -> np.ndarray:
        """Whether each point lies inside a body (Open3D's ray-parity ``compute_occupancy``).

        Meant for closed (watertight) meshes. Each body is tested on its own, so bodies that overlap
        each other (a hand pressed into an object) are still answered correctly.

        Parameters
        ----------
        points : (..., 3) float32 or float64, metres, world frame
        geometry_id : int, optional
            Test this body only; default: inside any body.
        world_from_body : mapping {geometry_id: (R, t)}, optional
            As in :meth:`cast`.
        nsamples : int
            Odd number of parity votes (rays) per point; more is robust to rays that graze an edge.

        Returns
        -------
        inside : (...) bool
        """
        p = _as_ray_array("points", points)
        if nsamples < 1 or nsamples % 2 != 1:
            raise ValueError(f"nsamples: expected an odd integer >= 1, got {nsamples}")
        ids = self._check_ids(None if geometry_id is None else [geometry_id])
        poses = self._check_poses(world_from_body)
        lead = p.shape[:-1]
        n = math.prod(lead)
        inside = np.zeros(n, dtype=bool)
        q = np.empty(lead + (3,), dtype=np.float32)
        packed_identity = False
        for i in ids:
            pose = poses.get(i)
            if pose is None:
                if not packed_identity:
                    q[...] = p
                    packed_identity = True
            else:
                R, t = pose
                q[...] = (p - t) @ R  # rows: Rᵀ (p − t)
                packed_identity = False
            occ = self._scene([i]).compute_occupancy(
                o3d.core.Tensor.from_numpy(q.reshape(n, 3)), nthreads=self._nthreads, nsamples=nsamples
            )
            inside |= occ.numpy() > 0.5
        return inside.reshape(lead)


def _pack_rays(rays: np.ndarray, o: np.ndarray, d: np.ndarray, pose: Pose | None) -> None:
    """Write ``[o, d]`` (world) or ``[Rᵀ(o − t), Rᵀd]`` (body frame of ``pose``) into float32 ``rays``.

    The body-frame transform is one float32 (N, 6) @ (6, 6) product over the packed world rays
    (what Embree consumes anyway): on 2M rays ~12 ms on top of the ~30 ms packing, where separate
    float64 (N, 3) products into the strided halves took ~65 ms.
    """
    if pose is None:
        rays[..., :3] = o
        rays[..., 3:] = d
        return
    R, t = pose
    world = np.empty_like(rays)
    world[..., :3] = o
    world[..., 3:] = d
    M = np.zeros((6, 6), dtype=np.float32)
    M[:3, :3] = R  # row vectors: (Rᵀ x)ᵀ = xᵀ R
    M[3:, 3:] = R
    np.matmul(world, M, out=rays)
    rays[..., :3] -= (t @ R).astype(np.float32)


def _world_normals(n_body: np.ndarray, hit: np.ndarray, R: np.ndarray | None) -> np.ndarray:
    """(N, 3) float64 world normals ``R n`` of the hits (misses stay zero)."""
    normals = n_body.astype(np.float64)
    if R is not None:
        normals[hit] = normals[hit] @ R.T
    return normals


def cast_rays(mesh: TriMesh | Sequence[TriMesh], origins: np.ndarray, directions: np.ndarray) -> RayHits:
    """One-shot :meth:`RayCaster.cast` (builds and discards the BVH; keep a RayCaster to reuse it).

    Parameters
    ----------
    mesh : TriMesh or sequence of TriMesh, metres, world frame
    origins, directions : (..., 3), broadcastable, world frame

    Returns
    -------
    RayHits
    """
    return RayCaster(mesh).cast(origins, directions)
