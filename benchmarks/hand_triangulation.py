"""Benchmark of multi-view keypoint triangulation (Eq. 1): ours (DLT and RANSAC) against aniposelib.

Run: ``.venv/bin/python benchmarks/hand_triangulation.py [--frames 2000] [--peer-ransac-points 4]``.

Synthetic data, the same for every method: 21 keypoints per frame in a hand-sized cloud (±8 cm)
at a random place in the workspace of the paper's rig (:func:`hmdo_geom.synth.rig.make_rig`: 10
cameras, 2048×1536, barrel distortion), projected through the distorted cameras, Gaussian pixel
noise (σ = 2 px) and, in each frame, one wrong view whose keypoints are all shifted by 50 px
(a left/right or person mix-up of a detector). Confidences are 0.9 everywhere, so every method uses
all views and only RANSAC can reject the wrong one.

Peer: aniposelib 0.8 (``pip install aniposelib``, the ``bench`` extra), ``CameraGroup.triangulate``
(its DLT by SVD, jax-jitted) and ``CameraGroup.triangulate_ransac`` (which tries view subsets point
by point in Python, up to all 2^V subsets); the latter is slow, so it runs on ``--peer-ransac-points``
keypoints only and its frames/s counts 21 keypoints a frame. Everything is timed in this one process,
best of ``--repeats``; the machine is shared, so read the ratios. ``cpu fr/s`` is from process time (all
threads), less sensitive than wall time to other users of the machine.
:func:`speed_rows` gives the rows to other benchmarks (``benchmarks/hand_views.py``).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hmdo_geom.hand.triangulate import TriangulationOptions, triangulate
from hmdo_geom.synth.rig import SynthRigOptions, make_rig

N_KEYPOINTS = 21


def synthetic_keypoints(n_frames: int, *, noise_px: float = 2.0, offset_px: float = 50.0, seed: int = 0,
                        rig=None) -> tuple[object, np.ndarray, np.ndarray, np.ndarray]:
    """Rig, true points (F, 21, 3) m, observed pixels (F, V, 21, 2) and confidences (F, V, 21).

    One view per frame (random) is shifted by ``offset_px`` in a random direction.
    """
    rig = rig or make_rig(SynthRigOptions(), seed=0)
    rng = np.random.default_rng(seed)
    centre = np.array([0.0, 0.0, 0.15]) + rng.uniform(-0.08, 0.08, (n_frames, 1, 3))
    X = centre + rng.uniform(-0.08, 0.08, (n_frames, N_KEYPOINTS, 3))
    uv, _ = rig.project(X.reshape(-1, 3))
    V = len(rig)
    uv = uv.reshape(V, n_frames, N_KEYPOINTS, 2).transpose(1, 0, 2, 3).copy()
    uv += rng.normal(size=uv.shape) * noise_px
    wrong = rng.integers(0, V, n_frames)
    ang = rng.uniform(0, 2 * np.pi, n_frames)
    uv[np.arange(n_frames), wrong] += offset_px * np.stack([np.cos(ang), np.sin(ang)], axis=1)[:, None, :]
    conf = np.full(uv.shape[:3], 0.9)
    return rig, X, uv, conf


def _anipose_group(rig):
    import cv2
    from aniposelib.cameras import Camera as ACamera
    from aniposelib.cameras import CameraGroup

    cams = [ACamera(matrix=c.K, dist=np.asarray(c.dist), size=c.size_wh, rvec=cv2.Rodrigues(c.R)[0].ravel(),
                    tvec=c.t, name=c.name) for c in rig]
    return CameraGroup(cams)


def _best(f, repeats: int) -> tuple[float, float, object]:
    """Best wall and CPU (process) seconds of ``repeats`` calls, and the last result."""
    best, best_cpu, out = np.inf, np.inf, None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = f()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, out


def _err_mm(P: np.ndarray, X: np.ndarray) -> tuple[float, float]:
    e = np.linalg.norm(P - X, axis=-1) * 1e3
    return float(np.nanmean(e)), float(np.mean(np.isfinite(e)))


def _row(method: str, frames: float, wall: float, cpu: float, P: np.ndarray, X: np.ndarray) -> dict:
    e, fin = _err_mm(P, X)
    return {"method": method, "frames": frames, "seconds": wall, "frames_per_s": frames / wall,
            "cpu_frames_per_s": frames / max(cpu, 1e-9), "error_mm": e, "finite": fin, "vs_peer": None}


def speed_rows(n_frames: int = 2000, *, peer_ransac_points: int = 4, repeats: int = 3, peer: bool = True,
               seed: int = 0) -> list[dict]:
    """Measure every method on the same synthetic frames (module notes).

    Parameters
    ----------
    n_frames : int, frames of 21 keypoints for our methods and aniposelib's DLT
    peer_ransac_points : int, keypoints given to aniposelib's RANSAC (its frames/s counts 21 per frame)
    repeats : int, best of this many runs (aniposelib's RANSAC runs once)
    peer : bool, measure aniposelib (skipped with a row saying so when it is not installed)

    Returns
    -------
    list of dict with ``method``, ``frames``, ``seconds`` (wall), ``frames_per_s`` (wall),
    ``cpu_frames_per_s`` (from process time, all threads), ``error_mm`` (mean 3D error), ``finite``
    (fraction of points returned) and ``vs_peer`` (wall frames/s over aniposelib's in the same mode).
    """
    rig, X, uv, conf = synthetic_keypoints(n_frames, seed=seed)
    rows: list[dict] = []
    backends = ["numpy"]
    try:
        import numba  # noqa: F401

        backends.append("numba")
    except ImportError:
        pass
    n_cpu = os.cpu_count() or 1
    for backend in backends:
        for name, ransac in (("DLT (weighted)", False), ("RANSAC", True)):
            for threads in ([1, n_cpu] if backend == "numba" and n_cpu > 1 else [1]):
                opt = TriangulationOptions(ransac=ransac, backend=backend, threads=threads)
                triangulate(rig, uv[:10], conf[:10], opt)  # warm-up (numba: compile or load the cache)
                wall, cpu, tri = _best(lambda o=opt: triangulate(rig, uv, conf, o), repeats)
                label = f"ours {name}, {backend}" + (f" {threads} thr" if backend == "numba" else "")
                rows.append(_row(label, n_frames, wall, cpu, tri.points, X))
    if not peer:
        return rows
    try:
        group = _anipose_group(rig)
    except ImportError as exc:  # the peer is optional (bench extra)
        rows.append({"method": f"aniposelib unavailable ({exc})", "frames": 0, "seconds": None})
        return rows
    pts = uv.transpose(1, 0, 2, 3).reshape(len(rig), -1, 2)  # (C, F*21, 2)
    group.triangulate(pts[:, :N_KEYPOINTS].copy())  # jit warm-up
    wall, cpu, P = _best(lambda: group.triangulate(pts), repeats)
    dlt = _row("aniposelib triangulate (DLT)", n_frames, wall, cpu, P.reshape(n_frames, N_KEYPOINTS, 3), X)
    m = max(1, min(peer_ransac_points, n_frames * N_KEYPOINTS))
    wall, cpu, out = _best(lambda: group.triangulate_ransac(pts[:, :m].copy(), min_cams=2), 1)
    rsc = _row(f"aniposelib triangulate_ransac ({m} kp)", m / N_KEYPOINTS, wall, cpu, out[0],
               X.reshape(-1, 3)[:m])
    for r in rows:
        r["vs_peer"] = r["frames_per_s"] / (rsc if "RANSAC" in r["method"] else dlt)["frames_per_s"]
    return rows + [dlt, rsc]


def format_rows(rows: list[dict]) -> str:
    """A text table of :func:`speed_rows`."""
    head = (f"{'method':38s} {'frames':>7s} {'wall s':>9s} {'frames/s':>10s} {'cpu fr/s':>10s} {'x peer':>9s} "
            f"{'3D err mm':>10s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        if r["seconds"] is None:
            lines.append(r["method"])
            continue
        vs = f"{r['vs_peer']:.3g}x" if r["vs_peer"] else ""
        lines.append(f"{r['method']:38s} {r['frames']:7.4g} {r['seconds']:9.4f} {r['frames_per_s']:10.4g} "
                     f"{r['cpu_frames_per_s']:10.4g} {vs:>9s} {r['error_mm']:10.2f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=2000)
    ap.add_argument("--peer-ransac-points", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-peer", action="store_true")
    a = ap.parse_args()
    rows = speed_rows(a.frames, peer_ransac_points=a.peer_ransac_points, repeats=a.repeats, peer=not a.no_peer)
    print("Triangulation, 21 keypoints x 10 views, sigma 2 px + one view off by 50 px per frame (2048x1536)")
    print(format_rows(rows))


if __name__ == "__main__":
    main()
