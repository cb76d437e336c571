"""Seconds per view of the MediaPipe hand backends: plain, search, multi-view (tracking + bootstrapping).

Runs on a synthetic session's renders (``hmdo synth sequence``, 512×384) at their size and upsampled ×4 to
2048×1536 (the rig scaled with them; the upsampled images hold no more detail than the renders, so the
2048×1536 column measures the cost of the resolution, not the detector's accuracy there). All six runs
happen in one process, one after the other, on the CPUs the process may use (``--cores``, default 2), so
their ratios are comparable. Per view:

- ``plain``: :class:`~hmdo_geom.hand.detect.mediapipe_backend.MediaPipeBackend` on the whole image;
- ``search``: :func:`~hmdo_geom.hand.detect.search.search_hands` (``SearchOptions()`` defaults);
- ``multiview``: :func:`~hmdo_geom.hand.detect.multiview.detect_frame_multiview` over the frames in order
  (the first frame searches every view, later ones crop around the track), divided by the views.

Make a session and run::

    OMP_NUM_THREADS=1 .venv/bin/hmdo synth sequence --doll tiger --n-frames 3 --out /tmp/synth3
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/hand_detect_speed.py --session /tmp/synth3 \\
        --rig /tmp/synth3/truth/rig.json [--frames 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # ahead of this script's folder: benchmarks/calibration.py must not shadow the package


def _images(session, rig, frames: list[int], factor: int) -> list[list]:
    import cv2

    out = []
    for k in frames:
        row = []
        for cam in rig:
            img = session.image(cam.name, k)
            if factor != 1:
                img = cv2.resize(img, (img.shape[1] * factor, img.shape[0] * factor), interpolation=cv2.INTER_LINEAR)
            row.append(img)
        out.append(row)
    return out


def measure_speed(session_root: str | Path, rig_path: str | Path, *, n_frames: int = 2,
                  factors: tuple[int, ...] = (1, 4)) -> dict:
    """Seconds per view of plain, search and multiview at each image scale factor (see the module notes)."""
    from hmdo_geom.dataset import read_session
    from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend
    from hmdo_geom.hand.detect.multiview import MultiviewOptions, detect_frame_multiview
    from hmdo_geom.hand.detect.search import SearchOptions, search_hands
    from hmdo_geom.rig import load_rig

    session = read_session(session_root)
    rig = load_rig(rig_path).subset(session.camera_names)
    frames = list(range(min(n_frames, session.n_frames)))
    out = {"frames": frames, "n_views": len(rig), "cores": len(os.sched_getaffinity(0)), "scales": {}}
    with MediaPipeBackend() as backend:
        backend.detect(session.image(rig.names[0], 0))  # warm up the graph
        for factor in factors:
            r = rig.scaled(factor) if factor != 1 else rig
            frames_images = _images(session, r, frames, factor)
            n = len(frames) * len(r)
            row = {"size_wh": list(r[0].size_wh)}
            t0 = time.perf_counter()
            found = sum(bool(backend.detect(im)) for imgs in frames_images for im in imgs)
            row["plain"] = {"s_per_view": (time.perf_counter() - t0) / n, "views_with_hand": found}
            t0 = time.perf_counter()
            found = sum(bool(search_hands(backend, im, SearchOptions())) for imgs in frames_images for im in imgs)
            row["search"] = {"s_per_view": (time.perf_counter() - t0) / n, "views_with_hand": found}
            t0, track, found, per_frame = time.perf_counter(), None, 0, []
            for imgs in frames_images:
                t1 = time.perf_counter()
                res = detect_frame_multiview(backend, imgs, r, MultiviewOptions(), track)
                per_frame.append((time.perf_counter() - t1) / len(r))
                track = res.track
                found += sum(bool(v) for v in res.views)
            row["multiview"] = {"s_per_view": (time.perf_counter() - t0) / n, "views_with_hand": found,
                                "s_per_view_by_frame": per_frame}
            out["scales"][f"{r[0].size_wh[0]}x{r[0].size_wh[1]}"] = row
    return out


def markdown_table(res: dict) -> str:
    scales = list(res["scales"])
    lines = ["| backend | " + " | ".join(f"{s} s/view (views with a hand)" for s in scales) + " | "
             + " | ".join(f"{s} ÷ plain" for s in scales) + " |",
             "|---|" + "---|" * (2 * len(scales))]
    for name in ("plain", "search", "multiview"):
        cells = [f"{res['scales'][s][name]['s_per_view']:.3f} ({res['scales'][s][name]['views_with_hand']}/"
                 f"{len(res['frames']) * res['n_views']})" for s in scales]
        ratios = [f"{res['scales'][s][name]['s_per_view'] / res['scales'][s]['plain']['s_per_view']:.1f}×"
                  for s in scales]
        lines.append(f"| {name} | " + " | ".join(cells) + " | " + " | ".join(ratios) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, required=True, help="a synthetic session (hmdo synth sequence), 512×384")
    ap.add_argument("--rig", type=Path, help="its rig.json (default SESSION/truth/rig.json)")
    ap.add_argument("--frames", type=int, default=2, help="frames to run (the first is untracked)")
    ap.add_argument("--cores", type=int, default=2, help="CPUs the process may use (os.sched_setaffinity)")
    ap.add_argument("--json", type=Path, help="also write the result as JSON")
    args = ap.parse_args(argv)
    cpus = sorted(os.sched_getaffinity(0))[:args.cores]
    os.sched_setaffinity(0, cpus)
    res = measure_speed(args.session, args.rig or args.session / "truth" / "rig.json", n_frames=args.frames)
    print(f"{args.session}: {len(res['frames'])} frame(s) × {res['n_views']} views on {res['cores']} core(s)\n")
    print(markdown_table(res))
    for s, row in res["scales"].items():
        by_frame = ", ".join(f"{t:.3f}" for t in row["multiview"]["s_per_view_by_frame"])
        print(f"\n{s}: multiview s/view by frame: {by_frame}")
    if args.json:
        from hmdo_geom.fileio import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
