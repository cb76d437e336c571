"""Per-session segmentation driver: masks ``S_n`` for every camera and frame of a capture session.

Output (CONVENTIONS "Masks folders")::

    MASKS/<camera>/<frame:06d>.png   uint8: 255 the object's visible pixels, 64 skin seen in front (classical)
    MASKS/segmentation.json          provenance, options, per-view mask areas and timings

Masks already on disk are kept (a rerun resumes); each is written atomically. The driver reads only what a
real capture has: the images, one empty-studio plate per camera (``SESSION/background/<cam>.png`` or
``background_dir/<cam>.png``) and, optionally, the template (whose vertex colours tell skin from object).
It never reads ``SESSION/truth``.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from enum import StrEnum
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import encode_mask, provenance, read_session
from hmdo_geom.fileio import read_image, read_json, write_json, write_png
from hmdo_geom.segment.classical import ClassicalOptions, segment_classical_labels
from hmdo_geom.segment.resample import read_working_image

log = logging.getLogger(__name__)

REPORT_NAME = "segmentation.json"


class SegmentMethod(StrEnum):
    """How masks are made: ``classical`` (plates, colour thresholds, optional GrabCut) or ``net`` (ONNX model)."""

    CLASSICAL = "classical"
    NET = "net"


def frame_indices(frames, n_frames: int) -> list[int]:
    """Frame indices within ``[0, n_frames)``: all for None, a ``FrameRange``'s, or an explicit list (checked)."""
    from hmdo_geom.frame_range import FrameRange

    if frames is None:
        return list(range(n_frames))
    if isinstance(frames, FrameRange):
        return frames.select(range(n_frames))
    out = [int(f) for f in frames]
    bad = [f for f in out if not 0 <= f < n_frames]
    if bad:
        raise ValueError(f"frames: {bad[:5]} out of range [0, {n_frames})")
    return out


def plate_path(session_root: str | os.PathLike, camera: str, background_dir: str | os.PathLike | None = None
               ) -> Path | None:
    """The background plate of ``camera``, or None when there is none.

    ``background_dir`` (default ``SESSION/background``) holds ``<camera>.png`` (or .jpg) plates, or is a capture
    session of the empty studio recorded through the trigger (``cams/<camera>/<frame>.png``): its first frame
    per camera is the plate.
    """
    from hmdo_geom.dataset import IMAGE_EXTS

    folder = Path(background_dir) if background_dir is not None else Path(session_root) / "background"
    for ext in IMAGE_EXTS:
        if (folder / f"{camera}{ext}").is_file():
            return folder / f"{camera}{ext}"
    take = sorted(p for p in (folder / "cams" / camera).glob("*") if p.suffix.lower() in IMAGE_EXTS)
    return take[0] if take else None


def load_plates(session_root: Path, cameras: Sequence[str], background_dir: str | os.PathLike | None = None, *,
                scale: float = 1.0, pool: ThreadPoolExecutor | None = None) -> dict[str, np.ndarray]:
    """{camera: (H, W, 3) uint8 RGB plate} (:func:`plate_path`); a missing plate raises FileNotFoundError.

    ``scale``: each plate area-averaged to the working resolution as it is decoded
    (:func:`hmdo_geom.segment.resample.working_image`'s pixels); ``pool``: threads decoding the plates at once
    (OpenCV releases the GIL).
    """
    from hmdo_geom.fileio import image_size
    from hmdo_geom.segment.resample import working_size

    folder = Path(background_dir) if background_dir is not None else Path(session_root) / "background"
    paths = {}
    for cam in cameras:
        path = plate_path(session_root, cam, background_dir)
        if path is None:
            raise FileNotFoundError(f"{folder / (cam + '.png')}: no background plate for camera {cam!r} (record an "
                                    "empty-studio frame per camera, or pass --background DIR)")
        paths[cam] = path

    def one(path: Path) -> np.ndarray:
        return read_image(path, size_wh=None if scale == 1.0 else working_size(image_size(path), scale))

    return dict(zip(paths, (pool.map if pool is not None else map)(one, paths.values()), strict=True))


