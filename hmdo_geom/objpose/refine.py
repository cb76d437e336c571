"""The stronger alternatives to the plain genetic search: a local Nelder–Mead refinement of its best
sample at a finer resolution, and CMA-ES (the ``cma`` library) from the best of a uniform first generation.

Both work in the tangent space of the starting sample ``(r0, p0)``: ``y = (δ, Δp / ℓ)`` maps to
``(log(exp(δ) exp(r0)), p0 + ℓ Δp / ℓ)``, so rotations never cross the axis-angle wrap at π and both
halves of ``y`` are of order one radian (ℓ: the template's bounding radius).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from hmdo_geom.objpose.ga import compose_rotvec

logger = logging.getLogger(__name__)

__all__ = ["refine_nelder_mead", "cma_search"]


def _from_tangent(x0: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    y = np.atleast_2d(y)
    out = np.empty((len(y), 6))
    out[:, :3] = compose_rotvec(y[:, :3], np.broadcast_to(x0[:3], (len(y), 3)))
    out[:, 3:] = x0[3:] + y[:, 3:] * radius
    return out


def refine_nelder_mead(problem, x0: np.ndarray, *, scale: float, max_evaluations: int,
                       step_rotation: float, step_translation: float, loss=None) -> np.ndarray:
    """Nelder–Mead on the loss at ``scale`` from the sample ``x0`` (6,); returns the best sample seen.

    Parameters
    ----------
    problem : PoseProblem
    step_rotation : radians, step_translation : metres — the initial simplex's edge lengths
    loss : callable (P, 6) -> (P,), optional; default ``problem.loss(scale)``
    """
    loss = problem.loss(scale) if loss is None else loss
    r = problem.radius
    x0 = np.asarray(x0, dtype=np.float64)
    best = {"x": x0.copy(), "f": float(loss(x0[None])[0])}

    def f(y: np.ndarray) -> float:
        x = _from_tangent(x0, y, r)
        v = float(loss(x)[0])
        if v < best["f"]:
            best["x"], best["f"] = x[0], v
        return v

    simplex = np.zeros((7, 6))
    simplex[1:4, :3] = np.eye(3) * step_rotation
    simplex[4:7, 3:] = np.eye(3) * step_translation / r
    minimize(f, np.zeros(6), method="Nelder-Mead",
             options={"initial_simplex": simplex, "maxfev": int(max_evaluations), "xatol": 1e-4, "fatol": 1e-5})
    logger.debug("Nelder-Mead at scale %.3g: loss %.4f", scale, best["f"])
    return best["x"]


def cma_search(problem, initial: np.ndarray, *, budget: int, popsize: int, sigma_rotation: float,
               sigma_translation: float, coarse_scale: float, fine_scale: float, switch_fraction: float,
               seed: int, n_starts: int = 4) -> tuple[np.ndarray, list[float]]:
    """CMA-ES (``cma.CMAEvolutionStrategy``, ask/tell, one batched silhouette call per generation).

    The first generation ``initial`` (P, 6) is scored at ``coarse_scale``; CMA-ES is then started from
    its ``n_starts`` best samples that are at least 30° apart (fewer when the budget gives a run less
    than 15 generations) (CMA-ES is a local method; the rotation
    landscape of a doll has a flipped local optimum), sharing the rest of ``budget`` evaluations, the
    first ``switch_fraction`` of each run at ``coarse_scale`` and the remainder at ``fine_scale``. The
    run whose best sample scores lowest at ``fine_scale`` wins.

    Returns
    -------
    best sample (6,), history of the best loss per generation (all runs, in order)
    """
    import cma

    coarse, fine = problem.loss(coarse_scale), problem.loss(fine_scale)
    L0 = coarse(initial)
    history = [float(L0.min())]
    popsize = max(4, int(popsize))
    # each run gets at least ~15 generations
    n_starts = max(1, min(int(n_starts), (budget - len(initial)) // (15 * popsize)))
    starts: list[np.ndarray] = []
    for i in np.argsort(L0, kind="stable"):
        r = Rotation.from_rotvec(initial[i, :3])
        if all((Rotation.from_rotvec(s[:3]) * r.inv()).magnitude() > np.deg2rad(30) for s in starts):
            starts.append(initial[i].copy())
        if len(starts) == max(1, n_starts):
            break
    r = problem.radius
    left = max(0, budget - len(initial)) // len(starts)
    stds = np.r_[np.full(3, sigma_rotation), np.full(3, sigma_translation / r)]
    best_x, best_f = starts[0], float("inf")
    for j, x0 in enumerate(starts):
        es = cma.CMAEvolutionStrategy(np.zeros(6), 1.0, {
            "popsize": popsize, "CMA_stds": stds, "seed": (int(seed) * 7919 + j) % (2 ** 31 - 2) + 1,
            "verbose": -9, "maxfevals": left, "tolfun": 1e-9, "tolfunhist": 0, "tolflatfitness": 10 ** 6,
            "tolx": 1e-7})
        used = 0
        run_x, run_f = x0, float("inf")
        fn = coarse if switch_fraction > 0 else fine
        switched = fn is fine
        while not es.stop() and used + popsize <= left:
            if not switched and used >= switch_fraction * left:
                fn, switched = fine, True
                run_f = float(fine(run_x[None])[0])
            Y = np.asarray(es.ask())
            X = _from_tangent(x0, Y, r)
            L = fn(X)
            es.tell(list(Y), list(L))
            used += len(Y)
            i = int(np.argmin(L))
            if L[i] < run_f:
                run_x, run_f = X[i].copy(), float(L[i])
            history.append(run_f)
        f_fine = float(fine(run_x[None])[0])
        if f_fine < best_f:
            best_x, best_f = run_x, f_fine
    return best_x, history
