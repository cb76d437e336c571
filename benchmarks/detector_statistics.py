"""How the real 2D hand detector (MediaPipe) errs: the statistics the simulated detector reproduces.

Two sources, each scored against its truth:

- **labelled real images** (``../shared/data/hands``: FreiHAND, RHD, CMU Panoptic, see
  ``benchmarks/hand_detect_real.py``): one image per hand, no time;
- **synthetic renders** (``--session DIR``, repeatable: sessions written by ``hmdo synth sequence``),
  against ``truth/hand_poses.json`` (exact projections ``keypoints_2d`` and the ray-cast ``occluded``
  flags per camera): consecutive frames of the same camera give the temporal correlation.

Per hand view: detected or missed (a detection matches when its mean error is below half the box, as
:func:`hmdo_geom.hand.detect.evaluate.match_detection`), its side (swap: the matched detection carries the
other side), the hand score (MediaPipe's one number per hand: every keypoint carries it), and the error of
each keypoint **relative to the hand box** ``max(w, h)`` of the true keypoints, in the hand's own 2D frame
(``x``: wrist → middle-finger MCP, ``y``: its left normal), so that a per-joint bias means the same in every
view. Statistics (names as in :class:`hmdo_geom.synth.keypoints.SimulatedDetectorOptions`):

- ``bias_rel`` (21, 2): per-joint median error; ``spread_rel`` (21,): per-joint robust per-axis std
  (1.4826 MAD of the residual after the bias, averaged over the two axes); ``sigma_rel`` the median of them;
- ``outlier_rate``: fraction of keypoints whose residual exceeds 3 ``spread_rel`` of its joint *beyond* the
  1.1 % a Gaussian puts there; ``outlier_scale_rel``: median residual / box of those keypoints;
- ``occluded_spread_ratio``: median residual of occluded keypoints over that of visible ones (renders);
- ``miss_rate`` overall, by occluded fraction of the hand's keypoints and by box size;
- ``swap_rate``: detected hands whose side is wrong;
- ``temporal_rho``: lag-1 correlation of the residual of a keypoint axis between consecutive frames of one
  camera (renders; outliers excluded);
- ``hand_log_spread``: std of the log of a hand view's median residual beyond what 21 Gaussian draws
  give (how much whole hands differ in difficulty);
- ``score``: mean, std, range of the hand score, and its Spearman rank correlation with the hand view's
  median error (``score_error_spearman``; negative: a higher score, a smaller error).

With ``--simulated`` the same statistics are also measured on the simulated detector's output for the same
sessions (``hmdo_geom.synth.keypoints.simulate_session_keypoints``, the honest model), side by side: the
check that the stand-in reproduces what was measured. Run::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/detector_statistics.py [--session SEQ ...] [--simulated]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # ahead of this script's folder: benchmarks/calibration.py must not shadow the package

logger = logging.getLogger("detector_statistics")

#: a Gaussian's share of 2D residuals beyond 3 per-axis σ (Rayleigh tail exp(-4.5))
GAUSS_TAIL_3SIGMA = float(np.exp(-4.5))
MISS_OCCLUSION_BINS = (0.0, 0.2, 0.5, 1.01)
MISS_BOX_BINS_PX = (0.0, 60.0, 120.0, 1e9)


def view_record(*, source: str, key: tuple, true_uv: np.ndarray, labelled: np.ndarray, occluded: np.ndarray,
                det_uv: np.ndarray | None, det_side: str | None, true_side: str | None, score: float) -> dict:
    """One hand in one view: detected, swapped, score, box (px), occluded fraction, relative error (21, 2)."""
    p = true_uv[labelled]
    box = float(np.max(p.max(axis=0) - p.min(axis=0))) if len(p) > 1 else float("nan")
    err = np.full((21, 2), np.nan)
    if det_uv is not None:
        from hmdo_geom.synth.keypoints import hand_axes

        err = (det_uv - true_uv) @ hand_axes(true_uv, true_side).T / box
        err[~labelled] = np.nan
    return {"source": source, "key": key, "detected": det_uv is not None, "box_px": box,
            "swapped": det_uv is not None and true_side is not None and det_side != true_side,
            "occluded": occluded & labelled,
            "occluded_fraction": float((occluded & labelled).sum() / max(labelled.sum(), 1)),
            "score": float(score), "err": err}


def match(true_uv: np.ndarray, labelled: np.ndarray, candidates: list[tuple[str, np.ndarray, float]],
          match_factor: float = 0.5):
    """The candidate ``(side, (21, 2) px, score)`` of least mean error over the labelled keypoints, or None
    when even that one is farther than ``match_factor`` box sizes (the rule of
    :func:`hmdo_geom.hand.detect.evaluate.match_detection`)."""
    p = true_uv[labelled]
    box = float(np.max(p.max(axis=0) - p.min(axis=0)))
    best, best_e = None, np.inf
    for side, uv, score in candidates:
        e = np.linalg.norm(uv - true_uv, axis=1)[labelled]
        e = e[np.isfinite(e)]
        if e.size and e.mean() < best_e:
            best, best_e = (side, uv, score), float(e.mean())
    return best if best is not None and best_e < match_factor * box else None


# -- sources ----------------------------------------------------------------------------------------------


def real_records(data_root: Path) -> tuple[list[dict], dict]:
    """Records of every labelled hand of ``data_root/hands`` under MediaPipe, and the backend's config."""
    from hmdo_geom.fileio import read_image
    from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend

    real = _benchmark_module("hand_detect_real")
    out, cache = [], {}
    with MediaPipeBackend() as backend:
        config = backend.config()
        for name in real.DATASETS:
            for i, lab in enumerate(real.labelled_hands(data_root, name)):
                key = str(lab.image)
                if key not in cache:
                    cache[key] = backend.detect(read_image(lab.image))
                cands = [(d.hand, d.points, d.score) for d in cache[key]]
                m = match(lab.points, lab.visible, cands)
                out.append(view_record(source=f"real/{name}", key=(name, i), true_uv=lab.points,
                                       labelled=lab.visible, occluded=~lab.visible, det_uv=None if m is None else m[1],
                                       det_side=None if m is None else m[0], true_side=lab.hand,
                                       score=np.nan if m is None else m[2]))
    return out, config


