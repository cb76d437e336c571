"""A SIMULATED 2D hand keypoint detector: a stand-in for benchmarks, not a real detector.

It reads the ground truth of a synthetic session: the true 3D keypoints are projected into every
camera and perturbed with Gaussian pixel noise; a fraction of detections are outliers (uniform in a
box around the hand's projection); keypoints hidden from the camera by the doll or by another hand
(ray cast to the keypoint, the hand's own skin ignored) get lower confidence and extra noise;
keypoints outside the image get confidence 0. The result is written as ``kp2d.json`` (CONVENTIONS)
with ``backend = "simulated"``. The real detectors belong to the hand-tracking stage.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.fileio import write_json
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

BACKEND = "simulated"


@dataclass(frozen=True, kw_only=True)
class SimulatedDetectorOptions:
    """Options of the simulated detector.

    Attributes
    ----------
    noise_px : float, pixels, std of the Gaussian noise on visible keypoints (per axis)
    occluded_noise_px : float, pixels, std on occluded keypoints
    outlier_rate : float in [0, 1], fraction of detections replaced by a uniform point
    outlier_box_px : float, pixels, half size of the box around the hand in which outliers land
    confidence_visible, confidence_occluded : (mean, std) of the confidence of each kind
    occlusion_tolerance : float, metres, a hit this close before the keypoint does not occlude it
    """

    noise_px: float = 2.0
    occluded_noise_px: float = 6.0
    outlier_rate: float = 0.02
    outlier_box_px: float = 40.0
    confidence_visible: tuple[float, float] = (0.9, 0.05)
    confidence_occluded: tuple[float, float] = (0.3, 0.1)
    occlusion_tolerance: float = 0.002

    def __post_init__(self) -> None:
        if not 0.0 <= self.outlier_rate <= 1.0:
            raise ValueError(f"outlier_rate: expected a fraction in [0, 1], got {self.outlier_rate}")
        if self.noise_px < 0 or self.occluded_noise_px < 0:
            raise ValueError("noise_px, occluded_noise_px: expected non-negative pixel stds")


@dataclass(frozen=True, kw_only=True, eq=False)
class SimulatedDetections:
    """Detections of one hand in one view.

    Attributes
    ----------
    points : (21, 2) float64, pixels (OpenCV convention)
    confidence : (21,) float64 in [0, 1]
    true_points : (21, 2) float64, pixels, the exact projections
    occluded : (21,) bool
    outlier : (21,) bool
    """

    points: np.ndarray
    confidence: np.ndarray
    true_points: np.ndarray
    occluded: np.ndarray
    outlier: np.ndarray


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


def detect(camera: Camera, keypoints: np.ndarray, occluders: Sequence[TriMesh], rng: np.random.Generator,
           options: SimulatedDetectorOptions | None = None) -> SimulatedDetections:
    """Simulated detections of one hand's 21 true keypoints ``(21, 3)`` (world, metres) in one camera."""
    o = options or SimulatedDetectorOptions()
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape != (21, 3):
        raise ValueError(f"keypoints: expected shape (21, 3), got {kp.shape}")
    uv, z = camera.project(kp)
    occ = occlusion(camera, kp, occluders, tolerance=o.occlusion_tolerance)
    sigma = np.where(occ, o.occluded_noise_px, o.noise_px)
    pts = uv + rng.normal(size=uv.shape) * sigma[:, None]
    mean = np.where(occ, o.confidence_occluded[0], o.confidence_visible[0])
    std = np.where(occ, o.confidence_occluded[1], o.confidence_visible[1])
    conf = np.clip(mean + std * rng.normal(size=len(kp)), 0.0, 1.0)
    out = rng.random(len(kp)) < o.outlier_rate
    if out.any():
        centre = uv.mean(axis=0)
        pts[out] = centre + rng.uniform(-o.outlier_box_px, o.outlier_box_px, (int(out.sum()), 2))
        conf[out] = rng.uniform(0.2, 0.7, int(out.sum()))
    seen = (z > 0) & camera.in_image(uv)
    conf[~seen] = 0.0
    return SimulatedDetections(points=pts, confidence=conf, true_points=uv, occluded=occ, outlier=out)


def write_kp2d(path: str | Path, frames: Sequence[dict], *, options: SimulatedDetectorOptions, seed: int) -> Path:
    """Write ``kp2d.json`` (CONVENTIONS) from ``[{"frame": k, "views": {cam: [{"hand", "points",
    "confidence"}]}}]``, recording the simulator's options and seed."""
    doc = {"schema_version": 1, "backend": BACKEND, "simulated": True,
           "options": asdict(options), "seed": int(seed), "frames": list(frames)}
    write_json(Path(path), doc)
    return Path(path)


def detect_frame(cameras: Sequence[Camera], hands: Sequence[dict], rng: np.random.Generator,
                 options: SimulatedDetectorOptions | None = None
                 ) -> tuple[dict[str, list[dict]], dict[str, list[SimulatedDetections]]]:
    """Simulated detections of every hand in every camera for one frame.

    Parameters
    ----------
    cameras : the (scaled) cameras of the session
    hands : ``[{"hand": "right" | "left", "keypoints": (21, 3) world metres, "occluders": [TriMesh, ...]}]``,
        the occluders being the doll and the other hands in the world frame
    rng : np.random.Generator

    Returns
    -------
    views : ``{camera name: [{"hand", "points", "confidence"}, ...]}``, the kp2d.json entry of the frame
    raw : ``{camera name: [SimulatedDetections, ...]}``, with the exact projections and occlusion flags
    """
    views: dict[str, list[dict]] = {}
    raw: dict[str, list[SimulatedDetections]] = {}
    for cam in cameras:
        views[cam.name] = []
        raw[cam.name] = []
        for h in hands:
            det = detect(cam, h["keypoints"], h["occluders"], rng, options)
            views[cam.name].append({"hand": h["hand"], "points": det.points.tolist(),
                                    "confidence": det.confidence.tolist()})
            raw[cam.name].append(det)
    return views, raw


