"""One compact archive per reconstructed sequence, and a per-frame PLY export for Blender and MeshLab.

:func:`write_archive` packs a sequence folder ``SEQ`` (CONVENTIONS.md, read through
:class:`hmdo_geom.dataset.Sequence`) into one NPZ that loads with ``np.load(..., allow_pickle=False)``:

=============================  ==================  ==========================================================
key                            shape, dtype        content
=============================  ==================  ==========================================================
``metadata``                   () str              JSON: schema, provenance, units, frames, hands, sources
``frames``                     (F,) int64          frame numbers, ascending: axis 0 of every per-frame array
``object_faces``               (M, 3) int32        the template's faces (fixed topology), once
``object_vertices``            (F, N, 3) float32   deformed object, world frame, metres (NaN: frame missing)
``template_vertices``          (N, 3) float64      optional: the template's rest shape, object frame, metres
``world_from_object``          (F, 4, 4) float64   rigid object pose, metres (NaN: frame missing)
``displacement_mm``            (F, N, 3) float32   contact displacement from the rigidly posed template, mm
``contact_mm``                 (F, N) float32      its norm per vertex, mm
``hand_<h>_faces``             (Mh, 3) int32       hand ``h`` (``right``, ``left``, ``single``), once
``hand_<h>_vertices``          (F, Nh, 3) float32  hand mesh, world frame, metres
``hand_<h>_theta``             (F, P) float64      hand pose parameters of ``hand/track.json``
``hand_<h>_joints``            (F, J, 3) float64   3D joints, world frame, metres
``hand_<h>_keypoints``         (F, 21, 3) float64  3D keypoints, world frame, metres
``hand_<h>_status``            (F,) str            the tracker's status per frame ("" where none)
``cameras``                    (C,) str            camera names (with ``session``)
``image_paths``                (C, F) str          images, relative to the session root (metadata ``session``)
``mask_paths``                 (C, F) str          object masks, relative to ``SEQ`` ("" where none)
``masks_packed``               (B,) uint8          optional: ``np.packbits`` of the (F, C, H, W) bool masks
=============================  ==================  ==========================================================

Images and masks are referenced by path, not copied (``pack_masks=True`` adds the masks as bits:
1 bit per pixel). :func:`read_archive` validates an archive and returns its arrays; :func:`export_ply_sequence`
writes one PLY per frame with the hand(s) and the object merged, the object coloured by contact magnitude.
"""

from __future__ import annotations

import json
import logging
import os
import zipfile
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import provenance, read_sequence
from hmdo_geom.fileio import atomic_path

log = logging.getLogger(__name__)

__all__ = ["ARCHIVE_SCHEMA", "ARCHIVE_VERSION", "export_obj_sequence", "export_ply_sequence", "read_archive",
           "unpack_masks", "write_archive"]

ARCHIVE_SCHEMA = "hmdo-sequence-archive"
ARCHIVE_VERSION = 1
UNITS = {"vertices": "metres", "joints": "metres", "keypoints": "metres", "world_from_object": "metres",
         "displacement_mm": "millimetres", "contact_mm": "millimetres", "theta": "radians"}
#: the hand colour of the export (a neutral skin tone)
HAND_RGB = (224, 172, 140)
REQUIRED = ("metadata", "frames")


def _hand_label(side: str) -> str:
    return side if side else "single"


def _stack(rows: list, shape: tuple, dtype) -> np.ndarray:
    """(F, *shape) array of ``rows`` (None → NaN)."""
    out = np.full((len(rows),) + tuple(shape), np.nan, dtype=dtype)
    for i, r in enumerate(rows):
        if r is not None:
            out[i] = np.asarray(r, dtype=dtype).reshape(shape)
    return out


def _first_shape(rows: list) -> tuple | None:
    for r in rows:
        if r is not None:
            return np.asarray(r).shape
    return None


