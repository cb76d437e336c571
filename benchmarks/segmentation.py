"""Object segmentation mIoU per method on synthetic interaction sessions, measured side by side in one run.

For each session (default the two development fixtures; any ``hmdo synth sequence`` output works) and method,
every (camera, frame) mask is compared with ``SESSION/truth/masks`` at the session's image size (512×384 per
view at scale 0.25):

* ``classical`` — background plates + shadow-robust differencing + skin removal with the template's colours;
* ``classical-box`` — the same with the generic YCrCb skin box only (no template colours);
* ``classical+grabcut`` — ``classical`` refined by GrabCut;
* ``net`` — the encoder-decoder (Fig. 4) trained here on composites of the session's template over its plates
  (``--train-minutes`` each on the 2-core machine), run through ``cv2.dnn``.

Columns: mIoU, the worst view's IoU, the fraction of the true hand pixels left in the mask (hand leak), and
seconds per view. The template used is ``SESSION/truth/object.ply`` (the synthetic stand-in for the template
the template builder makes: the same mesh, named as such); the benchmark may read truth, the stages never do.

``segmentation_rows(session_roots)`` returns the table rows for other benchmarks (benchmarks/object_pose.py).

Usage: ``.venv/bin/python benchmarks/segmentation.py [SESSION ...] [--frames 0:12] [--train-minutes 9.5]
[--threads 1] [--no-net | --no-train] [--workdir /tmp/hmdo_segbench]`` (a model already in the workdir is
reused, not retrained).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import read_session
from hmdo_geom.fileio import read_image
from hmdo_geom.frame_range import parse_frames
from hmdo_geom.segment.classical import ClassicalOptions, iou, segment_classical
from hmdo_geom.segment.session import frame_indices, load_plates, template_colors

DEFAULT_SESSIONS = ("/tmp/fixtures/squeeze_tiger", "/tmp/fixtures/poke_rabbit")
CLASSICAL_METHODS = ("classical", "classical-box", "classical+grabcut")


def _doll(root: Path) -> str:
    man = json.loads((root / "manifest.json").read_text())
    return man.get("provenance", {}).get("config", {}).get("doll", root.name)


def _truth(root: Path, kind: str, cam: str, frame: int) -> np.ndarray:
    return read_image(root / "truth" / kind / cam / f"{frame:06d}.png", unchanged=True) > 0


def _hand_truth(root: Path, cam: str, frame: int) -> np.ndarray | None:
    """True hand pixels from ``truth/hand_masks`` (interaction sessions) or ``truth/instance`` ≥ 2, else None."""
    p = root / "truth" / "hand_masks" / cam / f"{frame:06d}.png"
    if p.is_file():
        return read_image(p, unchanged=True) > 0
    p = root / "truth" / "instance" / cam / f"{frame:06d}.png"
    return read_image(p, unchanged=True) >= 2 if p.is_file() else None


def method_masks(root: Path, method: str, *, model: Path | None = None):
    """A function ``(camera, image) -> (H, W) bool`` for ``method`` on the session at ``root``."""
    session = read_session(root)
    colors = template_colors(root / "truth" / "object.ply")
    if method == "net":
        from hmdo_geom.segment.infer import OnnxSegmenter

        net = OnnxSegmenter(model)
        return lambda cam, img: net.segment(img)
    opts = {"classical": ClassicalOptions(object_colors=colors),
            "classical-box": ClassicalOptions(),
            "classical+grabcut": ClassicalOptions(object_colors=colors, grabcut=True)}[method]
    plates = load_plates(root, session.camera_names)
    return lambda cam, img: segment_classical(img, plates[cam], opts)


def evaluate(root: str | Path, method: str, *, frames: str | None = None, model: Path | None = None) -> dict:
    """One table row: mIoU, min IoU, hand leak and seconds per view of ``method`` on a session."""
    root = Path(root)
    session = read_session(root)
    fn = method_masks(root, method, model=model)
    ious, leak_num, leak_den, secs = [], 0, 0, []
    size = None
    for f in frame_indices(parse_frames(frames), session.n_frames):
        for cam in session.camera_names:
            img = session.image(cam, f)
            size = img.shape[1::-1]
            t0 = time.perf_counter()
            mask = fn(cam, img)
            secs.append(time.perf_counter() - t0)
            ious.append(iou(mask, _truth(root, "masks", cam, f)))
            hand = _hand_truth(root, cam, f)
            if hand is not None:
                leak_num += int(np.count_nonzero(mask & hand))
                leak_den += int(np.count_nonzero(hand))
    return {"session": root.name, "doll": _doll(root), "method": method, "miou": float(np.mean(ious)),
            "min_iou": float(np.min(ious)), "hand_leak": leak_num / leak_den if leak_den else None,
            "seconds_per_view": float(np.median(secs)), "n_views": len(ious), "size_wh": list(size or ())}


def train_model(root: Path, out: Path, *, minutes: float, threads: int = 1, seed: int = 0, steps: int = 100000
                ) -> dict:
    """Train a net for a session's template over its plates with the CLI (a time budget; kept if ``out`` exists)."""
    if not out.is_file():
        cmd = [sys.executable, "-m", "hmdo_geom.cli", "-q", "object", "train-segmenter",
               "--template", str(root / "truth" / "object.ply"), "--backgrounds", str(root / "background"),
               "--out", str(out), "--train-steps", str(steps), "--max-minutes", str(minutes), "--threads", str(threads),
               "--seed", str(seed)]
        subprocess.run(cmd, check=True)
    return json.loads(out.with_name(out.name + ".json").read_text())["training"]


