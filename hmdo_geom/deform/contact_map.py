"""The contact-deformation map: per-vertex displacement of the deformed object from its rigid pose.

For frame ``k`` of a sequence folder ``SEQ`` (CONVENTIONS.md, :class:`~hmdo_geom.dataset.SequenceLayout`)
:func:`write_contact_map` writes, each atomically:

- ``SEQ/contact/<k:06d>.npz``: ``displacement_mm`` (N, 3) float64, ``deformed − posed_rigid`` in the
  world frame, millimetres, template vertex order; ``magnitude_mm`` (N,) its norm; ``range_mm`` (2,)
  the colour-bar range and ``colormap`` (its name) used by the two pictures below.
- ``SEQ/contact/<k:06d>.ply``: the deformed mesh (world frame, metres) with vertex colours mapping
  ``magnitude_mm`` over ``range_mm`` through the colormap (MeshLab and Blender show PLY vertex colours).
- ``SEQ/contact/<k:06d>.png``: ray-cast rendering(s) of the deformed mesh coloured the same way, with
  Lambert shading and a colour bar labelled in mm. Views: the given cameras that face the contact
  region best (at most ``n_views``), or virtual cameras looking at the contact region along its mean
  normal and from the side.

No matplotlib: the colormap is OpenCV's (``cv2.applyColorMap``), the text ``cv2.putText``.
"""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.fileio import atomic_write_bytes, write_png
from hmdo_geom.mesh.io import save_mesh
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.transforms import look_at

logger = logging.getLogger(__name__)

__all__ = ["COLORMAPS", "colorize", "colorbar", "render_magnitude", "contact_views", "write_contact_map",
           "read_contact_map"]

#: Names accepted as ``colormap`` (OpenCV colormaps).
COLORMAPS = ("turbo", "viridis", "inferno", "magma", "plasma", "jet", "hot")


def _cv_colormap(name: str) -> int:
    import cv2

    if name not in COLORMAPS:
        raise ValueError(f"colormap: expected one of {COLORMAPS}, got {name!r}")
    return getattr(cv2, f"COLORMAP_{name.upper()}")


