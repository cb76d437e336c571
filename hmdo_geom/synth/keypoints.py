"""A SIMULATED 2D hand keypoint detector: a stand-in for benchmarks, not a real detector.

It reads the ground truth of a synthetic session (the true 3D keypoints, projected into every camera)
and perturbs it the way the real detector (MediaPipe) errs. Two models:

**honest** (the default, ``SimulatedDetectorOptions()``; named ``simulated (honest)``). Its statistics are
those measured by ``benchmarks/detector_statistics.py`` (MediaPipe 0.10.14 on the labelled real images of
``../shared/data/hands`` and on synthetic renders against their truth), written down once as the defaults
of :class:`SimulatedDetectorOptions`. Per hand and view:

- the hand is **missed** with a probability that grows with the fraction of its keypoints hidden
  (ray cast, as below) and always when its box is below ``min_box_px`` or it is (nearly) out of the image;
- a found hand carries the **other side's label** with ``swap_rate``;
- each keypoint's error, relative to the hand box ``max(w, h)`` and in the hand's own 2D frame
  (:func:`hand_axes`), is a per-joint **bias** plus per-joint Gaussian **spread**. Where the caller gives the
  hand's pose (``detector_keypoints``: the true pose's *MediaPipe keypoints*, the model's keypoints plus the 3D
  offsets of MediaPipe's keypoint definition, :mod:`hmdo_geom.hand.keypoint_definition`, see
  :func:`definition_keypoints`), the errors are added to their projection and the bias is the 2D residual
  left after the definition (``definition_bias_rel``, with the residual's spread ``definition_spread_rel``):
  the bias is then what the 3D definition offset projects
  to plus MediaPipe's measured residual, consistent with the map the tracker fits with. Without the pose the
  bias is the whole measured 2D one (``bias_rel``); (times
  ``occluded_spread_ratio`` for hidden keypoints), scaled per hand view by a log-normal **difficulty**,
  plus with ``tail_rate`` a broad **outlier** component;
- the Gaussian part, the difficulty and the miss/swap/score draws are **AR(1) across frames** per hand and
  camera (``temporal_rho``; pass the previous frame's detections as ``previous``);
- **one score per hand**, drawn like MediaPipe's (mean, std, range) and related to the difficulty only as
  weakly as measured (``score_coupling``); every keypoint of the hand carries it, keypoints outside the
  image get 0 (as the real backend). Nothing about a single keypoint — hidden or an outlier — reaches
  the confidence.

**oracle** (``SimulatedDetectorOptions(oracle=True)``, CLI ``--oracle``; named ``simulated (oracle)``):
the former model, kept for unit tests of other stages. Gaussian pixel noise i.i.d. per frame, outliers
uniform in a box around the hand, and hidden keypoints get more noise *and a low confidence*
(``confidence_occluded``): the confidence leaks which keypoints are hidden or outliers, which no real
detector tells. Every hand is found with its true side.

The result is written as ``kp2d.json`` (CONVENTIONS) with ``backend = "simulated"`` and ``model`` naming the
model. The real detectors belong to the hand-tracking stage.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.fileio import write_json
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

BACKEND = "simulated"

#: per-joint median error / box in the hand frame (x along wrist → middle MCP, y its normal; mirrored for left
#: hands), measured by ``benchmarks/detector_statistics.py`` (see :class:`SimulatedDetectorOptions`)
MEASURED_BIAS_REL: tuple[tuple[float, float], ...] = (
    (0.0871, 0.0105), (0.0477, -0.0338), (0.0065, 0.0405), (0.0152, 0.0578),
    (0.0452, 0.1055), (0.0471, -0.0024), (0.0075, -0.0046), (-0.0002, 0.007),
    (-0.0173, 0.0138), (0.0249, 0.0021), (-0.0015, -0.0018), (-0.0138, 0.0032),
    (0.0137, 0.0156), (0.0324, 0.0059), (-0.0043, 0.0015), (-0.0095, -0.0039),
    (0.0352, 0.0081), (0.0397, 0.01), (0.0066, 0.0148), (0.0075, 0.0105),
    (0.0349, 0.0159),
)
#: per-joint median 2D error / box in the hand frame left after MediaPipe's 3D keypoint definition (the error
#: against the projected true-pose MediaPipe keypoints), measured by ``benchmarks/keypoint_definition.py --fit``
#: on the training renders of ``hmdo_geom/hand/data/keypoint_definition_mediapipe.json`` (its provenance)
MEASURED_DEFINITION_BIAS_REL: tuple[tuple[float, float], ...] = (
    (0.002, -0.0028), (-0.0019, -0.0061), (0.0031, -0.0016), (0.0261, 0.005),
    (0.0467, -0.01), (-0.0085, 0.0012), (-0.0005, -0.0007), (0.0001, -0.0015),
    (0.0026, 0.0056), (-0.0029, 0.0016), (0.0033, -0.0007), (0.0062, 0.0034),
    (0.0062, 0.0084), (0.0018, 0.0039), (-0.0014, 0.0078), (0.0041, 0.0093),
    (0.0078, 0.0074), (-0.0008, 0.0069), (-0.0002, 0.016), (0.0114, 0.0048),
    (0.0144, 0.0034),
)
#: per-joint robust per-axis std / box of that residual, same measurement (smaller than ``MEASURED_SPREAD_REL``,
#: whose error against the true keypoints includes the definition offset's view-dependent projection)
MEASURED_DEFINITION_SPREAD_REL: tuple[float, ...] = (
    0.0301, 0.0337, 0.0431, 0.051, 0.0633, 0.0256, 0.0194,
    0.0179, 0.0192, 0.0221, 0.022, 0.0245, 0.0283, 0.0237,
    0.0249, 0.0307, 0.0338, 0.0242, 0.0311, 0.0342, 0.0402,
)
#: per-joint robust per-axis std / box of the residual after the bias, same measurement
MEASURED_SPREAD_REL: tuple[float, ...] = (
    0.0691, 0.0782, 0.0683, 0.1194, 0.179, 0.0388, 0.0265,
    0.0334, 0.0812, 0.0353, 0.0315, 0.0407, 0.0674, 0.0357,
    0.0311, 0.0487, 0.0697, 0.0387, 0.0342, 0.0503, 0.0894,
)


@dataclass(frozen=True, kw_only=True)
class SimulatedDetectorOptions:
    """Options of the simulated detector: the honest model's measured statistics, or the oracle.

    The honest defaults are MediaPipe 0.10.14's, measured by ``benchmarks/detector_statistics.py``
    (MediaPipe 0.10.14 on the 15 labelled hands of ../shared/data/hands and 120 hand views of a
    12-frame synthetic squeeze session rendered with the forearm and skin shading, pooled: the
    ``all MediaPipe`` column of ``python benchmarks/detector_statistics.py --session SEQ``, SEQ from
    ``hmdo synth sequence --doll tiger --form squeeze --n-frames 12 --seed 0``; temporal_rho and
    occluded_spread_ratio come from the renders alone, the only source with time and ray-cast occlusion).
    Three are calibrated (the ``--simulated`` column of the same run matched to the measured one):
    tail_rate, temporal_rho, score_coupling.
    Each default below is named as that benchmark names the statistic.

    Attributes
    ----------
    oracle : bool, use the former oracle model (hidden keypoints and outliers get a low confidence; no misses,
        swaps, bias or temporal correlation). For unit tests of other stages only.

    Honest model (``oracle=False``), errors relative to the hand box ``max(w, h)`` of the true keypoints:

    bias_rel : 21 (x, y) pairs, per-joint bias in the hand frame (:func:`hand_axes`), of detections given only the
        true keypoints
    keypoint_definition : str, the detector's keypoint definition (:mod:`hmdo_geom.hand.keypoint_definition`)
        whose 3D keypoints :func:`definition_keypoints` gives; ``"model"``: none (``bias_rel`` always)
    definition_bias_rel : 21 (x, y) pairs, per-joint bias in the hand frame of detections given the detector
        keypoints (``detector_keypoints``): the 2D residual after the definition
    definition_spread_rel : 21 floats, per-joint per-axis std of those detections (replaces ``spread_rel``)
    spread_rel : 21 floats, per-joint per-axis Gaussian std
    occluded_spread_ratio : float, spread factor of keypoints hidden by the doll or another hand
    hand_log_spread : float, std of the log-normal per-hand-view difficulty that scales the spread
    tail_rate : float in [0, 1], fraction of keypoints with an extra broad error (the heavy tail)
    tail_scale_rel : float, median radial size / box of that extra error
    temporal_rho : float in [0, 1), lag-1 correlation across frames of the Gaussian part, the difficulty and
        the miss/swap/score draws (AR(1) per hand and camera)
    miss_rate : float in [0, 1], probability of missing a fully visible hand
    miss_occluded_slope : float, added miss probability per unit fraction of hidden keypoints
    min_box_px : float, pixels, hands whose box is smaller are always missed
    swap_rate : float in [0, 1], probability that a found hand carries the other side's label
    score_mean, score_std : float, the hand score's mean and std (MediaPipe's handedness score)
    score_range : (low, high), the score is clipped to it
    score_coupling : float in [0, 1], correlation of the score's latent with minus the difficulty (calibrated
        so that the Spearman correlation of score and error matches the measured one)

    Oracle model (``oracle=True``), pixels:

    noise_px : float, std of the Gaussian noise on visible keypoints (per axis)
    occluded_noise_px : float, std on occluded keypoints
    outlier_rate : float in [0, 1], fraction of detections replaced by a uniform point
    outlier_box_px : float, half size of the box around the hand in which outliers land
    confidence_visible, confidence_occluded : (mean, std) of the confidence of each kind

    Both:

    occlusion_tolerance : float, metres, a hit this close before the keypoint does not occlude it
    """

    oracle: bool = False
    bias_rel: tuple[tuple[float, float], ...] = MEASURED_BIAS_REL
    keypoint_definition: str = "mediapipe"
    definition_bias_rel: tuple[tuple[float, float], ...] = MEASURED_DEFINITION_BIAS_REL
    definition_spread_rel: tuple[float, ...] = MEASURED_DEFINITION_SPREAD_REL
    spread_rel: tuple[float, ...] = MEASURED_SPREAD_REL
    occluded_spread_ratio: float = 2.87  # occluded_spread_ratio
    hand_log_spread: float = 0.63  # hand_log_spread
    tail_rate: float = 0.08  # calibrated: the simulated outlier_rate matches the measured 0.144
    tail_scale_rel: float = 0.254  # outlier_scale_rel
    temporal_rho: float = 0.95  # calibrated: the simulated temporal_rho matches the measured 0.82 (renders)
    miss_rate: float = 0.055  # miss_fit_rate
    miss_occluded_slope: float = 0.0  # miss_fit_occluded_slope
    min_box_px: float = 20.0  # below the smallest box MediaPipe found (not measured: no smaller hands in the data)
    swap_rate: float = 0.108  # swap_rate
    score_mean: float = 0.965  # score.mean
    score_std: float = 0.049  # score.std
    score_range: tuple[float, float] = (0.55, 0.999)  # score.min, score.max
    score_coupling: float = 0.05  # calibrated: simulated Spearman(score, error) ≈ score_error_spearman = -0.025
    noise_px: float = 2.0
    occluded_noise_px: float = 6.0
    outlier_rate: float = 0.02
    outlier_box_px: float = 40.0
    confidence_visible: tuple[float, float] = (0.9, 0.05)
    confidence_occluded: tuple[float, float] = (0.3, 0.1)
    occlusion_tolerance: float = 0.002

    def __post_init__(self) -> None:
        for name in ("outlier_rate", "tail_rate", "miss_rate", "swap_rate", "score_coupling"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: expected a fraction in [0, 1], got {v}")
        if not 0.0 <= self.temporal_rho < 1.0:
            raise ValueError(f"temporal_rho: expected a correlation in [0, 1), got {self.temporal_rho}")
        if self.noise_px < 0 or self.occluded_noise_px < 0:
            raise ValueError("noise_px, occluded_noise_px: expected non-negative pixel stds")
        bias = np.asarray(self.bias_rel, dtype=np.float64)
        spread = np.asarray(self.spread_rel, dtype=np.float64)
        if np.asarray(self.definition_bias_rel, dtype=np.float64).shape != (21, 2) or \
                np.asarray(self.definition_spread_rel, dtype=np.float64).shape != (21,):
            raise ValueError("definition_bias_rel, definition_spread_rel: expected 21 (x, y) pairs and 21 stds")
        from hmdo_geom.hand.keypoint_definition import DEFINITIONS

        if self.keypoint_definition not in DEFINITIONS:
            raise ValueError(f"keypoint_definition: expected one of {', '.join(DEFINITIONS)}, got "
                             f"{self.keypoint_definition!r}")
        if bias.shape != (21, 2) or spread.shape != (21,) or (spread < 0).any():
            raise ValueError(f"bias_rel, spread_rel: expected 21 (x, y) pairs and 21 non-negative stds, got shapes "
                             f"{bias.shape} and {spread.shape}")
        lo, hi = self.score_range
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"score_range: expected 0 <= low <= high <= 1, got {self.score_range}")

    @property
    def model(self) -> str:
        """``"simulated (honest)"`` or ``"simulated (oracle)"``: how every output names the model."""
        return f"{BACKEND} ({'oracle' if self.oracle else 'honest'})"


@dataclass(frozen=True, kw_only=True, eq=False)
class SimulatedDetections:
    """Detections of one hand in one view.

    Attributes
    ----------
    points : (21, 2) float64, pixels (OpenCV convention); where the hand would be even when missed
    confidence : (21,) float64 in [0, 1]; the hand score on every keypoint in the image (honest), 0 elsewhere
    true_points : (21, 2) float64, pixels, the exact projections
    occluded : (21,) bool
    outlier : (21,) bool, keypoints given the broad (tail / outlier) error
    detected : bool, the hand was found (always, for the oracle)
    swapped : bool, it carries the other side's label
    score : float, the hand score (honest; the mean confidence for the oracle)
    hand : str or None, the true side (set by :func:`detect_frame`)
    state : (46,) float64 or None, the AR(1) latents (42 keypoint axes, difficulty, miss, swap, score) that
        the next frame continues (honest only)
    """

    points: np.ndarray
    confidence: np.ndarray
    true_points: np.ndarray
    occluded: np.ndarray
    outlier: np.ndarray
    detected: bool = True
    swapped: bool = False
    score: float = 1.0
    hand: str | None = None
    state: np.ndarray | None = field(default=None, repr=False)


def hand_axes(uv: np.ndarray, side: str | None = "right") -> np.ndarray:
    """(2, 2) rows ``x`` (wrist → middle-finger MCP, unit) and ``y`` (its left normal, negated for a left hand
    so that it points the same way on a mirrored hand) of a hand's true 2D keypoints ``(21, 2)``, pixels.

    An error ``e_px`` (2,) in the image is ``e_px @ axes.T`` in the hand frame; ``e_hand @ axes`` back.
    """
    d = np.asarray(uv[9], dtype=np.float64) - np.asarray(uv[0], dtype=np.float64)
    n = float(np.linalg.norm(d))
    x = d / n if n > 0 else np.array([1.0, 0.0])
    y = np.array([-x[1], x[0]]) * (-1.0 if side == "left" else 1.0)
    return np.stack([x, y])


def occlusion(camera: Camera, keypoints: np.ndarray, occluders: Sequence[TriMesh], *,
              tolerance: float = 0.002) -> np.ndarray:
    """(21,) bool: keypoints hidden from ``camera`` by any of ``occluders`` (world-frame meshes)."""
    if not occluders:
        return np.zeros(len(keypoints), dtype=bool)
    from hmdo_geom.mesh.rays import cast_rays

    c = camera.center
    d = np.asarray(keypoints, dtype=np.float64) - c
    hits = cast_rays(list(occluders), np.broadcast_to(c, d.shape), d)  # t in units of |d|: 1 at the keypoint
    dist = np.linalg.norm(d, axis=1)
    return hits.hit & (hits.t_hit * dist < dist - tolerance)


def definition_keypoints(model, theta: np.ndarray, options: SimulatedDetectorOptions | None = None,
                         shape: np.ndarray | None = None) -> np.ndarray | None:
    """The true pose's detector keypoints ``(21, 3)`` (world, metres) under ``options.keypoint_definition``.

    The model's keypoints plus the definition's offsets (:mod:`hmdo_geom.hand.keypoint_definition`); None for
    the oracle model or the ``"model"`` definition (the detections then centre on the true keypoints).
    """
    from hmdo_geom.hand.keypoint_definition import detector_keypoints, load_definition, rest_offsets

    o = options or SimulatedDetectorOptions()
    if o.oracle or o.keypoint_definition == "model":
        return None
    fk = model.forward(np.asarray(theta, dtype=np.float64), shape=shape)
    off = rest_offsets(load_definition(o.keypoint_definition), model.side, model.shaped_rest(shape)[0])
    return detector_keypoints(fk.keypoints, fk.rotations, off, model.parents)


def detect(camera: Camera, keypoints: np.ndarray, occluders: Sequence[TriMesh], rng: np.random.Generator,
           options: SimulatedDetectorOptions | None = None, *, side: str | None = "right",
           previous: SimulatedDetections | None = None,
           detector_keypoints: np.ndarray | None = None) -> SimulatedDetections:
    """Simulated detections of one hand's 21 true keypoints ``(21, 3)`` (world, metres) in one camera.

    Parameters
    ----------
    camera : Camera
    keypoints : (21, 3) float64, world, metres
    occluders : world-frame meshes that may hide keypoints (the doll, the other hands)
    rng : np.random.Generator
    options : SimulatedDetectorOptions (default: the honest model)
    side : the hand's true side (the honest model's hand frame is mirrored for a left hand)
    previous : the same hand in the same camera one frame earlier (honest: continues its AR(1) latents)
    detector_keypoints : (21, 3) float64, world, metres, optional: the true pose's detector keypoints
        (:func:`definition_keypoints`); honest: the errors are added to their projection, with
        ``definition_bias_rel`` (module notes). Visibility, occlusion and the hand box stay the true keypoints'.
    """
    o = options or SimulatedDetectorOptions()
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape != (21, 3):
        raise ValueError(f"keypoints: expected shape (21, 3), got {kp.shape}")
    uv, z = camera.project(kp)
    occ = occlusion(camera, kp, occluders, tolerance=o.occlusion_tolerance)
    seen = (z > 0) & camera.in_image(uv)
    if o.oracle:
        return _detect_oracle(uv, occ, seen, rng, o)
    if detector_keypoints is not None and o.keypoint_definition != "model":
        centre = camera.project(np.asarray(detector_keypoints, dtype=np.float64))[0]
        o = replace(o, bias_rel=o.definition_bias_rel, spread_rel=o.definition_spread_rel)
        return _detect_honest(uv, occ, seen, rng, o, side, previous, centre=centre)
    return _detect_honest(uv, occ, seen, rng, o, side, previous)


def _detect_oracle(uv, occ, seen, rng, o: SimulatedDetectorOptions) -> SimulatedDetections:
    """The former model: i.i.d. Gaussian noise, uniform outliers; confidences flag hidden keypoints and outliers."""
    n = len(uv)
    sigma = np.where(occ, o.occluded_noise_px, o.noise_px)
    pts = uv + rng.normal(size=uv.shape) * sigma[:, None]
    mean = np.where(occ, o.confidence_occluded[0], o.confidence_visible[0])
    std = np.where(occ, o.confidence_occluded[1], o.confidence_visible[1])
    conf = np.clip(mean + std * rng.normal(size=n), 0.0, 1.0)
    out = rng.random(n) < o.outlier_rate
    if out.any():
        centre = uv.mean(axis=0)
        pts[out] = centre + rng.uniform(-o.outlier_box_px, o.outlier_box_px, (int(out.sum()), 2))
        conf[out] = rng.uniform(0.2, 0.7, int(out.sum()))
    conf[~seen] = 0.0
    return SimulatedDetections(points=pts, confidence=conf, true_points=uv, occluded=occ, outlier=out,
                               score=float(conf[seen].mean()) if seen.any() else 0.0)


def _norm_cdf(x: float) -> float:
    from math import erf, sqrt

    return 0.5 * (1.0 + erf(x / sqrt(2.0)))


def _detect_honest(uv, occ, seen, rng, o: SimulatedDetectorOptions, side, previous, *,
                   centre=None) -> SimulatedDetections:
    """The measured model (module notes). Draws, in this order: 46 AR(1) innovations, 21 tail flags, 21×2 tail
    errors — always, so that a seed reproduces a session whatever is missed."""
    eta = rng.normal(size=46)
    tail = rng.random(21) < o.tail_rate
    tail_err = rng.normal(size=(21, 2)) * (o.tail_scale_rel / np.sqrt(2.0 * np.log(2.0)))  # median radial = scale
    rho = o.temporal_rho
    if previous is not None and previous.state is not None:
        state = rho * previous.state + np.sqrt(1.0 - rho * rho) * eta
    else:
        state = eta
    e, d, m, s, q = state[:42].reshape(21, 2), state[42], state[43], state[44], state[45]
    inside = seen & np.isfinite(uv).all(axis=1)
    p = uv[inside]
    box = float(np.max(p.max(axis=0) - p.min(axis=0))) if len(p) >= 2 else 0.0
    occ_frac = float((occ & inside).sum() / max(inside.sum(), 1))
    p_miss = min(1.0, o.miss_rate + o.miss_occluded_slope * occ_frac)
    detected = inside.sum() >= 6 and box >= o.min_box_px and _norm_cdf(m) >= p_miss
    swapped = _norm_cdf(s) < o.swap_rate
    scale = np.exp(o.hand_log_spread * d - 0.5 * o.hand_log_spread ** 2)
    spread = np.asarray(o.spread_rel)[:, None] * np.where(occ, o.occluded_spread_ratio, 1.0)[:, None] * scale
    err_hand = np.asarray(o.bias_rel) + spread * e + np.where(tail[:, None], tail_err, 0.0)
    pts = (uv if centre is None else centre) + box * err_hand @ hand_axes(uv, side)
    c = o.score_coupling
    lo, hi = o.score_range
    score = float(np.clip(o.score_mean + o.score_std * (-c * d + np.sqrt(1.0 - c * c) * q), lo, hi))
    conf = np.where(inside, score, 0.0) if detected else np.zeros(21)
    return SimulatedDetections(points=pts, confidence=conf, true_points=uv, occluded=occ, outlier=tail,
                               detected=bool(detected), swapped=bool(swapped), score=score, state=state)


def write_kp2d(path: str | Path, frames: Sequence[dict], *, options: SimulatedDetectorOptions, seed: int) -> Path:
    """Write ``kp2d.json`` (CONVENTIONS) from ``[{"frame": k, "views": {cam: [{"hand", "points",
    "confidence"}]}}]``, recording the simulator's model (``simulated (honest)`` or ``simulated (oracle)``),
    options and seed."""
    doc = {"schema_version": 1, "backend": BACKEND, "simulated": True, "model": options.model,
           "options": asdict(options), "seed": int(seed), "frames": list(frames)}
    write_json(Path(path), doc)
    return Path(path)


def detect_frame(cameras: Sequence[Camera], hands: Sequence[dict], rng: np.random.Generator,
                 options: SimulatedDetectorOptions | None = None, *,
                 previous: dict[str, list[SimulatedDetections]] | None = None
                 ) -> tuple[dict[str, list[dict]], dict[str, list[SimulatedDetections]]]:
    """Simulated detections of every hand in every camera for one frame.

    Parameters
    ----------
    cameras : the (scaled) cameras of the session
    hands : ``[{"hand": "right" | "left", "keypoints": (21, 3) world metres, "occluders": [TriMesh, ...]}]``,
        the occluders being the doll and the other hands in the world frame; optionally
        ``"detector_keypoints"`` (21, 3) (:func:`definition_keypoints`, see :func:`detect`)
    rng : np.random.Generator
    options : SimulatedDetectorOptions (default: the honest model)
    previous : the ``raw`` of the previous frame (honest: its AR(1) latents continue, matched by camera and
        true side); None starts them afresh

    Returns
    -------
    views : ``{camera name: [{"hand", "points", "confidence"}, ...]}``, the kp2d.json entry of the frame: the
        honest model leaves missed hands out, labels swapped ones with the other side and, of two hands with one
        label, keeps the higher score (as the MediaPipe backend's ``duplicates = drop``)
    raw : ``{camera name: [SimulatedDetections, ...]}`` in the order of ``hands``, missed ones included, with
        the exact projections and occlusion flags
    """
    views: dict[str, list[dict]] = {}
    raw: dict[str, list[SimulatedDetections]] = {}
    for cam in cameras:
        prev = {d.hand: d for d in (previous or {}).get(cam.name, [])}
        raw[cam.name] = []
        for h in hands:
            det = detect(cam, h["keypoints"], h["occluders"], rng, options, side=h["hand"],
                         previous=prev.get(h["hand"]), detector_keypoints=h.get("detector_keypoints"))
            raw[cam.name].append(replace(det, hand=h["hand"]))
        views[cam.name] = _view_entries(raw[cam.name])
    return views, raw


def _view_entries(dets: Sequence[SimulatedDetections]) -> list[dict]:
    """The kp2d.json entries of one view: found hands under their (possibly swapped) label, one per label."""
    best: dict[str, SimulatedDetections] = {}
    for det in dets:
        if not det.detected:
            continue
        label = {"right": "left", "left": "right"}.get(det.hand, det.hand) if det.swapped else det.hand
        if label not in best or det.score > best[label].score:
            best[label] = det
    return [{"hand": label, "points": det.points.tolist(), "confidence": det.confidence.tolist()}
            for label, det in best.items()]


def simulate_session_keypoints(session_root: str | Path, options: SimulatedDetectorOptions | None = None,
                               seed: int = 0, *, progress=None):
    """The simulated detector run on a synthetic session's ground truth (``SESSION/truth``).

    Reads ``truth/rig.json`` (the cameras at image scale), ``truth/hand_poses.json`` (the true 3D
    keypoints of every hand and frame), and, for occlusion, the deformed doll ``truth/object/<frame>.ply``
    (object frame) placed by ``truth/object_poses.json``, plus the other hands' meshes
    ``truth/hand/<frame>_<side>.ply`` when there are several. The noise/outlier/occlusion model of
    :func:`detect` (the honest model unless ``options.oracle``; its AR(1) latents carried from frame to frame),
    one generator ``default_rng([seed, 11])`` drawn frame by frame, camera by camera, hand by hand, as
    :func:`hmdo_geom.synth.sequence.write_interaction_sequence` draws it, so the same seed and options
    reproduce the session's own ``kp2d.json`` (when that writer carries the latents too).

    Parameters
    ----------
    session_root : a session folder with ``truth/``
    options : SimulatedDetectorOptions (default: the honest model)
    seed : int
    progress : callable(done, total) per frame, optional

    Returns
    -------
    :class:`hmdo_geom.hand.kp2d.Keypoints2D` with ``backend = "simulated"``, views in the rig's order (the
    model, ``simulated (honest)`` or ``simulated (oracle)``, is logged)

    Raises
    ------
    FileNotFoundError naming a missing ground-truth file; ValueError for malformed ones.
    """
    from hmdo_geom.fileio import read_json
    from hmdo_geom.hand.kp2d import keypoints_from_frames
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.rig import load_rig

    o = options or SimulatedDetectorOptions()
    truth = Path(session_root) / "truth"
    if not truth.is_dir():
        raise FileNotFoundError(f"{truth}: no ground truth folder (the simulated detector needs a synthetic session)")
    rig = load_rig(truth / "rig.json")
    poses_path = truth / "hand_poses.json"
    doc = read_json(poses_path)
    hands = doc.get("hands") if isinstance(doc, dict) else None
    if not isinstance(hands, list) or not hands:
        raise ValueError(f"{poses_path}: hands: expected a list of hands with per-frame keypoints")
    per_hand: list[tuple[str, dict[int, np.ndarray]]] = []
    det_kps: dict[str, dict[int, np.ndarray]] = {}
    model = _truth_model(truth, o)
    for i, h in enumerate(hands):
        side = h.get("hand")
        if side not in ("right", "left"):
            raise ValueError(f"{poses_path}: hands[{i}].hand: expected 'right' or 'left', got {side!r}")
        kps = {}
        for j, fr in enumerate(h.get("frames", [])):
            kp = np.asarray(fr.get("keypoints"), dtype=np.float64)
            if kp.shape != (21, 3):
                raise ValueError(f"{poses_path}: hands[{i}].frames[{j}].keypoints: expected shape (21, 3), "
                                 f"got {kp.shape}")
            kps[int(fr["frame"])] = kp
            if model is not None and fr.get("theta") is not None and h.get("shape") is None:
                m = model if model.side == side else model.mirrored()
                det_kps.setdefault(side, {})[int(fr["frame"])] = definition_keypoints(m, fr["theta"], o)
        per_hand.append((side, kps))
    frame_ids = sorted(set().union(*(set(k) for _, k in per_hand)))
    object_R_t = {}
    if (truth / "object_poses.json").is_file():
        for fr in read_json(truth / "object_poses.json").get("frames", []):
            object_R_t[int(fr["frame"])] = (np.asarray(fr["R"], dtype=np.float64),
                                            np.asarray(fr["t"], dtype=np.float64))
    else:
        logger.info("%s: no object_poses.json; only the hands occlude", truth)
    logger.info("%s: %s detector, seed %d, %d frames", session_root, o.model, seed, len(frame_ids))
    rng = np.random.default_rng([seed, 11])
    frames = []
    raw = None
    for n, k in enumerate(frame_ids):
        occluders: list[TriMesh] = []
        if k in object_R_t:
            R, t = object_R_t[k]
            path = truth / "object" / f"{k:06d}.ply"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: deformed object of frame {k} missing (object_poses.json lists it)")
            occluders.append(load_mesh(path).transformed(R, t))
        sides = [s for s, kps in per_hand if k in kps]
        hand_meshes = {}
        if len(sides) > 1:
            for s in sides:
                path = truth / "hand" / f"{k:06d}_{s}.ply"
                if path.is_file():
                    hand_meshes[s] = load_mesh(path)
        entries = [{"hand": s, "keypoints": kps[k], "detector_keypoints": det_kps.get(s, {}).get(k),
                    "occluders": occluders + [m for s2, m in hand_meshes.items() if s2 != s]}
                   for s, kps in per_hand if k in kps]
        views, raw = detect_frame(list(rig.cameras), entries, rng, o, previous=raw)
        frames.append({"frame": k, "views": views})
        if progress is not None:
            progress(n + 1, len(frame_ids))
    return replace(keypoints_from_frames(frames, backend=BACKEND, camera_names=rig.names, source=str(poses_path)),
                   model=o.model)


def _truth_model(truth: Path, o: SimulatedDetectorOptions):
    """The world's hand model (``truth/hand_model.npz``) when the honest model centres on detector keypoints."""
    if o.oracle or o.keypoint_definition == "model" or not (truth / "hand_model.npz").is_file():
        return None
    from hmdo_geom.hand.model import HandModel

    return HandModel.load(truth / "hand_model.npz")


