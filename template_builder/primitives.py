"""Closed primitive meshes and multi-part models built from them (inputs of the repair tests and benchmark).

Every primitive is a closed, outward-oriented, 2-manifold triangle mesh in metres. The models are unions
of primitives that touch or interpenetrate, the way CAD exports and toy models arrive: separate shells,
no shared vertices. Sizes and placements are drawn from a seed (:func:`multipart_model`).
"""

from __future__ import annotations

import numpy as np

from hmdo_geom.mesh.trimesh import TriMesh

MODEL_KINDS = ("car", "snowman", "chair", "plate")


def box(center, size) -> TriMesh:
    """Axis-aligned box, 12 triangles.

    Parameters
    ----------
    center : (3,) metres
    size : (3,) metres, full side lengths
    """
    c, s = np.asarray(center, dtype=np.float64), 0.5 * np.asarray(size, dtype=np.float64)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int64)
    return TriMesh(vertices=c + corners * s, faces=f)


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, t)
    u /= np.linalg.norm(u)
    return a, u, np.cross(a, u)


def cylinder(center, axis, radius: float, length: float, n: int = 48) -> TriMesh:
    """Closed cylinder (capped), ``4 n`` triangles.

    Parameters
    ----------
    center : (3,) metres, middle of the axis
    axis : (3,) direction of the axis (any length)
    radius, length : metres
    n : int, segments around
    """
    a, u, w = _frame(axis)
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * w)
    c = np.asarray(center, dtype=np.float64)
    lo, hi = c - 0.5 * length * a + ring, c + 0.5 * length * a + ring
    v = np.concatenate([lo, hi, [c - 0.5 * length * a], [c + 0.5 * length * a]])
    i = np.arange(n)
    j = (i + 1) % n
    side = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    caps = np.concatenate([np.stack([np.full(n, 2 * n), j, i], 1), np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)])
    return TriMesh(vertices=v, faces=np.concatenate([side, caps]).astype(np.int64))


def sphere(center, radius: float, n: int = 32) -> TriMesh:
    """UV sphere with ``n`` latitude bands and ``2 n`` longitudes, metres."""
    th = np.linspace(0.0, np.pi, n + 1)[1:-1]
    ph = np.linspace(0.0, 2.0 * np.pi, 2 * n, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], axis=-1).reshape(-1, 3)
    v = np.asarray(center, dtype=np.float64) + radius * np.concatenate([[[0, 0, 1.0]], ring, [[0, 0, -1.0]]])
    m = 2 * n
    idx = 1 + np.arange((n - 1) * m).reshape(n - 1, m)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    bands = np.concatenate([np.stack([a.ravel(), d.ravel(), c.ravel()], 1),
                            np.stack([a.ravel(), c.ravel(), b.ravel()], 1)])
    top = np.stack([np.zeros(m, dtype=np.int64), idx[0], np.roll(idx[0], -1)], 1)
    bot = np.stack([np.full(m, len(v) - 1), np.roll(idx[-1], -1), idx[-1]], 1)
    return TriMesh(vertices=v, faces=np.concatenate([top, bands, bot]).astype(np.int64))


def concatenate(parts: list[TriMesh]) -> TriMesh:
    """One mesh holding every part as a separate shell (no vertex shared)."""
    off = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return TriMesh(vertices=np.concatenate([p.vertices for p in parts]),
                   faces=np.concatenate([p.faces + o for p, o in zip(parts, off, strict=True)]))


def toy_car(rng: np.random.Generator) -> list[TriMesh]:
    """Box body, 4 wheel cylinders touching or cutting into its sides, 2 axles through each wheel pair."""
    L, W, H = rng.uniform(0.12, 0.20), rng.uniform(0.06, 0.09), rng.uniform(0.03, 0.05)
    r, wt = rng.uniform(0.024, 0.034), rng.uniform(0.016, 0.026)
    zb = r + rng.uniform(-0.4, 0.2) * r  # body bottom height: the axles may pass through it or below it
    parts = [box([0, 0, zb + H / 2], [L, W, H])]
    y = W / 2 + wt / 2 - rng.uniform(0.0, 0.6) * wt  # 0: touching the side; > 0: cutting into it
    for x in (-0.32 * L, 0.32 * L):
        xs = x + rng.uniform(-0.02, 0.02)
        for s in (-1, 1):
            parts.append(cylinder([xs, s * y, r], [0, 1, 0], r, wt))
        parts.append(cylinder([xs, 0, r], [0, 1, 0], rng.uniform(0.15, 0.3) * r, 2 * y + wt * 0.6, n=24))
    return parts


def snowman(rng: np.random.Generator) -> list[TriMesh]:
    """Three overlapping spheres, stacked."""
    r0 = rng.uniform(0.05, 0.07)
    r1, r2 = r0 * rng.uniform(0.6, 0.8), r0 * rng.uniform(0.4, 0.55)
    z1 = r0 + r1 * rng.uniform(0.5, 0.85)
    z2 = z1 + r2 + r1 * rng.uniform(0.4, 0.8)
    dx = rng.uniform(-0.2, 0.2, size=2) * r1
    return [sphere([0, 0, r0], r0), sphere([dx[0], 0, z1], r1), sphere([dx[1], 0, z2], r2)]


def chair(rng: np.random.Generator) -> list[TriMesh]:
    """Seat box, four legs under it (touching or sunk into it), a backrest slab standing on its back edge."""
    S, T = rng.uniform(0.08, 0.12), rng.uniform(0.008, 0.015)
    hl, lw = rng.uniform(0.08, 0.12), rng.uniform(0.008, 0.014)
    sink = rng.uniform(0.0, 0.5) * T
    parts = [box([0, 0, hl + T / 2], [S, S, T])]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(box([sx * (S - lw) / 2, sy * (S - lw) / 2, (hl + sink) / 2], [lw, lw, hl + sink]))
    hb, tb = rng.uniform(0.08, 0.12), rng.uniform(0.008, 0.014)
    parts.append(box([-(S - tb) / 2, 0, hl + T - sink + hb / 2], [tb, S, hb]))
    return parts


def plate_model(rng: np.random.Generator, thickness: float = 0.002) -> list[TriMesh]:
    """A thin plate (default 2 mm) sunk into a slot of a block base, plus a rod through the base."""
    B = rng.uniform(0.05, 0.08)
    base = box([0, 0, 0.01], [B, B * 0.6, 0.02])
    ph = rng.uniform(0.06, 0.1)
    plate = box([0, 0, 0.02 + ph / 2 - 0.008], [B * rng.uniform(0.7, 0.9), thickness, ph])
    rod = cylinder([0, 0, 0.01], [1, 0, 0], 0.004, B * 1.2, n=24)
    return [base, plate, rod]


def multipart_model(kind: str, seed: int) -> TriMesh:
    """One of :data:`MODEL_KINDS`, sizes and placements drawn from ``seed``, as one multi-shell mesh (metres)."""
    makers = {"car": toy_car, "snowman": snowman, "chair": chair, "plate": plate_model}
    if kind not in makers:
        raise ValueError(f"multipart_model: kind: got {kind!r}, expected one of {MODEL_KINDS}")
    return concatenate(makers[kind](np.random.default_rng(seed)))