def session_truth(root: Path) -> list[tuple[str, int, str, np.ndarray, np.ndarray]]:
    """``[(side, frame, camera, true uv (21, 2), occluded (21,))]`` of a synthetic session's truth."""
    from hmdo_geom.fileio import read_json

    out = []
    for h in read_json(root / "truth" / "hand_poses.json")["hands"]:
        for fr in h["frames"]:
            occ = fr.get("occluded", {})
            for cam, uv in fr["keypoints_2d"].items():
                out.append((h["hand"], int(fr["frame"]), cam, np.asarray(uv, dtype=np.float64),
                            np.asarray(occ.get(cam, [False] * 21), dtype=bool)))
    return out


def keypoint_records(root: Path, kp, source: str) -> list[dict]:
    """Records of a session's truth against a :class:`~hmdo_geom.hand.kp2d.Keypoints2D` (any backend).

    A detection's keypoints outside the image (confidence 0) count as predicted where the backend put them;
    its score is its largest keypoint confidence (MediaPipe and the honest simulated detector give every
    keypoint of a hand the hand's score).
    """
    from hmdo_geom.rig import load_rig

    rig = load_rig(root / "truth" / "rig.json")
    size = {c.name: c.size_wh for c in rig}
    out = []
    for side, k, cam, uv, occ in session_truth(root):
        w, h = size[cam]
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
        if inside.sum() < 6:  # the hand is (nearly) out of the picture: no detector is expected to find it
            continue
        cands = []
        if k in set(kp.frames.tolist()) and cam in kp.cameras:
            fi, vi = kp.frame_index(k), kp.cameras.index(cam)
            for hi, s in enumerate(kp.hands):
                pts = kp.points[fi, vi, hi]
                if np.isfinite(pts).all() and kp.confidence[fi, vi, hi].max() > 0:
                    cands.append((s, pts, float(kp.confidence[fi, vi, hi].max())))
        m = match(uv, inside, cands)
        out.append(view_record(source=source, key=(side, cam, k), true_uv=uv, labelled=inside, occluded=occ,
                               det_uv=None if m is None else m[1], det_side=None if m is None else m[0],
                               true_side=side, score=np.nan if m is None else m[2]))
    return out


