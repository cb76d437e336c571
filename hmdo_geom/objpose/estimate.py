"""One frame's object pose from multi-view masks: :func:`estimate_pose` (paper §4.2, Eq. 5–6).

The search runs coarse to fine: the genetic search (or CMA-ES) scores silhouettes on pixel rays at
``coarse_scale`` (then ``search_scale``) of the resolution of a ``level_width``-pixel-wide mask, an
optional Nelder–Mead refinement at ``refine_scale``, and the reported ``miou`` is measured at the
masks' own resolution (scale 1), exactly (every pixel of the posed template's projected box).
Only each view's region of interest is cast: the mask's bounding box grown by ``roi_margin``, united
with the previous pose's projection.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np
from scipy.spatial.transform import Rotation

from hmdo_geom.camera import Camera
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.objpose.ga import compose_rotvec, genetic_search, sample_uniform_rotations, triangulate_centroids
from hmdo_geom.objpose.silhouette import SilhouetteRenderer, mask_roi, project_bbox, restrict_to_boundary

logger = logging.getLogger(__name__)

__all__ = ["SearchMethod", "InitDistribution", "PoseSearchOptions", "Pose", "PoseResult", "PoseProblem",
           "estimate_pose", "pose_miou"]


#: half-width (pixels at ``final_scale``) of the silhouette-boundary band the final refinement casts: the
#: refinement's moves (0.5°, 1 mm steps) shift a silhouette by under a pixel at half of 512×384
FINAL_BAND_PX = 4


class SearchMethod(StrEnum):
    GA = "ga"                #: the paper's genetic search
    CMA = "cma"              #: CMA-ES (``cma`` library) from the best of a uniform first generation
    GA_REFINE = "ga+refine"  #: the genetic search, then Nelder–Mead at ``refine_scale``


_SCALES = ("coarse_scale", "search_scale", "tracking_scale", "refine_scale", "tracking_refine_scale", "final_scale")


class InitDistribution(StrEnum):
    UNIFORM = "uniform"  #: U in Table 2
    NORMAL = "normal"    #: O in Table 2


@dataclass(frozen=True, kw_only=True)
class PoseSearchOptions:
    """Parameters of :func:`estimate_pose` (defaults: the paper's 500 × 20 first frame, 250 × 1 later).

    Later frames search 250 candidates for one generation, not the paper's 500: on the synthetic benchmark
    (``benchmarks/object_pose.py``, Table 4) the mIoU and pose errors of 250 × 1 + Nelder–Mead are no worse
    than 500 × 1's, for about 25 % less CPU per tracking frame (half the genetic search's rays); the paper's
    500 remains a setting.

    Attributes
    ----------
    population, iterations : first-frame population size and generations
    tracking_population, tracking_iterations : the same for frames with a previous pose
    method : SearchMethod
    init : InitDistribution of the first generation on a first frame
    coarse_scale, search_scale, refine_scale : ray resolutions relative to the masks (see ``level_width``)
    tracking_refine_scale : resolution of the refinement on frames with a previous pose
    final_scale, final_evaluations : a last Nelder–Mead of ``final_evaluations`` at ``final_scale`` with a
        small simplex (0.5°, 1 mm), on every frame (0 evaluations: none). A silhouette cast at the refinement's
        1/8 or 1/4 resolution quantises the pose to about a coarse pixel (several millimetres at 512×384);
        on plush interaction draws this step cut the later-frame pose error by a quarter to a half
        (``benchmarks/pose_refinement.py``); it casts only the rays near the silhouette's boundary
        (:meth:`PoseProblem.local_loss`), which about doubles a tracking frame's pose search
    tracking_scale : resolution of the search on frames with a previous pose
    level_width : the scales are fractions of a mask this many pixels wide (512: the benchmark's 512×384 views),
        so the search casts about as many rays whatever the masks' resolution (each scale × level_width / W,
        at most 1, for masks W pixels wide); None: fractions of the masks' own width
    coarse_fraction : share of the first-frame generations scored at ``coarse_scale``
    roi_margin, tracking_roi_margin : ROI growth, fraction of the mask box's larger side, on first and later
        frames (later frames also include the previous pose's projection)
    translation_box : half-width (metres) of the first-frame centre box around the triangulated
        mask centroids; None: 0.35 × the template's bounding radius (at least 2 cm)
    rotation_prior_rotvec, rotation_box_deg : None (default) draws first-frame rotations uniformly over
        SO(3); otherwise uniformly within ±rotation_box_deg (axis-angle cube) around the prior
    mutation_rotation_deg, mutation_translation : first-generation mutation half-widths
    tracking_rotation_deg, tracking_translation : half-widths of the population around the previous pose
    shrink : per-generation mutation shrink
    lambda_o : weight of the regulariser on the change from the previous pose (Eq. 5)
    temperature, n_elite : roulette temperature and elites kept
    cma_popsize : CMA-ES population (its generations fill the GA's evaluation budget)
    refine_evaluations, tracking_refine_evaluations : Nelder–Mead evaluations on first and later frames
    min_mask_pixels : views whose mask has fewer pixels are left out of the loss
    flip_check : on a first frame, also search locally around the best pose turned by a half turn about each
        of the template's principal axes and keep the best (a doll's front and back silhouettes are close:
        the flipped pose is the search's typical local optimum, Fig. 10 of the paper)
    flip_population, flip_iterations : the local searches of the flip check
    flip_coarse_fraction : share of their generations scored at ``coarse_scale`` (the rest at ``search_scale``);
        the winner is always picked at the finest resolution
    min_miou : a best pose whose mIoU stays below this is returned as failed (its R, t kept, ``reason`` set)
    """

    population: int = 500
    iterations: int = 20
    tracking_population: int = 250
    tracking_iterations: int = 1
    method: SearchMethod = SearchMethod.GA_REFINE
    init: InitDistribution = InitDistribution.UNIFORM
    coarse_scale: float = 0.0625
    search_scale: float = 0.125
    tracking_scale: float = 0.04167
    refine_scale: float = 0.25
    tracking_refine_scale: float = 0.125
    level_width: int | None = 512
    coarse_fraction: float = 1.0
    roi_margin: float = 0.25
    tracking_roi_margin: float = 0.1
    translation_box: float | None = None
    rotation_prior_rotvec: tuple[float, float, float] | None = None
    rotation_box_deg: float = 180.0
    mutation_rotation_deg: float = 30.0
    mutation_translation: float = 0.02
    tracking_rotation_deg: float = 6.0
    tracking_translation: float = 0.01
    shrink: float = 0.85
    lambda_o: float = 0.05
    temperature: float = 0.3
    n_elite: int = 2
    cma_popsize: int = 40
    refine_evaluations: int = 120
    tracking_refine_evaluations: int = 40
    final_scale: float = 0.5
    final_evaluations: int = 30
    min_mask_pixels: int = 20
    min_miou: float = 0.5
    flip_check: bool = True
    flip_population: int = 100
    flip_iterations: int = 10
    flip_coarse_fraction: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", SearchMethod(self.method))
        object.__setattr__(self, "init", InitDistribution(self.init))
        for name in ("population", "tracking_population"):
            if getattr(self, name) < 2:
                raise ValueError(f"{name}: expected at least 2, got {getattr(self, name)}")
        for name in ("iterations", "tracking_iterations", "refine_evaluations", "tracking_refine_evaluations",
                     "final_evaluations"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")
        if self.level_width is not None and self.level_width < 1:
            raise ValueError(f"level_width: expected a positive pixel width or None, got {self.level_width}")
        for name in _SCALES:
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name}: expected 0 < scale <= 1, got {getattr(self, name)}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Pose:
    """``world_from_object``: ``x_world = R @ x_object + t`` (metres)."""

    R: np.ndarray
    t: np.ndarray

    @property
    def rotvec(self) -> np.ndarray:
        return Rotation.from_matrix(self.R).as_rotvec()


@dataclass(kw_only=True, eq=False)
class PoseResult:
    """One frame's estimate.

    Attributes
    ----------
    R : (3, 3) float64, t : (3,) float64 metres, rotvec : (3,) radians — world_from_object
    fitness : mean soft IoU over the used views at the last search resolution
    miou : mean IoU over the used views at the masks' resolution
    ious : per camera IoU at the masks' resolution (NaN for a view left out)
    n_evaluations : silhouettes scored (candidate poses × resolutions)
    seconds : wall time
    reason : "" on success, otherwise why the estimate failed (R, t NaN when no search could run; the best
        pose found when the search did not reach ``min_miou``)
    extra_ious : list of (V,) float64, the per-view IoUs of the poses ``also_measure`` returned, in its order
    """

    R: np.ndarray
    t: np.ndarray
    rotvec: np.ndarray
    fitness: float
    miou: float
    ious: np.ndarray
    n_evaluations: int
    seconds: float
    reason: str = ""
    history: list[float] = field(default_factory=list)
    extra_ious: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.reason

    @property
    def pose(self) -> Pose:
        return Pose(R=self.R, t=self.t)


def _failed(reason: str, n_views: int, t0: float) -> PoseResult:
    nan3 = np.full(3, np.nan)
    return PoseResult(R=np.full((3, 3), np.nan), t=nan3, rotvec=nan3, fitness=0.0, miou=0.0,
                      ious=np.full(n_views, np.nan), n_evaluations=0, seconds=time.perf_counter() - t0,
                      reason=reason)


class PoseProblem:
    """Loss of samples ``(rotvec, centre)`` against one frame's masks, at several resolutions.

    Parameters
    ----------
    renderer : SilhouetteRenderer of the template
    cameras, masks : the frame (masks (V, H, W) bool)
    rois : per view box at the masks' resolution (None: view left out)
    hand_mesh : world-frame hand, optional
    previous : (6,) previous sample, optional (regulariser), lambda_o : its weight
    occluded : (V, H, W) bool, optional: pixels hidden whatever the depth (:meth:`SilhouetteRenderer.prepare`)
    """

    def __init__(self, renderer: SilhouetteRenderer, cameras: list[Camera], masks: np.ndarray, rois, *,
                 hand_mesh: TriMesh | None, previous: np.ndarray | None, lambda_o: float,
                 occluded: np.ndarray | None = None) -> None:
        self.renderer = renderer
        self.cameras, self.masks, self.rois, self.hand = cameras, masks, rois, hand_mesh
        self.occluded = occluded
        v = renderer.template.vertices
        lo, hi = v.min(0), v.max(0)
        self.center = 0.5 * (lo + hi)
        self.radius = float(np.linalg.norm(v - self.center, axis=1).max())
        self.previous = previous
        self.lambda_o = float(lambda_o)
        self._frames: dict[float, object] = {}

    def frame(self, scale: float):
        if scale not in self._frames:
            self._frames[scale] = self.renderer.prepare(self.cameras, self.masks, scale=scale, rois=self.rois,
                                                        hand_mesh=self.hand, occluded=self.occluded)
        return self._frames[scale]

    def pose_arrays(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, 6) samples to world_from_object R (P, 3, 3), t (P, 3)."""
        x = np.atleast_2d(x)
        R = Rotation.from_rotvec(x[:, :3]).as_matrix()
        return R, x[:, 3:] - R @ self.center

    def sample_of(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        return np.concatenate([Rotation.from_matrix(R).as_rotvec(), R @ self.center + t])

    def mean_iou(self, x: np.ndarray, scale: float) -> np.ndarray:
        R, t = self.pose_arrays(x)
        return self.renderer.iou(self.frame(scale), R, t).mean(axis=1)

    def regulariser(self, x: np.ndarray) -> np.ndarray:
        if self.previous is None or self.lambda_o == 0:
            return np.zeros(len(np.atleast_2d(x)))
        x = np.atleast_2d(x)
        rel = Rotation.from_rotvec(x[:, :3]) * Rotation.from_rotvec(self.previous[:3]).inv()
        theta = np.linalg.norm(rel.as_rotvec(), axis=1)
        dp = np.linalg.norm(x[:, 3:] - self.previous[3:], axis=1) / self.radius
        return self.lambda_o * np.sqrt(theta ** 2 + dp ** 2)

    def loss(self, scale: float):
        def fn(x: np.ndarray) -> np.ndarray:
            return 1.0 - self.mean_iou(x, scale) + self.regulariser(x)
        return fn

    def local_loss(self, scale: float, x0: np.ndarray, radius_px: int):
        """The loss at ``scale`` for samples near ``x0`` (6,): only the rays within ``radius_px`` of the
        silhouette's boundary at ``x0`` are cast (:func:`restrict_to_boundary`); exact for poses
        whose silhouettes move less than ``radius_px`` from ``x0``'s."""
        full = self.frame(scale)
        R0, t0 = self.pose_arrays(x0)
        local = restrict_to_boundary(full, self.renderer.visible(full, R0, t0)[0], radius_px)

        def fn(x: np.ndarray) -> np.ndarray:
            R, t = self.pose_arrays(x)
            return 1.0 - self.renderer.iou(local, R, t).mean(axis=1) + self.regulariser(x)
        return fn


def _initial_population(problem: PoseProblem, centre: np.ndarray, previous: np.ndarray | None, P: int,
                        o: PoseSearchOptions, rng: np.random.Generator) -> np.ndarray:
    pop = np.empty((P, 6))
    if previous is not None:
        w = np.r_[np.full(3, np.deg2rad(o.tracking_rotation_deg)), np.full(3, o.tracking_translation)]
        step = rng.uniform(-1, 1, (P, 6)) * w
        step[0] = 0.0  # the previous pose itself is a candidate
        pop[:, :3] = compose_rotvec(step[:, :3], np.broadcast_to(previous[:3], (P, 3)))
        pop[:, 3:] = previous[3:] + step[:, 3:]
        return pop
    box = o.translation_box if o.translation_box is not None else max(0.02, 0.35 * problem.radius)
    prior = None if o.rotation_prior_rotvec is None else np.asarray(o.rotation_prior_rotvec, np.float64)
    if o.init is InitDistribution.UNIFORM:
        if prior is None:
            pop[:, :3] = sample_uniform_rotations(P, rng)
        else:
            d = rng.uniform(-1, 1, (P, 3)) * np.deg2rad(o.rotation_box_deg)
            pop[:, :3] = compose_rotvec(d, np.broadcast_to(prior, (P, 3)))
        pop[:, 3:] = centre + rng.uniform(-box, box, (P, 3))
    else:
        sigma = np.deg2rad(o.rotation_box_deg) / 2 if prior is not None else np.pi / 2
        d = rng.normal(0.0, sigma, (P, 3))
        pop[:, :3] = d if prior is None else compose_rotvec(d, np.broadcast_to(prior, (P, 3)))
        pop[:, 3:] = centre + rng.normal(0.0, box / 2, (P, 3))
    return pop


def _principal_axes(vertices: np.ndarray) -> np.ndarray:
    """(3, 3) unit principal axes (rows) of a vertex cloud, object frame."""
    v = vertices - vertices.mean(0)
    return np.linalg.eigh(v.T @ v)[1].T


def _flip_check(problem: PoseProblem, best: np.ndarray, loss, final_loss, pick_loss, o: PoseSearchOptions,
                rng: np.random.Generator) -> np.ndarray:
    """``best`` or the best (by ``pick_loss``, the finest resolution) of short local searches (``loss`` then
    ``final_loss``) from its half turns about the template's principal axes."""
    axes = _principal_axes(problem.renderer.template.vertices)
    R = Rotation.from_rotvec(best[:3])
    starts = [np.r_[(R * Rotation.from_rotvec(np.pi * a)).as_rotvec(), best[3:]] for a in axes]
    # each local search starts on the cheap coarse loss and ends on the fine one, which picks the winner
    widths = np.r_[np.full(3, np.deg2rad(35.0)), np.full(3, 0.015)]
    results = [best]  # the GA's own best, as it is
    for x0 in starts:
        P = max(2, o.flip_population)
        step = rng.uniform(-1, 1, (P, 6)) * widths
        step[0] = 0.0
        init = np.empty((P, 6))
        init[:, :3] = compose_rotvec(step[:, :3], np.broadcast_to(x0[:3], (P, 3)))
        init[:, 3:] = x0[3:] + step[:, 3:]
        st = genetic_search([loss, final_loss], init, iterations=o.flip_iterations, mutation=widths / 2, shrink=0.75,
                            rng=rng, n_elite=1, temperature=o.temperature,
                            switch_at=int(round(o.flip_coarse_fraction * o.flip_iterations)))
        results.append(st.best)
    scores = pick_loss(np.stack(results))
    i = int(np.argmin(scores))
    if i:
        logger.debug("flip check: a half turn about principal axis %d scores better (%.4f < %.4f)",
                     i - 1, scores[i], scores[0])
    return results[i]


def _check_inputs(cameras, masks, template) -> np.ndarray:
    if not isinstance(template, TriMesh) or template.n_faces == 0:
        raise ValueError(f"template: expected a TriMesh with faces, got {type(template).__name__}")
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.shape[0] != len(cameras):
        raise ValueError(f"masks: expected shape ({len(cameras)}, H, W) for {len(cameras)} cameras, got {masks.shape}")
    for cam, m in zip(cameras, masks, strict=True):
        if m.shape != (cam.size_wh[1], cam.size_wh[0]):
            raise ValueError(f"masks: camera {cam.name!r} is {cam.size_wh[0]}x{cam.size_wh[1]} "
                             f"but its mask is {m.shape[1]}x{m.shape[0]}")
    return masks.astype(bool)


_BLAS: list = []


def _single_threaded_blas():
    """A context limiting BLAS to one thread (``threadpoolctl``, when installed; otherwise no change).

    The search's BLAS products are small (rays × 3 × 3): OpenBLAS threads spin-waiting next to Embree's
    threads doubled the CPU time of a tracking frame on 2 cores without making it faster.
    """
    if not _BLAS:
        try:
            from threadpoolctl import ThreadpoolController

            _BLAS.append(ThreadpoolController())
        except ImportError:
            _BLAS.append(None)
    return contextlib.nullcontext() if _BLAS[0] is None else _BLAS[0].limit(limits=1, user_api="blas")


def estimate_pose(cameras: list[Camera], masks: np.ndarray, template: TriMesh, *, hand_mesh: TriMesh | None = None,
                  previous: Pose | None = None, options: PoseSearchOptions | None = None, seed: int = 0,
                  renderer: SilhouetteRenderer | None = None,
                  also_measure: Callable[[np.ndarray, np.ndarray], list[Pose]] | None = None,
                  occluded: np.ndarray | None = None) -> PoseResult:
    """Object pose of one frame from multi-view masks (Eq. 5), occluded by the hand (Eq. 6).

    Parameters
    ----------
    cameras : V cameras at the masks' resolution
    masks : (V, H, W) bool, visible object pixels per view
    template : TriMesh, the rigid template in its object frame, metres
    hand_mesh : TriMesh, world frame, optional; hides the object behind it
    occluded : (V, H, W) bool, optional: pixels where an unmodelled occluder is seen (the segmenter's skin outside
        the object: the forearm); the object is hidden there (:meth:`SilhouetteRenderer.prepare`)
    previous : Pose, optional; the previous frame's pose (tracking: population around it, regulariser)
    options : PoseSearchOptions
    seed : int, the search's only randomness
    renderer : SilhouetteRenderer of ``template``, optional (reuse its BVH across frames)
    also_measure : callable(R, t) -> list of Pose, optional: poses derived from the estimate (e.g. a smoothed
        one) whose per-view IoUs are measured in the same pass as the estimate's (``PoseResult.extra_ious``)

    Returns
    -------
    PoseResult; ``reason`` says why when no estimate could be made (too few mask pixels).
    """
    with _single_threaded_blas():
        return _estimate_pose(cameras, masks, template, hand_mesh=hand_mesh, previous=previous, options=options,
                              seed=seed, renderer=renderer, also_measure=also_measure, occluded=occluded)


def _estimate_pose(cameras, masks, template, *, hand_mesh, previous, options, seed, renderer,
                   also_measure=None, occluded=None) -> PoseResult:
    t0 = time.perf_counter()
    o = options or PoseSearchOptions()
    cameras = list(cameras)
    masks = _check_inputs(cameras, masks, template)
    if o.level_width is not None:  # search levels in pixels of a level_width-wide mask
        k = o.level_width / masks.shape[2]
        o = replace(o, **{n: min(1.0, getattr(o, n) * k) for n in _SCALES})
    rng = np.random.default_rng(seed)
    renderer = renderer or SilhouetteRenderer(template)
    n0 = renderer.n_evaluations
    used = np.array([np.count_nonzero(m) >= o.min_mask_pixels for m in masks])
    if used.sum() < 1 or (previous is None and used.sum() < 2):
        return _failed(f"too few views with a mask of at least {o.min_mask_pixels} pixels "
                       f"({int(used.sum())} of {len(cameras)})", len(cameras), t0)
    prev_box = [None] * len(cameras)
    if previous is not None:
        pts = renderer.hull_vertices @ previous.R.T + previous.t
        prev_box = [project_bbox(c, pts) for c in cameras]
    margin = o.roi_margin if previous is None else o.tracking_roi_margin
    rois = [mask_roi(m, margin=margin, extra=b) if u else None
            for m, b, u in zip(masks, prev_box, used, strict=True)]
    problem = PoseProblem(renderer, cameras, masks, rois, hand_mesh=hand_mesh, previous=None, lambda_o=o.lambda_o,
                          occluded=occluded)
    prev_x = None if previous is None else problem.sample_of(previous.R, previous.t)
    problem.previous = prev_x
    if prev_x is None:
        centre = triangulate_centroids([c for c, u in zip(cameras, used, strict=True) if u], masks[used])
        if centre is None:
            return _failed("mask centroids do not triangulate (views nearly parallel)", len(cameras), t0)
        P, iters = o.population, o.iterations
        widths = np.r_[np.full(3, np.deg2rad(o.mutation_rotation_deg)), np.full(3, o.mutation_translation)]
        switch = int(round(o.coarse_fraction * iters))
        fns = [problem.loss(o.coarse_scale), problem.loss(o.search_scale)]
    else:
        centre = prev_x[3:]
        P, iters = o.tracking_population, o.tracking_iterations
        widths = np.r_[np.full(3, np.deg2rad(o.tracking_rotation_deg)), np.full(3, o.tracking_translation)] / 2
        switch = 0
        fns = [problem.loss(o.tracking_scale)]
    init = _initial_population(problem, centre, prev_x, P, o, rng)
    if o.method is SearchMethod.CMA:
        from hmdo_geom.objpose.refine import cma_search

        best, history = cma_search(problem, init, budget=P * max(iters, 1), popsize=o.cma_popsize,
                                   sigma_rotation=widths[0], sigma_translation=widths[3],
                                   coarse_scale=o.coarse_scale if prev_x is None else o.tracking_scale,
                                   fine_scale=o.search_scale if prev_x is None else o.tracking_scale,
                                   switch_fraction=o.coarse_fraction, seed=seed)
        last_scale = o.search_scale if prev_x is None else o.tracking_scale
    else:
        state = genetic_search(fns, init, iterations=iters, mutation=widths, shrink=o.shrink, rng=rng,
                               n_elite=o.n_elite, temperature=o.temperature, switch_at=switch)
        best, history = state.best, state.history
        last_scale = o.search_scale if prev_x is None else o.tracking_scale
        if prev_x is None and o.flip_check:
            best = _flip_check(problem, best, problem.loss(o.coarse_scale), problem.loss(o.search_scale),
                               problem.loss(max(o.search_scale, o.refine_scale)), o, rng)
        budget = o.refine_evaluations if prev_x is None else o.tracking_refine_evaluations
        if o.method is SearchMethod.GA_REFINE and budget > 0:
            from hmdo_geom.objpose.refine import refine_nelder_mead

            last_scale = o.refine_scale if prev_x is None else o.tracking_refine_scale
            best = refine_nelder_mead(problem, best, scale=last_scale, max_evaluations=budget,
                                      step_rotation=np.deg2rad(2.0), step_translation=0.004)
        if o.final_evaluations > 0 and o.final_scale > last_scale:
            from hmdo_geom.objpose.refine import refine_nelder_mead

            last_scale = o.final_scale
            best = refine_nelder_mead(problem, best, scale=last_scale, max_evaluations=o.final_evaluations,
                                      step_rotation=np.deg2rad(0.5), step_translation=0.001,
                                      loss=problem.local_loss(last_scale, best, FINAL_BAND_PX))
    fitness = float(problem.mean_iou(best, last_scale)[0])
    R, t = problem.pose_arrays(best)
    R, t = R[0], t[0]
    extra = list(also_measure(R, t)) if also_measure is not None else []
    all_ious = pose_ious(renderer, cameras, masks, np.stack([R] + [p.R for p in extra]),
                         np.stack([t] + [p.t for p in extra]), hand_mesh=hand_mesh, views=used, occluded=occluded)
    ious = all_ious[0]
    miou = float(np.nanmean(ious))
    reason = "" if miou >= o.min_miou else f"search did not converge: best mIoU {miou:.3f} < min_miou {o.min_miou}"
    return PoseResult(R=R, t=t, rotvec=Rotation.from_matrix(R).as_rotvec(), fitness=fitness, miou=miou, ious=ious,
                      n_evaluations=renderer.n_evaluations - n0, seconds=time.perf_counter() - t0, reason=reason,
                      history=history, extra_ious=list(all_ious[1:]))


def pose_ious(renderer: SilhouetteRenderer, cameras: list[Camera], masks: np.ndarray, R: np.ndarray, t: np.ndarray,
              *, hand_mesh: TriMesh | None = None, views: np.ndarray | None = None,
              occluded: np.ndarray | None = None) -> np.ndarray:
    """Per-view IoU (masks' resolution, exact) of the posed template's hand-occluded silhouette with ``masks``.

    Parameters
    ----------
    R : (3, 3) or (P, 3, 3) float64, t : (3,) or (P, 3) metres: one pose or P poses measured in one pass
        (the frame's rays and hand depths are prepared once)

    Returns
    -------
    (V,) float64, or (P, V) for P poses; NaN for views not in ``views`` (a bool mask, default all).
    """
    R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
    single = R.ndim == 2
    R, t = R.reshape(-1, 3, 3), t.reshape(-1, 3)
    V = len(cameras)
    views = np.ones(V, bool) if views is None else np.asarray(views, bool)
    # rays outside the posed template's projected box cannot hit it, so the box alone is an exact ROI (the union
    # of the poses' boxes for several): the mask's pixels outside it still count in the union through the
    # frame's whole-mask target area
    boxes = [[project_bbox(cameras[i], renderer.hull_vertices @ Rp.T + tp, margin_px=2) if views[i] else None
              for i in range(V)] for Rp, tp in zip(R, t, strict=True)]
    rois = []
    for i in range(V):
        bs = [b[i] for b in boxes if b[i] is not None]
        rois.append(None if not bs else (min(b[0] for b in bs), min(b[1] for b in bs), max(b[2] for b in bs),
                                         max(b[3] for b in bs)))
    frame = renderer.prepare(cameras, masks, scale=1.0, rois=rois, hand_mesh=hand_mesh, occluded=occluded)
    out = np.full((len(R), V), np.nan)
    if frame.n_rays:
        vals = renderer.iou(frame, R, t)
        renderer.n_evaluations -= len(R)  # measurements, not search evaluations
        out[:, frame.views] = vals
    for p, b in enumerate(boxes):  # the template projects outside this view's image
        out[p, views & np.array([r is None for r in b])] = 0.0
    return out[0] if single else out


def pose_miou(cameras: list[Camera], masks: np.ndarray, template: TriMesh, R: np.ndarray, t: np.ndarray, *,
              hand_mesh: TriMesh | None = None, min_mask_pixels: int = 20) -> float:
    """Mean IoU over views with a mask of at least ``min_mask_pixels`` (one-shot :func:`pose_ious`)."""
    masks = _check_inputs(list(cameras), masks, template)
    used = np.array([np.count_nonzero(m) >= min_mask_pixels for m in masks])
    ious = pose_ious(SilhouetteRenderer(template), list(cameras), masks, R, t, hand_mesh=hand_mesh, views=used)
    return float(np.nanmean(ious)) if used.any() else float("nan")