@dataclass(frozen=True)
class SimulatedDetector:
    """The detector plug-in ``simulated`` (:class:`hmdo_geom.hand.detect.base.SessionDetector`).

    Its flags and their defaults (those of :class:`SimulatedDetectorOptions`) reach ``hmdo hand detect``
    through the entry-point group ``hmdo_geom.keypoint_detectors`` (:mod:`hmdo_geom.plugins`).
    """

    title: str = "simulated backend (synthetic sessions with truth/)"
    needs_truth: bool = True

    def add_arguments(self, group) -> None:
        """``--oracle``, ``--noise-px``, ``--occluded-noise-px``, ``--outlier-rate``, ``--outlier-box-px``
        (the last four: the oracle model's), ``--seed``."""
        o = SimulatedDetectorOptions()
        group.add_argument("--oracle", action="store_true", default=o.oracle,
                           help="the oracle model (confidences flag hidden keypoints and outliers; for tests of "
                                "other stages) instead of the honest one measured on MediaPipe")
        group.add_argument("--noise-px", type=float, default=o.noise_px,
                           help="oracle model: Gaussian noise std of visible keypoints, pixels")
        group.add_argument("--occluded-noise-px", type=float, default=o.occluded_noise_px,
                           help="oracle model: noise std of occluded keypoints, pixels")
        group.add_argument("--outlier-rate", type=float, default=o.outlier_rate,
                           help="oracle model: fraction of keypoints replaced by outliers")
        group.add_argument("--outlier-box-px", type=float, default=o.outlier_box_px,
                           help="oracle model: outliers land in this half-size box, pixels")
        group.add_argument("--seed", type=int, default=0)

    def from_args(self, args) -> tuple[SimulatedDetectorOptions, int]:
        """``(options, seed)`` from the flags of :meth:`add_arguments` (an ``argparse.Namespace``)."""
        opts = SimulatedDetectorOptions(oracle=bool(getattr(args, "oracle", False)), noise_px=args.noise_px,
                                        occluded_noise_px=args.occluded_noise_px, outlier_rate=args.outlier_rate,
                                        outlier_box_px=args.outlier_box_px)
        if not opts.oracle and any(getattr(args, k) != getattr(SimulatedDetectorOptions(), k) for k in
                                   ("noise_px", "occluded_noise_px", "outlier_rate", "outlier_box_px")):
            logger.warning("--noise-px/--occluded-noise-px/--outlier-rate/--outlier-box-px set the oracle model; "
                           "the honest model (the default) uses its measured statistics: add --oracle")
        return opts, args.seed

    def config(self, options: SimulatedDetectorOptions) -> dict:
        """``{"backend": "simulated", "model": "simulated (honest)" | "simulated (oracle)", **options}``."""
        return {"backend": BACKEND, "model": options.model, **asdict(options)}

    def detect(self, session_root: str | Path, options: SimulatedDetectorOptions | None = None, seed: int = 0, *,
               progress=None):
        """:func:`simulate_session_keypoints`."""
        return simulate_session_keypoints(session_root, options, seed, progress=progress)


#: the entry point ``simulated`` of ``hmdo_geom.keypoint_detectors`` (pyproject.toml)
SIMULATED_DETECTOR = SimulatedDetector()