def render_records(root: Path) -> list[dict]:
    """Records of MediaPipe on a synthetic session's renders (``hmdo_geom.hand.detect.detect_session``)."""
    from hmdo_geom.hand.detect import detect_session

    return keypoint_records(root, detect_session(root, backend="mediapipe"), f"renders/{root.name}")


def simulated_records(root: Path, seed: int = 0, options=None) -> list[dict]:
    """Records of the simulated detector (honest model unless ``options`` says otherwise) on a session."""
    from hmdo_geom.synth.keypoints import simulate_session_keypoints

    return keypoint_records(root, simulate_session_keypoints(root, options, seed=seed), f"simulated/{root.name}")


# -- statistics -------------------------------------------------------------------------------------------


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 4:
        return float("nan")
    from scipy.stats import spearmanr

    return float(spearmanr(a[ok], b[ok]).statistic)


def _rates(records: list[dict], field: str, bins) -> list[dict]:
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        sel = [r for r in records if lo <= r[field] < hi]
        rows.append({"range": [lo, min(hi, 1e6)], "n": len(sel),
                     "miss_rate": float(np.mean([not r["detected"] for r in sel])) if sel else None})
    return rows


def miss_fit(records: list[dict]) -> dict:
    """``miss_rate`` (intercept) and ``miss_occluded_slope``: least squares of the miss indicator on the hand's
    occluded fraction (a linear probability model, as the simulated detector draws misses)."""
    x = np.array([r["occluded_fraction"] for r in records])
    y = np.array([0.0 if r["detected"] else 1.0 for r in records])
    if len(x) < 3 or np.ptp(x) == 0:
        return {"miss_fit_rate": float(y.mean()) if len(y) else float("nan"), "miss_fit_occluded_slope": 0.0}
    slope, icept = np.polyfit(x, y, 1)
    return {"miss_fit_rate": float(np.clip(icept, 0, 1)), "miss_fit_occluded_slope": float(max(slope, 0.0))}


def _log_median_sampling_std(n: int = 21, trials: int = 4000) -> float:
    """Std of log(median radial error) of ``n`` unit 2D Gaussian residuals (fixed seed): the spread of a hand
    view's median error that pure per-keypoint noise gives."""
    rng = np.random.default_rng(0)
    r = np.linalg.norm(rng.normal(size=(trials, n, 2)), axis=2)
    return float(np.std(np.log(np.median(r, axis=1))))


