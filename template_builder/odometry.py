"""Camera poses of an RGB-D scan: pairwise registration, loop closures and a pose graph (Open3D).

Every pair ``(s, t)`` of frames is registered from a few initial guesses and the best-verified one is kept:

1. Open3D's hybrid RGB-D odometry (``compute_rgbd_odometry`` with ``RGBDOdometryJacobianFromHybridTerm``,
   photometric + depth terms, coarse-to-fine image pyramid), started from the identity and, for consecutive
   frames, from the previous motion (constant velocity);
2. a global guess from FPFH features matched by a seeded RANSAC (wide baselines, e.g. five frames of a room);
3. each guess refined by multi-scale coloured ICP (Park, Zhou and Koltun 2017) on voxel-downsampled clouds.

The candidates, the raw odometry included, are scored on the finest clouds (fraction of source points within
``verify_voxels`` voxels of the target, then inlier RMSE), so the refined pose replaces Open3D's only when it
fits the data better. Consecutive pairs give the odometry edges of a pose graph; non-consecutive pairs whose
predicted views overlap (optical axes within ``loop_max_angle_deg``) are registered the same way and, when
verified (fitness and inlier RMSE), added as uncertain loop-closure edges. The graph is optimised with
Levenberg–Marquardt (``global_optimization``, line-process pruning of wrong loops) before integration.

Conventions: an edge's transformation is ``cam_t_from_cam_s`` (maps source points into the target camera);
a pose-graph node holds ``world_from_cam``; the world is the first camera; all distances in metres.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class PoseOptions:
    """Settings of :func:`estimate_camera_poses` (the CLI reuses the defaults).

    Attributes
    ----------
    odometry_iterations : tuple of int
        Gauss–Newton iterations per image-pyramid level of the hybrid RGB-D odometry (coarse to fine).
    depth_diff_max : float, metres
        Largest depth difference of an odometry correspondence (Open3D's default 0.03).
    voxel_m : float or None, metres
        Finest ICP voxel; None: the median measured depth of the first frame / 100 (5 mm at 0.5 m, 2 cm at 2 m).
    icp_scales : tuple of float
        Coloured-ICP voxel sizes, coarse to fine, in units of ``voxel_m``; the correspondence distance of a
        level is 1.5 of its voxel.
    icp_iterations : tuple of int
        Coloured-ICP iterations per level (same length as ``icp_scales``).
    refine : bool
        Refine the best odometry result by coloured ICP (always: on a 32-frame pig orbit hybrid odometry
        converged 88 mm / 9° off for one pair and verified at fitness 0.71, where ICP from it reached 0.86
        and the right pose; refining only below a fitness let that pair through and bent the whole orbit).
    global_init : bool
        Try an FPFH + RANSAC guess (wide baselines) when odometry verifies below ``global_below_fitness``.
    global_below_fitness : float
    replace_margin : float
        A refined or global candidate replaces the odometry result only when its fitness is higher by this much.
    verify_voxels : float
        Verification depth tolerance, in finest voxels (:func:`verify`).
    verify_intensity : float
        Verification intensity tolerance, intensities in [0, 1].
    loop_closure : bool
        Add verified non-consecutive edges and optimise the pose graph.
    loop_min_gap : int
        Smallest index gap of a loop-closure pair.
    loop_max_angle_deg : float, degrees
        Largest angle between the predicted optical axes of a loop-closure pair.
    loop_max_per_frame : int
        At most this many loop-closure candidates per frame (the largest index gaps first).
    loop_max_pairs : int
        At most this many loop-closure candidates in all (the largest index gaps first).
    loop_min_fitness : float
        Least fitness of an accepted loop-closure edge.
    loop_max_rmse_voxels : float
        Largest inlier RMSE of an accepted loop-closure edge, in finest voxels.
    loop_max_deviation_m, loop_max_deviation_deg : float, metres and degrees
        Largest disagreement of an accepted loop-closure edge with the chained odometry's prediction (the
        drift the odometry may have accumulated; raise them for long scans).
    preference_loop_closure : float
        Open3D's weight of loop-closure against odometry edges.
    edge_prune_threshold : float
        Loop edges whose line-process weight falls below are pruned (Choi, Zhou and Koltun 2015).
    seed : int
        Seed of the FPFH RANSAC (:func:`ransac_rigid`).
    """

    odometry_iterations: tuple[int, ...] = (20, 10, 5)
    depth_diff_max: float = 0.03
    voxel_m: float | None = None
    icp_scales: tuple[float, ...] = (4.0, 2.0, 1.0)
    icp_iterations: tuple[int, ...] = (50, 30, 14)
    refine: bool = True
    global_init: bool = True
    global_below_fitness: float = 0.5
    replace_margin: float = 0.05
    verify_voxels: float = 1.5
    verify_intensity: float = 0.1
    loop_closure: bool = True
    loop_min_gap: int = 2
    loop_max_angle_deg: float = 40.0
    loop_max_per_frame: int = 2
    loop_max_pairs: int = 32
    loop_min_fitness: float = 0.3
    loop_max_rmse_voxels: float = 0.8
    loop_max_deviation_m: float = 0.1
    loop_max_deviation_deg: float = 10.0
    preference_loop_closure: float = 1.0
    edge_prune_threshold: float = 0.25
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.icp_scales) != len(self.icp_iterations) or not self.icp_scales:
            raise ValueError(f"PoseOptions.icp_scales/icp_iterations: got {len(self.icp_scales)} and "
                             f"{len(self.icp_iterations)} levels, expected the same number (> 0)")
        if self.voxel_m is not None and not self.voxel_m > 0:
            raise ValueError(f"PoseOptions.voxel_m: got {self.voxel_m}, expected > 0 or None")
        if self.loop_min_gap < 2:
            raise ValueError(f"PoseOptions.loop_min_gap: got {self.loop_min_gap}, expected >= 2")


@dataclass(frozen=True, kw_only=True)
class PairRegistration:
    """One registered frame pair.

    Attributes
    ----------
    source, target : int, frame indices
    target_from_source : (4, 4) float64, metres
    information : (6, 6) float64, from the point correspondences
    fitness : float, share of source points verified
    inlier_rmse : float, metres
    method : str, the winning guess (``odometry``, ``odometry+icp``, ``global+icp``, …)
    """

    source: int
    target: int
    target_from_source: np.ndarray
    information: np.ndarray
    fitness: float
    inlier_rmse: float
    method: str


@dataclass(frozen=True, kw_only=True)
class PoseEstimate:
    """Outcome of :func:`estimate_camera_poses`.

    Attributes
    ----------
    cam_from_world : list of (4, 4) float64, world = first camera, metres
    odometry_cam_from_world : list of (4, 4) float64, the chained consecutive edges before the pose graph
    edges : list of PairRegistration, odometry then accepted loop closures
    report : dict, counts (loop candidates, accepted, kept after pruning), voxel, methods
    """

    cam_from_world: list[np.ndarray]
    odometry_cam_from_world: list[np.ndarray]
    edges: list[PairRegistration] = field(default_factory=list)
    report: dict = field(default_factory=dict)


@dataclass(kw_only=True)
class Frame:
    """One prepared RGB-D frame: Open3D images and clouds (camera frame, metres)."""

    rgbd: object | None
    clouds: list  # one legacy PointCloud (colours, normals) per ICP level, coarse to fine
    depth_m: np.ndarray  # (H, W) float64, metres, 0 = none
    gray: np.ndarray  # (H, W) float64 intensity in [0, 1]
    K: np.ndarray  # (3, 3) pixels
    fpfh: object | None = None


# --------------------------------------------------------------------------- geometry helpers (pure numpy)
def rotation_angle_rad(R: np.ndarray) -> float:
    """Angle of the rotation ``R`` (3, 3), radians."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def relative_pose_error(est_b_from_a: np.ndarray, true_b_from_a: np.ndarray) -> tuple[float, float]:
    """Translation (metres) and rotation (radians) of ``true⁻¹ · est`` for one relative motion (4, 4)."""
    e = np.linalg.inv(true_b_from_a) @ est_b_from_a
    return float(np.linalg.norm(e[:3, 3])), rotation_angle_rad(e[:3, :3])