def template_colors(template: str | os.PathLike | None) -> np.ndarray | None:
    """(N, 3) uint8 vertex colours of a template mesh (a ``template.ply`` or a template folder), or None."""
    if template is None:
        return None
    from hmdo_geom.mesh.io import load_mesh

    path = Path(template)
    if path.is_dir():
        path = path / "template.ply"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such template mesh")
    try:
        mesh = load_mesh(path)
    except Exception as exc:  # noqa: BLE001 - any loader failure is bad input naming the file
        raise ValueError(f"{path}: cannot load the template mesh ({exc})") from None
    if mesh.vertex_colors is None:
        log.warning("%s has no vertex colours; skin is told from the object by the YCrCb box alone", path)
        return None
    return np.asarray(mesh.vertex_colors, np.uint8)


def segment_session(session_root: str | os.PathLike, *, method: SegmentMethod | str = SegmentMethod.CLASSICAL,
                    out: str | os.PathLike, options: ClassicalOptions | None = None,
                    model: str | os.PathLike | None = None, frames: Sequence[int] | str | None = None,
                    background_dir: str | os.PathLike | None = None, template: str | os.PathLike | None = None,
                    progress: Callable[[int, int], None] | None = None, workers: int | None = None,
                    scale: float = 1.0, on_image: Callable[[str, int, np.ndarray], None] | None = None) -> dict:
    """Write the object masks of every (camera, frame) of a session.

    Parameters
    ----------
    session_root : session folder (``cams/``, ``background/``, ``manifest.json``)
    method : SegmentMethod, ``classical`` (default) or ``net``
    out : masks folder to write (``<camera>/<frame:06d>.png``)
    options : ClassicalOptions (classical; for ``net`` its ``min_area_*`` clean the network's mask)
    model : ONNX file (``net`` only; its ``.json`` sidecar from ``hmdo object train-segmenter``)
    frames : frame indices, or a :class:`hmdo_geom.cli.FrameRange` (default all)
    background_dir : folder of ``<camera>.png`` plates (default ``SESSION/background``)
    template : template mesh (or folder); its vertex colours become ``options.object_colors`` when those are unset
    progress : callback ``(done, total)`` after each view
    workers : threads segmenting the views of a frame at once (classical; default: the CPU count); the
        masks do not depend on it. The network runs one view at a time (one ``cv2.dnn`` net is not thread-safe)
    scale : float in (0, 1], the working resolution relative to the images: each image (and each plate, once) is
        area-averaged (``cv2.INTER_AREA``) to ``round(W·scale) × round(H·scale)`` pixels — the size of
        :meth:`hmdo_geom.camera.Camera.scaled` — before it is segmented, and the mask is written at that size
        (1: the images' own resolution, no resampling). A folder of masks at another scale is refused.
    on_image : callable(camera, frame, image) or None, given each segmented view's (h, w, 3) uint8 RGB image at
        the working resolution (from a worker thread), so a later stage can reuse it instead of decoding the
        file again (the pipeline's pose overlays)

    Returns
    -------
    dict report: method, cameras, frames, views written / kept / absent (``missing_views``: ``camera/frame``
    of the views the session did not record, manifest ``missing_frames``: no mask is written for them),
    per-view ``area_px`` and seconds, mean seconds.
    """
    method = SegmentMethod(method)
    if not 0 < scale <= 1:
        raise ValueError(f"scale: expected a working resolution 0 < scale <= 1 of the images, got {scale}")
    session = read_session(session_root)
    root = Path(session_root)
    out = Path(out)
    o = options or ClassicalOptions()
    inputs: list[Path] = []
    if template is not None:
        tpath = Path(template) / "template.ply" if Path(template).is_dir() else Path(template)
        if not tpath.is_file():
            raise FileNotFoundError(f"{tpath}: no such template mesh")
        if o.object_colors is None:
            o = replace(o, object_colors=template_colors(tpath))
        inputs.append(tpath)
    cams = session.camera_names
    try:
        frame_list = frame_indices(frames, session.n_frames)
    except ValueError as exc:
        raise ValueError(f"{root}: {exc}") from None
    # the views of a frame are independent: OpenCV and numpy release the GIL, so threads overlap them
    n_threads = 1 if method is SegmentMethod.NET else max(1, min(workers or os.cpu_count() or 1, len(cams)))
    pool = ThreadPoolExecutor(max_workers=n_threads)
    try:
        return _segment_frames(session, root, out, method, o, model, frame_list, background_dir, inputs, progress,
                               scale, on_image, pool)
    finally:
        pool.shutdown()