def error_statistics(records: list[dict]) -> dict:
    """The statistics of the module notes over ``records`` (any mix of sources)."""
    n = len(records)
    det = [r for r in records if r["detected"]]
    out: dict = {"n_views": n, "n_detected": len(det),
                 "miss_rate": 1.0 - len(det) / n if n else float("nan"),
                 "miss_by_occluded_fraction": _rates(records, "occluded_fraction", MISS_OCCLUSION_BINS),
                 "miss_by_box_px": _rates(records, "box_px", MISS_BOX_BINS_PX),
                 "mean_box_px": float(np.mean([r["box_px"] for r in records])) if records else float("nan")}
    out.update(miss_fit(records))
    sided = [r for r in det if r["key"] is not None]
    out["swap_rate"] = float(np.mean([r["swapped"] for r in sided])) if sided else float("nan")
    if not det:
        return out
    E = np.stack([r["err"] for r in det])  # (N, 21, 2)
    occ = np.stack([r["occluded"] for r in det])  # (N, 21)
    bias = np.nanmedian(E, axis=0)
    bias = np.where(np.isfinite(bias), bias, 0.0)
    R = E - bias
    mad = 1.4826 * np.nanmedian(np.abs(R - np.nanmedian(R, axis=0)), axis=0)  # (21, 2)
    spread = np.nanmean(mad, axis=1)
    spread = np.where(np.isfinite(spread), spread, np.nanmedian(spread))
    radial = np.linalg.norm(R, axis=2)  # (N, 21), NaN where unlabelled
    norm = radial / spread
    ok = np.isfinite(norm)
    tail = norm > 3.0
    frac = float(tail[ok].mean())
    out.update({
        "bias_rel": bias.round(4).tolist(), "spread_rel": spread.round(4).tolist(),
        "sigma_rel": float(np.median(spread)), "mean_abs_bias_rel": float(np.mean(np.linalg.norm(bias, axis=1))),
        "tail_fraction_3sigma": frac, "outlier_rate": max(0.0, frac - GAUSS_TAIL_3SIGMA),
        "outlier_scale_rel": float(np.median(radial[tail & ok])) if (tail & ok).any() else float("nan"),
        "n_keypoints": int(ok.sum()),
    })
    vis_r, occ_r = radial[ok & ~occ], radial[ok & occ]
    out["occluded_spread_ratio"] = (float(np.median(occ_r) / np.median(vis_r)) if occ_r.size >= 10 and vis_r.size
                                    else float("nan"))
    med = np.array([np.nanmedian(norm[i]) for i in range(len(det))])
    excess = np.var(np.log(med[med > 0])) - _log_median_sampling_std() ** 2
    out["hand_log_spread"] = float(np.sqrt(max(0.0, excess)))
    scores = np.array([r["score"] for r in det])
    out["score"] = {"mean": float(np.nanmean(scores)), "std": float(np.nanstd(scores)),
                    "min": float(np.nanmin(scores)), "max": float(np.nanmax(scores))}
    out["score_error_spearman"] = _spearman(scores, np.array([np.nanmedian(radial[i]) for i in range(len(det))]))
    out["temporal_rho"], out["n_temporal_pairs"] = temporal_rho(det, R, tail)
    return out


def temporal_rho(det: list[dict], R: np.ndarray, tail: np.ndarray) -> tuple[float, int]:
    """Lag-1 correlation of keypoint residuals (per axis, outliers excluded) between consecutive frames of one
    camera and hand (records keyed ``(side, camera, frame)``); NaN without such pairs."""
    index = {r["key"]: i for i, r in enumerate(det) if len(r["key"]) == 3 and isinstance(r["key"][2], int)}
    a, b = [], []
    for (side, cam, k), i in index.items():
        j = index.get((side, cam, k + 1))
        if j is None:
            continue
        ok = np.isfinite(R[i]).all(axis=1) & np.isfinite(R[j]).all(axis=1) & ~tail[i] & ~tail[j]
        a.append(R[i][ok].ravel())
        b.append(R[j][ok].ravel())
    if not a:
        return float("nan"), 0
    a, b = np.concatenate(a), np.concatenate(b)
    return float(np.corrcoef(a, b)[0, 1]) if a.size > 4 else float("nan"), int(a.size)


# -- output -----------------------------------------------------------------------------------------------


