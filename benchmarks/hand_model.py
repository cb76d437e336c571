"""Benchmark of the hand model: LBS (Eq. 4), forward kinematics and keypoint Jacobians per frame.

Run: ``.venv/bin/python benchmarks/hand_model.py`` (the script pins BLAS to one thread unless
``OMP_NUM_THREADS`` is set; LBS itself avoids BLAS, whose threads made a (12, 16) @ (16, N) product
20-50x slower on the shared 2-core machine). Prints a table of median times per call with the naive
baselines measured in the same run: a per-vertex Python loop LBS, a dense (N, 16, 3, 4) einsum LBS,
and finite-difference Jacobians.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from hmdo_geom.hand.model import HandModel, PoseMode, anatomical_to_free  # noqa: E402


def _median_ms(f, repeats: int) -> float:
    f()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def lbs_python_loop(model: HandModel, A: np.ndarray) -> np.ndarray:
    """Naive baseline: blend the 16 transforms vertex by vertex in Python."""
    out = np.empty_like(model.vertices)
    for i, v in enumerate(model.vertices):
        T = np.zeros((3, 4))
        for j in range(A.shape[0]):
            w = model.weights[i, j]
            if w:
                T += w * A[j]
        out[i] = T[:, :3] @ v + T[:, 3]
    return out


def lbs_dense_einsum(model: HandModel, A: np.ndarray) -> np.ndarray:
    """Baseline: transform every vertex by every joint, then blend (N × 16 × 3 × 4 work)."""
    Vh = np.concatenate([model.vertices, np.ones((len(model.vertices), 1))], axis=1)
    per_joint = np.einsum("jab,nb->nja", A, Vh)
    return np.einsum("nj,nja->na", model.weights, per_joint)


def fd_jacobian(model: HandModel, theta: np.ndarray, mode: PoseMode) -> np.ndarray:
    eps = 1e-6
    J = np.empty((21, 3, len(theta)))
    for i in range(len(theta)):
        d = np.zeros_like(theta)
        d[i] = eps
        J[:, :, i] = (model.keypoints(theta + d, mode) - model.keypoints(theta - d, mode)) / (2 * eps)
    return J


def main() -> None:
    t0 = time.perf_counter()
    model = HandModel.build("right")
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    th = HandModel.sample_pose(rng)
    thf = anatomical_to_free(model, th)
    fk = model.forward(th)
    A = fk.transforms
    ref = model.skin(fk)
    assert np.allclose(lbs_python_loop(model, A), ref) and np.allclose(lbs_dense_einsum(model, A), ref)
    rows = []
    t_lbs = _median_ms(lambda: model.skin(fk), 200)
    t_loop = _median_ms(lambda: lbs_python_loop(model, A), 3)
    t_dense = _median_ms(lambda: lbs_dense_einsum(model, A), 20)
    rows.append(("LBS, full mesh (FK given)", t_lbs, "per-vertex Python loop", t_loop))
    rows.append(("LBS, full mesh (FK given)", t_lbs, "dense N×16 einsum", t_dense))
    t_fk = _median_ms(lambda: model.forward(th), 200)
    rows.append(("FK + LBS (anatomical θ)", t_fk + t_lbs, "-", float("nan")))
    rows.append(("FK, anatomical (joints, keypoints)", t_fk, "-", float("nan")))
    t_fkf = _median_ms(lambda: model.forward(thf, PoseMode.FREE), 200)
    rows.append(("FK, free", t_fkf, "-", float("nan")))
    for mode, t in ((PoseMode.ANATOMICAL, th), (PoseMode.FREE, thf)):
        ta = _median_ms(lambda t=t, mode=mode: model.keypoint_jacobian(t, mode), 100)
        tf = _median_ms(lambda t=t, mode=mode: fd_jacobian(model, t, mode), 5)
        rows.append((f"keypoint Jacobian, {mode.value} (21×3×{len(t)})", ta, "central finite differences", tf))
    print(f"hand model: {len(model.vertices)} vertices, {len(model.faces)} faces, 16 joints; built in "
          f"{build_s:.1f} s (surface + bone heat)")
    print(f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    print()
    print(f"| {'operation':<40} | {'ms / frame':>10} | {'baseline':<28} | {'baseline ms':>11} | {'speed-up':>8} |")
    print(f"|{'-' * 42}|{'-' * 12}|{'-' * 30}|{'-' * 13}|{'-' * 10}|")
    for name, t, base, tb in rows:
        ratio = f"{tb / t:8.1f}" if np.isfinite(tb) else f"{'-':>8}"
        tbs = f"{tb:11.3f}" if np.isfinite(tb) else f"{'-':>11}"
        print(f"| {name:<40} | {t:10.3f} | {base:<28} | {tbs} | {ratio} |")


if __name__ == "__main__":
    main()
