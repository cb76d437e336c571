"""The MediaPipe backend on real labelled hand images (``../shared/data/hands``): detection, pixel error, PCK.

Datasets (MMPose's test samples): FreiHAND (8 crops 224×224, right hands only — the dataset records
right hands), RHD (3 renders 320×320, side in ``hand_type``), CMU Panoptic (4 labels on 2 images, side
from the ``_l``/``_r`` file suffix). Their keypoints are mapped to the project order explicitly
(RHD lists each finger tip first; see :mod:`hmdo_geom.hand.detect.file_backend`).

Reference size: ``max(w, h)`` of the tight box of the labelled keypoints; PCK@0.2 of that size.
``measure_real_detector(data_root)`` returns the numbers (``benchmarks/hand_views.py`` uses the
relative error to set the simulated detector's noise); ``measure_real_detector(data_root, search=SearchOptions())``
the same with :func:`hmdo_geom.hand.detect.search.search_hands` around the backend. Run as a script it
prints both, plain and search, side by side (one markdown table each, then per hand), with seconds per image::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/hand_detect_real.py [--data ../shared/data] [--json out.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # ahead of this script's folder: benchmarks/calibration.py must not shadow the package

from hmdo_geom.hand.detect.evaluate import score_labelled_hands, summarise  # noqa: E402
from hmdo_geom.hand.detect.file_backend import LabelledHand, read_coco_hand_labels  # noqa: E402

#: dataset folder → (label file, how the side of a hand is known)
DATASETS = {"freihand": "test_freihand.json", "rhd": "test_rhd.json", "panoptic": "test_panoptic.json"}


def labelled_hands(data_root: Path, dataset: str) -> list[LabelledHand]:
    """The dataset's labels in the project order, with the side filled in where the dataset implies it."""
    labels = read_coco_hand_labels(Path(data_root) / "hands" / dataset / DATASETS[dataset])
    out = []
    for lab in labels:
        side = lab.hand
        if dataset == "freihand":
            side = "right"
        elif dataset == "panoptic" and side is None:
            stem = lab.image.stem.lower()
            side = "left" if stem.endswith("_l") else "right" if stem.endswith("_r") else None
        out.append(LabelledHand(image=lab.image, size_wh=lab.size_wh, hand=side, points=lab.points,
                                visible=lab.visible))
    return out


def measure_real_detector(data_root: str | Path, *, options=None, search=None, pck_alpha: float = 0.2) -> dict:
    """The MediaPipe backend on every labelled hand of ``data_root/hands``.

    ``options``: MediaPipeOptions; ``search``: SearchOptions to wrap the backend in
    :class:`~hmdo_geom.hand.detect.search.SearchingBackend` (None: plain MediaPipe).

    Returns
    -------
    dict with ``datasets`` ({name: summary}), ``overall`` (summary of all hands), ``hands`` (per hand:
    dataset, image, side, detected, mean error px, box px), ``backend`` (config), ``box`` (the
    reference-size definition), ``seconds``, ``seconds_per_image`` and ``n_images``. A summary is
    :func:`hmdo_geom.hand.detect.evaluate.summarise`'s dict.
    """
    from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend

    data_root = Path(data_root)
    t0 = time.perf_counter()
    scores = {}
    backend = MediaPipeBackend(options)
    if search is not None:
        from hmdo_geom.hand.detect.search import SearchingBackend

        backend = SearchingBackend(backend, search)
    with backend:
        config = backend.config()
        for name in DATASETS:
            scores[name] = score_labelled_hands(backend, labelled_hands(data_root, name), dataset=name)
    all_scores = [s for v in scores.values() for s in v]
    return {
        "backend": config,
        "box": "max(w, h) of the tight box of the labelled keypoints, pixels",
        "datasets": {k: summarise(v, pck_alpha=pck_alpha) for k, v in scores.items()},
        "overall": summarise(all_scores, pck_alpha=pck_alpha),
        "hands": [{"dataset": s.dataset, "image": s.image, "hand": s.label_hand, "detected": s.detected,
                   "detected_hand": s.detected_hand, "box_px": s.box_size,
                   "mean_error_px": float(np.nanmean(s.error_px)) if s.detected else None} for s in all_scores],
        "n_images": len({(s.dataset, s.image) for s in all_scores}),
        "seconds": (seconds := time.perf_counter() - t0),
        "seconds_per_image": seconds / max(1, len({(s.dataset, s.image) for s in all_scores})),
    }


