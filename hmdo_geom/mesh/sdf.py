"""Signed distance primitives and smooth blends for procedural shapes (vectorised numpy).

Every shape maps query points ``p : (N, 3) float, metres`` to signed distances ``(N,) float, metres``
(negative inside). Ellipsoids use Inigo Quilez's bound-ish approximation, so distances are exact
only on the surface; round cones (tapered capsules) and capsules are exact. Shapes are immutable;
:meth:`Shape.mirrored` gives the reflection through the plane ``y = 0`` (left/right pairs).
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

logger = logging.getLogger(__name__)

_MIRROR = np.diag([1.0, -1.0, 1.0])


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (a smooth union of two distance fields).

    Parameters
    ----------
    a, b : (N,) float, metres
        Signed distances of the two shapes.
    k : float, metres
        Blend radius; ``k <= 0`` gives the hard minimum. The result lies in
        ``[min(a, b) - k / 4, min(a, b)]``.

    Returns
    -------
    (N,) float, metres
    """
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * (k * 0.25)


def smooth_max(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum (a smooth intersection); see :func:`smooth_min`."""
    return -smooth_min(-a, -b, k)


def rotation(axis: str, angle: float) -> np.ndarray:
    """(3, 3) float64 rotation by ``angle`` radians about the world axis ``"x"``, ``"y"`` or ``"z"``."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


class Shape(abc.ABC):
    """Base class: a signed distance field with an axis-aligned bounding box."""

    @abc.abstractmethod
    def sdf(self, p: np.ndarray) -> np.ndarray:
        """(N,) float64 signed distance (metres, negative inside) at points p (N, 3)."""

    @abc.abstractmethod
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 min and max corners of the solid, metres."""

    @abc.abstractmethod
    def mirrored(self) -> Shape:
        """The shape reflected through ``y = 0``."""


@dataclass(frozen=True, kw_only=True)
class Ellipsoid(Shape):
    """An ellipsoid; ``axes`` columns are its local axes in world coordinates (default: world axes).

    Attributes
    ----------
    center : (3,) float, metres
    radii : (3,) float, metres, semi-axes along the local axes
    axes : (3, 3) float, orthonormal columns (a reflection is allowed), or None
    """

    center: Sequence[float]
    radii: Sequence[float]
    axes: np.ndarray | None = None

    def sdf(self, p: np.ndarray) -> np.ndarray:
        q = p - np.asarray(self.center, dtype=p.dtype)
        if self.axes is not None:
            q = q @ np.asarray(self.axes, dtype=p.dtype)
        r = np.asarray(self.radii, dtype=p.dtype)
        k0 = np.sqrt(np.einsum("ij,ij->i", q / r, q / r))
        k1 = np.sqrt(np.einsum("ij,ij->i", q / (r * r), q / (r * r)))
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)

    def bounds(self) -> np.ndarray:
        A = np.eye(3) if self.axes is None else np.asarray(self.axes, dtype=float)
        half = np.sqrt(((A * np.asarray(self.radii, dtype=float)) ** 2).sum(axis=1))
        c = np.asarray(self.center, dtype=float)
        return np.stack([c - half, c + half])

    def mirrored(self) -> Ellipsoid:
        axes = None if self.axes is None else _MIRROR @ np.asarray(self.axes, dtype=float)
        return Ellipsoid(center=_MIRROR @ np.asarray(self.center, float), radii=self.radii, axes=axes)


@dataclass(frozen=True, kw_only=True)
class RoundCone(Shape):
    """A tapered capsule: the convex hull of a sphere ``(a, ra)`` and a sphere ``(b, rb)``.

    Attributes
    ----------
    a, b : (3,) float, metres, end centres (distinct)
    ra, rb : float, metres, end radii with ``|ra - rb| < |b - a|``
    """

    a: Sequence[float]
    b: Sequence[float]
    ra: float
    rb: float

    def sdf(self, p: np.ndarray) -> np.ndarray:
        a = np.asarray(self.a, dtype=p.dtype)
        ba = np.asarray(self.b, dtype=p.dtype) - a
        l2 = float(ba @ ba)
        rr = self.ra - self.rb
        a2 = l2 - rr * rr
        pa = p - a
        y = pa @ ba
        z = y - l2
        w = pa * l2 - y[:, None] * ba
        x2 = np.einsum("ij,ij->i", w, w)
        y2 = y * y * l2
        z2 = z * z * l2
        k = np.sign(rr) * rr * rr * x2
        d_b = np.sqrt(x2 + z2) / l2 - self.rb
        d_a = np.sqrt(x2 + y2) / l2 - self.ra
        d_side = (np.sqrt(np.maximum(x2 * a2 / l2, 0.0)) + y * rr) / l2 - self.ra
        return np.where(np.sign(z) * a2 * z2 > k, d_b, np.where(np.sign(y) * a2 * y2 < k, d_a, d_side))

    def bounds(self) -> np.ndarray:
        a, b = np.asarray(self.a, float), np.asarray(self.b, float)
        return np.stack([np.minimum(a - self.ra, b - self.rb), np.maximum(a + self.ra, b + self.rb)])

    def mirrored(self) -> RoundCone:
        return RoundCone(a=_MIRROR @ np.asarray(self.a, float), b=_MIRROR @ np.asarray(self.b, float),
                         ra=self.ra, rb=self.rb)


def capsule(a: Sequence[float], b: Sequence[float], r: float) -> RoundCone:
    """A capsule of radius ``r`` (metres) between the points ``a`` and ``b``."""
    return RoundCone(a=a, b=b, ra=r, rb=r)


def sphere(center: Sequence[float], r: float) -> Ellipsoid:
    """A sphere of radius ``r`` (metres)."""
    return Ellipsoid(center=center, radii=(r, r, r))


@dataclass(frozen=True, kw_only=True)
class Chain(Shape):
    """A tube through ``points`` whose radius varies linearly per segment (hard union of round cones).

    Chains of more than four segments evaluate, for each query point, only the segments next to its
    three nearest chain points: exact near the tube as long as segments are no longer than about the
    tube's diameter, an over-estimate far from it (where only the sign matters).

    Attributes
    ----------
    points : (K, 3) float, metres, K >= 2, consecutive points distinct
    radii : (K,) float, metres
    """

    points: np.ndarray
    radii: Sequence[float]

    def _cones(self) -> list[RoundCone]:
        P = np.asarray(self.points, dtype=float)
        return [RoundCone(a=P[i], b=P[i + 1], ra=float(self.radii[i]), rb=float(self.radii[i + 1]))
                for i in range(len(P) - 1)]

    def sdf(self, p: np.ndarray) -> np.ndarray:
        cones = self._cones()
        if len(cones) <= 4:
            return np.min([c.sdf(p) for c in cones], axis=0)
        P = np.asarray(self.points, dtype=float)
        nn = cKDTree(P).query(p, k=min(3, len(P)))[1]
        cone_of = np.concatenate([np.clip(nn - 1, 0, len(cones) - 1), np.minimum(nn, len(cones) - 1)], axis=1)
        cone_of = np.sort(cone_of, axis=1)
        keep = np.ones(cone_of.shape, dtype=bool)
        keep[:, 1:] = cone_of[:, 1:] != cone_of[:, :-1]
        which = cone_of[keep]
        point = np.broadcast_to(np.arange(len(p))[:, None], cone_of.shape)[keep]
        order = np.argsort(which, kind="stable")
        which, point = which[order], point[order]
        d = np.full(len(p), np.inf, dtype=p.dtype)
        starts = np.searchsorted(which, np.arange(len(cones) + 1))
        for c in range(len(cones)):
            idx = point[starts[c]:starts[c + 1]]
            if len(idx):
                d[idx] = np.minimum(d[idx], cones[c].sdf(p[idx]))
        return d

    def bounds(self) -> np.ndarray:
        b = np.stack([c.bounds() for c in self._cones()])
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

    def mirrored(self) -> Chain:
        return Chain(points=np.asarray(self.points, float) @ _MIRROR, radii=self.radii)


def sample_narrow_band(field: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray,
                       step: float, factor: int = 4, lipschitz: float = 1.5,
                       ) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Sample a signed distance field on a regular grid, finely only near its zero level set.

    The field is first sampled every ``factor`` cells; fine samples are then computed only in coarse
    cells that may hold the surface (a corner within ``lipschitz * sqrt(3) / 2 * factor * step`` of
    it). Elsewhere only the sign matters to marching cubes, and it is copied from the
    nearest coarse sample (valid when the field's slope is below ``lipschitz``).

    Parameters
    ----------
    field : callable
        ``(N, 3) float64, metres -> (N,) float64, metres``, negative inside.
    lo, hi : (3,) float64, metres
        Corners of the box to cover (the grid may extend past ``hi`` by up to one coarse cell).
    step : float, metres
        Fine grid spacing.
    factor : int
        Coarse-to-fine ratio.
    lipschitz : float
        Assumed bound on the field's gradient norm (1 for an exact distance).

    Returns
    -------
    S : (nx*ny*nz,) float64, metres
        Field values, x varying fastest (libigl's ``marching_cubes`` order).
    GV : (nx*ny*nz, 3) float64, metres
        Grid point positions in the same order.
    dims : tuple of int
        ``(nx, ny, nz)``.
    """
    m = np.maximum(np.ceil((hi - lo) / (step * factor)).astype(int), 1)
    n = m * factor + 1
    hc = step * factor
    axes_c = [lo[a] + hc * np.arange(m[a] + 1) for a in range(3)]
    Pc = np.stack(np.meshgrid(*axes_c, indexing="ij"), axis=-1).reshape(-1, 3)
    Dc = field(Pc).reshape(tuple(m + 1))
    A = np.abs(Dc)
    cell_min = np.minimum.reduce([A[i:i + m[0], j:j + m[1], k:k + m[2]]
                                  for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    # every point of a cube lies within half its diagonal of a corner
    active = cell_min < lipschitz * 0.5 * np.sqrt(3.0) * hc
    # a fine sample is needed when any coarse cell it touches (two along an axis on a cell face) is active
    cells = []
    for a in range(3):
        i = np.arange(n[a])
        cells.append((np.minimum(i // factor, m[a] - 1), np.maximum((i + factor - 1) // factor - 1, 0)))
    fine_active = np.zeros(tuple(n), dtype=bool)
    for ci in cells[0]:
        for cj in cells[1]:
            for ck in cells[2]:
                fine_active |= active[np.ix_(ci, cj, ck)]
    near = [np.rint(np.arange(n[a]) / factor).astype(int) for a in range(3)]
    D = np.where(Dc[np.ix_(*near)] < 0, -hc, hc)
    axes_f = [lo[a] + step * np.arange(n[a]) for a in range(3)]
    ii = np.nonzero(fine_active)
    P = np.stack([axes_f[a][ii[a]] for a in range(3)], axis=1)
    D[ii] = field(P)
    GV = np.stack(np.meshgrid(*axes_f, indexing="ij"), axis=-1)
    S = np.ascontiguousarray(D.transpose(2, 1, 0).ravel(), dtype=np.float64)
    GV = np.ascontiguousarray(GV.transpose(2, 1, 0, 3).reshape(-1, 3), dtype=np.float64)
    logger.debug("narrow band: %d of %d fine samples evaluated", P.shape[0], D.size)
    return S, GV, (int(n[0]), int(n[1]), int(n[2]))
