"""Ray-cast rendering of the synthetic world: colour, object and hand masks, depth, instance ids.

The scene is a table (the plane z = 0, a disk of ``table_radius``) in a studio whose backdrop is an
environment function of the ray direction, lit by one key light with cast shadows plus ambient and
a weak headlight, seen through each camera of a rig with its lens distortion (rays through every
pixel centre are undistorted once per camera and cached). Bodies (the doll, hands) are meshes in
their own frames placed by ``world_from_body``; one BVH per body serves every pose.

This is the synthetic stand-in for the paper's camera images (§3.1); every value it writes is
ground truth for tests and benchmarks.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.conventions import INSTANCE_HAND, INSTANCE_OBJECT
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.rig import Rig

log = logging.getLogger(__name__)

_SKIN = np.array([224, 172, 150], dtype=np.uint8)


@dataclass(frozen=True, kw_only=True, eq=False)
class SceneBody:
    """A rigid body of the scene.

    Attributes
    ----------
    mesh : TriMesh in the body frame (vertex colours used as albedo when present)
    instance_id : int, 1 for the object, 2, 3, ... for hands (see :mod:`hmdo_geom.conventions`)
    world_from_body : (R (3, 3), t (3,)) pose, metres
    color : (3,) uint8 albedo used when the mesh has no vertex colours
    wrap : float >= 0, wrap lighting (a cheap sub-surface look for skin): the key light reaches ``wrap`` past the
        terminator, ``max(n·l + wrap, 0) / (1 + wrap)``, and a cast shadow keeps ``wrap / (1 + wrap)`` of it;
        0 is plain Lambert (see :data:`SKIN_WRAP`)
    """

    mesh: TriMesh
    instance_id: int = INSTANCE_OBJECT
    world_from_body: tuple[np.ndarray, np.ndarray] = field(
        default_factory=lambda: (np.eye(3), np.zeros(3)))
    color: tuple[int, int, int] = tuple(int(c) for c in _SKIN)
    wrap: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.instance_id <= 255:
            raise ValueError(f"SceneBody.instance_id: expected 1..255, got {self.instance_id}")
        if not 0.0 <= self.wrap <= 1.0:
            raise ValueError(f"SceneBody.wrap: expected 0..1, got {self.wrap}")


@dataclass(frozen=True, kw_only=True)
class RenderOptions:
    """Rendering parameters.

    Attributes
    ----------
    scale : float, image size relative to the rig's (0.25: 2048×1536 → 512×384)
    noise_sigma : float, Gaussian read noise, 8-bit digital numbers
    light_dir : (3,) world direction towards the key light (normalised internally)
    ambient, key, headlight : float, light weights
    shadows : bool, cast shadows of the bodies (on themselves and the table)
    table_radius : float, metres; 0 disables the table
    seed : int, noise seed (combined with the frame and camera index)
    """

    scale: float = 0.25
    noise_sigma: float = 2.0
    light_dir: tuple[float, float, float] = (0.35, -0.45, 1.0)
    ambient: float = 0.32
    key: float = 0.62
    headlight: float = 0.18
    shadows: bool = True
    table_radius: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.scale <= 4:
            raise ValueError(f"scale: expected 0 < scale <= 4, got {self.scale}")
        if self.noise_sigma < 0:
            raise ValueError(f"noise_sigma: expected >= 0, got {self.noise_sigma}")


@dataclass(frozen=True, kw_only=True, eq=False)
class RenderedView:
    """One camera's render.

    Attributes
    ----------
    camera : str
    color : (H, W, 3) uint8 RGB
    depth : (H, W) float32, z-depth of the bodies in metres, 0 where no body is seen
    instance : (H, W) uint8, 0 background/table, 1 object, 2+ hands
    """

    camera: str
    color: np.ndarray
    depth: np.ndarray
    instance: np.ndarray

    @property
    def object_mask(self) -> np.ndarray:
        """(H, W) bool: visible (not hand-occluded) object pixels."""
        return self.instance == INSTANCE_OBJECT

    @property
    def hand_mask(self) -> np.ndarray:
        """(H, W) bool: visible hand pixels."""
        return self.instance >= INSTANCE_HAND


def _fbm(x: np.ndarray, y: np.ndarray, seed: int = 0) -> np.ndarray:
    """Smooth deterministic pseudo-noise in [-1, 1] from sums of rotated sines (no state, no tables)."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(x)
    amp, freq = 0.5, 1.0
    for _ in range(5):
        a = rng.uniform(0, np.pi)
        ph = rng.uniform(0, 2 * np.pi, 2)
        u = np.cos(a) * x + np.sin(a) * y
        v = -np.sin(a) * x + np.cos(a) * y
        out += amp * np.sin(freq * u + ph[0]) * np.cos(0.7 * freq * v + ph[1])
        amp *= 0.55
        freq *= 2.1
    return out


