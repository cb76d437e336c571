"""MediaPipe on synthetic interaction renders: does the rendered hand look like one? (old world, skin, skin + forearm)

Synthetic sequences (several dolls, forms and seeds; 10 views at 512×384, a few frames each) are written with
:func:`hmdo_geom.synth.sequence.write_interaction_sequence` (cached under ``--out``: a rerun reuses them), then every
frame is rendered again from its truth (the deformed doll, the hand pose) in three looks of the hand, side by
side on the same poses:

- ``old``: the hand model's mesh alone in one flat skin colour (the world before the forearm),
- ``skin``: skin shading (texture, darker back, nails, wrap lighting), no forearm,
- ``skin+forearm``: the default world (:mod:`hmdo_geom.synth.arm`).

The plain MediaPipe backend (:class:`hmdo_geom.hand.detect.MediaPipeBackend`, defaults) runs on every view; when
:mod:`hmdo_geom.hand.detect.search` exists, :class:`SearchingBackend` (its defaults) gets a column too.

Definitions. A view counts when **at least half the hand is visible**: of the 21 true keypoints, the fraction
inside the image (in front of the camera) and not occluded by the doll
(:func:`hmdo_geom.synth.keypoints.occlusion`, the truth's ``occluded`` record) is ≥ 0.5. The hand is **found**
when a detection's mean error over the in-image true keypoints is below half the reference size; the reference
size is ``max(w, h)`` of the true keypoints' tight box (in-image ones). **PCK@0.2**: fraction of in-image true
keypoints (doll-occluded ones included) within 0.2 × that size, over the found views.

    OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/hand_detect_renders.py [--out DIR] [--frames 4]
        [--cases tiger:squeeze:1,rabbit:poke:2] [--json out.json]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

#: doll:form:seed of the default cases (six dolls, the four forms, six seeds)
DEFAULT_CASES = ("tiger:squeeze:1", "rabbit:poke:2", "ox:pinch:3", "dog:rotate:4", "monkey:poke:5",
                 "horse:squeeze:6")
LOOKS = {"old": {"skin": False, "forearm": False}, "skin": {"skin": True, "forearm": False},
         "skin+forearm": {"skin": True, "forearm": True}}


def write_case(out: Path, doll_name: str, form: str, seed: int, n_frames: int) -> Path:
    """The case's session (written once; a complete one is reused)."""
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import make_rig
    from hmdo_geom.synth.sequence import sequence_options, write_interaction_sequence

    root = out / f"{doll_name}_{form}_{seed}"
    if (root / "truth" / "hand_poses.json").is_file():
        return root
    opts = sequence_options("plush", form=form, n_frames=n_frames, render=RenderOptions(scale=0.25, seed=seed))
    write_interaction_sequence(root, make_rig(seed=0), make_doll(doll_name, seed=seed, target_vertices=6300),
                               options=opts, hand=HandModel.build("right"), seed=seed, doll_name=doll_name)
    return root


def render_looks(root: Path, seed: int) -> dict:
    """Per look, per frame, the rendered views ``{look: [(frame, [RenderedView, ...]), ...]}`` and the truth."""
    from hmdo_geom.fileio import read_json
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.sequence import SequenceOptions, hand_look, workspace_center

    truth = root / "truth"
    rig = load_rig(truth / "rig.json")
    model = HandModel.load(truth / "hand_model.npz")
    hand = read_json(truth / "hand_poses.json")["hands"][0]["frames"]
    objs = read_json(truth / "object_poses.json")["frames"]
    rest = load_mesh(truth / "object.ply")
    kps = np.array([f["keypoints"] for f in hand])
    poses = [(np.array(o["R"]), np.array(o["t"])) for o in objs]
    dolls = [rest.vertices @ R.T + t for R, t in poses]
    renderer = RigRenderer(rig, RenderOptions(scale=1.0, seed=seed))
    out = {}
    for name, flags in LOOKS.items():
        look = hand_look(model, kps, dolls, workspace_center(rig), SequenceOptions(**flags))
        frames = []
        for f, (R, t) in zip(hand, poses, strict=True):
            k = int(f["frame"])
            fk = model.forward(np.array(f["theta"]))
            doll = load_mesh(truth / "object" / f"{k:06d}.ply")
            bodies = [SceneBody(mesh=doll, instance_id=1, world_from_body=(R, t)),
                      *look.bodies(model, model.posed_mesh(fk), fk.keypoints)]
            frames.append((k, renderer.render(bodies, frame=k)))
        out[name] = frames
    return {"looks": out, "hand": hand, "cameras": {c.name: c for c in renderer.cameras}}