def consecutive_errors(est_cam_from_world: list[np.ndarray], true_cam_from_world: list[np.ndarray]) -> np.ndarray:
    """Relative pose error of each consecutive pair, (N-1, 2): translation metres, rotation radians."""
    out = []
    for i in range(len(est_cam_from_world) - 1):
        est = est_cam_from_world[i] @ np.linalg.inv(est_cam_from_world[i + 1])
        true = true_cam_from_world[i] @ np.linalg.inv(true_cam_from_world[i + 1])
        out.append(relative_pose_error(est, true))
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def loop_drift(est_cam_from_world: list[np.ndarray], true_cam_from_world: list[np.ndarray]) -> tuple[float, float]:
    """Error of the motion from the last to the first camera (metres, radians): the drift round the loop."""
    est = est_cam_from_world[0] @ np.linalg.inv(est_cam_from_world[-1])
    true = true_cam_from_world[0] @ np.linalg.inv(true_cam_from_world[-1])
    return relative_pose_error(est, true)


def camera_centres(cam_from_world: list[np.ndarray]) -> np.ndarray:
    """Camera centres in the world, (N, 3) metres."""
    return np.array([-p[:3, :3].T @ p[:3, 3] for p in cam_from_world]).reshape(-1, 3)


def rigid_align(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``dst_from_src`` (4, 4): the least-squares rigid motion (no scale, Kabsch) mapping points (N, 3) onto dst."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.sign(np.linalg.det(u @ vt))
    R = u @ np.diag([1.0, 1.0, d]) @ vt
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, md - R @ ms
    return out


def absolute_trajectory_error(est_cam_from_world: list[np.ndarray], true_cam_from_world: list[np.ndarray]
                              ) -> tuple[float, np.ndarray]:
    """RMS camera-centre error after the best rigid alignment (metres) and ``true_world_from_est_world`` (4, 4)."""
    a, b = camera_centres(est_cam_from_world), camera_centres(true_cam_from_world)
    T = rigid_align(a, b)
    r = a @ T[:3, :3].T + T[:3, 3] - b
    return float(np.sqrt((r ** 2).sum(axis=1).mean())), T


def chain_poses(cam_t_from_cam_s: list[np.ndarray]) -> list[np.ndarray]:
    """cam_from_world per frame from consecutive motions ``cam_i_from_cam_{i+1}`` (world = first camera)."""
    poses = [np.eye(4)]
    for m in cam_t_from_cam_s:
        poses.append(np.linalg.inv(m) @ poses[-1])
    return poses


def loop_candidates(cam_from_world: list[np.ndarray], options: PoseOptions) -> list[tuple[int, int]]:
    """Non-consecutive pairs ``(s, t)``, t < s, whose predicted optical axes are within the angle limit.

    Per source frame, at most ``loop_max_per_frame`` targets, and at most ``loop_max_pairs`` in all, the largest
    index gaps first (they constrain drift most); pairs are returned in increasing source index.
    """
    axes = np.array([p[2, :3] for p in cam_from_world])  # optical axis (camera z) in world coordinates
    cos_max = np.cos(np.radians(options.loop_max_angle_deg))
    pairs = []
    for s in range(len(axes)):
        ts = [t for t in range(s - options.loop_min_gap + 1) if axes[s] @ axes[t] >= cos_max]
        pairs += [(s, t) for t in ts[:options.loop_max_per_frame]]
    pairs = sorted(pairs, key=lambda st: st[1] - st[0])[:options.loop_max_pairs]
    return sorted(pairs)


# --------------------------------------------------------------------------- Open3D pieces
def auto_voxel(depth: np.ndarray, depth_scale: float) -> float:
    """Finest ICP voxel (metres) for a depth image (H, W) in ``depth_scale`` units per metre: median depth / 100."""
    z = depth[depth > 0].astype(np.float64) / depth_scale
    return float(np.clip(np.median(z) / 100.0, 0.002, 0.05)) if len(z) else 0.01


def prepare_frame(color: np.ndarray, depth: np.ndarray, K: np.ndarray, depth_scale: float, depth_max: float,
                  voxel: float, options: PoseOptions, *, keep_rgbd: bool = True) -> Frame:
    """Open3D images and multi-scale clouds of one frame.

    Parameters
    ----------
    color : (H, W, 3) uint8
    depth : (H, W) uint16, ``depth_scale`` units per metre, 0 = none
    K : (3, 3) float64, pixels
    depth_max : float, metres
    voxel : float, metres, finest ICP voxel
    """
    import open3d as o3d

    h, w = depth.shape
    intr = pinhole(K, (w, h))
    col, dep = o3d.geometry.Image(np.ascontiguousarray(color)), o3d.geometry.Image(np.ascontiguousarray(depth))
    gray = o3d.geometry.RGBDImage.create_from_color_and_depth(col, dep, depth_scale=depth_scale,
                                                              depth_trunc=depth_max, convert_rgb_to_intensity=True)
    rgb = o3d.geometry.RGBDImage.create_from_color_and_depth(col, dep, depth_scale=depth_scale,
                                                             depth_trunc=depth_max, convert_rgb_to_intensity=False)
    full = o3d.geometry.PointCloud.create_from_rgbd_image(rgb, intr)
    clouds = []
    for s in options.icp_scales:
        v = voxel * s
        pc = full.voxel_down_sample(v)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * v, max_nn=30))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        clouds.append(pc)
    z = depth.astype(np.float64) / depth_scale
    z[z > depth_max] = 0.0
    inten = color.astype(np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0
    return Frame(rgbd=gray if keep_rgbd else None, clouds=clouds, depth_m=z, gray=inten, K=np.asarray(K, float))


def pinhole(K: np.ndarray, size_wh: tuple[int, int]):
    """Open3D ``PinholeCameraIntrinsic`` of ``K`` (3, 3) pixels for an image ``size_wh``."""
    import open3d as o3d

    w, h = size_wh
    return o3d.camera.PinholeCameraIntrinsic(int(w), int(h), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                                             float(K[1, 2]))


def rgbd_odometry(src: Frame, dst: Frame, intrinsic, init: np.ndarray, depth_max: float,
                  options: PoseOptions) -> np.ndarray | None:
    """Open3D hybrid RGB-D odometry ``dst_from_src`` (4, 4) from ``init``; None when it fails."""
    import open3d as o3d

    odo = o3d.pipelines.odometry
    levels = o3d.utility.IntVector(list(options.odometry_iterations))
    opt = odo.OdometryOption(iteration_number_per_pyramid_level=levels,
                             depth_diff_max=options.depth_diff_max, depth_min=0.0, depth_max=depth_max)
    ok, T, _ = odo.compute_rgbd_odometry(src.rgbd, dst.rgbd, intrinsic, init,
                                         odo.RGBDOdometryJacobianFromHybridTerm(), opt)
    return np.asarray(T) if ok else None


def colored_icp(src: Frame, dst: Frame, init: np.ndarray, voxel: float, options: PoseOptions) -> np.ndarray:
    """Multi-scale coloured ICP ``dst_from_src`` (4, 4) from ``init`` (levels that fail keep the previous pose)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    T = np.asarray(init, dtype=np.float64)
    for a, b, s, n in zip(src.clouds, dst.clouds, options.icp_scales, options.icp_iterations, strict=True):
        if len(a.points) < 30 or len(b.points) < 30:
            continue
        try:
            r = reg.registration_colored_icp(a, b, 1.5 * voxel * s, T, reg.TransformationEstimationForColoredICP(),
                                             reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                                                        max_iteration=n))
        except RuntimeError as exc:  # too few correspondences at this level
            log.debug("coloured ICP level %.4g m: %s", voxel * s, exc)
            continue
        if r.fitness > 0:
            T = np.asarray(r.transformation)
    return T


def feature_matches(src_features: np.ndarray, dst_features: np.ndarray) -> np.ndarray:
    """(M, 2) int64 mutual nearest neighbours ``(source, target)`` in feature space, by source index.

    Parameters
    ----------
    src_features, dst_features : (Ns, D), (Nt, D) float64, one descriptor (e.g. FPFH, D = 33) per point
    """
    from scipy.spatial import cKDTree

    if len(src_features) == 0 or len(dst_features) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    _, st = cKDTree(dst_features).query(src_features)
    _, ts = cKDTree(src_features).query(dst_features)
    s = np.nonzero(ts[st] == np.arange(len(src_features)))[0]
    return np.stack([s, st[s]], axis=1).astype(np.int64)


def kabsch_batch(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(B, 4, 4) least-squares rigid motions mapping each point set ``p[b]`` (B, K, 3) onto ``q[b]`` (metres)."""
    mp, mq = p.mean(axis=1, keepdims=True), q.mean(axis=1, keepdims=True)
    u, _, vt = np.linalg.svd(np.einsum("bki,bkj->bij", q - mq, p - mp))
    d = np.sign(np.linalg.det(u @ vt))
    D = np.tile(np.eye(3), (len(p), 1, 1))
    D[:, 2, 2] = d
    R = u @ D @ vt
    out = np.tile(np.eye(4), (len(p), 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = mq[:, 0] - np.einsum("bij,bj->bi", R, mp[:, 0])
    return out


def ransac_rigid(p: np.ndarray, q: np.ndarray, inlier_m: float, *, n_hypotheses: int = 20000,
                 edge_similarity: float = 0.9, seed: int = 0, batch: int = 512) -> tuple[np.ndarray | None, int]:
    """``q_from_p`` (4, 4) by RANSAC over putative matches ``p[i] ↔ q[i]`` (M, 3) metres; deterministic.

    Three-point samples drawn from ``numpy.random.default_rng(seed)``; a sample passes when its edge lengths
    agree within ``edge_similarity`` (Open3D's ``CorrespondenceCheckerBasedOnEdgeLength``); the hypothesis
    with the most matches within ``inlier_m`` wins (ties: the first drawn) and is refitted to its inliers.
    Unlike Open3D's multi-threaded RANSAC, the result does not depend on thread scheduling.

    Returns
    -------
    q_from_p : (4, 4) float64 or None (fewer than 3 matches, or no sample passed)
    n_inliers : int
    """
    m = len(p)
    if m < 3:
        return None, 0
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, m, size=(n_hypotheses, 3))
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])]
    lp = np.linalg.norm(p[idx] - p[np.roll(idx, 1, axis=1)], axis=2)
    lq = np.linalg.norm(q[idx] - q[np.roll(idx, 1, axis=1)], axis=2)
    ok = np.all((lp >= edge_similarity * lq) & (lq >= edge_similarity * lp), axis=1) & (lp.min(axis=1) > 0)
    idx = idx[ok]
    if len(idx) == 0:
        return None, 0
    best_T, best_n = None, -1
    for a in range(0, len(idx), batch):
        T = kabsch_batch(p[idx[a:a + batch]], q[idx[a:a + batch]])
        r = np.einsum("bij,mj->bmi", T[:, :3, :3], p) + T[:, None, :3, 3] - q[None]
        n_in = ((r ** 2).sum(axis=2) <= inlier_m ** 2).sum(axis=1)
        k = int(np.argmax(n_in))
        if n_in[k] > best_n:
            best_T, best_n = T[k], int(n_in[k])
    inl = ((p @ best_T[:3, :3].T + best_T[:3, 3] - q) ** 2).sum(axis=1) <= inlier_m ** 2
    if inl.sum() >= 3:
        best_T = kabsch_batch(p[inl][None], q[inl][None])[0]
    return best_T, best_n


