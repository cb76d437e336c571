"""RGB-D frames → coarse coloured mesh: TSDF fusion in Open3D's ``VoxelBlockGrid``.

Input folder layouts read by :func:`read_rgbd_folder`:

- the synthetic-scan layout (``hmdo synth scan``): ``color/*.png``, ``depth/*.png`` (uint16),
  ``intrinsics.json`` (``K``, ``size_wh``, ``depth_scale``), optional ``poses.json``
  (``frames[i].cam_from_world`` 4x4);
- a TUM/slambook-style folder: ``color/*.png``, ``depth/*.png|*.pgm`` and optional ``pose.txt``
  (one ``tx ty tz qx qy qz qw`` line per frame, world_from_cam); the intrinsics and depth scale then
  come from the caller (``K`` and ``depth_scale`` arguments).

Without poses (or with ``use_poses=False``) they are estimated (:mod:`template_builder.odometry`): Open3D's
hybrid RGB-D odometry between consecutive frames (coloured ICP and a global FPFH guess where it verifies
poorly), loop-closure edges between overlapping non-consecutive frames, and a pose graph (world = first
camera). The object is isolated by an optional crop box, a depth range,
RANSAC removal of the dominant (table) plane with everything on its far side from the cameras, and
the largest remaining component.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh
from template_builder.odometry import PoseOptions

log = logging.getLogger(__name__)


class PoseMethod(StrEnum):
    """How :func:`estimate_poses` estimates the poses of a scan without given poses.

    ``chained`` (default): hybrid RGB-D odometry from the previous motion + point-to-plane ICP, chained. The
    ``pose-graph`` method (verified odometry, coloured-ICP and global fallbacks, loop closures, Open3D's pose
    graph; repeatable: seeded single-threaded RANSAC, candidates in a fixed order) measures better on real
    wide-baseline frames and on the orbit scans of benchmarks/rgbd_poses.py (ATE and the fused surface's
    distance to the doll), but costs 10-20x the time of ``chained``; it stays an option for that reason.
    """

    CHAINED = "chained"
    POSE_GRAPH = "pose-graph"


@dataclass(kw_only=True)
class FuseOptions:
    """Settings of :func:`fuse_rgbd`.

    Attributes
    ----------
    voxel_size : float, metres
    block_count : int, voxel blocks allocated (8³ voxels each)
    depth_min, depth_max : float, metres; depths outside are ignored
    weight_threshold : float
        Minimum TSDF weight (observations) of a voxel on the extracted surface.
    use_poses : bool
        Use the folder's poses when present (False: always estimate).
    crop_min, crop_max : (3,) float or None, metres, world frame
        Keep only vertices inside this box.
    remove_plane : bool
        Remove the dominant plane (the table) and what lies beyond it.
    plane_distance : float, metres, RANSAC inlier distance and cut margin
    keep_largest : bool
        Keep only the largest connected piece.
    pose_method : str, :class:`PoseMethod`
        How estimated poses are estimated: ``chained`` odometry + ICP, or the ``pose-graph`` of
        :mod:`template_builder.odometry`.
    poses : PoseOptions
        Settings of the ``pose-graph`` method (odometry, loop closure, pose graph).
    """

    voxel_size: float = 0.003
    block_count: int = 40000
    depth_min: float = 0.1
    depth_max: float = 1.5
    weight_threshold: float = 2.0
    use_poses: bool = True
    crop_min: tuple[float, float, float] | None = None
    crop_max: tuple[float, float, float] | None = None
    remove_plane: bool = True
    plane_distance: float = 0.004
    keep_largest: bool = True
    pose_method: str = "chained"
    poses: PoseOptions = field(default_factory=PoseOptions)

    def __post_init__(self) -> None:
        if not self.voxel_size > 0:
            raise ValueError(f"FuseOptions.voxel_size: got {self.voxel_size}, expected > 0")
        if not self.depth_max > self.depth_min >= 0:
            raise ValueError(f"FuseOptions.depth_min/depth_max: got {self.depth_min}, {self.depth_max}, "
                             "expected 0 <= min < max")
        if self.pose_method not in tuple(PoseMethod):
            raise ValueError(f"FuseOptions.pose_method: got {self.pose_method!r}, expected one of "
                             f"{', '.join(PoseMethod)}")


@dataclass(kw_only=True)
class RGBDSequence:
    """Frames of one RGB-D scan.

    Attributes
    ----------
    color_paths, depth_paths : list of Path
    K : (3, 3) float64, pixels (colour registered to depth)
    depth_scale : float, depth units per metre
    cam_from_world : list of (4, 4) float64 or None
    """

    color_paths: list[Path]
    depth_paths: list[Path]
    K: np.ndarray
    depth_scale: float
    cam_from_world: list[np.ndarray] | None = None


@dataclass(kw_only=True)
class FuseResult:
    """Outcome of :func:`fuse_rgbd`.

    Attributes
    ----------
    mesh : TriMesh
        The isolated coarse coloured surface (world frame, metres); may be empty (see ``reason``).
    raw_mesh : TriMesh
        Everything the TSDF extracted (table included).
    cam_from_world : list of (4, 4) float64
        The poses used.
    pose_source : str
        ``"given"`` or ``"estimated"``.
    timings_s : dict
        ``poses``, ``integrate``, ``extract``, ``isolate`` and ``per_frame`` (integration), seconds.
    plane : (4,) float64 or None
        Table plane ``a x + b y + c z + d = 0`` (unit normal towards the cameras) when removed.
    reason : str
        Empty on success; why the result is empty otherwise.
    pose_report : dict
        Pose-estimation counts (loop-closure candidates, accepted, kept) when estimated.
    """

    mesh: TriMesh
    raw_mesh: TriMesh
    cam_from_world: list[np.ndarray]
    pose_source: str
    timings_s: dict = field(default_factory=dict)
    plane: np.ndarray | None = None
    reason: str = ""
    pose_report: dict = field(default_factory=dict)


def _sorted_images(folder: Path, exts: tuple[str, ...]) -> list[Path]:
    def key(p: Path):
        return (int(p.stem), p.stem) if p.stem.isdigit() else (10 ** 12, p.stem)

    return sorted((p for p in folder.iterdir() if p.suffix.lower() in exts), key=key)


def _quat_pose(row: list[float]) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    tx, ty, tz, qx, qy, qz, qw = row
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
    world_from_cam[:3, 3] = [tx, ty, tz]
    return np.linalg.inv(world_from_cam)


def read_rgbd_folder(root: str | Path, *, K: np.ndarray | None = None, depth_scale: float | None = None
                     ) -> RGBDSequence:
    """Read a scan folder (layouts in the module docstring); ``K``/``depth_scale`` override the files."""
    from hmdo_geom.fileio import read_json

    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such scan folder")
    cdir, ddir = root / "color", root / "depth"
    if not cdir.is_dir() or not ddir.is_dir():
        raise FileNotFoundError(f"{root}: expected color/ and depth/ subfolders")
    colors = _sorted_images(cdir, (".png", ".jpg", ".jpeg"))
    depths = _sorted_images(ddir, (".png", ".pgm"))
    if not colors or len(colors) != len(depths):
        raise ValueError(f"{root}: got {len(colors)} colour and {len(depths)} depth frames, expected the same "
                         "number (> 0)")
    intr = root / "intrinsics.json"
    if intr.is_file():
        d = read_json(intr)
        K = np.asarray(d["K"], dtype=np.float64) if K is None else K
        depth_scale = float(d["depth_scale"]) if depth_scale is None else depth_scale
    if K is None:
        raise ValueError(f"{root}: intrinsics.json missing and no K given (expected --intrinsics fx fy cx cy)")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{root}: K: got shape {K.shape}, expected (3, 3)")
    poses = None
    if (root / "poses.json").is_file():
        fr = read_json(root / "poses.json")["frames"]
        poses = [np.asarray(x["cam_from_world"], dtype=np.float64) for x in fr]
    elif (root / "pose.txt").is_file():
        rows = [list(map(float, ln.split())) for ln in (root / "pose.txt").read_text().splitlines() if ln.strip()]
        bad = [i for i, r in enumerate(rows) if len(r) != 7]
        if bad:
            raise ValueError(f"{root / 'pose.txt'}: line {bad[0] + 1}: expected 7 numbers (tx ty tz qx qy qz qw)")
        poses = [_quat_pose(r) for r in rows]
    if poses is not None and len(poses) != len(colors):
        raise ValueError(f"{root}: got {len(poses)} poses for {len(colors)} frames")
    return RGBDSequence(color_paths=colors, depth_paths=depths, K=K, depth_scale=float(depth_scale or 1000.0),
                        cam_from_world=poses)


def _load_frame(seq: RGBDSequence, i: int) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    from hmdo_geom.fileio import read_image

    color = read_image(seq.color_paths[i])
    depth = cv2.imread(str(seq.depth_paths[i]), cv2.IMREAD_UNCHANGED)
    if depth is None or depth.ndim != 2:
        raise ValueError(f"{seq.depth_paths[i]}: unreadable or not a single-channel depth image")
    if depth.shape != color.shape[:2]:
        raise ValueError(f"{seq.depth_paths[i]}: depth {depth.shape} and colour {color.shape[:2]} differ in size")
    return np.ascontiguousarray(color), np.ascontiguousarray(depth.astype(np.uint16))


class _FrameReader:
    """Indexable ``i -> (color, depth)`` view of a sequence (what the pose estimator reads)."""

    def __init__(self, seq: RGBDSequence) -> None:
        self.seq = seq

    def __len__(self) -> int:
        return len(self.seq.color_paths)

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        return _load_frame(self.seq, i)


def chained_odometry_poses(seq: RGBDSequence, options: FuseOptions) -> list[np.ndarray]:
    """cam_from_world per frame by chained RGB-D odometry + point-to-plane ICP (world = first camera).

    Multi-scale hybrid odometry (Open3D tensor pipeline) from the previous frame-to-frame motion, refined by
    point-to-plane ICP: the default :class:`PoseMethod` (deterministic, one pass).
    """
    import open3d as o3d

    o3c = o3d.core
    K = o3c.Tensor(seq.K, o3c.float64)
    method = o3d.t.pipelines.odometry.Method.Hybrid
    crit = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(n) for n in (20, 10, 5)]
    poses = [np.eye(4)]
    prev = None
    velocity = np.eye(4)  # constant-velocity initial guess: the previous frame-to-frame motion
    for i in range(len(seq.color_paths)):
        c, d = _load_frame(seq, i)
        cur = o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(c), o3d.t.geometry.Image(d))
        if prev is not None:
            init = o3c.Tensor(velocity, o3c.float64)
            try:
                res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                    cur, prev, K, init, seq.depth_scale, options.depth_max, crit, method)
                s = res.transformation.numpy()
                ok = res.fitness > 0
            except RuntimeError as exc:  # pragma: no cover - depends on the data
                log.warning("odometry %d→%d failed (%s); keeping the previous pose", i, i - 1, exc)
                s, ok = np.eye(4), False
            s = _icp_refine(cur, prev, seq, options, s)
            if not ok:
                log.warning("odometry %d→%d: no correspondences", i, i - 1)
            velocity = s if ok else np.eye(4)
            poses.append(np.linalg.inv(s) @ poses[-1])
        prev = cur
    return poses


def _icp_refine(src, dst, seq: RGBDSequence, options: FuseOptions, init: np.ndarray) -> np.ndarray:
    import open3d as o3d

    o3c = o3d.core
    K = o3c.Tensor(seq.K, o3c.float64)

    def cloud(rgbd):
        pc = o3d.t.geometry.PointCloud.create_from_depth_image(rgbd.depth, K, depth_scale=seq.depth_scale,
                                                               depth_max=options.depth_max, stride=2)
        pc = pc.voxel_down_sample(options.voxel_size * 2).to_legacy()
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=options.voxel_size * 8, max_nn=30))
        return pc

    a, b = cloud(src), cloud(dst)
    if len(a.points) < 50 or len(b.points) < 50:
        return init
    reg = o3d.pipelines.registration.registration_icp(
        a, b, options.voxel_size * 4, init, o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
    return reg.transformation if reg.fitness > 0.3 else init


def estimate_poses(seq: RGBDSequence, options: FuseOptions, *, progress=None):
    """Estimate cam_from_world per frame (world = first camera) by ``options.pose_method``.

    ``chained`` (default): :func:`chained_odometry_poses`; ``pose-graph``:
    :func:`template_builder.odometry.estimate_camera_poses` (loop closures and a pose graph).

    Returns
    -------
    PoseEstimate
        ``cam_from_world`` (pose graph with loop closures when ``options.poses.loop_closure``), the chained
        odometry and a report.
    """
    from template_builder.odometry import PoseEstimate, estimate_camera_poses

    if PoseMethod(options.pose_method) is PoseMethod.CHAINED:
        poses = chained_odometry_poses(seq, options)
        return PoseEstimate(cam_from_world=poses, odometry_cam_from_world=poses, report={"method": "chained"})
    return estimate_camera_poses(_FrameReader(seq), seq.K, seq.depth_scale, options.depth_max, options.poses,
                                 progress=progress)


def _isolate(mesh: TriMesh, poses: list[np.ndarray], options: FuseOptions) -> tuple[TriMesh, np.ndarray | None]:
    from template_builder.repair import compact_vertices, largest_component_faces

    v, f = mesh.vertices, mesh.faces
    keep = np.ones(len(v), dtype=bool)
    if options.crop_min is not None:
        keep &= np.all(v >= np.asarray(options.crop_min), axis=1)
    if options.crop_max is not None:
        keep &= np.all(v <= np.asarray(options.crop_max), axis=1)
    plane = None
    if options.remove_plane and len(v) > 100:
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(v))
        model, inl = pc.segment_plane(options.plane_distance, 3, 500)
        n = np.asarray(model[:3], dtype=np.float64)
        dd = float(model[3]) / np.linalg.norm(n)
        n = n / np.linalg.norm(n)
        centres = np.array([(-p[:3, :3].T @ p[:3, 3]) for p in poses])
        if np.mean(centres @ n + dd) < 0:
            n, dd = -n, -dd
        if len(inl) > 0.1 * len(v):
            keep &= v @ n + dd > options.plane_distance
            plane = np.append(n, dd)
    fk = f[keep[f].all(axis=1)]
    if len(fk) == 0:
        return TriMesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=np.int64)), plane
    cols = mesh.vertex_colors
    if options.keep_largest:
        fk = fk[largest_component_faces(v, fk)]
    used = np.zeros(len(v), dtype=bool)
    used[fk.reshape(-1)] = True
    vv, ff = compact_vertices(v, fk)
    return TriMesh(vertices=vv, faces=ff, vertex_colors=None if cols is None else cols[used]), plane


def fuse_rgbd(seq: RGBDSequence, options: FuseOptions | None = None, *, progress=None,
              pose_progress=None) -> FuseResult:
    """TSDF-fuse ``seq`` into a coarse coloured mesh and isolate the object (module docstring).

    ``progress(i, n)`` is called after each integrated frame, ``pose_progress(done, total)`` after each
    registered frame pair when the poses are estimated.
    """
    import open3d as o3d

    o3c = o3d.core
    opts = options or FuseOptions()
    t0 = time.perf_counter()
    pose_report: dict = {}
    if opts.use_poses and seq.cam_from_world is not None:
        poses, source = [np.asarray(p, dtype=np.float64) for p in seq.cam_from_world], "given"
    else:
        est = estimate_poses(seq, opts, progress=pose_progress)
        poses, source, pose_report = est.cam_from_world, "estimated", est.report
    t_pose = time.perf_counter() - t0
    dev = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight", "color"),
                                        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
                                        attr_channels=((1), (1), (3)), voxel_size=opts.voxel_size,
                                        block_resolution=8, block_count=opts.block_count, device=dev)
    K = o3c.Tensor(seq.K, o3c.float64)
    t1 = time.perf_counter()
    n = len(seq.color_paths)
    for i in range(n):
        c, d = _load_frame(seq, i)
        d = d.copy()
        d[d < opts.depth_min * seq.depth_scale] = 0
        depth = o3d.t.geometry.Image(d).to(dev)
        color = o3d.t.geometry.Image(c).to(dev)
        ext = o3c.Tensor(poses[i], o3c.float64)
        blocks = vbg.compute_unique_block_coordinates(depth, K, ext, seq.depth_scale, opts.depth_max)
        vbg.integrate(blocks, depth, color, K, K, ext, seq.depth_scale, opts.depth_max)
        if progress:
            progress(i + 1, n)
    t_int = time.perf_counter() - t1
    t2 = time.perf_counter()
    m = vbg.extract_triangle_mesh(weight_threshold=opts.weight_threshold)
    v = m.vertex.positions.numpy().astype(np.float64)
    f = m.triangle.indices.numpy().astype(np.int64) if "indices" in m.triangle else np.zeros((0, 3), np.int64)
    col = None
    if "colors" in m.vertex:
        c = m.vertex.colors.numpy().astype(np.float64)
        col = np.clip(np.round(c * (255.0 if c.max(initial=0) <= 1.0 + 1e-6 else 1.0)), 0, 255).astype(np.uint8)
    raw = TriMesh(vertices=v, faces=f, vertex_colors=col)
    t_ext = time.perf_counter() - t2
    t3 = time.perf_counter()
    reason = ""
    if len(f) == 0:
        iso, plane, reason = raw, None, f"TSDF extracted no surface (weight_threshold {opts.weight_threshold})"
    else:
        iso, plane = _isolate(raw, poses, opts)
        if len(iso.faces) == 0:
            reason = "nothing left after cropping and table removal"
    timings = {"poses": t_pose, "integrate": t_int, "extract": t_ext, "isolate": time.perf_counter() - t3,
               "per_frame": t_int / max(n, 1), "frames": n}
    log.info("fused %d frames (%s poses): %d vertices raw, %d isolated", n, source, len(v), len(iso.vertices))
    return FuseResult(mesh=iso, raw_mesh=raw, cam_from_world=poses, pose_source=source, timings_s=timings,
                      plane=plane, reason=reason, pose_report=pose_report)