def write_archive(seq_dir: str | os.PathLike, out_npz: str | os.PathLike, *, session: str | os.PathLike | None = None,
                  masks: str | os.PathLike | None = None, template: str | os.PathLike | None = None,
                  pack_masks: bool = False) -> dict:
    """Pack the sequence folder ``seq_dir`` into one NPZ (layout in the module docstring).

    Parameters
    ----------
    seq_dir : the sequence folder ``SEQ``
    out_npz : the archive to write (atomically)
    session : the capture session (its cameras and image paths are referenced); None: no image paths
    masks : a masks folder ``<camera>/<frame:06d>.png`` (default ``SEQ/masks`` when it exists)
    template : the template folder (or mesh file) the sequence was reconstructed with: its rest shape goes in
        as ``template_vertices`` (object frame); its faces must be the sequence's
    pack_masks : also store the masks as bits (``masks_packed``; needs ``masks``)

    Returns
    -------
    dict : the archive's metadata (also stored in it)
    """
    seq = read_sequence(seq_dir)
    root = seq.layout.root
    if not seq.frames:
        raise ValueError(f"{root}: no frames to archive (no poses.json, hand/, object/ or contact/)")
    frames = np.asarray(seq.frames, dtype=np.int64)
    parts = [seq[k] for k in seq.frames]
    arrays: dict[str, np.ndarray] = {"frames": frames}
    object_arrays, first = _object_arrays(seq, parts)
    arrays.update(object_arrays)
    n_obj = 0 if first is None else len(first.vertices)
    if template is not None:
        template_vertices, template_faces = _template_arrays(template, first)
        arrays["template_vertices"] = template_vertices
        arrays.setdefault("object_faces", template_faces)
    arrays.update(_pose_arrays(parts))
    arrays.update(_contact_arrays(parts, n_obj, root))
    hand_arrays, sides = _hand_arrays(parts)
    arrays.update(hand_arrays)
    meta_session = None
    cams: list[str] = []
    if session is not None:
        meta_session = str(Path(session).resolve())
        session_arrays, cams = _session_arrays(session, frames)
        arrays.update(session_arrays)
    mask_root = Path(masks) if masks is not None else (root / "masks" if (root / "masks").is_dir() else None)
    if mask_root is not None:
        mask_arrays, cams = _mask_arrays(mask_root, root, frames, cams, pack_masks)
        arrays.update(mask_arrays)
    elif pack_masks:
        raise ValueError(f"pack_masks: no masks folder (give masks=, or write {root}/masks)")
    meta = {"schema": ARCHIVE_SCHEMA, "version": ARCHIVE_VERSION, "mesh_frame": "world",
            "pose_convention": "world_from_object: x_world = R @ x_object + t", "units": UNITS,
            "frame_order": "ascending frame number along axis 0 of every per-frame array; NaN where missing",
            "frames": [int(k) for k in frames], "hands": [_hand_label(s) for s in sides],
            "sequence": str(root.resolve()), "session": meta_session, "cameras": cams,
            "template": None if template is None else str(Path(template).resolve()),
            "mask_root": None if mask_root is None else str(mask_root.resolve()),
            "provenance": provenance("hmdo_geom.archive.write_archive",
                                     config={"pack_masks": pack_masks},
                                     inputs=[p for p in (seq.layout.poses, seq.layout.manifest) if p.is_file()])}
    arrays["metadata"] = np.asarray(json.dumps(meta, sort_keys=True))
    with atomic_path(Path(out_npz)) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    log.info("archived %d frames of %s into %s", len(frames), root, out_npz)
    return meta


def _object_arrays(seq, parts: list) -> tuple[dict[str, np.ndarray], object]:
    """``object_faces`` (F, 3) int32 and ``object_vertices`` (T, N, 3) float32 (metres, world; NaN where a
    frame has none), and the first object mesh (None: no frame has one).

    Raises
    ------
    ValueError, when an object frame's topology differs from the first one's
    """
    objs = [p.object for p in parts]
    first = next((m for m in objs if m is not None), None)
    if first is None:
        return {}, None
    n_obj = len(first.vertices)
    for k, m in zip(seq.frames, objs, strict=True):
        if m is not None and (len(m.vertices) != n_obj or not np.array_equal(m.faces, first.faces)):
            raise ValueError(f"{seq.layout.object(k)}: topology differs from the first object frame "
                             f"({len(m.vertices)} vertices, expected {n_obj} and the same faces)")
    return {"object_faces": first.faces.astype(np.int32),
            "object_vertices": _stack([None if m is None else m.vertices for m in objs], (n_obj, 3), np.float32)}, first