def segmentation_rows(session_roots, *, methods=("classical", "classical+grabcut"), frames: str | None = None,
                      models: dict | None = None) -> list[dict]:
    """Rows (dicts) of segmentation mIoU per session and method; ``net`` rows need ``models[session_root]``."""
    rows = []
    for root in session_roots:
        for m in methods:
            model = None
            if m == "net":
                model = (models or {}).get(str(root))
                if model is None:
                    continue
            rows.append(evaluate(root, m, frames=frames, model=model))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sessions", nargs="*", default=list(DEFAULT_SESSIONS))
    ap.add_argument("--frames", help="frames 'a:b' (default all)")
    ap.add_argument("--train-minutes", type=float, default=9.5, help="training budget per net (+ ~15 s set-up)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1 is faster than 2 on a loaded 2-core machine: no OpenMP spin-waits)")
    ap.add_argument("--no-net", action="store_true")
    ap.add_argument("--no-train", action="store_true", help="net rows only for sessions with a model in --workdir")
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/hmdo_segbench"))
    args = ap.parse_args()
    methods = list(CLASSICAL_METHODS) + ([] if args.no_net else ["net"])
    models, training = {}, {}
    if not args.no_net:
        args.workdir.mkdir(parents=True, exist_ok=True)
        for root in args.sessions:
            out = args.workdir / f"{Path(root).name}.onnx"
            if args.no_train and not out.is_file():
                continue
            training[root] = train_model(Path(root), out, minutes=args.train_minutes, threads=args.threads)
            models[root] = out
    rows = segmentation_rows(args.sessions, methods=methods, frames=args.frames, models=models)
    print(f"{'session':<16} {'doll':<8} {'method':<18} {'mIoU %':>7} {'min %':>7} {'hand leak %':>11} "
          f"{'s/view':>7} {'views':>5}  size")
    for r in rows:
        leak = "—" if r["hand_leak"] is None else f"{100 * r['hand_leak']:.2f}"
        print(f"{r['session']:<16} {r['doll']:<8} {r['method']:<18} {100 * r['miou']:7.2f} {100 * r['min_iou']:7.2f} "
              f"{leak:>11} {r['seconds_per_view']:7.3f} {r['n_views']:5d}  {r['size_wh'][0]}×{r['size_wh'][1]}")
    for root, t in training.items():
        print(f"net for {Path(root).name}: {t['steps']} steps (batch {t['net']['batch']}, width {t['net']['width']}, "
              f"input {t['composites']['size_wh'][0]}×{t['composites']['size_wh'][1]}) in {t['seconds']:.0f} s on "
              f"{t['threads']} thread(s), loss {t['loss_first']:.4f} → {t['loss_last']:.4f}")


if __name__ == "__main__":
    main()