def table_albedo(points: np.ndarray) -> np.ndarray:
    """(N, 3) float albedo in [0, 1] of the table top at world points (N, 3): a light wood grain."""
    x, y = points[:, 0], points[:, 1]
    grain = 0.5 + 0.5 * np.sin(140.0 * (x + 0.03 * _fbm(9 * x, 9 * y, 1)))
    n = _fbm(25 * x, 25 * y, 2)
    base = np.array([0.74, 0.62, 0.47])
    shade = 0.88 + 0.07 * grain + 0.05 * n
    return base[None] * shade[:, None]


#: wrap lighting of skin bodies (:attr:`SceneBody.wrap`)
SKIN_WRAP = 0.3
#: albedo factor of the back of the hand and forearm against the palm side: a little darker, hardly another hue
#: (the classical segmenter tells skin from the doll by rg chromaticity near :data:`_SKIN`'s; a tanned, redder
#: back took the tiger's orange side there and cost the pipeline test its object poses)
DORSAL_TINT = (0.88, 0.875, 0.875)
#: albedo factor of the palm side (lighter, a touch pinker)
PALMAR_TINT = (1.04, 1.03, 1.03)
#: nail albedo (lighter and pinker than the skin) and that of the nail's free edge
NAIL_RGB = (238, 196, 192)
NAIL_EDGE_RGB = (246, 226, 216)


def skin_albedo(points: np.ndarray, seed: int = 4) -> np.ndarray:
    """(N, 3) float albedo in [0, 1] of skin at points (N, 3) of a body's own frame (metres): the renderer's skin
    colour with a low-frequency variation (±6 % brightness over ~5 cm, ±1 % redness over ~2 cm)."""
    p = np.asarray(points, dtype=np.float64)

    def fbm3(scale: float, s: int) -> np.ndarray:
        q = p * scale
        return (_fbm(q[:, 0], q[:, 1], s) + _fbm(q[:, 1], q[:, 2], s + 1) + _fbm(q[:, 2], q[:, 0], s + 2)) / 3

    bright = 1.0 + 0.06 * fbm3(60.0, seed)
    red = 0.01 * fbm3(150.0, seed + 10)
    base = _SKIN.astype(np.float64) / 255.0
    return np.clip(base[None] * bright[:, None] * np.column_stack([1 + red, 1 - 0.5 * red, 1 - 0.5 * red]), 0, 1)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _dorsal_directions(model) -> np.ndarray:
    """(16, 3) unit directions out of the back of each joint's segment of the rest hand: the bone direction crossed
    with the flexion axis, signed against the middle finger's rest curl (its tip bends towards the palm); the
    wrist's is the mean of the four finger knuckles'."""
    from hmdo_geom.hand.skeleton import JOINT_KEYPOINT

    kp = np.asarray(model.rest_keypoints, dtype=np.float64)
    out = np.empty((len(JOINT_KEYPOINT), 3))
    for j in range(1, len(JOINT_KEYPOINT)):
        k = int(JOINT_KEYPOINT[j])
        e = np.cross(kp[k + 1] - kp[k], np.asarray(model.axes[j])[:, 0])
        out[j] = e / np.linalg.norm(e)
    bone = (kp[10] - kp[9]) / np.linalg.norm(kp[10] - kp[9])
    curl = kp[12] - kp[9]
    palmar = curl - (curl @ bone) * bone
    mcp = [list(JOINT_KEYPOINT).index(k) for k in (5, 9, 13, 17)]
    if out[mcp[1]] @ palmar > 0:  # the flexion axes' sign convention: one flip for the whole hand
        out[1:] *= -1
    back = out[mcp].mean(axis=0)
    out[0] = back / np.linalg.norm(back)
    return out


