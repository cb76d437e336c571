"""MediaPipe over a calibrated rig: tracking crops, multi-view bootstrapping, sides and confidences from 3D.

Per frame, for every view (:func:`detect_frame_multiview`):

1. **Crops from the track.** Each view is first searched in the crops of the previous frame's hands in
   that view (their keypoints' box, padded by ``track_pad``, turned upright by the wrist → middle-MCP
   direction; :func:`~hmdo_geom.hand.detect.search.detect_in_box`). A view without a track, or whose
   tracked crop finds nothing, or every view while fewer than ``n_hands`` hands are tracked, also gets
   the plain whole-image detection (a hand coming into view). Bootstrapping (step 3) covers the views
   where a known hand was missed; only when no hand is seen in two views does every view get the
   whole-image search (:func:`~hmdo_geom.hand.detect.search.search_hands`), the costly step.
2. **Hands in 3D.** Detections are grouped into physical hands: first by their per-image label, then
   each group is triangulated (:func:`hmdo_geom.hand.triangulate.triangulate`, RANSAC over views) and
   every view's detections are re-assigned to the 3D hand whose reprojection they agree with (mean
   keypoint distance below ``agree_factor`` × the reprojected hand's box ``max(w, h)``), at most one
   detection per hand and view — a view that sees two hands of one side keeps the 3D-consistent one;
   two 3D hands whose keypoint centroids are closer than ``same_hand_m`` are one hand (a few views that
   fit the mirror image of a hand triangulate to a "hand" of the other side in the same place). Two
   rounds.
3. **Bootstrapping** (Simon et al., CVPR 2017). For every 3D hand and every view where it got no
   detection, or one that disagrees (another side than the hand's, step 4, or farther from the
   reprojection than half the agreement bound), its 3D keypoints are projected into the view
   (:meth:`hmdo_geom.camera.Camera.project`) and the landmark model is run in that crop, upright
   (``bootstrap_pad``); the detection agreeing best with the projection replaces the view's when it
   agrees better, and the hand is triangulated again.
4. **Sides from 3D consistency**, not from the per-image label: each 3D hand gets one side for every
   view. The evidence is the hand's chirality in 3D — with ``n = (index MCP − little MCP) ×
   (middle MCP − wrist)``, a right hand's finger tips lie on the ``+n`` side of their knuckles, a left
   hand's on the ``−n`` side — weighted by how clear it is (``chirality_weight`` votes at a flexion of
   a tenth of the wrist → middle-MCP length or more), plus one vote per view of ``2 · score − 1`` for its
   label. With two hands they get different sides (the clearer keeps its own). A view whose label
   differs is relabelled (logged).
5. **Per-keypoint confidence from evidence**::

       confidence = c_detector · exp(−(d / σ)²),   σ = agreement_sigma · max(w, h) of the reprojected box

   with ``c_detector`` the backend's keypoint confidence (MediaPipe: the hand score; 0 outside the
   image) and ``d`` the pixel distance between the detected keypoint and the reprojection of the
   final triangulation (the view itself took part in it, so a lone view cannot vouch for itself: a
   keypoint with no triangulated point gets ``c_detector · single_view_factor``). A frame with no 3D
   hand at all keeps the per-image detections, sides by label, at ``single_view_factor``.

A view that never sees a hand has no detection for it (NaN points, confidence 0), named in the log;
it is not an error.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hmdo_geom.hand.detect.base import HandDetection, KeypointBackend, Progress, check_image, select_hands
from hmdo_geom.hand.detect.search import SearchOptions, detect_in_box, hand_size, merge_detections, search_hands
from hmdo_geom.hand.kp2d import HAND_SIDES, Keypoints2D, empty_keypoints, order_hands
from hmdo_geom.hand.triangulate import TriangulationOptions, triangulate

logger = logging.getLogger(__name__)

WRIST, INDEX_MCP, MIDDLE_MCP, LITTLE_MCP = 0, 5, 9, 17
MCP_TIP = ((5, 8), (9, 12), (13, 16), (17, 20))


@dataclass(frozen=True, kw_only=True)
class MultiviewOptions:
    """Options of :func:`detect_session_multiview` (see the module notes for each step).

    Attributes
    ----------
    search : SearchOptions, the whole-image search of every view when no hand is seen twice otherwise
        (``max_tries=0``: never)
    n_hands : int ≥ 1, hands in the scene at most: while fewer are tracked, every view also gets the plain
        whole-image detection
    track : bool, crop each view around the previous frame's hands
    track_pad : float ≥ 0, padding of a tracked crop, fraction of the hand box's longer side
    bootstrap : bool, re-detect failed or disagreeing views in the crop of the reprojected 3D hand
    bootstrap_pad : float ≥ 0, padding of a bootstrapping crop
    agree_factor : float > 0, a detection agrees with a 3D hand when its mean keypoint distance to the
        reprojection is below this times the reprojected box's ``max(w, h)``
    agreement_sigma : float > 0, σ of the keypoint confidence, fraction of the reprojected box
    single_view_factor : float in [0, 1], confidence factor of keypoints without a triangulated point
    same_hand_m : float > 0, metres, two 3D hands whose keypoint centroids are closer than this are one
        (two real hands cannot overlap; a mirror-image fit of one hand by a few views lands on it)
    min_keypoints_3d : int, a 3D hand needs at least this many triangulated keypoints
    chirality_weight : float ≥ 0, votes of a clear 3D chirality against the views' labels
    triangulation : TriangulationOptions (RANSAC over views; inlier threshold 2 % of the image diagonal)
    """

    search: SearchOptions = field(default_factory=SearchOptions)
    n_hands: int = 2
    track: bool = True
    track_pad: float = 0.5
    bootstrap: bool = True
    bootstrap_pad: float = 0.5
    agree_factor: float = 0.35
    agreement_sigma: float = 0.15
    single_view_factor: float = 0.3
    same_hand_m: float = 0.05
    min_keypoints_3d: int = 8
    chirality_weight: float = 2.0
    triangulation: TriangulationOptions = field(
        default_factory=lambda: TriangulationOptions(min_confidence=0.3, inlier_threshold_fraction=0.02))

    def __post_init__(self) -> None:
        for name in ("track_pad", "bootstrap_pad", "chirality_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"MultiviewOptions.{name}: expected ≥ 0, got {getattr(self, name)}")
        for name in ("agree_factor", "agreement_sigma", "same_hand_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MultiviewOptions.{name}: expected > 0, got {getattr(self, name)}")
        if not 0.0 <= self.single_view_factor <= 1.0:
            raise ValueError(f"MultiviewOptions.single_view_factor: expected a value in [0, 1], got "
                             f"{self.single_view_factor}")
        if self.n_hands < 1:
            raise ValueError(f"MultiviewOptions.n_hands: expected ≥ 1, got {self.n_hands}")
        if not 1 <= self.min_keypoints_3d <= 21:
            raise ValueError(f"MultiviewOptions.min_keypoints_3d: expected 1..21, got {self.min_keypoints_3d}")


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackBox:
    """Where a hand was in one view: its keypoints' box (pixels, xyxy) and the turn that makes it upright."""

    box_xyxy: tuple[float, float, float, float]
    rotation: float