def _template_arrays(template: str | os.PathLike, first) -> tuple[np.ndarray, np.ndarray]:
    """The template's rest vertices (N, 3) float64 (metres, object frame) and faces (F, 3) int32.

    ``template`` is a folder holding ``template.ply`` or a mesh file; ``first`` the sequence's first object
    mesh (or None), whose faces the template's must equal.

    Raises
    ------
    FileNotFoundError, no template mesh; ValueError, faces that differ from the objects'
    """
    from hmdo_geom.mesh.io import load_mesh

    tpath = Path(template)
    tpath = tpath / "template.ply" if tpath.is_dir() else tpath
    if not tpath.is_file():
        raise FileNotFoundError(f"{tpath}: no template mesh")
    tmesh = load_mesh(tpath)
    if first is not None and not np.array_equal(tmesh.faces, first.faces):
        raise ValueError(f"{tpath}: faces differ from the sequence's objects ({len(tmesh.vertices)} vertices, "
                         f"{len(tmesh.faces)} faces; expected {len(first.vertices)} vertices, "
                         f"{len(first.faces)} faces)")
    return tmesh.vertices.astype(np.float64), tmesh.faces.astype(np.int32)


def _pose_arrays(parts: list) -> dict[str, np.ndarray]:
    """``world_from_object`` (T, 4, 4) float64 (metres; NaN where a frame has no pose), when any frame has one."""
    poses = []
    for p in parts:
        if p.world_from_object is None:
            poses.append(None)
        else:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = p.world_from_object
            poses.append(T)
    if any(T is not None for T in poses):
        return {"world_from_object": _stack(poses, (4, 4), np.float64)}
    return {}


def _contact_arrays(parts: list, n_obj: int, root: Path) -> dict[str, np.ndarray]:
    """``contact_mm`` (T, N) float32 and, where the frames hold vectors, ``displacement_mm`` (T, N, 3) float32.

    Raises
    ------
    ValueError, when the displacements do not have the object's ``n_obj`` vertices (0: no object)
    """
    disp = [p.displacement_mm for p in parts]
    shape = _first_shape(disp)
    if shape is None:
        return {}
    if n_obj and shape[0] != n_obj:
        raise ValueError(f"{root}/contact: displacement_mm has {shape[0]} vertices, the object {n_obj}")
    if len(shape) == 1:  # magnitudes only
        return {"contact_mm": _stack(disp, shape, np.float32)}
    d = _stack(disp, shape, np.float32)
    return {"displacement_mm": d, "contact_mm": np.linalg.norm(d, axis=-1).astype(np.float32)}


def _hand_arrays(parts: list) -> tuple[dict[str, np.ndarray], list[str]]:
    """Per hand side: faces, vertices (T, V, 3) float32 metres, theta / joints / keypoints float64, status;
    and the sorted sides (an unnamed hand mesh with one tracked side is that side)."""
    arrays: dict[str, np.ndarray] = {}
    mesh_sides = {s for p in parts for s in p.hands}
    state_sides = {s for p in parts for s in p.hand_state}
    # one unnamed hand mesh (hand/<frame>.ply) and one tracked side: the same hand
    alias = {next(iter(state_sides)): ""} if mesh_sides == {""} and len(state_sides) == 1 else {}
    sides = sorted((mesh_sides - set(alias.values())) | state_sides)
    for side in sides:
        lab = _hand_label(side)
        meshes = [p.hands.get(alias.get(side, side)) for p in parts]
        ref = next((m for m in meshes if m is not None), None)
        if ref is not None:
            arrays[f"hand_{lab}_faces"] = ref.faces.astype(np.int32)
            arrays[f"hand_{lab}_vertices"] = _stack([None if m is None else m.vertices for m in meshes],
                                                    ref.vertices.shape, np.float32)
        for key in ("theta", "joints", "keypoints"):
            rows = [p.hand_state.get(side, {}).get(key) for p in parts]
            shp = _first_shape(rows)
            if shp is not None:
                arrays[f"hand_{lab}_{key}"] = _stack(rows, shp, np.float64)
        if side in state_sides:
            arrays[f"hand_{lab}_status"] = np.asarray([str(p.hand_state.get(side, {}).get("status") or "")
                                                       for p in parts], dtype=str)
    return arrays, sides


