"""Feature-based rig calibration (no board): pycolmap SIFT, exhaustive matching and incremental mapping
over synchronised frames, then the rig configuration applied so every frame shares the same
camera-from-rig poses, and a rig bundle adjustment (``refine_sensor_from_rig``).

Images are linked into ``work/images/<camera>/<frame:06d>.png``: one COLMAP camera per folder, and
images with the same name under different folders form one frame of the rig. The first camera is
the rig's reference sensor. COLMAP reconstructions have no scale: give a known distance between two
camera centres, or a board view (lengths of board corners triangulated by the rig), or the result is
in COLMAP's arbitrary unit (the result says so).

Pixel origins are converted through :mod:`hmdo_geom.conventions` only (via :mod:`calibration.convert`).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.conventions import colmap_K_from_opencv, opencv_K_from_colmap
from hmdo_geom.rig import Rig

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SfmOptions:
    """Attributes
    ----------
    frames : frame indices to use (default all)
    max_features : SIFT features per image
    intrinsics : Rig, optional: known intrinsics (kept fixed), e.g. from ``hmdo calib intrinsics``
    known_distance : (camera a, camera b, metres), optional metric scale from two camera centres
    seed : mapper random seed
    num_threads : int
    """

    frames: tuple[int, ...] | None = None
    max_features: int = 4000
    intrinsics: Rig | None = None
    known_distance: tuple[str, str, float] | None = None
    seed: int = 0
    num_threads: int = 2


@dataclass(kw_only=True)
class SfmResult:
    """Attributes
    ----------
    rig : Rig or None; world = the reference camera's frame; metric when ``scale_source`` is not "none"
    scale_source : "known_distance", "board" or "none"
    n_registered_images, n_points : int
    rms_px : float, COLMAP's mean reprojection error
    reason : str, empty on success
    """

    rig: Rig | None
    scale_source: str = "none"
    n_registered_images: int = 0
    n_points: int = 0
    rms_px: float = float("nan")
    reason: str = ""
    metadata: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.rig is not None and not self.reason


def _link_images(session, cams: list[str], frames: list[int], images: Path) -> None:
    from hmdo_geom.fileio import write_png

    for c in cams:
        (images / c).mkdir(parents=True, exist_ok=True)
        for k in frames:
            dst = images / c / f"{k:06d}.png"
            if dst.exists():
                continue
            src = session.frames[c][k] if session.frames.get(c) else None
            if src is not None and src.suffix.lower() == ".png":
                os.symlink(os.path.abspath(src), dst)
            else:
                write_png(dst, session.image(c, k))


def calibrate_sfm(session, work: str | os.PathLike, *, options: SfmOptions | None = None) -> SfmResult:
    """Calibrate a synchronised rig from features (see the module docstring).

    Parameters
    ----------
    session : hmdo_geom.dataset.Session with a manifest (synchronised)
    work : folder for COLMAP's database, images and models (created)

    Returns
    -------
    SfmResult (failed with a reason when the mapping registers no frame with every camera)
    """
    import pycolmap

    o = options or SfmOptions()
    work = Path(work)
    cams = list(session.camera_names)
    frames = list(o.frames) if o.frames is not None else list(range(session.n_frames))
    if len(cams) < 2 or not frames:
        raise ValueError(f"{session.root}: the SfM path needs at least 2 cameras and 1 frame, got {len(cams)} "
                         f"cameras and {len(frames)} frames")
    images = work / "images"
    _link_images(session, cams, frames, images)
    db_path = work / "database.db"
    if db_path.exists():
        db_path.unlink()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "OPENCV"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.max_num_features = o.max_features
    extraction.num_threads = o.num_threads
    pycolmap.extract_features(db_path, images, camera_mode=pycolmap.CameraMode.PER_FOLDER, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    db = pycolmap.Database.open(str(db_path))
    folder_of_camera = {}
    for im in db.read_all_images():
        folder_of_camera[im.camera_id] = Path(im.name).parts[0]
    if o.intrinsics is not None:
        for cam in db.read_all_cameras():
            name = folder_of_camera[cam.camera_id]
            known = o.intrinsics[name]
            Kc = colmap_K_from_opencv(known.K)
            d = np.zeros(4)
            d[: min(4, known.dist.size)] = known.dist[:4]
            cam.params = [Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2], *d]
            cam.has_prior_focal_length = True
            db.update_camera(cam)
    db.close()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = o.num_threads
    pycolmap.match_exhaustive(db_path, matching_options=matching, device=pycolmap.Device.cpu)
    configs = [pycolmap.RigConfig(cameras=[pycolmap.RigConfigCamera(image_prefix=f"{c}/", ref_sensor=(i == 0))
                                           for i, c in enumerate(cams)])]
    mapper = pycolmap.IncrementalPipelineOptions()
    mapper.random_seed = o.seed
    mapper.num_threads = o.num_threads
    fixed = o.intrinsics is not None
    mapper.ba_refine_focal_length = not fixed
    mapper.ba_refine_principal_point = False
    mapper.ba_refine_extra_params = not fixed
    out = work / "sparse"
    out.mkdir(parents=True, exist_ok=True)
    recs = pycolmap.incremental_mapping(db_path, images, out, options=mapper)
    if not recs:
        return SfmResult(rig=None, reason="COLMAP registered no images (too few matches: more texture or frames)")
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    db = pycolmap.Database.open(str(db_path))
    pycolmap.apply_rig_config(configs, db, rec)  # derives cam_from_rig from the reconstruction
    db.close()
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_sensor_from_rig = True
    ba.refine_focal_length = not fixed
    ba.refine_principal_point = False
    ba.refine_extra_params = not fixed
    pycolmap.bundle_adjustment(rec, ba)
    return _rig_from_reconstruction(rec, cams, folder_of_camera, o)


def _rig_from_reconstruction(rec, cams: list[str], folder_of_camera: dict, o: SfmOptions) -> SfmResult:
    rig_c = next(iter(rec.rigs.values()))
    cam_ids = {folder_of_camera[cid]: cid for cid in rec.cameras}
    missing = [c for c in cams if c not in cam_ids]
    out = []
    for c in cams:
        if c in missing:
            continue
        cam = rec.cameras[cam_ids[c]]
        sid = pycolmap_sensor(cam_ids[c])
        if rig_c.is_ref_sensor(sid):
            R, t = np.eye(3), np.zeros(3)
        elif rig_c.has_sensor(sid) and rig_c.has_sensor_from_rig(sid):
            pose = rig_c.sensor_from_rig(sid)
            R, t = pose.rotation.matrix(), np.asarray(pose.translation, np.float64)
        else:
            missing.append(c)
            continue
        p = np.asarray(cam.params, np.float64)
        K = opencv_K_from_colmap(np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1.0]]))
        out.append(Camera(name=c, size_wh=(int(cam.width), int(cam.height)), K=K, dist=np.array([*p[4:8], 0.0]),
                          R=R, t=t))
    if missing:
        return SfmResult(rig=None, reason=f"COLMAP did not register {', '.join(missing)} in the rig "
                                          f"(no matches with the others: more overlap or texture)")
    rig = Rig(cameras=tuple(out), name="sfm")
    scale, source = 1.0, "none"
    if o.known_distance is not None:
        a, b, dist = o.known_distance
        d = np.linalg.norm(rig[a].center - rig[b].center)
        if d <= 0:
            return SfmResult(rig=None, reason=f"known distance: cameras {a} and {b} coincide")
        scale, source = dist / d, "known_distance"
    if scale != 1.0:
        rig = Rig(cameras=tuple(c.with_pose(c.R, c.t * scale) for c in rig), name=rig.name)
    return SfmResult(rig=rig, scale_source=source, n_registered_images=int(rec.num_reg_images()),
                     n_points=int(rec.num_points3D()), rms_px=float(rec.compute_mean_reprojection_error()),
                     metadata={"scale": scale})


def pycolmap_sensor(camera_id: int):
    import pycolmap

    return pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id)


def scale_from_board(rig: Rig, detections, board) -> float | None:
    """Metric scale factor for an up-to-scale rig from board views: the ratio of true to triangulated board
    lengths (median over frames), or None when no length is seen by two cameras in one frame."""
    from calibration.bundle import observations_from_detections
    from calibration.diagnostics import board_lengths

    pairs = board_lengths(rig, observations_from_detections(detections, rig.names), board)
    return float(np.median([true / measured for measured, true in pairs])) if pairs else None