@dataclass(frozen=True, kw_only=True, eq=False)
class FrameHands:
    """The hands of one frame.

    Attributes
    ----------
    views : list (V) of {side: HandDetection}, the final per-view detections (sides from 3D)
    points_3d : {side: (21, 3) float64}, metres, world frame, NaN where not triangulated
    track : {(view index, side): TrackBox} for the next frame
    relabelled : int, view detections whose per-image label was changed
    bootstrapped : int, view detections found by bootstrapping
    """

    views: list[dict[str, HandDetection]]
    points_3d: dict[str, np.ndarray]
    track: dict[tuple[int, str], TrackBox]
    relabelled: int = 0
    bootstrapped: int = 0


def upright_rotation(points: np.ndarray) -> float:
    """The crop turn (radians, :func:`~hmdo_geom.hand.detect.search.crop_from_image`) that points the
    wrist → middle-MCP direction of (21, 2) pixel keypoints up; 0 when either is missing."""
    d = points[MIDDLE_MCP] - points[WRIST]
    if not np.isfinite(d).all() or not np.any(d):
        return 0.0
    return math.atan2(float(d[0]), float(-d[1]))


def keypoint_box(points: np.ndarray) -> tuple[float, float, float, float] | None:
    """xyxy box (pixels) of the finite keypoints, None when fewer than 2 or zero-sized."""
    p = points[np.isfinite(points).all(axis=1)]
    if len(p) < 2:
        return None
    lo, hi = p.min(axis=0), p.max(axis=0)
    if not np.all(hi - lo > 0):
        return None
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def chirality(points_3d: np.ndarray) -> float:
    """Signed flexion of the fingers towards the palm normal, relative to the wrist → middle-MCP length.

    ``n = (index MCP − little MCP) × (middle MCP − wrist)``, normalised; returns the mean over the four
    fingers of ``(tip − MCP) · n`` divided by ``|middle MCP − wrist|``: positive for a right hand, negative for
    a left one, near 0 for a flat hand (undecided); NaN when a needed keypoint is missing.
    """
    p = np.asarray(points_3d)
    n = np.cross(p[INDEX_MCP] - p[LITTLE_MCP], p[MIDDLE_MCP] - p[WRIST])
    length = np.linalg.norm(p[MIDDLE_MCP] - p[WRIST])
    if not np.isfinite(n).all() or not np.linalg.norm(n) > 0 or not length > 0:
        return float("nan")
    n /= np.linalg.norm(n)
    flex = [(p[t] - p[m]) @ n for m, t in MCP_TIP if np.isfinite(p[t]).all() and np.isfinite(p[m]).all()]
    return float(np.mean(flex) / length) if flex else float("nan")