def global_guess(src: Frame, dst: Frame, voxel: float, options: PoseOptions) -> np.ndarray | None:
    """FPFH + RANSAC ``dst_from_src`` (4, 4) on the coarsest clouds; None when it finds nothing.

    FPFH features (Open3D) matched mutually, then :func:`ransac_rigid` seeded with ``options.seed``: the same
    frames give the same guess in every run (Open3D's own RANSAC does not, even seeded, on several threads).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    v = voxel * options.icp_scales[0]
    for f, pc in ((src, src.clouds[0]), (dst, dst.clouds[0])):
        if f.fpfh is None:
            f.fpfh = reg.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * v, max_nn=100))
    if len(src.clouds[0].points) < 30 or len(dst.clouds[0].points) < 30:
        return None
    match = feature_matches(np.asarray(src.fpfh.data).T, np.asarray(dst.fpfh.data).T)
    p, q = np.asarray(src.clouds[0].points)[match[:, 0]], np.asarray(dst.clouds[0].points)[match[:, 1]]
    T, n_in = ransac_rigid(p, q, 1.5 * v, seed=options.seed)
    return T if T is not None and n_in >= 3 else None


def verify(src: Frame, dst: Frame, T: np.ndarray, voxel: float, options: PoseOptions) -> tuple[float, float]:
    """Projective check of ``dst_from_src`` ``T``: fitness and depth RMSE of the inliers (metres).

    The source's finest cloud is moved into the target camera and projected; a point is an inlier when the
    target measured a depth within ``verify_voxels`` voxels of it and an intensity within
    ``verify_intensity`` of its own. Fitness = inliers / source points. Unlike a nearest-neighbour check,
    this tells a slide along the table (geometrically self-consistent) from the right pose.
    """
    pts = np.asarray(src.clouds[-1].points)
    if len(pts) == 0:
        return 0.0, 0.0
    gray = np.asarray(src.clouds[-1].colors) @ np.array([0.299, 0.587, 0.114])
    q = pts @ T[:3, :3].T + T[:3, 3]
    z = q[:, 2]
    h, w = dst.depth_m.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(dst.K[0, 0] * q[:, 0] / z + dst.K[0, 2])
        v = np.round(dst.K[1, 1] * q[:, 1] / z + dst.K[1, 2])
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    ui, vi = u[inside].astype(np.int64), v[inside].astype(np.int64)
    dz = np.abs(dst.depth_m[vi, ui] - z[inside])
    ok = (dst.depth_m[vi, ui] > 0) & (dz < options.verify_voxels * voxel)
    ok &= np.abs(dst.gray[vi, ui] - gray[inside]) < options.verify_intensity
    rmse = float(np.sqrt(np.mean(dz[ok] ** 2))) if ok.any() else 0.0
    return float(ok.sum() / len(pts)), rmse


def information(src: Frame, dst: Frame, T: np.ndarray, voxel: float, options: PoseOptions) -> np.ndarray:
    """6x6 information matrix of ``dst_from_src`` ``T`` from the finest clouds' correspondences."""
    import open3d as o3d

    return np.asarray(o3d.pipelines.registration.get_information_matrix_from_point_clouds(
        src.clouds[-1], dst.clouds[-1], options.verify_voxels * voxel, T))


