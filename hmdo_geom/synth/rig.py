"""The synthetic capture rig, modelled on the paper's (§3.1): 10 industrial cameras, 2048×1536,
8 mm lenses on 3.45 µm pixels (f ≈ 2319 px), on the upper hemisphere around a 40 cm workspace.

World frame: metres, +z up, origin at the centre of the table top; the workspace is a sphere of
diameter ``workspace_diameter`` centred ``workspace_center`` above it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.rig import Rig
from hmdo_geom.transforms import look_at, rotvec_to_matrix


@dataclass(frozen=True, kw_only=True)
class SynthRigOptions:
    """Parameters of :func:`make_rig`; the defaults are the paper's rig.

    Attributes
    ----------
    n_cameras : int
    size_wh : (width, height) pixels
    focal_length_mm, pixel_pitch_um : lens and sensor (f_px = focal_length_mm / pixel_pitch_um * 1000)
    radius_range : (min, max) metres from the workspace centre
    elevation_range_deg : (min, max) elevation above the horizontal plane through the workspace centre
    workspace_center : (3,) metres; workspace_diameter : metres
    distortion : bool, small realistic barrel distortion (k1, k2, p1, p2, k3) when True
    """

    n_cameras: int = 10
    size_wh: tuple[int, int] = (2048, 1536)
    focal_length_mm: float = 8.0
    pixel_pitch_um: float = 3.45
    radius_range: tuple[float, float] = (0.70, 0.80)
    elevation_range_deg: tuple[float, float] = (15.0, 60.0)
    workspace_center: tuple[float, float, float] = (0.0, 0.0, 0.15)
    workspace_diameter: float = 0.40
    distortion: bool = True
    name: str = "hmdo-synth-rig"

    def __post_init__(self) -> None:
        if self.n_cameras < 1:
            raise ValueError(f"n_cameras: expected at least 1, got {self.n_cameras}")
        if min(self.size_wh) < 8:
            raise ValueError(f"size_wh: expected at least 8×8 pixels, got {self.size_wh}")
        lo, hi = self.radius_range
        if not 0 < lo <= hi:
            raise ValueError(f"radius_range: expected 0 < min <= max, got {self.radius_range}")
        if self.focal_length_mm <= 0 or self.pixel_pitch_um <= 0:
            raise ValueError("focal_length_mm and pixel_pitch_um must be positive")

    @property
    def focal_px(self) -> float:
        return self.focal_length_mm / self.pixel_pitch_um * 1000.0


def make_rig(options: SynthRigOptions | None = None, *, seed: int = 0) -> Rig:
    """Build the synthetic rig, deterministic by seed.

    Cameras alternate between a low and a high ring (elevations spread over
    ``elevation_range_deg``), azimuths evenly spaced with ±8° jitter, each aimed at the workspace
    centre within ±1 cm, rolled by up to ±3°, with focal lengths within ±0.5 % and principal
    points within ±12 px of the centre. Distortion is mild barrel (k1 ∈ [−0.12, −0.06]).

    Returns
    -------
    Rig with cameras ``cam_00``, ``cam_01``, ... and ``metadata`` holding the options and seed.
    """
    o = options or SynthRigOptions()
    rng = np.random.default_rng(seed)
    n = o.n_cameras
    center = np.asarray(o.workspace_center, dtype=np.float64)
    w, h = o.size_wh
    lo_el, hi_el = np.deg2rad(o.elevation_range_deg)
    cams = []
    for i in range(n):
        az = 2 * np.pi * i / n + np.deg2rad(rng.uniform(-8, 8))
        ring = (i % 2) if n > 1 else 0.5
        el = lo_el + (hi_el - lo_el) * (0.15 + 0.7 * ring) + np.deg2rad(rng.uniform(-4, 4))
        r = rng.uniform(*o.radius_range)
        eye = center + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        target = center + rng.uniform(-0.01, 0.01, 3)
        R, _ = look_at(eye, target, up=(0.0, 0.0, 1.0))
        roll = np.deg2rad(rng.uniform(-3, 3))
        R = rotvec_to_matrix(np.array([0.0, 0.0, roll])) @ R  # roll about the optical axis
        t = -R @ eye
        f = o.focal_px * (1 + rng.uniform(-0.005, 0.005))
        K = np.array([[f * (1 + rng.uniform(-5e-4, 5e-4)), 0.0, (w - 1) / 2 + rng.uniform(-12, 12)],
                      [0.0, f, (h - 1) / 2 + rng.uniform(-12, 12)],
                      [0.0, 0.0, 1.0]])
        if o.distortion:
            dist = np.array([rng.uniform(-0.12, -0.06), rng.uniform(0.05, 0.15),
                             rng.uniform(-3e-4, 3e-4), rng.uniform(-3e-4, 3e-4), 0.0])
        else:
            dist = np.zeros(5)
        cams.append(Camera(name=f"cam_{i:02d}", size_wh=(w, h), K=K, dist=dist, R=R, t=t,
                           serial=f"SYN{seed:04d}{i:03d}"))
    meta = {"generator": "hmdo_geom.synth.rig.make_rig", "seed": seed, "options": asdict(o)}
    return Rig(cameras=tuple(cams), name=o.name, metadata=meta)


def workspace_points(options: SynthRigOptions | None = None, n: int = 2000, *, seed: int = 0) -> np.ndarray:
    """(n, 3) float64 points on the workspace sphere's surface, metres (for visibility checks)."""
    o = options or SynthRigOptions()
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.asarray(o.workspace_center) + 0.5 * o.workspace_diameter * d