def project_hand(camera, points_3d: np.ndarray) -> np.ndarray:
    """(21, 2) pixels of a 3D hand in ``camera``; NaN for missing points and points behind the camera."""
    out = np.full((len(points_3d), 2), np.nan)
    ok = np.isfinite(points_3d).all(axis=1)
    if ok.any():
        uv, z = camera.project(points_3d[ok])
        uv = np.where((z > 0)[:, None], uv, np.nan)
        out[ok] = uv
    return out


def agreement(det: HandDetection, projected: np.ndarray) -> float:
    """Mean keypoint distance of a detection to a reprojected hand, in units of the projection's box."""
    d = np.linalg.norm(det.points - projected, axis=1)
    d = d[np.isfinite(d)]
    size = hand_size(projected)
    return float(d.mean() / size) if d.size >= 3 and size > 0 else float("inf")


def triangulate_hand(cameras, dets: Sequence[HandDetection | None], options: MultiviewOptions) -> np.ndarray:
    """(21, 3) world keypoints (metres) of one hand from its per-view detections; NaN where not triangulated."""
    V = len(cameras)
    pts = np.full((V, 21, 2), np.nan)
    conf = np.zeros((V, 21))
    for v, d in enumerate(dets):
        if d is not None:
            pts[v], conf[v] = d.points, d.confidence
    if sum(d is not None for d in dets) < 2:
        return np.full((21, 3), np.nan)
    return triangulate(cameras, pts, conf, options.triangulation).points[0]


def view_candidates(backend: KeypointBackend, image: np.ndarray, track: Sequence[TrackBox],
                    options: MultiviewOptions, *, whole: bool = False) -> list[HandDetection]:
    """The detections of one view: in the tracked crops, plus the plain whole-image detection when ``whole``,
    when there is no tracked crop or when one finds nothing."""
    found: list[HandDetection] = []
    lost = whole or not track
    for t in track:
        new = detect_in_box(backend, image, t.box_xyxy, rotation=t.rotation, pad=options.track_pad,
                            crop_px=options.search.crop_px)
        lost |= not new
        found = merge_detections(found, new, options.search.merge_factor)
    if lost:
        found = merge_detections(found, backend.detect(image), options.search.merge_factor)
    return found