def colorize(values: np.ndarray, vrange: tuple[float, float], colormap: str = "turbo") -> np.ndarray:
    """Map values to RGB colours.

    Parameters
    ----------
    values : (...) float
    vrange : (lo, hi), the values mapped to the two ends of the colormap (clipped outside)
    colormap : str, one of :data:`COLORMAPS`

    Returns
    -------
    rgb : (..., 3) uint8
    """
    import cv2

    lo, hi = float(vrange[0]), float(vrange[1])
    v = np.asarray(values, dtype=np.float64)
    x = np.clip((np.nan_to_num(v, nan=lo) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    idx = np.round(x * 255).astype(np.uint8).reshape(-1, 1)
    bgr = cv2.applyColorMap(idx, _cv_colormap(colormap)).reshape(-1, 3)
    return bgr[:, ::-1].reshape(v.shape + (3,)).copy()


def _nice_max(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 × 10^k at or above ``x`` (> 0)."""
    if not np.isfinite(x) or x <= 0:
        return 1.0
    e = 10.0 ** np.floor(np.log10(x))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * e >= x * (1 - 1e-9):
            return float(m * e)
    return float(10 * e)


def colorbar(height: int, vrange: tuple[float, float], colormap: str = "turbo", *, width: int = 90,
             label: str = "mm") -> np.ndarray:
    """A vertical colour bar with ticks: (height, width, 3) uint8 RGB on white, top = ``vrange[1]``."""
    import cv2

    bar = np.full((height, width, 3), 255, np.uint8)
    top, bottom = 24, height - 12
    x0, x1 = 8, 30
    vals = np.linspace(vrange[1], vrange[0], max(bottom - top, 2))
    bar[top:bottom, x0:x1] = colorize(vals, vrange, colormap)[:, None, :]
    cv2.rectangle(bar, (x0, top), (x1 - 1, bottom - 1), (0, 0, 0), 1)
    for k in range(5):
        v = vrange[0] + (vrange[1] - vrange[0]) * k / 4
        y = int(round(bottom - 1 - (bottom - 1 - top) * k / 4))
        cv2.line(bar, (x1, y), (x1 + 4, y), (0, 0, 0), 1)
        cv2.putText(bar, f"{v:.3g}", (x1 + 7, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(bar, label, (x0, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


def render_magnitude(mesh: TriMesh, values: np.ndarray, camera: Camera, vrange: tuple[float, float],
                     colormap: str = "turbo", *, caster=None) -> np.ndarray:
    """Ray-cast ``mesh`` in ``camera``, coloured by per-vertex ``values`` (interpolated), Lambert-shaded.

    A picture, not a measurement: the mesh is seen through the camera's **pinhole** (``K``, ``R``, ``t``,
    lens distortion left out), so the rays come straight from ``K⁻¹`` (no per-pixel undistortion, no
    cache to fill for each new camera), and only the pixels around the mesh's projected vertices are
    cast (the rest stays white).

    Parameters
    ----------
    mesh : TriMesh, metres, world frame
    values : (N,) float per vertex
    camera : Camera
    vrange : (lo, hi) colour range
    caster : hmdo_geom.mesh.rays.RayCaster of ``mesh``, optional (reuse one BVH for several views)

    Returns
    -------
    image : (H, W, 3) uint8 RGB, white background
    """
    from hmdo_geom.mesh.rays import RayCaster
    from hmdo_geom.metrics import projection_roi

    w, h = camera.size_wh
    img = np.full((h, w, 3), 255, np.uint8)
    pinhole = Camera(name=camera.name, size_wh=camera.size_wh, K=camera.K, dist=np.zeros(5), R=camera.R,
                     t=camera.t)
    roi = projection_roi([mesh], pinhole)
    rows, cols = roi if roi is not None else (slice(0, h), slice(0, w))
    if rows.stop <= rows.start or cols.stop <= cols.start:
        return img
    vv, uu = np.mgrid[rows, cols]
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1).astype(np.float64)
    d = (pix @ np.linalg.inv(camera.K).T).astype(np.float32)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    Rc = camera.R.astype(np.float32)
    dirs = d[:, :1] * Rc[0] + d[:, 1:2] * Rc[1] + d[:, 2:] * Rc[2]  # rows of (Rᵀ d)ᵀ
    hits = (caster or RayCaster(mesh)).cast(camera.center[None], dirs)
    ok = hits.hit
    sub = np.full((len(dirs), 3), 255, np.uint8)
    if ok.any():
        wts = hits.barycentric_weights()[ok]
        tri = mesh.faces[hits.triangle_id[ok]]
        val = (np.asarray(values, dtype=np.float64)[tri] * wts).sum(axis=1)
        rgb = colorize(val, vrange, colormap).astype(np.float32)
        shade = 0.35 + 0.65 * np.abs((hits.normals[ok] * dirs[ok]).sum(axis=1))
        sub[ok] = np.clip(rgb * shade[:, None], 0, 255).astype(np.uint8)
    img[rows, cols] = sub.reshape(rows.stop - rows.start, cols.stop - cols.start, 3)
    return img


def _vertex_normals(mesh: TriMesh) -> np.ndarray:
    """(N, 3) area-weighted unit vertex normals (bincount: a few times faster than ``np.add.at``)."""
    tri = mesh.vertices[mesh.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    f = mesh.faces.ravel()
    n = mesh.n_vertices
    vn = np.stack([np.bincount(f, weights=np.repeat(fn[:, c], 3), minlength=n) for c in range(3)], axis=1)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(norm > 0, norm, 1.0)


def contact_views(mesh: TriMesh, magnitude_mm: np.ndarray, *, n_views: int = 2, size_wh: tuple[int, int] = (480, 400),
                  cameras: Sequence[Camera] | None = None) -> list[Camera]:
    """Cameras looking at the contact region (the most displaced vertices) of ``mesh``.

    With ``cameras``: those whose viewing direction is most opposite to the region's mean normal and
    which see the region in their image, best first (at most ``n_views``). Without: a virtual pinhole
    (50° horizontal field of view) on the region's mean normal framing the whole mesh, then a
    three-quarter view (~30° about the vertical, from a little above). Without displacement the mesh
    is seen from +x.
    """
    mag = np.asarray(magnitude_mm, dtype=np.float64)
    normals = _vertex_normals(mesh)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    if mag.size and mag.max() > 0:
        wgt = np.where(mag >= 0.5 * mag.max(), mag, 0.0)
        focus = (mesh.vertices * wgt[:, None]).sum(axis=0) / wgt.sum()
        axis = (normals * wgt[:, None]).sum(axis=0)
    else:
        focus = 0.5 * (lo + hi)
        axis = np.array([1.0, 0.0, 0.0])
    if np.linalg.norm(axis) < 1e-9:
        axis = np.array([1.0, 0.0, 0.0])
    axis = axis / np.linalg.norm(axis)
    if cameras:
        scored = []
        for cam in cameras:
            uv, z = cam.project(focus[None])
            if z[0] <= 0 or not cam.in_image(uv)[0]:
                continue
            view = focus - cam.center
            scored.append((float(-(view / np.linalg.norm(view)) @ axis), cam))
        scored.sort(key=lambda s: -s[0])
        chosen = [c for _, c in scored[:n_views]]
        if chosen:
            return chosen
        logger.debug("contact_views: no given camera sees the contact region; using virtual views")
    w, h = size_wh
    f = 0.5 * w / np.tan(np.radians(25.0))
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    centre = 0.5 * (lo + hi)
    target = centre + 0.3 * (focus - centre)
    radius = float(np.linalg.norm(mesh.vertices - target, axis=1).max()) or 0.1
    half_fov = np.arctan(0.5 * min(w, h) / f)
    dist = 1.1 * radius / np.sin(half_fov)  # the bounding sphere fits the shorter side
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(up, axis)
    if np.linalg.norm(side) < 1e-6:  # contact seen from straight above or below
        up = np.array([1.0, 0.0, 0.0])
        side = np.cross(up, axis)
    side /= np.linalg.norm(side)
    three_quarter = 1.7 * axis + side + 0.5 * up  # ~30° about the vertical, a little from above
    out = []
    for k, direction in enumerate([axis, three_quarter / np.linalg.norm(three_quarter)][:n_views]):
        R, t = look_at(target + direction * dist, target, up)
        out.append(Camera(name=f"contact_view_{k}", size_wh=(w, h), K=K, R=R, t=t))
    return out


def _title(image: np.ndarray, text: str) -> None:
    import cv2

    cv2.putText(image, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)


def _save_npz_atomic(path: Path, **arrays) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def write_contact_map(out_seq_layout_or_dir: SequenceLayout | str | os.PathLike, frame: int, template: TriMesh,
                      posed_rigid: np.ndarray, deformed: np.ndarray, *, cameras: Sequence[Camera] | None = None,
                      vmax_mm: float | None = None, colormap: str = "turbo", n_views: int = 2,
                      view_size_wh: tuple[int, int] = (480, 400), max_view_width: int = 640) -> dict:
    """Write the contact-deformation map of one frame (npz, coloured PLY, PNG), each atomically.

    Parameters
    ----------
    out_seq_layout_or_dir : SequenceLayout or path
        The sequence folder ``SEQ``; files go to ``SEQ/contact/<frame:06d>.{npz,ply,png}``.
    frame : int >= 0
    template : TriMesh
        Gives the faces (template topology); its vertices are not used.
    posed_rigid : (N, 3) float64, metres, world frame
        The rigidly posed template (§4.2) of this frame.
    deformed : (N, 3) float64, metres, world frame
        The deformed object (§4.3), same vertex order.
    cameras : sequence of Camera, optional
        Render from the (at most ``n_views``) cameras facing the contact region best, rescaled to at
        most ``max_view_width`` pixels wide; default virtual views (:func:`contact_views`).
    vmax_mm : float, optional
        Top of the colour range (default: the largest displacement rounded up to 1, 2, 2.5 or 5 × 10^k,
        and at least 1 mm). The range starts at 0.
    colormap : str, one of :data:`COLORMAPS`

    Returns
    -------
    dict
        ``npz``, ``ply``, ``png`` (paths as str), ``range_mm``, ``colormap``, ``max_mm``, ``mean_mm``,
        ``n_displaced`` (vertices moved by more than 0.1 mm), ``views`` (camera names).
    """
    layout = out_seq_layout_or_dir if isinstance(out_seq_layout_or_dir, SequenceLayout) \
        else SequenceLayout(Path(out_seq_layout_or_dir))
    if int(frame) < 0:
        raise ValueError(f"frame: expected a non-negative frame index, got {frame}")
    if not isinstance(template, TriMesh):
        raise ValueError(f"template: expected a TriMesh, got {type(template).__name__}")
    n = template.n_vertices
    rigid = np.asarray(posed_rigid, dtype=np.float64)
    deform = np.asarray(deformed, dtype=np.float64)
    for name, a in (("posed_rigid", rigid), ("deformed", deform)):
        if a.shape != (n, 3):
            raise ValueError(f"{name}: expected shape ({n}, 3) (the template's vertex count), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains NaN or inf")
    _cv_colormap(colormap)
    disp_mm = (deform - rigid) * 1000.0
    mag = np.linalg.norm(disp_mm, axis=1)
    top = float(vmax_mm) if vmax_mm is not None else max(_nice_max(float(mag.max())), 1.0)
    if not (np.isfinite(top) and top > 0):
        raise ValueError(f"vmax_mm: expected a positive number, got {vmax_mm}")
    vrange = (0.0, top)
    frame = int(frame)

    npz_path = layout.contact(frame, ".npz")
    _save_npz_atomic(npz_path, displacement_mm=disp_mm, magnitude_mm=mag, range_mm=np.array(vrange),
                     colormap=np.array(colormap))
    mesh = TriMesh(vertices=deform, faces=template.faces, vertex_colors=colorize(mag, vrange, colormap),
                   metadata={"range_mm": list(vrange), "colormap": colormap, "frame": frame})
    ply_path = save_mesh(layout.contact(frame, ".ply"), mesh)

    if cameras:
        cams = []
        for c in contact_views(mesh, mag, n_views=n_views, cameras=cameras):
            cams.append(c.scaled(max_view_width / c.size_wh[0]) if c.size_wh[0] > max_view_width else c)
    else:
        cams = contact_views(mesh, mag, n_views=n_views, size_wh=view_size_wh)
    from hmdo_geom.mesh.rays import RayCaster

    caster = RayCaster(mesh)  # one BVH for every view
    panels = [render_magnitude(mesh, mag, c, vrange, colormap, caster=caster) for c in cams]
    _title(panels[0], f"frame {frame}  max {float(mag.max()) if n else 0.0:.2f} mm")
    height = max(p.shape[0] for p in panels)
    panels = [np.pad(p, ((0, height - p.shape[0]), (0, 0), (0, 0)), constant_values=255) for p in panels]
    gap = np.full((height, 6, 3), 255, np.uint8)
    pieces = []
    for p in panels:
        pieces += [p, gap]
    image = np.concatenate(pieces + [colorbar(height, vrange, colormap)], axis=1)
    png_path = write_png(layout.contact(frame, ".png"), image)
    summary = {
        "npz": str(npz_path), "ply": str(ply_path), "png": str(png_path), "range_mm": list(vrange),
        "colormap": colormap, "max_mm": float(mag.max()) if n else 0.0, "mean_mm": float(mag.mean()) if n else 0.0,
        "n_displaced": int((mag > 0.1).sum()), "views": [c.name for c in cams],
    }
    logger.debug("contact map frame %d: max %.2f mm, %d vertices displaced", frame, summary["max_mm"],
                 summary["n_displaced"])
    return summary


def read_contact_map(out_seq_layout_or_dir: SequenceLayout | str | os.PathLike, frame: int) -> dict:
    """Read ``SEQ/contact/<frame:06d>.npz`` back.

    Returns
    -------
    dict with ``displacement_mm`` (N, 3) float64, ``magnitude_mm`` (N,) float64, ``range_mm`` (2,) and
    ``colormap`` (str).

    Raises
    ------
    FileNotFoundError
        No contact map for that frame.
    ValueError
        The file lacks a field or its shapes disagree.
    """
    layout = out_seq_layout_or_dir if isinstance(out_seq_layout_or_dir, SequenceLayout) \
        else SequenceLayout(Path(out_seq_layout_or_dir))
    path = layout.contact(int(frame), ".npz")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with np.load(path) as z:
        missing = [k for k in ("displacement_mm", "magnitude_mm", "range_mm", "colormap") if k not in z.files]
        if missing:
            raise ValueError(f"{path}: missing fields {missing}; expected a contact map written by write_contact_map")
        out = {"displacement_mm": z["displacement_mm"].astype(np.float64),
               "magnitude_mm": z["magnitude_mm"].astype(np.float64),
               "range_mm": z["range_mm"].astype(np.float64), "colormap": str(z["colormap"])}
    d, m = out["displacement_mm"], out["magnitude_mm"]
    if d.ndim != 2 or d.shape[1] != 3 or m.shape != (len(d),):
        raise ValueError(f"{path}: displacement_mm {d.shape} and magnitude_mm {m.shape}: expected (N, 3) and (N,)")
    return out