def view_truth(camera, frame_truth: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """True keypoints (21, 2) px, in-image mask (21,), visible fraction (in image and not doll-occluded)."""
    kp = np.asarray(frame_truth["keypoints"], dtype=np.float64)
    uv, z = camera.project(kp)
    inside = (z > 0) & camera.in_image(uv)
    occluded = np.asarray(frame_truth["occluded"][camera.name], dtype=bool)
    return uv, inside, float(np.mean(inside & ~occluded))


def score_view(detections, uv: np.ndarray, inside: np.ndarray, alpha: float = 0.2) -> dict:
    """Found (a detection within half the box), side, PCK@alpha of the best detection of one view."""
    box = float(np.max(uv[inside].max(axis=0) - uv[inside].min(axis=0))) if inside.sum() >= 2 else np.nan
    best, best_err = None, np.inf
    for det in detections:
        e = np.linalg.norm(det.points[inside] - uv[inside], axis=1)
        m = float(np.nanmean(e)) if np.isfinite(e).any() else np.inf
        if m < best_err:
            best, best_err, errs = det, m, e
    if best is None or not best_err < 0.5 * box:
        return {"found": False, "side": None, "pck": np.nan, "err_rel": np.nan}
    return {"found": True, "side": best.hand, "pck": float(np.nanmean(errs < alpha * box)),
            "err_rel": best_err / box}


def measure(cases, out: Path, n_frames: int, backends: dict) -> dict:
    """Every case, look and backend: per-view records and the summary rows."""
    records = []
    for case in cases:
        doll_name, form, seed = case.split(":")
        t0 = time.perf_counter()
        root = write_case(out, doll_name, form, int(seed), n_frames)
        logging.info("%s: session %.0f s", case, time.perf_counter() - t0)
        r = render_looks(root, int(seed))
        for look, frames in r["looks"].items():
            for (k, views), ft in zip(frames, r["hand"], strict=True):
                for v in views:
                    uv, inside, vis = view_truth(r["cameras"][v.camera], ft)
                    for bname, backend in backends.items():
                        s = score_view(backend.detect(v.color), uv, inside)
                        records.append({"case": case, "look": look, "backend": bname, "frame": k,
                                        "camera": v.camera, "visible": vis, **s})
        logging.info("%s: scored (%.0f s)", case, time.perf_counter() - t0)
    return {"records": records, "summary": summarise(records)}


def summarise(records: list[dict]) -> dict:
    """{(look, backend): row}: views, views ≥ 50 % visible, found among those, PCK@0.2, side right."""
    rows = {}
    for key in sorted({(r["look"], r["backend"]) for r in records}, key=lambda k: (list(LOOKS).index(k[0]), k[1])):
        rs = [r for r in records if (r["look"], r["backend"]) == key]
        vis = [r for r in rs if r["visible"] >= 0.5]
        found = [r for r in vis if r["found"]]
        rows[f"{key[0]} | {key[1]}"] = {
            "views": len(rs), "found_all": sum(r["found"] for r in rs), "views_half_visible": len(vis),
            "found": len(found), "found_rate": len(found) / len(vis) if vis else float("nan"),
            "pck": float(np.mean([r["pck"] for r in found])) if found else float("nan"),
            "side_right": sum(r["side"] == "right" for r in found)}
    return rows


def markdown(summary: dict) -> str:
    lines = ["| look | backend | views | found (all views) | views ≥ 50 % visible | found there | PCK@0.2 (found) "
             "| side right |", "|---|---|---|---|---|---|---|---|"]
    for key, s in summary.items():
        look, backend = key.split(" | ")
        lines.append(f"| {look} | {backend} | {s['views']} | {s['found_all']} | {s['views_half_visible']} | "
                     f"{s['found']} ({100 * s['found_rate']:.0f} %) | {100 * s['pck']:.1f} % | {s['side_right']} |")
    return "\n".join(lines)


def per_case(records: list[dict]) -> str:
    lines = ["| case | " + " | ".join(LOOKS) + " |", "|---|" + "---|" * len(LOOKS)]
    for case in dict.fromkeys(r["case"] for r in records):
        cells = []
        for look in LOOKS:
            vis = [r for r in records if r["case"] == case and r["look"] == look and r["backend"] == "plain"
                   and r["visible"] >= 0.5]
            cells.append(f"{sum(r['found'] for r in vis)}/{len(vis)}")
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/hmdo_hand_detect_renders"),
                    help="where the sessions are written (and reused)")
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES), help="doll:form:seed,...")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--no-search", action="store_true", help="skip the SearchingBackend column")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    for name in ("hmdo_geom.synth.contact_truth", "hmdo_geom.synth.sequence", "hmdo_geom.synth.dolls"):
        logging.getLogger(name).setLevel(logging.WARNING)
    from hmdo_geom.hand.detect import MediaPipeBackend

    backends = {"plain": MediaPipeBackend()}
    if not args.no_search:
        try:
            from hmdo_geom.hand.detect.search import SearchingBackend, SearchOptions

            backends["search"] = SearchingBackend(MediaPipeBackend(), SearchOptions())
        except ImportError:
            logging.info("no hmdo_geom.hand.detect.search: plain MediaPipe only")
    t0 = time.perf_counter()
    res = measure([c for c in args.cases.split(",") if c], args.out, args.frames, backends)
    for b in backends.values():
        b.close()
    print(f"MediaPipe on synthetic renders, {len(args.cases.split(','))} sequences × {args.frames} frames × 10 views "
          f"(512×384); {time.perf_counter() - t0:.0f} s\n")
    print(markdown(res["summary"]) + "\n")
    print("plain MediaPipe, found / views ≥ 50 % visible, per case:\n")
    print(per_case(res["records"]))
    if args.json:
        from hmdo_geom.fileio import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
