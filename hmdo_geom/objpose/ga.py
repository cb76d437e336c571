"""Global object pose by a genetic search over hand-occluded silhouettes (paper §4.2, Eq. 5–6).

A sample is ``α = (r, p)``: an axis-angle rotation ``r`` (radians) and the world position ``p``
(metres) of the template's centre ``c`` (the centre of its bounding box, object frame), so
``world_from_object = (R(r), p − R(r) c)``. Searching the centre rather than the origin decouples
rotation from translation (the dolls' origin is their base).

The loss of a sample (Eq. 5) is ``Σ_n D_n / V + λ_o ‖α − α_prev‖`` with ``D_n = 1 − IoU`` of the
hand-occluded silhouette and the mask in view ``n`` (Eq. 6), averaged over the V views whose mask is
not empty, and ``‖α − α_prev‖² = θ² + (‖p − p_prev‖ / ℓ)²`` (θ the angle of the relative rotation, ℓ the
template's bounding radius; the term vanishes on a first frame). Each generation keeps a few elites,
draws parents by the roulette wheel (probability ``∝ exp(−(L − L_min) / τ)``, τ a fraction of the
population's loss spread, so a smaller loss is likelier to be inherited) and mutates each parent
uniformly in a box that shrinks over the generations (rotation by a left-composed axis-angle
uniform in a cube). The first frame starts from a uniform population (rotations uniform over
SO(3), or a box around a given rotation; centres uniform in a box around the triangulated mask
centroids); later frames start from the previous pose.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hmdo_geom.camera import Camera

logger = logging.getLogger(__name__)

__all__ = ["GAState", "LossFn", "genetic_search", "sample_uniform_rotations", "triangulate_centroids",
           "roulette_weights", "compose_rotvec"]

#: loss(samples (P, 6)) -> (P,) float64
LossFn = Callable[[np.ndarray], np.ndarray]


def sample_uniform_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) axis-angle vectors of rotations uniform over SO(3) (Shoemake's uniform quaternions)."""
    u1, u2, u3 = rng.random((3, n))
    q = np.stack([np.sqrt(1 - u1) * np.sin(2 * np.pi * u2), np.sqrt(1 - u1) * np.cos(2 * np.pi * u2),
                  np.sqrt(u1) * np.sin(2 * np.pi * u3), np.sqrt(u1) * np.cos(2 * np.pi * u3)], axis=1)
    return Rotation.from_quat(q).as_rotvec()


def compose_rotvec(delta: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """(P, 3) axis-angle of ``exp(delta) · exp(rotvec)`` (left perturbation, world frame)."""
    d = Rotation.from_rotvec(np.array(delta, dtype=np.float64))
    return (d * Rotation.from_rotvec(np.array(rotvec, dtype=np.float64))).as_rotvec()


def roulette_weights(loss: np.ndarray, temperature: float) -> np.ndarray:
    """Roulette-wheel probabilities, larger for smaller loss: ``∝ exp(−(L − L_min) / τ)``.

    ``τ = temperature ×`` (median − min of the finite losses), so the pressure adapts to the spread.
    """
    L = np.where(np.isfinite(loss), loss, np.inf)
    lo = L.min()
    spread = float(np.median(L[np.isfinite(L)]) - lo) if np.isfinite(lo) else 0.0
    tau = max(temperature * spread, 1e-9)
    w = np.exp(-(L - lo) / tau)
    s = w.sum()
    return w / s if s > 0 and np.isfinite(s) else np.full(len(L), 1.0 / len(L))


def triangulate_centroids(cameras: list[Camera], masks: np.ndarray, *, min_pixels: int = 20) -> np.ndarray | None:
    """The world point closest (least squares) to the rays through the masks' centroids.

    Parameters
    ----------
    cameras : V cameras; masks : (V, H, W) bool
    min_pixels : views whose mask has fewer pixels are ignored

    Returns
    -------
    (3,) float64 metres, or None with fewer than two usable views.
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    used = 0
    for cam, m in zip(cameras, masks, strict=True):
        ys, xs = np.nonzero(m)
        if len(xs) < min_pixels:
            continue
        o, d = cam.pixel_rays(np.array([[xs.mean(), ys.mean()]]))
        d = d[0] / np.linalg.norm(d[0])
        Pm = np.eye(3) - np.outer(d, d)
        A += Pm
        b += Pm @ o[0]
        used += 1
    if used < 2 or np.linalg.cond(A) > 1e8:
        return None
    return np.linalg.solve(A, b)


@dataclass(kw_only=True, eq=False)
class GAState:
    """The result of :func:`genetic_search`: the final population, its losses, the best sample, history."""

    population: np.ndarray
    loss: np.ndarray
    best: np.ndarray
    best_loss: float
    history: list[float]
    n_evaluations: int


def genetic_search(loss_fn: LossFn | list[LossFn], initial: np.ndarray, *, iterations: int,
                   mutation: np.ndarray, shrink: float, rng: np.random.Generator, n_elite: int = 2,
                   temperature: float = 0.3, switch_at: int | None = None) -> GAState:
    """Roulette-wheel genetic search with uniform mutation (Eq. 5).

    Parameters
    ----------
    loss_fn : callable or [coarse, fine] pair; samples (P, 6) -> (P,) loss. With a pair the
        population is re-scored by the fine loss from generation ``switch_at`` on (coarse to fine).
    initial : (P, 6) float64, the first generation (rotvec, centre)
    iterations : generations after the first
    mutation : (6,) half-widths of the uniform mutation box at the first generation (radians, metres)
    shrink : per-generation factor of the mutation box (≤ 1)
    rng : the only randomness
    n_elite : best samples copied unchanged into the next generation
    temperature : roulette temperature (see :func:`roulette_weights`)
    """
    fns = loss_fn if isinstance(loss_fn, list) else [loss_fn]
    switch = iterations if switch_at is None or len(fns) == 1 else int(switch_at)
    fn = fns[0]
    pop = np.array(initial, dtype=np.float64)
    P = len(pop)
    n_elite = min(max(0, n_elite), P - 1)
    loss = fn(pop)
    n_eval = P
    history = [float(loss.min())]
    width = np.asarray(mutation, dtype=np.float64)
    for k in range(iterations):
        if k == switch and len(fns) > 1:
            fn = fns[1]
            loss = fn(pop)
            n_eval += P
        p = roulette_weights(loss, temperature)
        order = np.argsort(loss, kind="stable")
        elites = pop[order[:n_elite]]
        parents = pop[rng.choice(P, size=P - n_elite, p=p)]
        step = rng.uniform(-1.0, 1.0, parents.shape) * width
        children = np.empty_like(parents)
        children[:, :3] = compose_rotvec(step[:, :3], parents[:, :3])
        children[:, 3:] = parents[:, 3:] + step[:, 3:]
        child_loss = fn(children)
        n_eval += len(children)
        pop = np.concatenate([elites, children])
        loss = np.concatenate([loss[order[:n_elite]], child_loss])
        history.append(float(loss.min()))
        width = width * shrink
    i = int(np.argmin(loss))
    return GAState(population=pop, loss=loss, best=pop[i].copy(), best_loss=float(loss[i]), history=history,
                   n_evaluations=n_eval)