def _fmt(x, spec=".3f") -> str:
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def markdown_table(stats: dict[str, dict]) -> str:
    """One column per source."""
    names = list(stats)
    rows = [("statistic", *names)]

    def row(label, f):
        rows.append((label, *(f(stats[n]) for n in names)))

    row("hand views", lambda s: str(s["n_views"]))
    row("mean box px", lambda s: _fmt(s["mean_box_px"], ".0f"))
    row("miss rate", lambda s: _fmt(s["miss_rate"]))
    for i, lo in enumerate(MISS_OCCLUSION_BINS[:-1]):
        row(f"  miss, occluded ≥ {lo:.0%}", lambda s, i=i: (f"{_fmt(s['miss_by_occluded_fraction'][i]['miss_rate'])}"
                                                           f" (n={s['miss_by_occluded_fraction'][i]['n']})"))
    for i, lo in enumerate(MISS_BOX_BINS_PX[:-1]):
        row(f"  miss, box ≥ {lo:.0f} px", lambda s, i=i: (f"{_fmt(s['miss_by_box_px'][i]['miss_rate'])}"
                                                         f" (n={s['miss_by_box_px'][i]['n']})"))
    row("miss fit: rate + slope × occluded",
        lambda s: f"{_fmt(s['miss_fit_rate'])} + {_fmt(s['miss_fit_occluded_slope'], '.2f')}")
    row("swap rate (detected)", lambda s: _fmt(s["swap_rate"]))
    row("σ/box per axis (median joint)", lambda s: _fmt(s.get("sigma_rel"), ".4f"))
    row("spread/box min–max joint", lambda s: (f"{min(s['spread_rel']):.3f}–{max(s['spread_rel']):.3f}"
                                               if "spread_rel" in s else "–"))
    row("mean |bias|/box", lambda s: _fmt(s.get("mean_abs_bias_rel"), ".4f"))
    row("tail > 3σ (Gaussian 1.1 %)", lambda s: _fmt(s.get("tail_fraction_3sigma")))
    row("outlier rate (excess)", lambda s: _fmt(s.get("outlier_rate")))
    row("outlier median /box", lambda s: _fmt(s.get("outlier_scale_rel")))
    row("occluded/visible spread", lambda s: _fmt(s.get("occluded_spread_ratio"), ".2f"))
    row("hand log spread", lambda s: _fmt(s.get("hand_log_spread"), ".2f"))
    row("temporal ρ (lag 1)", lambda s: f"{_fmt(s.get('temporal_rho'))} (n={s.get('n_temporal_pairs', 0)})")
    row("score mean ± std", lambda s: (f"{s['score']['mean']:.3f} ± {s['score']['std']:.3f}" if "score" in s else "–"))
    row("score range", lambda s: (f"{s['score']['min']:.3f}–{s['score']['max']:.3f}" if "score" in s else "–"))
    row("Spearman(score, error)", lambda s: _fmt(s.get("score_error_spearman")))
    lines = ["| " + " | ".join(r) + " |" for r in rows]
    lines.insert(1, "|" + "|".join("---" for _ in rows[0]) + "|")
    return "\n".join(lines)


def _benchmark_module(name: str):
    """Import ``benchmarks/<name>.py`` by path (a site-packages ``benchmarks`` package may shadow ours)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"hmdo_bench_{name}", REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--session", type=Path, action="append", default=[],
                    help="a synthetic session with renders and truth/ (repeatable)")
    ap.add_argument("--no-real", action="store_true", help="skip the labelled real images")
    ap.add_argument("--simulated", action="store_true",
                    help="also measure the simulated detector (honest model) on the same sessions")
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulated detector")
    ap.add_argument("--json", type=Path, help="also write the statistics as JSON")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    t0 = time.perf_counter()
    records: dict[str, list[dict]] = {}
    config = None
    if not a.no_real:
        records["real images (MediaPipe)"], config = real_records(a.data)
    renders = []
    for root in a.session:
        renders += render_records(root)
    if renders:
        records["renders (MediaPipe)"] = renders
    if renders and not a.no_real:
        records["all MediaPipe"] = records["real images (MediaPipe)"] + renders
    if a.simulated:
        sim = [r for root in a.session for r in simulated_records(root, a.seed)]
        if sim:
            records["renders' truth (simulated, honest)"] = sim
    stats = {k: error_statistics(v) for k, v in records.items()}
    print(f"MediaPipe {config.get('mediapipe') if config else ''} error statistics; sessions "
          f"{[str(s) for s in a.session]}; errors relative to the box max(w, h) of the true keypoints, in the "
          f"hand's frame (wrist → middle MCP); {time.perf_counter() - t0:.0f} s\n")
    print(markdown_table(stats))
    if a.json:
        from hmdo_geom.fileio import write_json

        write_json(a.json, {"backend": config, "sessions": [str(s) for s in a.session], "statistics": stats})
    return 0


if __name__ == "__main__":
    sys.exit(main())
