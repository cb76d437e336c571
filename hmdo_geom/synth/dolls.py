"""The twelve zodiac plush dolls of HMDO (paper §3.2, §5.1) as procedural, textured templates.

Each doll is a signed distance field: ellipsoids, capsules and tapered capsules joined by polynomial
smooth unions (:mod:`hmdo_geom.mesh.sdf`) in a chibi sitting pose (big head, stubby limbs, flat
base). The field is sampled on a narrow-band grid, extracted with marching cubes (libigl) and
isotropically remeshed (pymeshlab) to the paper's template budget: 6,000–13,000 vertices and
12,000–25,000 faces, one watertight, 2-manifold, genus-0, outward-oriented component.

Frame of every doll: metres, origin at the centre of the base (bottom of the bounding box,
centred in x and y), +z up, +x the direction the face looks, left/right symmetric about y = 0
(the texture need not be).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import igl
import numpy as np

from hmdo_geom.mesh.remesh import (
    RemeshOptions,
    closed_genus0_problem,
    min_angle_deg,
    remesh_to_vertex_count,
    signed_volume,
)
from hmdo_geom.mesh.sdf import Chain, Ellipsoid, RoundCone, Shape, rotation, sample_narrow_band, smooth_max, smooth_min
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

GENERATOR = "hmdo_geom.synth.dolls"
GENERATOR_VERSION = "1.0"
DOLL_KINDS = ("rat", "ox", "tiger", "rabbit", "dragon", "snake", "horse", "goat", "monkey", "rooster", "dog",
              "pig")
VERTEX_RANGE = (6000, 13000)  # the paper's template budget (§5.1) ...
FACE_RANGE = (12000, 25000)
TARGET_RANGE = (6000, 12500)  # ... where F = 2V - 4 (closed, genus 0) caps V at 12,502


@dataclass(frozen=True, kw_only=True)
class DollOptions:
    """Knobs of :func:`make_doll` (the defaults give the tested guarantees).

    Attributes
    ----------
    grid_step : float, metres
        Marching-cubes grid spacing in the doll's design frame (about 1.5–2 mm is plenty before
        remeshing; the design frame is within ±30 % of the final size).
    coarse_factor : int
        The field is first sampled every ``coarse_factor`` cells; only cells near the surface are
        then sampled finely (narrow band).
    blend_scale : float
        Multiplier on every part's smooth-union radius (larger: softer, rounder seams).
    remesh_iterations : int
        Iterations of pymeshlab's isotropic explicit remeshing per attempt.
    vertex_tolerance : float
        Accepted relative deviation of the vertex count from ``target_vertices`` before a second
        remeshing attempt with a corrected edge length.
    polish_below_deg : float, degrees
        If the smallest triangle angle is below this, up to two extra remeshing passes of two
        iterations run on the result.
    color_noise : float
        Amplitude of the seeded multiplicative colour noise (0 disables it).
    """

    grid_step: float = 0.0018
    coarse_factor: int = 4
    blend_scale: float = 1.0
    remesh_iterations: int = 5
    vertex_tolerance: float = 0.08
    polish_below_deg: float = 15.0
    color_noise: float = 0.07

    def remesh_options(self) -> RemeshOptions:
        return RemeshOptions(iterations=self.remesh_iterations, vertex_tolerance=self.vertex_tolerance,
                             polish_below_deg=self.polish_below_deg)


@dataclass(frozen=True, kw_only=True)
class DollInfo:
    """Documentation of one doll kind.

    Attributes
    ----------
    kind : str
    description : str
    parts : tuple of str
        Geometric parts, in the order they are blended (left/right pairs named once).
    colors : dict of str to (3,) tuple of int
        Colour regions and paint patches, uint8 RGB.
    size : float, metres
        Nominal largest extent before the seeded ±5 % jitter.
    """

    kind: str
    description: str
    parts: tuple[str, ...]
    colors: dict
    size: float


def _check_kind(kind: str) -> None:
    if kind not in DOLL_KINDS:
        raise ValueError(f"unknown doll kind {kind!r}; expected one of {', '.join(DOLL_KINDS)}")


# --------------------------------------------------------------------------- design (nominal frame)

_BLACK, _WHITE = (25, 22, 22), (250, 250, 250)


@dataclass(frozen=True, kw_only=True)
class _Part:
    name: str
    shape: Shape
    blend: float
    region: str


@dataclass(frozen=True, kw_only=True)
class _Paint:
    name: str
    shape: Shape
    rgb: tuple[int, int, int]
    only: tuple[str, ...] | None = None
    on_top: bool = False


class _Spec:
    """A doll under construction: parts blended in order, colour regions, paint patches, patterns."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.parts: list[_Part] = []
        self.paints: list[_Paint] = []
        self.patterns: list[tuple[tuple[str, ...], Callable, tuple[int, int, int]]] = []
        self.palette: dict[str, tuple[int, int, int]] = {}
        self.size, self.base_blend, self.description = 0.2, 0.006, ""
        self._jitter: dict[str, float] = {}

    def jitter(self, key: str) -> float:
        """A seeded factor in [0.95, 1.05], the same for every call with ``key``."""
        if key not in self._jitter:
            self._jitter[key] = float(self.rng.uniform(0.95, 1.05))
        return self._jitter[key]

    def add(self, name: str, shape: Shape, k: float = 0.012, region: str = "fur", pair: bool = False) -> None:
        for s in (shape, shape.mirrored()) if pair else (shape,):
            self.parts.append(_Part(name=name, shape=s, blend=k, region=region))

    def paint(self, name: str, shape: Shape, rgb: tuple[int, int, int], pair: bool = False,
              only: tuple[str, ...] | None = None, on_top: bool = False) -> None:
        """A colour patch on the surface inside ``shape`` (regions ``only``); ``on_top`` ones last."""
        for s in (shape, shape.mirrored()) if pair else (shape,):
            self.paints.append(_Paint(name=name, shape=s, rgb=rgb, only=only, on_top=on_top))