def _assign(cameras, candidates: list[list[HandDetection]], hands_3d: list[np.ndarray], options: MultiviewOptions
            ) -> list[list[HandDetection | None]]:
    """Per 3D hand, per view, the detection that agrees best (greedy, each detection used once)."""
    out: list[list[HandDetection | None]] = [[None] * len(cameras) for _ in hands_3d]
    for v, cam in enumerate(cameras):
        proj = [project_hand(cam, X) for X in hands_3d]
        pairs = sorted((agreement(d, p), h, i) for h, p in enumerate(proj) for i, d in enumerate(candidates[v]))
        used_h, used_i = set(), set()
        for a, h, i in pairs:
            if a < options.agree_factor and h not in used_h and i not in used_i:
                out[h][v] = candidates[v][i]
                used_h.add(h)
                used_i.add(i)
    return out


def _hands_3d(cameras, groups: list[list[HandDetection | None]], options: MultiviewOptions) -> tuple[list, list]:
    """Triangulate each group; drop thin ones; merge coincident ones. Returns (points list, groups list)."""
    hands, kept = [], []
    for g in groups:
        X = triangulate_hand(cameras, g, options)
        if np.isfinite(X).all(axis=1).sum() < options.min_keypoints_3d:
            continue
        centre = np.nanmean(X, axis=0)
        dup = next((j for j, Y in enumerate(hands)
                    if np.linalg.norm(np.nanmean(Y, axis=0) - centre) < options.same_hand_m), None)
        if dup is None:
            hands.append(X)
            kept.append(g)
        elif sum(d is not None for d in g) > sum(d is not None for d in kept[dup]):
            hands[dup], kept[dup] = X, g
    return hands, kept


def _side_evidence(X: np.ndarray, group: Sequence[HandDetection | None], options: MultiviewOptions) -> float:
    """Votes for ``right`` (positive) or ``left`` (negative): 3D chirality plus the views' labels."""
    c = chirality(X)
    votes = options.chirality_weight * float(np.clip(c / 0.1, -1.0, 1.0)) if np.isfinite(c) else 0.0
    for d in group:
        if d is not None:
            votes += (1.0 if d.hand == "right" else -1.0) * max(0.0, 2.0 * d.score - 1.0)
    return votes


def _sides(hands_3d: list[np.ndarray], groups, options: MultiviewOptions) -> list[str]:
    ev = [_side_evidence(X, g, options) for X, g in zip(hands_3d, groups, strict=True)]
    sides = ["right" if e >= 0 else "left" for e in ev]
    if len(sides) == 2 and sides[0] == sides[1]:
        weaker = int(abs(ev[1]) < abs(ev[0]))
        sides[weaker] = "left" if sides[weaker] == "right" else "right"
    return sides


def _needs_bootstrap(det: HandDetection | None, side: str, projected: np.ndarray, options: MultiviewOptions) -> bool:
    """No detection, or one that disagrees: another side, or farther than half the agreement bound."""
    return det is None or det.hand != side or agreement(det, projected) > 0.5 * options.agree_factor


def _bootstrap(backend, images, cameras, hands_3d, groups, sides, options: MultiviewOptions) -> int:
    """Re-detect each hand's failed or disagreeing views in the crop of its reprojection (groups updated in
    place: the better-agreeing of old and new is kept); returns how many views changed."""
    n = 0
    for X, g, side in zip(hands_3d, groups, sides, strict=True):
        for v, cam in enumerate(cameras):
            if images[v] is None:
                continue
            proj = project_hand(cam, X)
            box = keypoint_box(proj)
            if box is None or np.isfinite(proj).all(axis=1).sum() < options.min_keypoints_3d:
                continue
            w, h = cam.size_wh
            if box[2] < -0.5 or box[3] < -0.5 or box[0] > w - 0.5 or box[1] > h - 0.5:
                continue  # the hand is outside this view
            if not _needs_bootstrap(g[v], side, proj, options):
                continue
            found = detect_in_box(backend, images[v], box, rotation=upright_rotation(proj), pad=options.bootstrap_pad,
                                  crop_px=options.search.crop_px)
            best = min(found, key=lambda d: agreement(d, proj), default=None)
            old = float("inf") if g[v] is None else agreement(g[v], proj)
            if best is not None and agreement(best, proj) < min(options.agree_factor, old):
                g[v] = best
                n += 1
    return n