def _session_arrays(session: str | os.PathLike, frames: np.ndarray) -> tuple[dict[str, np.ndarray], list[str]]:
    """``cameras`` (C,) str and ``image_paths`` (C, T) str (relative to the session) of the capture session,
    and its camera names."""
    from hmdo_geom.dataset import read_session

    ses = read_session(session)
    cams = list(ses.camera_names)
    return {"cameras": np.asarray(cams, dtype=str),
            "image_paths": np.asarray([[str(ses.layout.image(c, int(k)).relative_to(ses.root)) for k in frames]
                                       for c in cams], dtype=str)}, cams


def _mask_arrays(mask_root: Path, root: Path, frames: np.ndarray, cams: list[str],
                 pack_masks: bool) -> tuple[dict[str, np.ndarray], list[str]]:
    """``mask_paths`` (C, T) str (relative to ``root``; "" where missing), ``cameras`` when ``cams`` is empty
    (the mask folder's sub-folders), and with ``pack_masks`` ``masks_packed`` / ``masks_shape``; and the
    camera names (``cams``, or those sub-folders).

    Raises
    ------
    FileNotFoundError, no such masks folder; ValueError, masks of different shapes
    """
    if not mask_root.is_dir():
        raise FileNotFoundError(f"{mask_root}: no such masks folder")
    arrays: dict[str, np.ndarray] = {}
    if not cams:
        cams = sorted(p.name for p in mask_root.iterdir() if p.is_dir())
        arrays["cameras"] = np.asarray(cams, dtype=str)
    paths = [[mask_root / c / f"{int(k):06d}.png" for k in frames] for c in cams]
    arrays["mask_paths"] = np.asarray([[os.path.relpath(p, root) if p.is_file() else "" for p in row]
                                       for row in paths], dtype=str)
    if pack_masks:
        stack = _read_masks(paths)
        if stack is not None:
            arrays["masks_packed"] = np.packbits(stack.ravel())
            arrays["masks_shape"] = np.asarray(stack.shape, dtype=np.int64)
    return arrays, cams


def _read_masks(paths: list[list[Path]]) -> np.ndarray | None:
    """(T, C, H, W) bool masks (pixel > 127) of ``paths[camera][frame]``; False where a file is missing;
    None when none exists.

    Raises
    ------
    ValueError, a mask whose shape differs from the first one's
    """
    from hmdo_geom.fileio import read_image

    stack = None
    n_frames = len(paths[0]) if paths else 0
    for ci, row in enumerate(paths):
        for fi, p in enumerate(row):
            if not p.is_file():
                continue
            m = read_image(p, unchanged=True)
            m = (m[..., 0] if m.ndim == 3 else m) > 127
            if stack is None:
                stack = np.zeros((n_frames, len(paths)) + m.shape, dtype=bool)
            if m.shape != stack.shape[2:]:
                raise ValueError(f"{p}: mask of shape {m.shape}, expected {stack.shape[2:]}")
            stack[fi, ci] = m
    return stack


def _check(path: Path, cond: bool, what: str) -> None:
    if not cond:
        raise ValueError(f"{path}: {what}")