def _segment_frames(session, root: Path, out: Path, method: SegmentMethod, o: ClassicalOptions, model, frame_list,
                    background_dir, inputs: list, progress, scale: float, on_image, pool) -> dict:
    """:func:`segment_session` after its checks, the views of each frame on the threads of ``pool``."""
    cams = session.camera_names
    plates: dict[str, np.ndarray] = {}
    net = None
    if method is SegmentMethod.CLASSICAL:
        plates = load_plates(root, cams, background_dir, scale=scale, pool=pool)
        folder = Path(background_dir) if background_dir is not None else root / "background"
        inputs += [p for p in (folder / f"{c}.png" for c in cams) if p.is_file()]
        if o.remove_hand and o.object_colors is None:
            log.warning("no template colours: skin is told from the object by the YCrCb box alone, which also "
                        "removes skin-like dolls (pink, beige, light brown); pass the template")
    else:
        if model is None:
            raise ValueError("--segment-model: the net method needs an ONNX file "
                             "(hmdo object train-segmenter --out net.onnx)")
        from hmdo_geom.segment.infer import OnnxSegmenter

        net = OnnxSegmenter(model)
        inputs.append(Path(model))
    report_path = out / REPORT_NAME
    views: dict[str, dict] = {}
    if report_path.is_file():
        old = read_json(report_path)
        if float(old.get("scale", 1.0)) != float(scale) and any(out.glob("*/*.png")):
            raise ValueError(f"{report_path}: scale: the masks there are at scale {old.get('scale', 1.0)}, "
                             f"not {scale} (write them into another folder)")
        if old.get("method") == method.value:
            views = dict(old.get("views", {}))
    total = len(cams) * len(frame_list)
    done = kept = written = 0
    seconds: list[float] = []
    absent: list[str] = []  # camera/frame of the views the session did not record

    def one_view(cam: str, f: int) -> tuple[np.ndarray, float]:
        image = read_working_image(session, cam, f, scale)
        if on_image is not None:
            on_image(cam, f, image)
        t0 = time.perf_counter()
        if net is not None:
            mask, skin = net.segment(image, options=o), None
        else:
            plate = plates[cam]
            if plate.shape != image.shape:
                raise ValueError(f"{Path(background_dir or root / 'background') / (cam + '.png')}: plate "
                                 f"size {plate.shape[1]}×{plate.shape[0]} differs from the camera's image "
                                 f"size {image.shape[1]}×{image.shape[0]} (frame {f})")
            mask, skin = segment_classical_labels(image, plate, o)
        dt = time.perf_counter() - t0
        write_png(out / cam / f"{f:06d}.png", encode_mask(mask, skin))
        return mask, dt

    for f in frame_list:
        todo = [cam for cam in cams if session.recorded(cam, f) and not (out / cam / f"{f:06d}.png").is_file()]
        results = dict(zip(todo, pool.map(lambda c, f=f: one_view(c, f), todo), strict=True))
        for cam in cams:
            if not session.recorded(cam, f):
                absent.append(f"{cam}/{f:06d}")
            elif cam in results:
                mask, dt = results[cam]
                seconds.append(dt)
                views[f"{cam}/{f:06d}"] = {"area_px": int(mask.sum()), "seconds": round(dt, 4)}
                written += 1
            else:
                kept += 1
            done += 1
            if progress is not None:
                progress(done, total)
    if absent:
        log.debug("%d view(s) not recorded (manifest missing_frames), no mask written: e.g. %s", len(absent),
                  absent[0])
    empty = sorted(k for k, v in views.items() if v.get("area_px", 1) == 0)
    if empty:
        log.warning("%d view(s) have an empty object mask (e.g. %s)", len(empty), empty[0])
    report = {
        "method": method.value, "scale": float(scale), "session": str(root), "cameras": cams, "frames": frame_list,
        "views_written": written, "views_kept": kept, "missing_views": absent, "empty_views": empty,
        "mean_seconds_per_view": float(np.mean(seconds)) if seconds else None,
        "options": o.to_dict(), "model": None if net is None else net.describe(),
        "views": views,
        "provenance": provenance("hmdo object segment", config={"method": method.value,
                                                                  "background_dir": str(background_dir or "")},
                                 inputs=inputs),
    }
    write_json(report_path, report)
    return report


def read_masks(masks_dir: str | os.PathLike, camera: str, frame: int) -> np.ndarray:
    """(H, W) bool mask of ``camera`` at ``frame`` from a masks folder (FileNotFoundError naming the file)."""
    path = Path(masks_dir) / camera / f"{frame:06d}.png"
    img = read_image(path, unchanged=True)
    if img.ndim == 3:
        img = img[..., 0]
    return img > 127