def hand_skin_colors(model) -> np.ndarray:
    """(N, 3) uint8 albedo of the hand model's vertices (rest topology): skin with a low-frequency variation
    (:func:`skin_albedo`), a darker back (:data:`DORSAL_TINT`) against a lighter palm (:data:`PALMAR_TINT`), faint
    flexion creases on the palm side of the finger joints, and nails (:data:`NAIL_RGB`, a paler free edge) on
    the back of each distal segment from 35 % of its length to the tip.

    Parameters
    ----------
    model : hmdo_geom.hand.model.HandModel

    Returns
    -------
    (N, 3) uint8, to set as the posed mesh's ``vertex_colors`` (they ride with the skinning)
    """
    from hmdo_geom.hand.skeleton import JOINT_KEYPOINT, KEYPOINT_JOINT, TIP_KEYPOINTS

    V = np.asarray(model.vertices, dtype=np.float64)
    normals = model.rest_mesh.compute_vertex_normals()
    kp = np.asarray(model.rest_keypoints, dtype=np.float64)
    owner = np.asarray(model.weights).argmax(axis=1)
    dorsal = _dorsal_directions(model)
    back = _smoothstep((np.einsum("ij,ij->i", normals, dorsal[owner]) + 0.25) / 0.6)[:, None]
    tint = np.asarray(PALMAR_TINT) + back * (np.asarray(DORSAL_TINT) - np.asarray(PALMAR_TINT))
    alb = skin_albedo(V) * tint
    crease = np.zeros(len(V))
    for j in range(2, len(JOINT_KEYPOINT)):  # the finger joints' planes (not the thumb's CMC, joint 1)
        k = int(JOINT_KEYPOINT[j])
        d = kp[k + 1] - kp[k]
        d /= np.linalg.norm(d)
        rel = V - kp[k]
        near = np.linalg.norm(rel, axis=1) < 0.02
        crease = np.maximum(crease, near * np.exp(-(rel @ d / 0.0009) ** 2))
    alb *= (1.0 - 0.12 * crease * (1.0 - back[:, 0]))[:, None]
    for t in TIP_KEYPOINTS:
        j = int(KEYPOINT_JOINT[t])
        base = kp[t - 1]
        d = kp[t] - base
        length = np.linalg.norm(d)
        d /= length
        rel = V - base
        along = rel @ d / length
        facing = normals @ dorsal[j]
        w = (_smoothstep((along - 0.35) / 0.12) * _smoothstep((facing - 0.35) / 0.2)
             * (owner == j) * (rel @ dorsal[j] > 0))[:, None]
        edge = _smoothstep((along - 0.84) / 0.1)[:, None]
        nail = (np.asarray(NAIL_RGB) + edge * (np.asarray(NAIL_EDGE_RGB) - np.asarray(NAIL_RGB))) / 255.0
        alb = alb + w * (nail - alb)
    return np.clip(np.round(alb * 255.0), 0, 255).astype(np.uint8)


def backdrop_radiance(directions: np.ndarray) -> np.ndarray:
    """(N, 3) float radiance in [0, 1] of the studio backdrop seen along unit world directions (N, 3)."""
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    az = np.arctan2(d[:, 1], d[:, 0])
    el = d[:, 2]
    base = 0.50 + 0.22 * np.clip(el + 0.3, 0, 1)
    panel = 0.06 * np.sign(np.sin(6 * az)) * (np.abs(el) < 0.6)
    tex = 0.04 * _fbm(8 * az, 8 * el, 3)
    lum = np.clip(base + panel + tex, 0, 1)
    tint = np.array([0.93, 0.96, 1.0])
    return lum[:, None] * tint[None]