def read_archive(path: str | os.PathLike) -> dict:
    """Read and validate an archive of :func:`write_archive`.

    Returns
    -------
    dict : every array of the archive by key, with ``"metadata"`` parsed into a dict

    Raises
    ------
    FileNotFoundError : no such file
    ValueError : not an NPZ, not this schema or version, or arrays whose shapes disagree (the message
        names the file and key)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such archive")
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise ValueError(f"{path}: not an NPZ archive ({type(e).__name__}: {e})") from None
    for k in REQUIRED:
        _check(path, k in out, f"missing key {k!r} (keys: {sorted(out)[:8]}); expected an hmdo sequence archive")
    try:
        meta = json.loads(str(out["metadata"]))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: metadata: not JSON ({e})") from None
    got = meta.get("schema") if isinstance(meta, dict) else meta
    _check(path, got == ARCHIVE_SCHEMA, f"metadata.schema: expected {ARCHIVE_SCHEMA!r}, got {got!r}")
    _check(path, meta.get("version") == ARCHIVE_VERSION,
           f"metadata.version: expected {ARCHIVE_VERSION}, got {meta.get('version')!r}")
    out["metadata"] = meta
    frames = out["frames"]
    _check(path, frames.ndim == 1 and frames.dtype.kind == "i" and bool(np.all(np.diff(frames) > 0)),
           f"frames: expected ascending integers (F,), got {frames.dtype} {frames.shape}")
    n = len(frames)
    for key, arr in out.items():
        if key in ("metadata", "frames", "cameras", "masks_packed", "masks_shape", "template_vertices") \
                or key.endswith("_faces"):
            continue
        axis = 1 if key in ("image_paths", "mask_paths") else 0
        _check(path, arr.ndim > axis and arr.shape[axis] == n,
               f"{key}: expected {n} frames along axis {axis}, got shape {arr.shape}")
    for key in [k for k in out if k.endswith("_faces")]:
        verts = out.get(key[: -len("faces")] + "vertices")
        f = out[key]
        _check(path, f.ndim == 2 and f.shape[1] == 3, f"{key}: expected (M, 3) faces, got {f.shape}")
        if verts is not None:
            _check(path, verts.ndim == 3 and verts.shape[2] == 3 and (f.size == 0 or 0 <= f.min()
                                                                       and f.max() < verts.shape[1]),
                   f"{key}: indices must lie in [0, {verts.shape[1] if verts.ndim == 3 else '?'})")
    if "object_vertices" in out:
        nv = out["object_vertices"].shape[1]
        if "template_vertices" in out:
            _check(path, out["template_vertices"].shape == (nv, 3),
                   f"template_vertices: expected ({nv}, 3), got {out['template_vertices'].shape}")
        for key in ("displacement_mm", "contact_mm"):
            if key in out:
                _check(path, out[key].shape[1] == nv, f"{key}: expected {nv} vertices, got {out[key].shape}")
    if "world_from_object" in out:
        _check(path, out["world_from_object"].shape[1:] == (4, 4),
               f"world_from_object: expected (F, 4, 4), got {out['world_from_object'].shape}")
    if "masks_packed" in out:
        _check(path, "masks_shape" in out, "masks_packed without masks_shape")
        shape = tuple(int(s) for s in out["masks_shape"])
        _check(path, len(shape) == 4 and shape[0] == n and out["masks_packed"].size * 8 >= int(np.prod(shape)),
               f"masks_shape: expected (F={n}, C, H, W) covered by masks_packed, got {shape}")
    return out


def unpack_masks(archive: dict) -> np.ndarray:
    """(F, C, H, W) bool masks of an archive written with ``pack_masks=True``."""
    if "masks_packed" not in archive:
        raise ValueError("archive: no masks_packed (write it with pack_masks=True)")
    shape = tuple(int(s) for s in archive["masks_shape"])
    return np.unpackbits(archive["masks_packed"], count=int(np.prod(shape))).astype(bool).reshape(shape)


def export_ply_sequence(source: str | os.PathLike | dict, out_dir: str | os.PathLike, *,
                        max_mm: float | None = None, colormap: str = "turbo", suffix: str = ".ply") -> list[Path]:
    """One PLY (or OBJ) per frame, ``out_dir/<frame:06d>.ply``: the hand(s) and the object merged into one mesh.

    The object's vertex colours show the contact magnitude (``contact_mm``, 0 … ``max_mm`` through
    ``colormap``; grey where the frame has none); hands are skin-coloured. World frame, metres. Blender
    (File → Import → Stanford PLY, or a mesh-sequence add-on for the whole folder) and MeshLab open them.

    Parameters
    ----------
    source : an archive path, a :func:`read_archive` dict, or a sequence folder (archived in memory)
    out_dir : folder to write
    max_mm : the top of the colour scale, mm (default: the 99th percentile of the sequence, at least 1 mm)
    colormap : a colormap of :func:`hmdo_geom.deform.contact_map.colorize`
    suffix : ``".ply"`` (binary, vertex colours) or ``".obj"`` (text, colours as ``v x y z r g b``)

    Returns
    -------
    list of Path : the PLY files, frame order
    """
    from hmdo_geom.deform.contact_map import colorize
    from hmdo_geom.fileio import write_json
    from hmdo_geom.mesh.io import save_mesh
    from hmdo_geom.mesh.trimesh import TriMesh

    if suffix not in (".ply", ".obj"):
        raise ValueError(f"suffix: expected '.ply' or '.obj', got {suffix!r}")
    if isinstance(source, dict):
        arc = source
    elif Path(source).is_dir():
        import tempfile

        with tempfile.TemporaryDirectory(prefix="hmdo_export_") as td:
            write_archive(source, Path(td) / "archive.npz")
            arc = read_archive(Path(td) / "archive.npz")
    else:
        arc = read_archive(source)
    meta = arc["metadata"]
    contact = arc.get("contact_mm")
    if max_mm is None:
        finite = contact[np.isfinite(contact)] if contact is not None else np.zeros(0)
        max_mm = max(float(np.percentile(finite, 99)), 1.0) if finite.size else 1.0
    if not max_mm > 0:
        raise ValueError(f"max_mm: expected a positive colour-scale top, got {max_mm}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for i, k in enumerate(arc["frames"]):
        verts, faces, cols = [], [], []
        base = 0
        if "object_vertices" in arc and np.all(np.isfinite(arc["object_vertices"][i])):
            v = arc["object_vertices"][i].astype(np.float64)
            c = (np.full((len(v), 3), 170, np.uint8) if contact is None or not np.all(np.isfinite(contact[i]))
                 else colorize(contact[i], (0.0, max_mm), colormap))
            verts.append(v), faces.append(arc["object_faces"].astype(np.int64)), cols.append(c)
            base += len(v)
        for lab in meta.get("hands", []):
            key = f"hand_{lab}_vertices"
            if key in arc and np.all(np.isfinite(arc[key][i])):
                v = arc[key][i].astype(np.float64)
                verts.append(v), faces.append(arc[f"hand_{lab}_faces"].astype(np.int64) + base)
                cols.append(np.tile(np.asarray(HAND_RGB, np.uint8), (len(v), 1)))
                base += len(v)
        if not verts:
            log.warning("frame %d: neither object nor hand; no PLY", int(k))
            continue
        mesh = TriMesh(vertices=np.concatenate(verts), faces=np.concatenate(faces), vertex_colors=np.concatenate(cols))
        written.append(save_mesh(out_dir / f"{int(k):06d}{suffix}", mesh))
    write_json(out_dir / "export.json", {"frames": [int(k) for k in arc["frames"]], "colour": "contact_mm",
                                         "format": suffix[1:],
                                         "colormap": colormap, "range_mm": [0.0, float(max_mm)],
                                         "hand_rgb": list(HAND_RGB), "units": "metres", "frame": "world",
                                         "provenance": provenance("hmdo_geom.archive.export_ply_sequence",
                                                                  config={"max_mm": max_mm})})
    return [Path(p) for p in written]


def export_obj_sequence(source: str | os.PathLike | dict, out_dir: str | os.PathLike, **kw) -> list[Path]:
    """:func:`export_ply_sequence` as OBJ files (``out_dir/<frame:06d>.obj``, vertex colours as ``v x y z r g b``)."""
    return export_ply_sequence(source, out_dir, suffix=".obj", **kw)

