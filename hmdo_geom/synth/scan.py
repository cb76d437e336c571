"""Synthetic hand-held RGB-D scans of a doll standing on a table (a named synthetic stand-in).

A pinhole depth camera (colour registered to depth, one intrinsic matrix) orbits the doll on a
wobbly helix, looking at its centre. Each frame is ray cast (:class:`hmdo_geom.mesh.rays.RayCaster`)
against the doll and a textured table slab, then degraded like a structured-light / active-stereo
sensor:

- axial noise ``sigma_z = a + b (z - z0)^2`` (Nguyen, Izadi and Lovell 2012 for the Kinect:
  a = 1.2 mm, b = 1.9 mm/m², z0 = 0.4 m), plus a small lateral jitter of the hit pixel;
- drop-outs at grazing incidence (probability rising from 0 at ``grazing_start_deg`` to 1 at 88°)
  and at the depth range limits, and random speckle drop-outs;
- the doll's underside is never seen (it stands on the table) and the table is in every frame.

Folder layout (what ``hmdo template fuse`` reads)::

    scan/color/000000.png      RGB uint8
    scan/depth/000000.png      uint16, depth z = value / depth_scale metres, 0 = no measurement
    scan/intrinsics.json       {"size_wh", "K", "depth_scale", "depth_min", "depth_max"}
    scan/poses.json            {"frames": [{"frame", "cam_from_world" (4x4)}]}: the true poses
    scan/truth/doll.ply        the true doll (world frame = doll frame, table top at z = 0)
    scan/provenance.json
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.transforms import look_at

log = logging.getLogger(__name__)


@dataclass(kw_only=True)
class ScanOptions:
    """Settings of :func:`render_scan`.

    Attributes
    ----------
    n_frames : int
    size_wh : (2,) int, pixels
    fov_deg : float, horizontal field of view
    radius : float, metres, orbit radius around the doll's centre
    height_range : (2,) float, metres, camera heights above the table over the orbit
    n_turns : float, turns of the orbit
    jitter : float, metres, hand-held position wobble
    depth_scale : float, depth PNG units per metre
    depth_min, depth_max : float, metres, measurable range
    noise_a, noise_b, noise_z0 : float, axial noise model (metres, 1/m, metres)
    grazing_start_deg : float
    speckle_dropout : float, probability of a random missing pixel
    table_half_size : float, metres
    """

    n_frames: int = 24
    size_wh: tuple[int, int] = (320, 240)
    fov_deg: float = 58.0
    radius: float = 0.5
    height_range: tuple[float, float] = (0.12, 0.45)
    n_turns: float = 1.0
    jitter: float = 0.01
    depth_scale: float = 5000.0
    depth_min: float = 0.2
    depth_max: float = 1.5
    noise_a: float = 0.0012
    noise_b: float = 0.0019
    noise_z0: float = 0.4
    grazing_start_deg: float = 70.0
    speckle_dropout: float = 0.01
    table_half_size: float = 0.4

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"ScanOptions.n_frames: got {self.n_frames}, expected >= 1")
        if min(self.size_wh) < 8:
            raise ValueError(f"ScanOptions.size_wh: got {self.size_wh}, expected both >= 8 pixels")


@dataclass(kw_only=True)
class ScanFrame:
    """One synthetic RGB-D frame.

    Attributes
    ----------
    color : (H, W, 3) uint8 RGB
    depth : (H, W) float64 z-depth, metres, 0 where missing
    cam_from_world : (4, 4) float64
    """

    color: np.ndarray
    depth: np.ndarray
    cam_from_world: np.ndarray


def make_table(half_size: float, *, thickness: float = 0.02) -> TriMesh:
    """A box table top whose upper face is z = 0, with a checker-ish vertex colouring (metres)."""
    n = 21
    g = np.linspace(-half_size, half_size, n)
    x, y = np.meshgrid(g, g, indexing="ij")
    top = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    bottom = top - [0, 0, thickness]
    v = np.concatenate([top, bottom])
    f = np.concatenate([faces, faces[:, ::-1] + n * n])
    checker = ((np.floor(x.ravel() / 0.05) + np.floor(y.ravel() / 0.05)) % 2).astype(bool)
    col = np.where(checker[:, None], [150, 120, 90], [200, 180, 150]).astype(np.uint8)
    return TriMesh(vertices=v, faces=f.astype(np.int64), vertex_colors=np.concatenate([col, col]))


def scan_cameras(doll: TriMesh, opts: ScanOptions, *, seed: int = 0) -> list[Camera]:
    """The orbit's cameras (cam_from_world), looking at the doll's bounding-box centre."""
    rng = np.random.default_rng(seed)
    lo, hi = doll.vertices.min(axis=0), doll.vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    w, h = opts.size_wh
    f = 0.5 * w / np.tan(np.radians(opts.fov_deg) / 2)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    cams = []
    for i in range(opts.n_frames):
        s = i / max(opts.n_frames, 1)
        ang = 2 * np.pi * opts.n_turns * s
        z = opts.height_range[0] + (opts.height_range[1] - opts.height_range[0]) * (0.5 - 0.5 * np.cos(2 * np.pi * s))
        eye = centre + [opts.radius * np.cos(ang), opts.radius * np.sin(ang), 0.0]
        eye[2] = z
        eye = eye + rng.normal(0, opts.jitter, 3)
        target = centre + rng.normal(0, opts.jitter * 0.5, 3)
        R, t = look_at(eye, target)
        cams.append(Camera(name=f"scan_{i:06d}", size_wh=(w, h), K=K, dist=np.zeros(5), R=R, t=t))
    return cams


def render_scan_frame(caster, meshes: list[TriMesh], cam: Camera, opts: ScanOptions,
                      rng: np.random.Generator) -> ScanFrame:
    """Ray cast one noisy RGB-D frame (see the module docstring)."""
    w, h = cam.size_wh
    o, d = cam.pixel_rays(normalize=False)
    hits = caster.cast(o, d)
    z = hits.t_hit.copy()
    hit = np.isfinite(z)
    color = np.zeros((len(z), 3), dtype=np.float64)
    dunit = d / np.linalg.norm(d, axis=1, keepdims=True)
    cos_inc = np.abs(np.einsum("ij,ij->i", hits.normals, dunit))
    for gid, m in enumerate(meshes):
        sel = hit & (hits.geometry_id == gid)
        if not sel.any():
            continue
        tri = m.faces[hits.triangle_id[sel]]
        uv = hits.barycentric_uv[sel]
        wts = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        col = np.einsum("nk,nkc->nc", wts, m.vertex_colors[tri].astype(np.float64))
        color[sel] = col * (0.35 + 0.65 * cos_inc[sel, None])
    color = np.clip(color + rng.normal(0, 2.0, color.shape), 0, 255).astype(np.uint8)
    # Depth degradation.
    sigma = opts.noise_a + opts.noise_b * (np.where(hit, z, 0) - opts.noise_z0) ** 2
    zn = np.where(hit, z + rng.normal(size=z.shape) * sigma, 0.0)
    inc_deg = np.degrees(np.arccos(np.clip(cos_inc, 0, 1)))
    p_drop = np.clip((inc_deg - opts.grazing_start_deg) / (88.0 - opts.grazing_start_deg), 0, 1)
    drop = (rng.random(z.shape) < p_drop) | (rng.random(z.shape) < opts.speckle_dropout)
    drop |= (zn < opts.depth_min) | (zn > opts.depth_max)
    zn[drop | ~hit] = 0.0
    return ScanFrame(color=color.reshape(h, w, 3), depth=zn.reshape(h, w),
                     cam_from_world=_mat(cam.R, cam.t))


def _mat(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, t
    return m


def render_scan(doll: TriMesh, opts: ScanOptions | None = None, *, seed: int = 0):
    """Yield (camera, :class:`ScanFrame`) for each frame of a synthetic scan of ``doll`` on a table."""
    from hmdo_geom.mesh.rays import RayCaster

    opts = opts or ScanOptions()
    table = make_table(opts.table_half_size)
    meshes = [doll, table]
    caster = RayCaster(meshes)
    rng = np.random.default_rng(seed + 1)
    for cam in scan_cameras(doll, opts, seed=seed):
        yield cam, render_scan_frame(caster, meshes, cam, opts, rng)


def write_scan(out: str | Path, doll: TriMesh, opts: ScanOptions | None = None, *, seed: int = 0,
               config: dict | None = None, progress=None) -> Path:
    """Render and write a scan folder (layout in the module docstring); returns the folder.

    Complete frames already on disk are kept (a rerun resumes); ``progress(i, n)`` is called per frame.
    """
    from hmdo_geom.dataset import provenance
    from hmdo_geom.fileio import write_json, write_png
    from hmdo_geom.mesh.io import save_mesh

    opts = opts or ScanOptions()
    out = Path(out)
    (out / "color").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(parents=True, exist_ok=True)
    save_mesh(out / "truth" / "doll.ply", doll)
    frames = []
    cams = scan_cameras(doll, opts, seed=seed)
    gen = None
    for i, cam in enumerate(cams):
        frames.append({"frame": i, "cam_from_world": _mat(cam.R, cam.t).tolist()})
        cp, dp = out / "color" / f"{i:06d}.png", out / "depth" / f"{i:06d}.png"
        if cp.is_file() and dp.is_file():
            continue
        if gen is None:
            gen = render_scan(doll, opts, seed=seed)
            for _ in range(i):
                next(gen)
        _, fr = next(gen)
        write_png(cp, fr.color)
        write_png(dp, np.clip(np.round(fr.depth * opts.depth_scale), 0, 65535).astype(np.uint16))
        if progress:
            progress(i + 1, len(cams))
    cam = cams[0]
    write_json(out / "intrinsics.json", {"size_wh": list(cam.size_wh), "K": cam.K.tolist(),
                                         "depth_scale": opts.depth_scale, "depth_min": opts.depth_min,
                                         "depth_max": opts.depth_max})
    write_json(out / "poses.json", {"convention": "cam_from_world, x_cam = T @ x_world (homogeneous)",
                                    "frames": frames})
    write_json(out / "provenance.json", provenance("hmdo synth scan", config={**(config or {}), **asdict(opts)},
                                                   seed=seed))
    log.info("wrote scan %s: %d frames %dx%d", out, len(cams), *opts.size_wh)
    return out