def simulate_session_keypoints(session_root: str | Path, options: SimulatedDetectorOptions | None = None,
                               seed: int = 0, *, progress=None):
    """The simulated detector run on a synthetic session's ground truth (``SESSION/truth``).

    Reads ``truth/rig.json`` (the cameras at image scale), ``truth/hand_poses.json`` (the true 3D
    keypoints of every hand and frame), and, for occlusion, the deformed doll ``truth/object/<frame>.ply``
    (object frame) placed by ``truth/object_poses.json``, plus the other hands' meshes
    ``truth/hand/<frame>_<side>.ply`` when there are several. The noise/outlier/occlusion model of
    :func:`detect`, one generator ``default_rng([seed, 11])`` drawn frame by frame, camera by camera,
    hand by hand, exactly as :func:`hmdo_geom.synth.sequence.write_interaction_sequence` draws it, so
    the same seed and options reproduce the session's own ``kp2d.json``.

    Parameters
    ----------
    session_root : a session folder with ``truth/``
    options : SimulatedDetectorOptions (default: the defaults)
    seed : int
    progress : callable(done, total) per frame, optional

    Returns
    -------
    :class:`hmdo_geom.hand.kp2d.Keypoints2D` with ``backend = "simulated"``, views in the rig's order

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
        per_hand.append((side, kps))
    frame_ids = sorted(set().union(*(set(k) for _, k in per_hand)))
    object_R_t = {}
    if (truth / "object_poses.json").is_file():
        for fr in read_json(truth / "object_poses.json").get("frames", []):
            object_R_t[int(fr["frame"])] = (np.asarray(fr["R"], dtype=np.float64),
                                            np.asarray(fr["t"], dtype=np.float64))
    else:
        logger.info("%s: no object_poses.json; only the hands occlude", truth)
    rng = np.random.default_rng([seed, 11])
    frames = []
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
        entries = [{"hand": s, "keypoints": kps[k],
                    "occluders": occluders + [m for s2, m in hand_meshes.items() if s2 != s]}
                   for s, kps in per_hand if k in kps]
        views, _ = detect_frame(list(rig.cameras), entries, rng, o)
        frames.append({"frame": k, "views": views})
        if progress is not None:
            progress(n + 1, len(frame_ids))
    return keypoints_from_frames(frames, backend=BACKEND, camera_names=rig.names, source=str(poses_path))


@dataclass(frozen=True)
class SimulatedDetector:
    """The detector plug-in ``simulated`` (:class:`hmdo_geom.hand.detect.base.SessionDetector`).

    Its flags and their defaults (those of :class:`SimulatedDetectorOptions`) reach ``hmdo hand detect``
    through the entry-point group ``hmdo_geom.keypoint_detectors`` (:mod:`hmdo_geom.plugins`).
    """

    title: str = "simulated backend (synthetic sessions with truth/)"
    needs_truth: bool = True

    def add_arguments(self, group) -> None:
        """``--noise-px``, ``--occluded-noise-px``, ``--outlier-rate``, ``--outlier-box-px``, ``--seed``."""
        o = SimulatedDetectorOptions()
        group.add_argument("--noise-px", type=float, default=o.noise_px,
                           help="Gaussian noise std of visible keypoints, pixels")
        group.add_argument("--occluded-noise-px", type=float, default=o.occluded_noise_px,
                           help="noise std of occluded keypoints, pixels")
        group.add_argument("--outlier-rate", type=float, default=o.outlier_rate,
                           help="fraction of keypoints replaced by outliers")
        group.add_argument("--outlier-box-px", type=float, default=o.outlier_box_px,
                           help="outliers land in this half-size box, pixels")
        group.add_argument("--seed", type=int, default=0)

    def from_args(self, args) -> tuple[SimulatedDetectorOptions, int]:
        """``(options, seed)`` from the flags of :meth:`add_arguments` (an ``argparse.Namespace``)."""
        opts = SimulatedDetectorOptions(noise_px=args.noise_px, occluded_noise_px=args.occluded_noise_px,
                                        outlier_rate=args.outlier_rate, outlier_box_px=args.outlier_box_px)
        return opts, args.seed

    def config(self, options: SimulatedDetectorOptions) -> dict:
        """``{"backend": "simulated", **options}`` (JSON-ready)."""
        return {"backend": BACKEND, **asdict(options)}

    def detect(self, session_root: str | Path, options: SimulatedDetectorOptions | None = None, seed: int = 0, *,
               progress=None):
        """:func:`simulate_session_keypoints`."""
        return simulate_session_keypoints(session_root, options, seed, progress=progress)


#: the entry point ``simulated`` of ``hmdo_geom.keypoint_detectors`` (pyproject.toml)
SIMULATED_DETECTOR = SimulatedDetector()