class RigRenderer:
    """Renders bodies through every camera of a rig; caches each camera's rays and background.

    Parameters
    ----------
    rig : Rig at full resolution (the renderer scales it by ``options.scale``)
    options : RenderOptions

    Notes
    -----
    Cameras are cast in batches of at most ``max_rays`` rays (all 10 views at 512×384 in one
    Embree call; one view at a time at 2048×1536, which bounds memory).
    """

    max_rays = 4_000_000

    def __init__(self, rig: Rig, options: RenderOptions | None = None) -> None:
        self.options = options or RenderOptions()
        self.rig = rig.scaled(self.options.scale) if self.options.scale != 1 else rig
        light = np.asarray(self.options.light_dir, dtype=np.float64)
        self._light = light / np.linalg.norm(light)
        self._views = [self._prepare(cam) for cam in self.rig]
        self._batches: list[dict] = []
        group: list[int] = []
        for i, v in enumerate(self._views):
            if group and sum(self._views[j]["n"] for j in group) + v["n"] > self.max_rays:
                self._batches.append(self._batch(group))
                group = []
            group.append(i)
        self._batches.append(self._batch(group))

    @property
    def cameras(self) -> tuple[Camera, ...]:
        return self.rig.cameras

    def _batch(self, views: list[int]) -> dict:
        def cat(key):
            parts = [self._views[i][key] for i in views]
            return parts[0] if len(parts) == 1 else np.concatenate(parts)
        table_t = cat("table_t")
        on_table = np.flatnonzero(np.isfinite(table_t))
        origins, dirs = cat("origins"), cat("dirs")
        table_points = origins[on_table] + dirs[on_table] * table_t[on_table, None]
        return {"views": views, "origins": origins, "dirs": dirs, "background": cat("background"),
                "table_t": table_t, "table_index": on_table, "table_points": table_points.astype(np.float32)}

    def _prepare(self, cam: Camera) -> dict:
        origins, dirs = cam.pixel_rays(normalize=False)  # z_cam = 1: hit distance is z-depth
        n = len(dirs)
        unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        background = backdrop_radiance(unit)
        table_t = np.full(n, np.inf, np.float32)
        if self.options.table_radius > 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                s = -origins[:, 2] / dirs[:, 2]
            p = origins + dirs * s[:, None]
            on = (s > 0) & (np.hypot(p[:, 0], p[:, 1]) <= self.options.table_radius)
            table_t[on] = s[on]
            background[on] = table_albedo(p[on]) * self._table_light()
        return {"origins": origins.astype(np.float32), "dirs": dirs.astype(np.float32), "n": n,
                "background": background.astype(np.float32), "table_t": table_t}

    def primary_rays(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The cached primary rays per batch: origins (N, 3) and z-unit directions (N, 3), float32, world."""
        return [(b["origins"], b["dirs"]) for b in self._batches]

    def _table_light(self) -> float:
        return self.options.ambient + self.options.key * max(self._light[2], 0.0)

    def background_plates(self, *, frame: int = 0) -> list[np.ndarray]:
        """(H, W, 3) uint8 RGB plate per camera: the empty scene with sensor noise (as a real plate)."""
        return [v.color for v in self._render([], (1, frame))]

    def render(self, bodies: Sequence[SceneBody], *, frame: int = 0) -> list[RenderedView]:
        """Render every camera.

        Parameters
        ----------
        bodies : SceneBody sequence (may be empty)
        frame : int >= 0, mixed into the noise seed so frames get independent noise

        Returns
        -------
        list of RenderedView, in rig order.
        """
        if frame < 0:
            raise ValueError(f"frame: expected a non-negative index, got {frame}")
        return self._render(bodies, (0, frame))

    def _render(self, bodies: Sequence[SceneBody], noise_key: tuple[int, int]) -> list[RenderedView]:
        from hmdo_geom.mesh.rays import RayCaster

        caster = RayCaster([b.mesh for b in bodies]) if bodies else None
        poses = {i: b.world_from_body for i, b in enumerate(bodies)}
        out: list[RenderedView] = []
        for batch in self._batches:
            radiance, instance, depth = self._shade_batch(batch, bodies, caster, poses)
            start = 0
            for ci in batch["views"]:
                n = self._views[ci]["n"]
                sl = slice(start, start + n)
                start += n
                out.append(self._finish(ci, radiance[sl], instance[sl], depth[sl], noise_key))
        return out

    def _shade_batch(self, batch, bodies, caster, poses) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = self.options
        origins, dirs, table_t = batch["origins"], batch["dirs"], batch["table_t"]
        radiance = batch["background"].copy()
        instance = np.zeros(len(dirs), np.uint8)
        depth = np.zeros(len(dirs), np.float32)
        if caster is None:
            return radiance, instance, depth
        hits = caster.cast(origins, dirs, world_from_body=poses)
        seen = hits.hit & (hits.t_hit < table_t)
        idx = np.flatnonzero(seen)
        gid = hits.geometry_id[idx]
        t_hit = hits.t_hit[idx]
        instance[idx] = np.array([b.instance_id for b in bodies], np.uint8)[gid]
        depth[idx] = t_hit
        albedo, normal = self._surface(bodies, gid, hits.triangle_id[idx], hits.barycentric_uv[idx])
        del hits
        view = dirs[idx].astype(np.float64)
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        normal[np.einsum("ij,ij->i", normal, view) > 0] *= -1  # seen from inside through a gap
        n_dot_l = normal @ self._light
        head = np.clip(-np.einsum("ij,ij->i", normal, view), 0, None)
        if o.shadows:  # a shadowed point keeps only its wrapped, unlit part: continuous across the terminator
            points = origins[idx] + dirs[idx] * t_hit[:, None]
            shadowed = self._occluded(caster, poses, points + normal * 1e-4)
            n_dot_l = np.where(shadowed, np.minimum(n_dot_l, 0.0), n_dot_l)
        wrap = np.array([b.wrap for b in bodies], np.float64)[gid]
        lit_key = np.clip((n_dot_l + wrap) / (1.0 + wrap), 0, None)
        radiance[idx] = albedo * (o.ambient + o.key * lit_key + o.headlight * head)[:, None]
        if o.shadows:
            self._table_shadows(caster, poses, bodies, batch, radiance, seen)
        return radiance, instance, depth

    def _surface(self, bodies, gid, tri, uv) -> tuple[np.ndarray, np.ndarray]:
        """Albedo (M, 3) float and world unit normals (M, 3) at hits, interpolated per body."""
        albedo = np.empty((len(gid), 3), np.float32)
        normal = np.empty((len(gid), 3), np.float64)
        w = np.concatenate([1 - uv.sum(axis=1, keepdims=True), uv], axis=1)  # weights of v0, v1, v2
        for g, body in enumerate(bodies):
            sel = np.flatnonzero(gid == g)
            if not len(sel):
                continue
            mesh = body.mesh
            f = mesh.faces[tri[sel]]  # (m, 3)
            vn = mesh.vertex_normals if mesh.vertex_normals is not None else mesh.compute_vertex_normals()
            n = np.einsum("mk,mkj->mj", w[sel], vn[f]) @ np.asarray(body.world_from_body[0]).T
            normal[sel] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            if mesh.vertex_colors is not None:
                albedo[sel] = np.einsum("mk,mkj->mj", w[sel], mesh.vertex_colors[f].astype(np.float32)) / 255
            else:
                albedo[sel] = np.asarray(body.color, np.float32) / 255
        return albedo, normal

    def _occluded(self, caster, poses, points: np.ndarray) -> np.ndarray:
        dirs = np.broadcast_to(self._light, points.shape)
        return caster.cast(points, dirs, world_from_body=poses).hit

    def _table_shadows(self, caster, poses, bodies, batch, radiance, seen) -> None:
        """Darken table pixels whose light ray is blocked; rays that clearly miss every body are skipped."""
        index, p = batch["table_index"], batch["table_points"]
        if not len(index):
            return
        light = self._light.astype(np.float32)
        keep = np.zeros(len(index), bool)
        for body in bodies:
            R, t = (np.asarray(a, np.float64) for a in body.world_from_body)
            lo, hi = body.mesh.bounds()
            c = (R @ ((lo + hi) / 2) + t).astype(np.float32)
            r = np.float32(np.linalg.norm(hi - lo) / 2)
            rel = c - p
            along = rel @ light
            keep |= (along > -r) & (np.einsum("ij,ij->i", rel, rel) - along * along < r * r)
        keep &= ~seen[index]
        if keep.any():
            blocked = self._occluded(caster, poses, p[keep].astype(np.float64) + [0, 0, 1e-4])
            radiance[index[keep][blocked]] *= self.options.ambient / self._table_light()

    def _finish(self, ci: int, radiance, instance, depth, noise_key) -> RenderedView:
        o = self.options
        cam = self.rig[ci]
        w, h = cam.size_wh
        img = radiance.reshape(h, w, 3) * np.float32(255.0)
        if o.noise_sigma > 0:
            rng = np.random.default_rng([o.seed, *noise_key, ci])
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(o.noise_sigma)
        color = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        return RenderedView(camera=cam.name, color=color, depth=depth.reshape(h, w),
                            instance=instance.reshape(h, w))


def render_views(rig: Rig, bodies: Sequence[SceneBody], options: RenderOptions | None = None,
                 *, frame: int = 0) -> list[RenderedView]:
    """One-shot :class:`RigRenderer` render (rays are rebuilt; keep a renderer for many frames)."""
    return RigRenderer(rig, options).render(bodies, frame=frame)