def register_pair(s: int, t: int, src: Frame, dst: Frame, guesses: dict[str, np.ndarray], intrinsic,
                  depth_max: float, voxel: float, options: PoseOptions) -> PairRegistration:
    """Register frame ``s`` into frame ``t`` from the named guesses (module docstring).

    ``guesses`` maps a name to a ``cam_t_from_cam_s`` (4, 4) guess. Hybrid odometry runs from each (the
    best-verified result is the reference); a coloured ICP refinement of it and, when the reference verifies
    poorly (fitness below ``global_below_fitness``), a refined FPFH + RANSAC guess replace it only when their
    fitness is higher by ``replace_margin`` (ICP optimises nearly the verified quantity, so a tie is no evidence).
    """
    odo: dict[str, np.ndarray] = {}
    for name, g in guesses.items():
        T = rgbd_odometry(src, dst, intrinsic, g, depth_max, options) if src.rgbd is not None else None
        odo[f"odometry({name})"] = g if T is None else T
    scored = {k: verify(src, dst, T, voxel, options) for k, T in odo.items()}
    best = max(scored, key=lambda k: (scored[k][0], -scored[k][1]))
    cands = dict(odo)
    poor = scored[best][0] < options.global_below_fitness
    if options.refine:
        cands[f"icp({best})"] = colored_icp(src, dst, odo[best], voxel, options)
    if options.global_init and poor:
        G = global_guess(src, dst, voxel, options)
        if G is not None:
            cands["icp(global)"] = colored_icp(src, dst, G, voxel, options)
    for k in [k for k in cands if k not in scored]:  # insertion order: the same choice in every run
        scored[k] = verify(src, dst, cands[k], voxel, options)
        if scored[k][0] > scored[best][0] + options.replace_margin:
            best = k
    T = cands[best]
    fit, rmse = scored[best]
    log.debug("pair %d→%d: %s → %s", s, t, ", ".join(f"{k} {f:.3f}/{r * 1e3:.2f}mm" for k, (f, r) in scored.items()),
              best)
    return PairRegistration(source=s, target=t, target_from_source=T,
                            information=information(src, dst, T, voxel, options), fitness=fit, inlier_rmse=rmse,
                            method=best)