def measure_on_session(session_root: str | Path, *, options=None, search=False, rig=None,
                       pck_alpha: float = 0.2) -> dict:
    """The MediaPipe backend on a synthetic session's renders, against the true 2D keypoints.

    ``search``: False (plain), True or SearchOptions (see :func:`hmdo_geom.hand.detect.make_backend`);
    ``rig``: a rig.json path for :func:`hmdo_geom.hand.detect.multiview.detect_session_multiview` instead.
    Truth: ``truth/hand_poses.json`` (``keypoints_2d`` per camera: exact projections, occluded ones
    included). The reference size is the true keypoints' tight-box ``max(w, h)`` in each view.
    """
    from hmdo_geom.fileio import read_json
    from hmdo_geom.hand.detect import detect_session

    root = Path(session_root)
    t0 = time.perf_counter()
    if rig is not None:
        from hmdo_geom.dataset import read_session
        from hmdo_geom.hand.detect.multiview import detect_session_multiview
        from hmdo_geom.rig import load_rig

        kp = detect_session_multiview(read_session(root), load_rig(rig), mediapipe=options)
    else:
        kp = detect_session(root, backend="mediapipe", options=options, search=search)
    hands = read_json(root / "truth" / "hand_poses.json")["hands"]
    views, found, side_ok, errs, rels, boxes = 0, 0, 0, [], [], []
    for h in hands:
        for fr in h["frames"]:
            fi = kp.frame_index(int(fr["frame"]))
            for cam, uv in fr["keypoints_2d"].items():
                uv = np.asarray(uv)
                box = float(np.max(uv.max(axis=0) - uv.min(axis=0)))
                vi = kp.cameras.index(cam)
                views += 1
                best = None
                for hi, side in enumerate(kp.hands):
                    if not kp.valid[fi, vi, hi].any():
                        continue
                    e = np.linalg.norm(kp.points[fi, vi, hi] - uv, axis=1)
                    if np.nanmean(e) < 0.5 * box and (best is None or np.nanmean(e) < np.nanmean(best[0])):
                        best = (e, side)
                if best is not None:
                    found += 1
                    side_ok += best[1] == h["hand"]
                    errs.append(best[0])
                    rels.append(best[0] / box)
                    boxes.append(box)
    e = np.concatenate(errs) if errs else np.zeros(0)
    r = np.concatenate(rels) if rels else np.zeros(0)
    return {"n_views": views, "n_detected": found, "detection_rate": found / views if views else float("nan"),
            "side_ok": side_ok, "mean_error_px": float(np.nanmean(e)) if e.size else float("nan"),
            "median_error_px": float(np.nanmedian(e)) if e.size else float("nan"),
            "mean_box_px": float(np.mean(boxes)) if boxes else float("nan"),
            "mean_rel_error": float(np.nanmean(r)) if r.size else float("nan"),
            "pck": float(np.nanmean(r < pck_alpha)) if r.size else float("nan"),
            "seconds": time.perf_counter() - t0}


def markdown_table(result: dict) -> str:
    rows = [("dataset", "hands", "detected", "side ok", "mean err px", "median err px", "box px", "err/box",
             "σ/box (robust, per axis)", "outliers", "PCK@0.2", "PCK@0.2 (misses count)")]
    for name, s in [*result["datasets"].items(), ("overall", result["overall"])]:
        rows.append((f"**{name}**" if name == "overall" else name, str(s["n_hands"]),
                     f"{s['n_detected']}/{s['n_hands']} ({100 * s['detection_rate']:.0f}%)",
                     f"{s['handedness_accuracy'] * s['n_sided']:.0f}/{s['n_sided']}" if s["n_sided"] else "–",
                     f"{s['mean_error_px']:.2f}", f"{s['median_error_px']:.2f}", f"{s['mean_box_px']:.0f}",
                     f"{s['mean_rel_error']:.3f}", f"{s['sigma_rel_robust']:.3f}", f"{100 * s['outlier_rate']:.1f}%",
                     f"{100 * s['pck']:.1f}%", f"{100 * s['pck_all']:.1f}%"))
    lines = ["| " + " | ".join(r) + " |" for r in rows]
    lines.insert(1, "|" + "|".join("---" for _ in rows[0]) + "|")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--json", type=Path, help="also write the result as JSON")
    ap.add_argument("--session", type=Path, action="append", default=[],
                    help="also run on a synthetic session's renders against its truth (repeatable): plain, search "
                         "and multiview (with SESSION/truth/rig.json)")
    args = ap.parse_args(argv)
    from hmdo_geom.hand.detect.search import SearchOptions

    res = measure_real_detector(args.data)
    res["search"] = measure_real_detector(args.data, search=SearchOptions())
    print(f"MediaPipe {res['backend'].get('mediapipe')} ({res['backend'].get('api')}, model_complexity "
          f"{res['backend'].get('model_complexity')}) on {res['n_images']} images of {args.data / 'hands'}; "
          f"box = {res['box']}\n")
    for name, r in (("plain", res), ("search (SearchOptions() defaults)", res["search"])):
        print(f"**{name}**: {r['seconds']:.1f} s, {r['seconds_per_image']:.3f} s per image\n")
        print(markdown_table(r) + "\n")
    print("per hand (plain | search):")
    for h, g in zip(res["hands"], res["search"]["hands"], strict=True):
        err = [f"{x['mean_error_px']:.1f} px" if x["detected"] else "missed" for x in (h, g)]
        print(f"  {h['dataset']:9s} {h['image']:24s} {h['hand'] or '?':5s} → {h['detected_hand'] or '-':5s} "
              f"{err[0]:>9s} | {g['detected_hand'] or '-':5s} {err[1]:>9s}  (box {h['box_px']:.0f} px)")
    runs = [(root, how) for root in args.session for how in ("plain", "search", "multiview")
            if how != "multiview" or (root / "truth" / "rig.json").is_file()]
    for root, how in runs:
        r = measure_on_session(root, search=how == "search",
                               rig=root / "truth" / "rig.json" if how == "multiview" else None)
        res.setdefault("sessions", {}).setdefault(str(root), {})[how] = r
        print(f"\nsynthetic renders {root} ({how}): hand found in {r['n_detected']}/{r['n_views']} views "
              f"({100 * r['detection_rate']:.0f}%), side right in {r['side_ok']}, mean error "
              f"{r['mean_error_px']:.1f} px (median {r['median_error_px']:.1f}) of a {r['mean_box_px']:.0f} px box "
              f"({r['mean_rel_error']:.3f}), PCK@0.2 {100 * r['pck']:.1f}% over the found views; "
              f"{r['seconds']:.1f} s")
    if args.json:
        from hmdo_geom.fileio import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