def _rot(axis: str, angle_deg: float) -> np.ndarray:
    return rotation(axis, np.radians(angle_deg))


def _E(c, r, axes=None) -> Ellipsoid:
    return Ellipsoid(center=np.asarray(c, float), radii=np.asarray(r, float), axes=axes)


def _C(a, b, ra: float, rb: float | None = None) -> RoundCone:
    return RoundCone(a=np.asarray(a, float), b=np.asarray(b, float), ra=ra, rb=ra if rb is None else rb)


def _surf(c, r, az_deg: float, el_deg: float) -> np.ndarray:
    """The point of the axis-aligned ellipsoid ``(c, r)`` in the direction (azimuth, elevation)."""
    az, el = np.radians(az_deg), np.radians(el_deg)
    return np.asarray(c, float) + np.asarray(r, float) * [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                                           np.sin(el)]


def _wave_noise(p: np.ndarray, rng: np.random.Generator, n: int, wl: tuple[float, float]) -> np.ndarray:
    """Smooth seeded noise in about [-1, 1]: a sum of ``n`` plane waves of wavelength in ``wl`` metres."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k = 2 * np.pi / rng.uniform(*wl, size=n)
    return np.cos(p @ (d * k[:, None]).T + rng.uniform(0, 2 * np.pi, n)).sum(axis=1) * np.sqrt(2.0 / n)


def _chibi(s: _Spec, *, body=(0.052, 0.05, 0.06), head=(0.058, 0.064, 0.054), head_x=0.012, arms=True,
           foot=(0.027, 0.019, 0.016), arm_r=0.014, eye_az=30.0, eye_el=8.0, eye_r=0.0105, eye_rgb=_BLACK):
    """Body, head, sitting legs, stubby arms and eyes shared by the four-legged dolls."""
    br = np.asarray(body) * s.jitter("body")
    bc = np.array([0.0, 0.0, br[2] - 0.005])
    hr = np.asarray(head) * s.jitter("head")
    hc = np.array([head_x, 0.0, bc[2] + br[2] + hr[2] - 0.014])
    s.add("body", _E(bc, br), k=0.0)
    s.add("head", _E(hc, hr), k=0.022)
    jl = s.jitter("limbs")
    s.add("thigh", _E([0.25 * br[0], 0.75 * br[1], 0.022], np.array([0.034, 0.022, 0.022]) * jl), k=0.012,
          pair=True, region="limb")
    fr = np.asarray(foot) * jl
    s.add("foot", _E([0.95 * br[0] + 0.2 * fr[0], 0.72 * br[1], fr[2] - 0.004], fr), k=0.01, pair=True,
          region="foot")
    if arms:
        s.add("arm", _C([0.35 * br[0], 0.8 * br[1], bc[2] + 0.55 * br[2]], [br[0], 0.85 * br[1], bc[2]],
                        arm_r * jl), k=0.01, pair=True, region="limb")
    e = _surf(hc, hr, eye_az, eye_el)
    s.paint("eye", _E(e, [eye_r] * 3), eye_rgb, pair=True, on_top=True)
    s.paint("eye highlight", _E(_surf(hc, hr, eye_az - 4, eye_el + 5), [0.36 * eye_r] * 3), _WHITE, pair=True,
            on_top=True)
    return hc, hr, bc, br


def _rat(s: _Spec) -> None:
    s.description = "grey rat: big round ears, pointed snout, long thin pink tail lying on the ground"
    s.palette = {"fur": (150, 148, 155), "tail": (232, 172, 172), "foot": (232, 172, 172)}
    hc, hr, bc, br = _chibi(s, head=(0.056, 0.06, 0.05))
    s.add("snout", _C(hc + [0.6 * hr[0], 0, -0.01], hc + [hr[0] + 0.035, 0, -0.018], 0.026, 0.011), k=0.015)
    ear = _E(hc + [-0.008, 0.05, 0.042], np.array([0.008, 0.03, 0.03]) * s.jitter("ear"), _rot("x", -25))
    s.add("ear", ear, k=0.008, pair=True)
    s.paint("inner ear", _E(hc + [-0.001, 0.05, 0.042], [0.004, 0.021, 0.021], _rot("x", -25)), (238, 170, 180),
            pair=True)
    jt = s.jitter("tail")
    pts = np.array([[-0.03, 0, 0.016], [-0.07, 0.0, 0.008], [-0.1, 0.025, 0.007], [-0.1, 0.06, 0.007],
                    [-0.08, 0.085, 0.007]]) * [jt, jt, 1]
    s.add("tail", Chain(points=pts, radii=[0.009, 0.007, 0.006, 0.0055, 0.005]), k=0.008, region="tail")
    s.paint("nose", _E(hc + [hr[0] + 0.045, 0, -0.018], [0.008] * 3), (205, 105, 120))
    s.paint("belly", _E(bc + [0.04, 0, 0.005], [0.03, 0.04, 0.045]), (215, 210, 205), only=("fur",))
    s.size = 0.21


def _ox(s: _Spec) -> None:
    s.description = "white ox with black patches: wide pink muzzle, cream horns curving up, side ears"
    s.palette = {"fur": (245, 244, 238), "muzzle": (238, 196, 178), "horn": (236, 222, 170), "foot": (90, 70, 60)}
    hc, hr, bc, br = _chibi(s, body=(0.056, 0.054, 0.06), head=(0.056, 0.066, 0.05))
    s.add("muzzle", _E(hc + [0.046, 0, -0.018], [0.028, 0.042, 0.026]), k=0.012, region="muzzle")
    jh = s.jitter("horn")
    pts = hc + np.array([[-0.005, 0.04, 0.03], [-0.005, 0.07, 0.045], [0.0, 0.088, 0.07], [0.005, 0.09, 0.09]]) * jh
    s.add("horn", Chain(points=pts, radii=[0.012, 0.01, 0.008, 0.005]), k=0.006, pair=True, region="horn")
    s.add("ear", _E(hc + [-0.005, 0.068, 0.0], [0.01, 0.022, 0.011], _rot("x", 15)), k=0.008, pair=True)
    s.add("tail", Chain(points=np.array([[-0.045, 0, 0.045], [-0.07, 0, 0.03], [-0.078, 0, 0.012]]),
                        radii=[0.007, 0.006, 0.009]), k=0.006)
    s.paint("nostril", _E(hc + [0.073, 0.016, -0.015], [0.004, 0.004, 0.005]), (90, 50, 50), pair=True)
    s.patterns.append((("fur", "limb"), lambda p, rng: np.clip((_wave_noise(p, rng, 10, (0.05, 0.09)) - 0.35)
                                                                 / 0.1, 0, 1), (30, 28, 30)))
    s.size = 0.2


def _stripes(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    theta = np.arctan2(p[:, 1], p[:, 0])
    g = 7 * theta + 1.5 * np.sin(60 * p[:, 2] + rng.uniform(0, 2 * np.pi)) + 30 * p[:, 2]
    return np.clip((np.sin(g) - 0.62) / 0.12, 0, 1)


def _tiger(s: _Spec) -> None:
    s.description = "orange tiger with dark stripes: white muzzle and belly, small round ears, thick tail"
    s.palette = {"fur": (236, 138, 38), "muzzle": (246, 240, 228)}
    hc, hr, bc, br = _chibi(s, body=(0.054, 0.05, 0.06), head=(0.06, 0.068, 0.054))
    s.add("muzzle", _E(hc + [0.048, 0, -0.018], [0.024, 0.036, 0.02]), k=0.012, region="muzzle")
    s.add("ear", _E(hc + [-0.006, 0.046, 0.044], np.array([0.01, 0.018, 0.017]) * s.jitter("ear"),
                    _rot("x", -30)), k=0.008, pair=True)
    pts = np.array([[-0.035, 0, 0.025], [-0.075, 0.0, 0.015], [-0.095, 0.035, 0.013], [-0.085, 0.07, 0.013]])
    s.add("tail", Chain(points=pts * [s.jitter("tail"), 1, 1], radii=[0.014, 0.012, 0.011, 0.01]), k=0.01)
    s.patterns.append((("fur", "limb"), _stripes, (45, 32, 28)))
    s.paint("belly", _E(bc + [0.04, 0, 0.005], [0.03, 0.038, 0.045]), (246, 240, 228), only=("fur",))
    s.paint("nose", _E(hc + [0.072, 0, -0.008], [0.007, 0.009, 0.006]), (60, 40, 40))
    s.paint("tail tip", _E([-0.085 * s.jitter("tail"), 0.07, 0.013], [0.016] * 3), (45, 32, 28))
    s.size = 0.21


def _rabbit(s: _Spec) -> None:
    s.description = "white rabbit: long upright ears with pink insides, red eyes, round tail puff, big feet"
    s.palette = {"fur": (246, 245, 241)}
    hc, hr, bc, br = _chibi(s, body=(0.05, 0.048, 0.058), head=(0.056, 0.06, 0.052), foot=(0.033, 0.02, 0.016),
                            eye_rgb=(130, 20, 35))
    s.add("snout", _E(hc + [0.042, 0, -0.014], [0.02, 0.03, 0.018]), k=0.012)
    je = s.jitter("ear")
    axes = _rot("x", -12) @ _rot("y", -10)
    ec = hc + [-0.012, 0.03, 0.035 + 0.055 * je]
    s.add("ear", _E(ec, [0.01, 0.02, 0.055 * je], axes), k=0.01, pair=True)
    s.paint("inner ear", _E(ec + axes @ [0.008, 0, 0.004], [0.006, 0.012, 0.045 * je], axes), (242, 168, 185),
            pair=True)
    s.add("tail", _E([-br[0] - 0.002, 0, 0.035], [0.018] * 3), k=0.01)
    s.paint("nose", _E(hc + [0.061, 0, -0.008], [0.006, 0.007, 0.005]), (222, 118, 140))
    s.size = 0.25


def _dragon(s: _Spec) -> None:
    s.description = "green dragon with scales: yellow belly, long snout, yellow horns, orange back spikes, tail"
    s.palette = {"fur": (72, 160, 82), "horn": (246, 226, 150), "spike": (236, 124, 40)}
    hc, hr, bc, br = _chibi(s, body=(0.054, 0.05, 0.06), head=(0.055, 0.06, 0.05))
    s.add("snout", _C(hc + [0.02, 0, -0.008], hc + [0.075, 0, -0.016], 0.032, 0.022), k=0.012)
    jh = s.jitter("horn")
    s.add("horn", _C(hc + [-0.015, 0.03, 0.035], hc + np.array([-0.05, 0.045, 0.075]) * [1, 1, jh], 0.01, 0.004),
          k=0.006, pair=True, region="horn")
    for el in (60.0, 30.0, 0.0):  # spikes down the back of the body, one behind the head
        base = _surf(bc, br, 180.0, el) * [0.9, 1, 1]
        out = np.array([-np.cos(np.radians(el)), 0, np.sin(np.radians(el))])
        s.add("spike", _C(base, base + 0.02 * out, 0.008, 0.003), k=0.004, region="spike")
    base = _surf(hc, hr, 180.0, 20.0) * [0.95, 1, 1]
    s.add("spike", _C(base, base + [-0.02, 0, 0.006], 0.008, 0.003), k=0.004, region="spike")
    pts = np.array([[-0.03, 0, 0.02], [-0.08, 0.0, 0.014], [-0.1, -0.035, 0.012], [-0.09, -0.07, 0.011]])
    s.add("tail", Chain(points=pts * [s.jitter("tail"), 1, 1], radii=[0.016, 0.013, 0.011, 0.007]), k=0.01)
    s.patterns.append((("fur", "limb", "foot"), lambda p, rng: 0.45 * np.clip(
        np.cos(2 * np.pi * p[:, 0] / 0.012) * np.cos(2 * np.pi * p[:, 1] / 0.012) * np.cos(2 * np.pi * p[:, 2] / 0.012)
        + 0.2, 0, 1), (30, 90, 50)))
    s.paint("belly", _E(bc + [0.042, 0, 0.005], [0.03, 0.036, 0.048]), (242, 212, 92), only=("fur",))
    s.paint("nostril", _E(hc + [0.097, 0.009, -0.01], [0.004] * 3), (30, 60, 30), pair=True)
    s.size = 0.22


def _snake(s: _Spec) -> None:
    s.description = "green banded snake coiled in a mound (2.4 turns round a core), head raised on a neck"
    s.palette = {"fur": (120, 186, 80), "head": (120, 186, 80)}
    t = np.linspace(0.0, 2.35, 48)
    theta = np.pi + 2 * np.pi * (t - t[-1])  # the coil ends at the back, where the neck rises
    R = (0.058 - 0.011 * t) * s.jitter("body")
    coil = np.stack([R * np.cos(theta), R * np.sin(theta), 0.024 + 0.033 * t], axis=1)
    # the tail leaves the bottom turn along its tangent, away from the turn above and the core
    back = -np.array([-np.sin(theta[0]), np.cos(theta[0]), 0.0])
    u = np.linspace(0, 1, 7)[1:, None]
    tail = coil[0] + 0.075 * s.jitter("tail") * u * back + [0, 0, -0.013] * u
    coil = np.concatenate([tail[::-1], coil])
    r = np.concatenate([0.023 - 0.016 * u[::-1, 0], 0.023 - 0.0015 * t])
    s.add("core", _C([0, 0, 0.025], [0, 0, 0.09], 0.055, 0.03), k=0.0)
    s.add("coil", Chain(points=coil, radii=r), k=0.01)
    neck = np.array([coil[-1], [-0.02, 0, 0.135], [0.0, 0, 0.16]])
    s.add("neck", Chain(points=neck, radii=[r[-1], 0.018, 0.018]), k=0.012)
    hr = np.array([0.048, 0.042, 0.034]) * s.jitter("head")
    hc = np.array([0.02, 0, 0.172])
    s.add("head", _E(hc, hr), k=0.015, region="head")
    s.patterns.append((("fur",), lambda p, rng: np.clip((np.sin(10 * np.arctan2(p[:, 1], p[:, 0]) + 30 * p[:, 2]
                                                                + rng.uniform(0, 6.3)) - 0.5) / 0.2, 0, 1),
                       (60, 110, 45)))
    s.paint("belly", _E(hc + [0.01, 0, -0.03], [0.04, 0.03, 0.012]), (226, 222, 140))
    s.paint("eye", _E(_surf(hc, hr, 35, 20), [0.0105] * 3), _BLACK, pair=True)
    s.paint("eye highlight", _E(_surf(hc, hr, 31, 26), [0.003] * 3), _WHITE, pair=True)
    s.paint("tongue", _E(hc + [hr[0], 0, -0.012], [0.008, 0.008, 0.004]), (215, 40, 55))
    s.size = 0.2


def _horse(s: _Spec) -> None:
    s.description = "brown horse: long light muzzle, pointed ears, dark mane and hanging tail, dark hooves"
    s.palette = {"fur": (172, 112, 62), "muzzle": (228, 192, 152), "mane": (78, 48, 30)}
    hc, hr, bc, br = _chibi(s, body=(0.056, 0.048, 0.06), head=(0.05, 0.054, 0.05), head_x=0.005, eye_az=38)
    s.add("muzzle", _E(hc + [0.04, 0, -0.024], [0.038 * s.jitter("muzzle"), 0.034, 0.028]), k=0.014,
          region="muzzle")
    je = s.jitter("ear")
    s.add("ear", _C(hc + [0.0, 0.028, 0.04], hc + [-0.004, 0.036, 0.04 + 0.032 * je], 0.012, 0.004), k=0.006,
          pair=True)
    mane = hc + np.array([[-0.028, 0, 0.046], [-0.045, 0, 0.03], [-0.056, 0, 0.0], [-0.05, 0, -0.035]])
    s.add("mane", Chain(points=mane, radii=[0.011, 0.012, 0.012, 0.011]), k=0.008, region="mane")
    jt = s.jitter("tail")
    tail = np.array([[-0.045, 0, 0.065], [-0.075, 0, 0.055], [-0.092, 0, 0.03], [-0.094, 0, 0.008]]) * [jt, 1, 1]
    s.add("tail", Chain(points=tail, radii=[0.011, 0.014, 0.015, 0.013]), k=0.008, region="mane")
    for name, c in (("hoof", [0.95 * br[0] + 0.03, 0.72 * br[1], 0.012]), ("front hoof", [br[0] + 0.014,
                                                                                          0.85 * br[1], bc[2]])):
        s.paint(name, _E(c, [0.012, 0.03, 0.03]), (70, 50, 38), pair=True, only=("foot", "limb"))
    s.paint("nostril", _E(hc + [0.078, 0.014, -0.022], [0.004, 0.004, 0.006]), (80, 50, 40), pair=True)
    s.size = 0.21


def _goat(s: _Spec) -> None:
    s.description = "cream goat: grey-brown horns sweeping back, sideways ears, chin beard, short tail"
    s.palette = {"fur": (242, 236, 220), "horn": (150, 128, 108), "muzzle": (240, 214, 200)}
    hc, hr, bc, br = _chibi(s, head=(0.054, 0.058, 0.05))
    s.add("snout", _E(hc + [0.043, 0, -0.015], [0.028, 0.03, 0.024]), k=0.012, region="muzzle")
    jh = s.jitter("horn")
    horn = hc + np.array([[0.0, 0.025, 0.04], [-0.02, 0.03, 0.065], [-0.045, 0.036, 0.068],
                          [-0.062, 0.04, 0.05]]) * [jh, 1, jh]
    s.add("horn", Chain(points=horn, radii=[0.011, 0.009, 0.007, 0.005]), k=0.006, pair=True, region="horn")
    s.add("ear", _E(hc + [-0.005, 0.062, 0.004], [0.011, 0.026, 0.008], _rot("x", 20)), k=0.008, pair=True)
    s.add("beard", _C(hc + [0.038, 0, -0.036], hc + [0.045, 0, -0.062 * s.jitter("beard")], 0.011, 0.005),
          k=0.01, region="beard")
    s.palette["beard"] = (220, 216, 205)
    s.add("tail", _C([-br[0] + 0.01, 0, 0.05], [-br[0] - 0.012, 0, 0.068], 0.01, 0.007), k=0.008)
    s.paint("nose", _E(hc + [0.07, 0, -0.008], [0.006, 0.01, 0.005]), (170, 110, 110))
    s.paint("hoof", _E([0.095, 0.036, 0.01], [0.012, 0.03, 0.03]), (120, 100, 90), pair=True, only=("foot",))
    s.size = 0.2


def _monkey(s: _Spec) -> None:
    s.description = "brown monkey: beige face mask, muzzle, belly and big round side ears, long curling tail"
    beige = (236, 202, 160)
    s.palette = {"fur": (142, 92, 56), "muzzle": beige}
    hc, hr, bc, br = _chibi(s, head=(0.056, 0.06, 0.052), arm_r=0.013, eye_el=10)
    s.add("muzzle", _E(hc + [0.045, 0, -0.02], [0.022, 0.034, 0.02]), k=0.012, region="muzzle")
    je = s.jitter("ear")
    s.add("ear", _E(hc + [-0.004, 0.062, 0.004], np.array([0.009, 0.022, 0.022]) * je), k=0.008, pair=True)
    s.paint("inner ear", _E(hc + [0.003, 0.064, 0.004], [0.006, 0.014 * je, 0.014 * je]), beige, pair=True)
    s.paint("face", _E(hc + [0.04, 0, 0.004], [0.03, 0.05, 0.036]), beige, only=("fur",))
    jt = s.jitter("tail")
    tail = np.array([[-0.035, 0, 0.03], [-0.075, 0, 0.03], [-0.1, 0, 0.055], [-0.1, 0, 0.09], [-0.08, 0, 0.108]])
    s.add("tail", Chain(points=tail * [jt, 1, 1], radii=[0.01, 0.009, 0.008, 0.008, 0.008]), k=0.008)
    s.paint("belly", _E(bc + [0.04, 0, 0.005], [0.03, 0.04, 0.045]), beige, only=("fur",))
    s.paint("nose", _E(hc + [0.067, 0, -0.012], [0.004, 0.01, 0.004]), (90, 55, 40))
    s.size = 0.21


def _rooster(s: _Spec) -> None:
    s.description = "white rooster: red comb and wattle, yellow beak and feet, wings, dark tail-feather fan"
    s.palette = {"fur": (248, 245, 236), "wing": (232, 228, 218), "comb": (222, 32, 36), "beak": (250, 190, 42),
                 "foot": (246, 178, 48), "tail": (40, 74, 62)}
    hc, hr, bc, br = _chibi(s, body=(0.056, 0.05, 0.06), head=(0.05, 0.052, 0.048), head_x=0.02, arms=False,
                            foot=(0.024, 0.017, 0.013), eye_az=40)
    jw = s.jitter("wing")
    s.add("wing", _E(bc + [-0.005, 0.046, 0.008], np.array([0.038, 0.011, 0.026]) * jw, _rot("y", 20)), k=0.008,
          pair=True, region="wing")
    jc = s.jitter("comb")
    for dx, dz, rr in ((0.018, 0.95, 0.013), (-0.002, 1.08, 0.016), (-0.022, 0.95, 0.013)):
        s.add("comb", _E(hc + [dx, 0, dz * hr[2]], [rr * jc] * 3), k=0.008, region="comb")
    s.add("beak", _C(hc + [0.85 * hr[0], 0, -0.004], hc + [0.85 * hr[0] + 0.028, 0, -0.01], 0.013, 0.004),
          k=0.006, region="beak")
    s.add("wattle", _E(hc + [0.8 * hr[0], 0, -0.03], [0.009, 0.008, 0.016]), k=0.008, region="comb")
    root = np.array([-0.8 * br[0], 0, bc[2] + 0.01])
    jt = s.jitter("tail")
    for tip in ([-0.035, 0, 0.075], [-0.03, 0.03, 0.06], [-0.03, -0.03, 0.06]):
        s.add("tail feather", _C(root, root + np.array(tip) * jt, 0.014, 0.007), k=0.006, region="tail")
    s.size = 0.2


def _dog(s: _Spec) -> None:
    s.description = "tan dog: white muzzle, big black nose, brown floppy ears, brown patch on one eye, red collar"
    s.palette = {"fur": (212, 162, 102), "muzzle": (246, 240, 228), "ear": (124, 78, 42)}
    hc, hr, bc, br = _chibi(s, head=(0.058, 0.064, 0.054))
    s.paint("eye patch", _E(_surf(hc, hr, -30, 8), [0.02, 0.017, 0.017]), (124, 78, 42))
    s.add("muzzle", _E(hc + [0.048, 0, -0.018], [0.03, 0.035, 0.024]), k=0.014, region="muzzle")
    je = s.jitter("ear")
    s.add("ear", _E(hc + [-0.008, 0.06, -0.01], np.array([0.018, 0.011, 0.042]) * [1, 1, je], _rot("x", 18)),
          k=0.01, pair=True, region="ear")
    s.add("tail", _C([-br[0] + 0.012, 0, 0.04], [-br[0] - 0.03, 0, 0.055], 0.012, 0.008), k=0.008)
    s.paint("nose", _E(hc + [0.078, 0, -0.008], [0.01, 0.014, 0.009]), (30, 26, 26))
    s.paint("collar", _E([0.005, 0, bc[2] + br[2] - 0.006], [0.09, 0.09, 0.0055]), (200, 30, 40),
            only=("fur",))
    s.size = 0.21


def _pig(s: _Spec) -> None:
    s.description = "pink pig: round body, flat snout disc with nostrils, small pointed ears, curly tail"
    s.palette = {"fur": (246, 176, 182), "snout": (232, 140, 152)}
    hc, hr, bc, br = _chibi(s, body=(0.058, 0.056, 0.058), head=(0.058, 0.066, 0.052))
    s.add("snout", _E(hc + [0.057, 0, -0.012], [0.014, 0.028 * s.jitter("snout"), 0.021]), k=0.006,
          region="snout")
    je = s.jitter("ear")
    s.add("ear", _C(hc + [0.0, 0.034, 0.038], hc + np.array([0.012, 0.05, 0.038 + 0.028 * je]), 0.014, 0.004),
          k=0.008, pair=True)
    a = np.radians(np.linspace(0, 300, 9))
    curl = np.stack([-br[0] - 0.016 - 0.025 * a / a[-1], 0.011 * np.sin(a), bc[2] + 0.011 - 0.011 * np.cos(a)],
                    axis=1)
    tail = np.concatenate([[[-br[0] + 0.01, 0, bc[2]]], curl])
    s.add("tail", Chain(points=tail, radii=np.linspace(0.008, 0.005, len(tail))), k=0.006)
    s.paint("nostril", _E(hc + [0.071, 0.01, -0.012], [0.005, 0.0045, 0.007]), (150, 70, 85), pair=True)
    s.size = 0.2


_BUILDERS = {"rat": _rat, "ox": _ox, "tiger": _tiger, "rabbit": _rabbit, "dragon": _dragon, "snake": _snake,
             "horse": _horse, "goat": _goat, "monkey": _monkey, "rooster": _rooster, "dog": _dog, "pig": _pig}


def _build(kind: str, rng: np.random.Generator) -> _Spec:
    s = _Spec(rng)
    s.jitter("size")
    _BUILDERS[kind](s)
    return s


def _colorize(spec: _Spec, V: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """(N, 3) uint8 RGB per vertex: region colours, patterns, paint patches, seeded noise."""
    D = np.stack([p.shape.sdf(V) for p in spec.parts], axis=1)
    regions = np.array([p.region for p in spec.parts])[np.argmin(D, axis=1)]
    col = np.array([spec.palette.get(r, spec.palette["fur"]) for r in regions], dtype=float)
    for regs, fn, rgb in spec.patterns:
        w = (fn(V, rng) * np.isin(regions, regs))[:, None]
        col = col * (1 - w) + np.asarray(rgb, float) * w
    for paint in sorted(spec.paints, key=lambda q: q.on_top):  # stable: design order within a layer
        inside = paint.shape.sdf(V) < 0
        if paint.only is not None:
            inside &= np.isin(regions, paint.only)
        col[inside] = paint.rgb
    # brightness: smooth multi-scale waves plus per-vertex grain; a weaker per-channel tint
    shade = 1 + noise * (0.5 * _wave_noise(V, rng, 24, (0.004, 0.03)) + 0.3 * rng.uniform(-1, 1, len(V)))
    tint = 0.25 * noise * np.stack([_wave_noise(V, rng, 8, (0.01, 0.04)) for _ in range(3)], axis=1)
    return np.clip(col * (shade[:, None] + tint), 0, 255).round().astype(np.uint8)


def doll_info(kind: str) -> DollInfo:
    """What a doll kind is made of (parts, colour regions, nominal size), for documentation.

    Raises
    ------
    ValueError
        If ``kind`` is not one of :data:`DOLL_KINDS`.
    """
    _check_kind(kind)
    spec = _build(kind, np.random.default_rng(0))
    names = tuple(dict.fromkeys(p.name for p in spec.parts))
    colors = dict(spec.palette)
    colors.update({p.name: p.rgb for p in spec.paints})
    return DollInfo(kind=kind, description=spec.description, parts=names, colors=colors, size=spec.size)


# --------------------------------------------------------------------------- field and sampling


def _field(spec: _Spec, p: np.ndarray, blend_scale: float, band: float) -> np.ndarray:
    """Signed distance (m) of the whole doll at ``p : (N, 3)``, design frame, with a flat base at z = 0.

    Evaluated in float32; a part is evaluated only inside its bounding box grown by ``band`` plus its
    blend radius (outside, it cannot change values below ``band``).
    """
    p = np.asarray(p, dtype=np.float32)
    d = np.full(len(p), 1.0, dtype=np.float32)
    for part in spec.parts:
        k = part.blend * blend_scale
        lo, hi = part.shape.bounds() - [[band + 1.25 * k], [-(band + 1.25 * k)]]
        inside = np.all((p >= lo.astype(np.float32)) & (p <= hi.astype(np.float32)), axis=1)
        idx = np.nonzero(inside)[0]
        if len(idx) == len(p):
            d = smooth_min(d, part.shape.sdf(p), k)
        elif len(idx):
            d[idx] = smooth_min(d[idx], part.shape.sdf(p[idx]), k)
    return smooth_max(d, -p[:, 2], spec.base_blend * blend_scale).astype(np.float64)


# --------------------------------------------------------------------------- remeshing and checks


# --------------------------------------------------------------------------- the generator


def make_doll(kind: str, *, seed: int = 0, target_vertices: int = 8000,
              options: DollOptions | None = None) -> TriMesh:
    """A procedural zodiac plush doll, textured per vertex.

    Parameters
    ----------
    kind : str
        One of :data:`DOLL_KINDS`.
    seed : int, >= 0
        Varies the proportions (about ±5 % per part and overall size) and the texture; the same seed
        always gives identical arrays.
    target_vertices : int
        Wanted vertex count, in [6000, 12500] (a closed genus-0 mesh has F = 2V - 4 faces, so the
        face budget caps V at 12,502). The result lands within about 10 % of it (aiming at least
        6,300 and at most 12,200) and always inside [6000, 13000] vertices, [12000, 25000] faces.
    options : DollOptions, optional

    Returns
    -------
    TriMesh
        ``vertices : (N, 3) float64, metres`` in the doll frame (see the module docstring),
        ``faces : (F, 3) int64`` counter-clockwise from outside, ``vertex_colors : (N, 3) uint8``,
        ``vertex_normals : (N, 3) float64``, and ``metadata`` with kind, seed, generator version,
        target vertex count, edge length and grid step (m) and minimum triangle angle (degrees).

    Raises
    ------
    ValueError
        Unknown ``kind``, a negative ``seed`` or ``target_vertices`` outside [6000, 12500].
    RuntimeError
        If the generated mesh breaks a guarantee (a generator bug), naming the reason.
    """
    _check_kind(kind)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    if not TARGET_RANGE[0] <= int(target_vertices) <= TARGET_RANGE[1]:
        raise ValueError(f"target_vertices must lie in [{TARGET_RANGE[0]}, {TARGET_RANGE[1]}] (the template "
                         f"budget: 6,000-13,000 vertices and 12,000-25,000 faces), got {target_vertices}")
    opts = options or DollOptions()
    t0 = time.perf_counter()
    shape_seq, texture_seq = np.random.SeedSequence(seed).spawn(2)
    rng = np.random.default_rng(shape_seq)
    spec = _build(kind, rng)
    bounds = np.stack([p.shape.bounds() for p in spec.parts])
    margin = 0.25 * max(p.blend for p in spec.parts) * opts.blend_scale + 3 * opts.grid_step
    lo = bounds[:, 0].min(axis=0) - margin
    hi = bounds[:, 1].max(axis=0) + margin
    lo[2] = -2 * opts.grid_step

    band = 0.5 * np.sqrt(3.0) * opts.coarse_factor * opts.grid_step * 1.5 + 2 * opts.grid_step

    def field(p: np.ndarray) -> np.ndarray:
        return _field(spec, p, opts.blend_scale, band)

    S, GV, (nx, ny, nz) = sample_narrow_band(field, lo, hi, opts.grid_step, opts.coarse_factor)
    V, F, _ = igl.marching_cubes(S, GV, nx, ny, nz, 0.0)
    if signed_volume(V, F) < 0:
        F = F[:, ::-1]
    t1 = time.perf_counter()
    V, F, edge = remesh_to_vertex_count(V, F, int(target_vertices), opts.remesh_options())
    if signed_volume(V, F) < 0:
        F = np.ascontiguousarray(F[:, ::-1])
    t2 = time.perf_counter()
    problem = closed_genus0_problem(V, F)
    if problem is None and not VERTEX_RANGE[0] <= len(V) <= VERTEX_RANGE[1]:
        problem = f"{len(V)} vertices, outside {VERTEX_RANGE}"
    if problem is None and not FACE_RANGE[0] <= len(F) <= FACE_RANGE[1]:
        problem = f"{len(F)} faces, outside {FACE_RANGE}"
    if problem is not None:
        raise RuntimeError(f"make_doll({kind!r}, seed={seed}): generated mesh is invalid: {problem}")

    colors = _colorize(spec, V, np.random.default_rng(texture_seq), noise=opts.color_noise)
    extent = float((V.max(axis=0) - V.min(axis=0)).max())
    scale = spec.size * spec.jitter("size") / extent
    V = V * scale
    lo_v, hi_v = V.min(axis=0), V.max(axis=0)
    V = V - np.array([(lo_v[0] + hi_v[0]) / 2, (lo_v[1] + hi_v[1]) / 2, lo_v[2]])
    mesh = TriMesh(vertices=V, faces=F, vertex_colors=colors)
    min_angle = float(min_angle_deg(V, F).min())
    mesh = mesh.copy_with(vertex_normals=mesh.compute_vertex_normals(), metadata={
        "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "kind": kind, "seed": int(seed),
        "target_vertices": int(target_vertices), "edge_length": edge * scale, "min_angle_deg": min_angle,
        "grid_step": opts.grid_step * scale})
    logger.info("doll %s seed %d: %d vertices, %d faces, extent %.3f m, min angle %.1f deg, field+MC %.2f s, "
                "remesh %.2f s, total %.2f s", kind, seed, len(V), len(F), spec.size * spec.jitter("size"),
                min_angle, t1 - t0, t2 - t1, time.perf_counter() - t0)
    return mesh