def _evidence_confidence(det: HandDetection, projected: np.ndarray, options: MultiviewOptions) -> np.ndarray:
    """(21,) ``c_detector · exp(−(d/σ)²)`` (module notes); ``c_detector · single_view_factor`` without a 3D point."""
    sigma = options.agreement_sigma * max(hand_size(projected), 1.0)
    d = np.linalg.norm(det.points - projected, axis=1)
    conf = np.where(np.isfinite(d), det.confidence * np.exp(-(np.nan_to_num(d) / sigma) ** 2),
                    det.confidence * options.single_view_factor)
    # to 1e-9: the triangulation's last bits depend on the BLAS threads of the process (a Dask worker's differ), and
    # the hand stage resumes by a hash of its inputs
    return np.round(conf, 9)


def _group(cams, candidates, options: MultiviewOptions) -> tuple[list, list]:
    """3D hands and their per-view detections: by label first, then two rounds of re-assignment (step 2)."""
    by_label = [[select_hands(c).get(side) for c in candidates] for side in HAND_SIDES]
    hands_3d, groups = _hands_3d(cams, by_label, options)
    for _ in range(2):
        if not hands_3d:
            break
        hands_3d, groups = _hands_3d(cams, _assign(cams, candidates, hands_3d, options), options)
    return hands_3d, groups


def detect_frame_multiview(backend: KeypointBackend, images: Sequence[np.ndarray | None], cameras,
                           options: MultiviewOptions | None = None,
                           track: dict[tuple[int, str], TrackBox] | None = None) -> FrameHands:
    """The hands of one frame seen by a calibrated rig (module notes, steps 1–5).

    Parameters
    ----------
    backend : KeypointBackend, an image backend
    images : V images, (H, W, 3) uint8 RGB at the cameras' size, None for a view not recorded
    cameras : V Camera (or a Rig), cam_from_world, in the images' order
    options : MultiviewOptions
    track : {(view, side): TrackBox} of the previous frame, optional

    Returns
    -------
    FrameHands
    """
    o = options or MultiviewOptions()
    cams = list(cameras)
    if len(cams) != len(images):
        raise ValueError(f"detect_frame_multiview: {len(images)} images for {len(cams)} cameras")
    track = track or {}
    imgs = [None if im is None else check_image(im, f"view {cams[v].name}") for v, im in enumerate(images)]
    tracked = track if o.track else {}
    known = {side for _, side in tracked}
    candidates = [[] if im is None else view_candidates(backend, im, [t for (tv, _), t in tracked.items() if tv == v],
                                                        o, whole=len(known) < o.n_hands)
                  for v, im in enumerate(imgs)]
    hands_3d, groups = _group(cams, candidates, o)
    if not hands_3d and o.search.max_tries > 0:  # no hand seen twice: search every view's whole image
        candidates = [c if im is None else merge_detections(c, search_hands(backend, im, o.search),
                                                            o.search.merge_factor)
                      for c, im in zip(candidates, imgs, strict=True)]
        hands_3d, groups = _group(cams, candidates, o)
    n_boot = 0
    if o.bootstrap and hands_3d:
        n_boot = _bootstrap(backend, imgs, cams, hands_3d, groups, _sides(hands_3d, groups, o), o)
        if n_boot:
            hands_3d = [triangulate_hand(cams, g, o) for g in groups]
    if not hands_3d:  # nothing seen twice: the per-image detections, at single-view confidence
        views = [{s: HandDetection(hand=s, points=d.points, confidence=d.confidence * o.single_view_factor,
                                   score=d.score) for s, d in select_hands(c).items()} for c in candidates]
        return FrameHands(views=views, points_3d={}, track=_next_track(views, {}, cams, o))
    sides = _sides(hands_3d, groups, o)
    views: list[dict[str, HandDetection]] = [{} for _ in cams]
    relabelled = 0
    for X, g, side in zip(hands_3d, groups, sides, strict=True):
        for v, d in enumerate(g):
            if d is None:
                continue
            relabelled += d.hand != side
            conf = _evidence_confidence(d, project_hand(cams[v], X), o)
            views[v][side] = HandDetection(hand=side, points=d.points, confidence=conf, score=d.score)
    if relabelled:
        logger.debug("%d view detection(s) relabelled by 3D consistency", relabelled)
    points_3d = dict(zip(sides, hands_3d, strict=True))
    return FrameHands(views=views, points_3d=points_3d, track=_next_track(views, points_3d, cams, o),
                      relabelled=relabelled, bootstrapped=n_boot)