# --------------------------------------------------------------------------- the whole scan
def optimise_pose_graph(n_frames: int, edges: list[PairRegistration], init_cam_from_world: list[np.ndarray],
                        voxel: float, options: PoseOptions) -> tuple[list[np.ndarray], int]:
    """Levenberg–Marquardt pose-graph optimisation; returns cam_from_world per frame and the edges kept.

    Consecutive edges are certain, the others uncertain (line process, pruned below ``edge_prune_threshold``).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    g = reg.PoseGraph()
    for p in init_cam_from_world:
        g.nodes.append(reg.PoseGraphNode(np.linalg.inv(p)))  # node pose: world_from_cam
    for e in edges:
        g.edges.append(reg.PoseGraphEdge(e.source, e.target, e.target_from_source, e.information,
                                         uncertain=abs(e.source - e.target) != 1))
    opt = reg.GlobalOptimizationOption(max_correspondence_distance=options.verify_voxels * voxel,
                                       edge_prune_threshold=options.edge_prune_threshold,
                                       preference_loop_closure=options.preference_loop_closure, reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(g, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), opt)
    w0 = np.asarray(g.nodes[0].pose)
    poses = [np.linalg.inv(np.asarray(nd.pose)) @ w0 for nd in g.nodes]  # re-anchor: world = first camera
    assert len(poses) == n_frames
    return poses, len(g.edges)


def estimate_camera_poses(frames, K: np.ndarray, depth_scale: float, depth_max: float,
                          options: PoseOptions | None = None, *, progress=None) -> PoseEstimate:
    """cam_from_world of every frame of a scan (module docstring).

    Parameters
    ----------
    frames : sequence of ((H, W, 3) uint8, (H, W) uint16)
        Colour and depth per frame, or a callable ``i -> (color, depth)`` together with ``len``: anything
        indexable; frames are read once, in order.
    K : (3, 3) float64, pixels
    depth_scale : float, depth units per metre
    depth_max : float, metres; farther depths are ignored
    progress : callable (done, total) or None
        Called after each registered pair (the total grows once the loop candidates are known).
    """
    opts = options or PoseOptions()
    n = len(frames)
    prepared: list[Frame] = []
    odo: list[PairRegistration] = []
    voxel = opts.voxel_m
    intrinsic = None
    velocity = np.eye(4)
    for i in range(n):
        c, d = frames[i]
        if voxel is None:
            voxel = auto_voxel(d, depth_scale)
            log.info("pose estimation: ICP voxel %.4g m (median depth / 100)", voxel)
        intrinsic = intrinsic or pinhole(K, (d.shape[1], d.shape[0]))
        prepared.append(prepare_frame(c, d, K, depth_scale, depth_max, voxel, opts))
        if i > 0:
            guesses = {"identity": np.eye(4)}
            if not np.allclose(velocity, np.eye(4)):
                guesses["velocity"] = velocity
            e = register_pair(i, i - 1, prepared[i], prepared[i - 1], guesses, intrinsic, depth_max, voxel, opts)
            odo.append(e)
            velocity = e.target_from_source
            if progress:
                progress(i, n - 1)
    chained = chain_poses([e.target_from_source for e in odo])
    report = {"voxel_m": voxel, "odometry_methods": [e.method for e in odo],
              "odometry_fitness": [e.fitness for e in odo]}
    if not opts.loop_closure or n < 3:
        return PoseEstimate(cam_from_world=chained, odometry_cam_from_world=chained, edges=odo, report=report)
    loops = loop_edges(prepared, chained, intrinsic, depth_max, voxel, opts, progress=progress, done=n - 1)
    poses, kept = optimise_pose_graph(n, odo + loops, chained, voxel, opts)
    report.update({"loop_candidates": len(loop_candidates(chained, opts)), "loop_accepted": len(loops),
                   "edges_after_pruning": kept, "edges_before_pruning": len(odo) + len(loops)})
    log.info("pose graph: %d odometry + %d loop-closure edges (%d kept after pruning)", len(odo), len(loops), kept)
    return PoseEstimate(cam_from_world=poses, odometry_cam_from_world=chained, edges=odo + loops, report=report)


def loop_edges(prepared: list[Frame], cam_from_world: list[np.ndarray], intrinsic, depth_max: float, voxel: float,
               options: PoseOptions, *, progress=None, done: int = 0) -> list[PairRegistration]:
    """Register the loop-closure candidates from the predicted motion; keep the verified ones.

    Verified: fitness and inlier RMSE within the limits, and within ``loop_max_deviation_m`` /
    ``loop_max_deviation_deg`` of the chained odometry's prediction (an orbit's wrong loop, "both views
    see the doll in the middle of the table", fits the data fairly well but contradicts the odometry).
    """
    pairs = loop_candidates(cam_from_world, options)
    out = []
    for k, (s, t) in enumerate(pairs):
        guess = cam_from_world[t] @ np.linalg.inv(cam_from_world[s])
        e = register_pair(s, t, prepared[s], prepared[t], {"predicted": guess}, intrinsic, depth_max, voxel,
                          options)
        dt, dr = relative_pose_error(e.target_from_source, guess)
        if (e.fitness >= options.loop_min_fitness and e.inlier_rmse <= options.loop_max_rmse_voxels * voxel
                and dt <= options.loop_max_deviation_m and dr <= np.radians(options.loop_max_deviation_deg)):
            out.append(e)
        else:
            log.debug("loop %d→%d rejected: fitness %.3f, rmse %.2f mm, %.1f mm / %.2f° from the odometry", s, t,
                      e.fitness, e.inlier_rmse * 1e3, dt * 1e3, np.degrees(dr))
        if progress:
            progress(done + k + 1, done + len(pairs))
    return out