def _next_track(views, points_3d, cams, options: MultiviewOptions) -> dict[tuple[int, str], TrackBox]:
    """Boxes for the next frame: each view's detection, else the reprojection of the 3D hand."""
    out = {}
    for v, cam in enumerate(cams):
        for side in HAND_SIDES:
            pts = views[v][side].points if side in views[v] else None
            if pts is None and side in points_3d:
                pts = project_hand(cam, points_3d[side])
                w, h = cam.size_wh
                inside = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
                if inside.sum() < options.min_keypoints_3d:
                    continue
            box = None if pts is None else keypoint_box(pts)
            if box is not None:
                out[v, side] = TrackBox(box_xyxy=box, rotation=upright_rotation(pts))
    return out


def detect_session_multiview(session, rig, options: MultiviewOptions | None = None, *,
                             frames: Sequence[int] | None = None, progress: Progress | None = None,
                             backend: KeypointBackend | None = None, mediapipe=None) -> Keypoints2D:
    """2D hand keypoints of a session with a calibrated rig: tracking, bootstrapping, 3D sides and confidences.

    Parameters
    ----------
    session : :class:`hmdo_geom.dataset.Session`
    rig : :class:`hmdo_geom.rig.Rig`, at the images' scale, with every camera of the session
    options : MultiviewOptions
    frames : frame numbers, default all (in order: the track runs from one to the next)
    progress : callable(done, total) per frame, optional
    backend : image backend (default: MediaPipe with ``mediapipe`` options; closed here only when made here)
    mediapipe : MediaPipeOptions for the default backend

    Returns
    -------
    Keypoints2D in the session's camera order, ``backend = backend.name``
    """
    o = options or MultiviewOptions()
    frame_ids = list(range(session.n_frames)) if frames is None else [int(f) for f in frames]
    if not frame_ids:
        raise ValueError(f"{session.root}: no frames to detect in (n_frames = {session.n_frames})")
    names = list(session.camera_names)
    lacking = [n for n in names if n not in rig.names]
    if lacking:
        raise ValueError(f"rig {rig.name!r}: lacks the session's camera(s) {lacking} (it has {rig.names})")
    cams = [rig[n] for n in names]
    own = backend is None
    if own:
        from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend

        backend = MediaPipeBackend(mediapipe)
    try:
        results, track = [], {}
        for i, k in enumerate(frame_ids):
            images = []
            for cam in cams:
                if not session.recorded(cam.name, k):
                    images.append(None)
                    continue
                img = check_image(session.image(cam.name, k), f"{session.root}: {cam.name} frame {k}")
                if (img.shape[1], img.shape[0]) != tuple(cam.size_wh):
                    raise ValueError(f"{session.root}: {cam.name} frame {k}: image size {img.shape[1]}x{img.shape[0]} "
                                     f"differs from the rig's size_wh {cam.size_wh[0]}x{cam.size_wh[1]} (give the rig "
                                     f"at the images' scale)")
                images.append(img)
            res = detect_frame_multiview(backend, images, cams, o, track)
            track = res.track
            results.append(res)
            if progress is not None:
                progress(i + 1, len(frame_ids))
    finally:
        if own:
            backend.close()
    return _stack(results, frame_ids, names, backend.name)


def _stack(results: list[FrameHands], frame_ids, names, backend_name: str) -> Keypoints2D:
    sides = order_hands([s for r in results for v in r.views for s in v])
    pts, conf = empty_keypoints(frame_ids, names, sides, backend=backend_name)
    for fi, r in enumerate(results):
        for vi, per_side in enumerate(r.views):
            for side, det in per_side.items():
                pts[fi, vi, sides.index(side)] = det.points
                conf[fi, vi, sides.index(side)] = det.confidence
    for side in sides:
        h = sides.index(side)
        never = [n for vi, n in enumerate(names) if not np.isfinite(pts[:, vi, h]).any()]
        if never:
            logger.info("multiview: no %s hand in any frame of camera(s) %s", side, never)
    n_boot = sum(r.bootstrapped for r in results)
    n_rel = sum(r.relabelled for r in results)
    logger.info("multiview: %d frame(s) × %d view(s): %d view detection(s) by bootstrapping, %d relabelled by 3D "
                "consistency", len(frame_ids), len(names), n_boot, n_rel)
    return Keypoints2D(frames=np.array(frame_ids, dtype=np.int64), cameras=tuple(names), hands=sides,
                       points=pts, confidence=conf, backend=backend_name)


def relabel_by_3d(keypoints: Keypoints2D, cameras, options: MultiviewOptions | None = None
                  ) -> tuple[Keypoints2D, int]:
    """Sides from 3D consistency for keypoints labelled image by image (the simulated detector, a keypoint file).

    Per frame, the views' detections are grouped into 3D hands and each hand gets one side (module notes, steps 2
    and 4: triangulation with RANSAC, re-assignment by agreement with the reprojection, chirality plus label
    votes); every detection of a hand takes its side — a detector's left/right swap in one view is undone. A
    detection that fits no 3D hand of a frame that has one is dropped (a lone view cannot be triangulated and
    would start a hand of its own); a frame with no 3D hand keeps its labels. Points and confidences are kept.

    Parameters
    ----------
    keypoints : Keypoints2D, views in ``cameras`` order
    cameras : V Camera (or a Rig), cam_from_world, at the keypoints' pixel scale
    options : MultiviewOptions (its grouping and side settings)

    Returns
    -------
    (Keypoints2D with the sides found, same frames, cameras and backend; the number of view detections
    relabelled or dropped)
    """
    o = options or MultiviewOptions()
    cams = list(cameras)
    kp = keypoints
    if len(cams) != len(kp.cameras):
        raise ValueError(f"relabel_by_3d: {len(cams)} cameras for keypoints of {len(kp.cameras)} views")
    frames_views, changed = [], 0
    for fi in range(len(kp.frames)):
        candidates = [[HandDetection(hand=side, points=kp.points[fi, v, h], confidence=kp.confidence[fi, v, h],
                                     score=float(kp.confidence[fi, v, h].max()))
                       for h, side in enumerate(kp.hands) if kp.confidence[fi, v, h].max() > 0]
                      for v in range(len(cams))]
        hands_3d, groups = _group(cams, candidates, o)
        if not hands_3d:
            frames_views.append([{d.hand: d for d in c} for c in candidates])
            continue
        views: list[dict[str, HandDetection]] = [{} for _ in cams]
        for g, side in zip(groups, _sides(hands_3d, groups, o), strict=True):
            for v, d in enumerate(g):
                if d is not None:
                    views[v][side] = HandDetection(hand=side, points=d.points, confidence=d.confidence, score=d.score)
        changed += sum(1 for v, c in enumerate(candidates) for d in c
                       if not (d.hand in views[v]
                               and np.array_equal(views[v][d.hand].points, d.points, equal_nan=True)))
        frames_views.append(views)
    sides = order_hands([s for f in frames_views for v in f for s in v])
    pts, conf = empty_keypoints(list(kp.frames), list(kp.cameras), sides, backend=kp.backend)
    for fi, views in enumerate(frames_views):
        for v, per_side in enumerate(views):
            for side, d in per_side.items():
                pts[fi, v, sides.index(side)] = d.points
                conf[fi, v, sides.index(side)] = d.confidence
    if changed:
        logger.info("%d view detection(s) relabelled or dropped by 3D consistency", changed)
    return Keypoints2D(frames=np.asarray(kp.frames), cameras=tuple(kp.cameras), hands=sides, points=pts,
                       confidence=conf, backend=kp.backend, model=kp.model), changed
