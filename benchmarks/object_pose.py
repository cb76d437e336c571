"""Object pose search (paper §4.2): Tables 2 and 4 on synthetic rigid dolls, side by side with the paper.

Synthetic rigid sessions (``hmdo_geom.synth.session.write_synth_session``: the paper's 10-camera rig,
512×384 views, a doll sliding and turning on the table) are rendered once into ``--cache``. Table 2
treats frames as independent initial frames (uniform or normal first generation, population ×
generations); Table 4 tracks the later frames from the previous estimate (1 and 3 generations). The
mIoU is always measured at 512×384 against the TRUE masks (whatever masks the search was given and
whatever resolution it searched at); pose errors are against the true poses. Extra rows: the
stronger alternatives (GA + Nelder–Mead, CMA-ES), the classical segmenter's masks (engineer C's
``segment_classical``), an interaction sequence with hand occlusion (ground-truth hands standing in
for tracked ones), and real silhouettes (Middlebury templeSparseRing).

Table 4 and the interaction rows also print a "tracking frame s" line: the default later-frame population (250 × 1)
against the paper's 500 × 1, wall and CPU seconds per tracking frame measured side by side in the same run.

Run: ``.venv/bin/python benchmarks/object_pose.py`` (full grid) or ``--quick``; pin cores with
``taskset -c 0,1`` for the 2-core goals.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hmdo_geom.fileio import read_image, read_json
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.objpose.estimate import PoseSearchOptions, estimate_pose, pose_ious
from hmdo_geom.objpose.silhouette import SilhouetteRenderer
from hmdo_geom.rig import load_rig

REPO = Path(__file__).resolve().parents[1]
PAPER_T2 = {(100, 20, "uniform"): (83.33, 17.72), (300, 20, "uniform"): (84.72, 49.76),
            (500, 20, "uniform"): (86.91, 82.70), (700, 20, "uniform"): (86.90, 123.59),
            (500, 5, "uniform"): (58.36, 20.72), (500, 10, "uniform"): (82.98, 43.27),
            (500, 30, "uniform"): (86.79, 120.18), (500, 20, "normal"): (84.74, 84.47)}
PAPER_T4 = {(500, 1): (84.63, 4.17), (500, 3): (84.82, 12.53)}
D_POP = PoseSearchOptions().tracking_population  # the default later-frame population (250; the paper's 500)
TEMPLE_BOX = (np.array([-0.073568, 0.021728, -0.012445]), np.array([0.028855, 0.181892, 0.062736]))


class Problem:
    """One synthetic session: rig, template, true poses, true masks per frame."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.rig = load_rig(root / "truth" / "rig.json")
        self.cams = list(self.rig)
        self.template = load_mesh(root / "truth" / "object.ply")
        self.renderer = SilhouetteRenderer(self.template)
        frames = read_json(root / "truth" / "object_poses.json")["frames"]
        self.poses = [(np.array(f["R"]), np.array(f["t"])) for f in frames]
        self._masks: dict[int, np.ndarray] = {}

    def masks(self, k: int) -> np.ndarray:
        if k not in self._masks:
            self._masks[k] = np.stack([read_image(self.root / "truth" / "masks" / c.name / f"{k:06d}.png",
                                                  unchanged=True) > 127 for c in self.cams])
        return self._masks[k]

    def hand(self, k: int):
        p = self.root / "truth" / "hand" / f"{k:06d}.ply"
        return load_mesh(p) if p.is_file() else None

    def score(self, res, k: int, hand=None) -> dict:
        """mIoU against the true masks at the masks' resolution, rotation (deg) and translation (mm) errors."""
        R, t = self.poses[k]
        if not np.isfinite(res.t).all():  # no search could run (a converged-but-poor pose is still scored)
            return {"miou": 0.0, "deg": 180.0, "mm": 1e3, "seconds": res.seconds}
        used = np.array([m.sum() >= 20 for m in self.masks(k)])
        ious = pose_ious(self.renderer, self.cams, self.masks(k), res.R, res.t, hand_mesh=hand, views=used)
        deg = float(np.degrees(Rotation.from_matrix(res.R.T @ R).magnitude()))
        return {"miou": float(np.nanmean(ious)), "deg": deg, "mm": float(1000 * np.linalg.norm(res.t - t)),
                "seconds": res.seconds}


def render_sessions(cache: Path, dolls: list[str], n_frames: int) -> list[Path]:
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.session import SynthSessionOptions, write_synth_session

    rig = make_rig(SynthRigOptions(), seed=0)
    roots = []
    for i, kind in enumerate(dolls):
        root = cache / f"rigid_{kind}_{n_frames}"
        if not (root / "manifest.json").is_file():
            t0 = time.perf_counter()
            write_synth_session(root, rig, make_doll(kind, seed=i),
                                options=SynthSessionOptions(n_frames=n_frames, render=RenderOptions(scale=0.25)),
                                seed=10 + i, object_name=kind)
            print(f"# rendered {root} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        roots.append(root)
    return roots


def _mean(rows: list[dict]) -> dict:
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} | {
        "success": float(np.mean([r["deg"] < 5 and r["mm"] < 5 for r in rows]))}


def _row(label: str, m: dict, paper: tuple[float, float] | None) -> str:
    p = f"{paper[0]:6.2f} | {paper[1]:7.2f}" if paper else "     — |       —"
    ratio = f"{paper[1] / m['seconds']:6.1f}×" if paper else "      —"
    return (f"| {label:<34} | {100 * m['miou']:6.2f} | {m['seconds']:7.2f} | {m['cpu']:6.2f} | {m['deg']:6.2f} "
            f"| {m['mm']:6.1f} "
            f"| {100 * m['success']:5.0f}% | {p} | {ratio} |")


HEADER = ("| setting                            |  mIoU% |  wall s |  CPU s |  err ° | err mm | ok<5°5mm | paper mIoU% "
          "| paper s | paper/ours (wall) |\n|---|---|---|---|---|---|---|---|---|---|")


def table2(problems: list[Problem], frames: list[int], grid: list[tuple[int, int, str, str]], seed: int,
           masks_fn=None) -> list[tuple[str, dict, tuple | None]]:
    out = []
    for pop, iters, init, method in grid:
        # the paper's GA rows run without the flip check (ours, on by default; used by ga and ga+refine)
        o = PoseSearchOptions(population=pop, iterations=iters, init=init, method=method, flip_check=method != "ga")
        rows = []
        for pb in problems:
            for k in frames:
                masks = pb.masks(k) if masks_fn is None else masks_fn(pb, k)
                c0 = time.process_time()
                res = estimate_pose(pb.cams, masks, pb.template, options=o, seed=seed + k, renderer=pb.renderer)
                cpu = time.process_time() - c0  # before scoring, which is not part of the search
                rows.append(pb.score(res, k) | {"cpu": cpu})
        flip = "+flip" if method == "ga+refine" else ""
        label = f"size={pop}, iter={iters}, {'U' if init == 'uniform' else 'O'}, {method}{flip}"
        out.append((label, _mean(rows), PAPER_T2.get((pop, iters, init)) if method == "ga" else None))
        print(_row(*out[-1]), flush=True)
    return out


def table4(problems: list[Problem], n_frames: int, settings: list[tuple[int, int, str]], seed: int,
           hands: bool = False, masks_fn=None, suffix: str = "") -> list[tuple[str, dict, tuple | None]]:
    out = []
    first = PoseSearchOptions()
    for pop, iters, method in settings:
        o = PoseSearchOptions(tracking_population=pop, tracking_iterations=iters, method=method)
        rows = []
        for pb in problems:
            prev = None
            for k in range(n_frames):
                masks = pb.masks(k) if masks_fn is None else masks_fn(pb, k)
                hand = pb.hand(k) if hands else None
                c0 = time.process_time()
                res = estimate_pose(pb.cams, masks, pb.template, hand_mesh=hand, previous=prev,
                                    options=first if prev is None else o, seed=seed + k, renderer=pb.renderer)
                cpu = time.process_time() - c0  # before scoring, which is not part of the search
                if prev is not None:  # scored with the true hand occluding whenever there is one
                    rows.append(pb.score(res, k, pb.hand(k)) | {"cpu": cpu})
                prev = res.pose if np.isfinite(res.t).all() else None
        label = f"size={pop}, iter={iters}, U, {method}{suffix}"
        out.append((label, _mean(rows), PAPER_T4.get((pop, iters)) if method == "ga" else None))
        print(_row(*out[-1]), flush=True)
    return out


def speed_ratio(rows: list[tuple[str, dict, tuple | None]], what: str, suffix: str = "") -> None:
    """Print the tracking-frame seconds of the default (D_POP × 1) against the paper's 500 × 1, same run."""
    by = {label: m for label, m, _ in rows}
    new, old = by.get(f"size={D_POP}, iter=1, U, ga+refine{suffix}"), by.get(f"size=500, iter=1, U, ga+refine{suffix}")
    if new and old:
        print(f"\ntracking frame s ({what}, measured side by side in this run): 500×1 {old['seconds']:.3f} wall / "
              f"{old['cpu']:.3f} CPU → default {D_POP}×1 {new['seconds']:.3f} wall / {new['cpu']:.3f} CPU "
              f"(×{old['seconds'] / new['seconds']:.2f} wall, ×{old['cpu'] / new['cpu']:.2f} CPU); mIoU "
              f"{100 * old['miou']:.2f}% → {100 * new['miou']:.2f}%\n", flush=True)


def classical_masks_fn():
    """(problem, frame) -> classical-segmenter masks via engineer C's benchmark helper, or None if absent."""
    path = REPO / "benchmarks" / "segmentation.py"
    try:
        spec = importlib.util.spec_from_file_location("seg_bench", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    except Exception as exc:  # noqa: BLE001 - another engineer's module; report and skip its rows
        print(f"# classical segmenter unavailable ({type(exc).__name__}: {exc})", file=sys.stderr)
        return None, None
    from hmdo_geom.dataset import read_session

    cache: dict = {}

    def fn(pb: Problem, k: int) -> np.ndarray:
        if pb.root not in cache:
            cache[pb.root] = (mod.method_masks(pb.root, "classical"), read_session(pb.root))
        seg, session = cache[pb.root]
        masks = np.stack([seg(c.name, session.image(c.name, k)) for c in pb.cams])
        truth = pb.masks(k)
        fn.ious.extend((a & b).sum() / max((a | b).sum(), 1) for a, b in zip(masks, truth, strict=True))
        return masks
    fn.ious = []
    return fn, mod


def temple_row(scale: float, seed: int) -> tuple[str, dict, None] | None:
    from hmdo_geom.objpose.hull import read_middlebury, threshold_silhouettes, visual_hull

    folder = REPO.parent / "shared" / "data" / "multiview" / "templeSparseRing"
    if not folder.is_dir():
        return None
    import cv2

    cams, images = read_middlebury(folder)
    masks = threshold_silhouettes(images, cams, box=TEMPLE_BOX)
    hull = visual_hull(cams, masks, *TEMPLE_BOX, resolution=96)
    rows = []
    for j, (rv, dt) in enumerate((([0.2, -0.3, 0.25], [0.01, -0.02, 0.015]), ([-0.35, 0.1, -0.4], [-0.02, 0.01, 0.0]))):
        G_R = Rotation.from_rotvec(rv).as_matrix()
        G_t = 0.5 * (TEMPLE_BOX[0] + TEMPLE_BOX[1]) + np.array(dt)
        template = hull.transformed(G_R.T, -G_R.T @ G_t)
        small = [c.scaled(scale) for c in cams]
        m = np.stack([cv2.resize(x.astype(np.float32), small[0].size_wh, interpolation=cv2.INTER_AREA) > 0.5
                      for x in masks])
        o = PoseSearchOptions(rotation_prior_rotvec=(0.0, 0.0, 0.0), rotation_box_deg=45)
        c0 = time.process_time()
        res = estimate_pose(small, m, template, options=o, seed=seed + j)
        deg = float(np.degrees(Rotation.from_matrix(res.R.T @ G_R).magnitude()))
        rows.append({"cpu": time.process_time() - c0, "miou": res.miou, "deg": deg,
                     "mm": float(1000 * np.linalg.norm(res.t - G_t)), "seconds": res.seconds})
    w, h = small[0].size_wh
    return (f"temple (real, 16 views {w}×{h}), ±45° box", _mean(rows), None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="reduced grid (one doll, fewer settings)")
    ap.add_argument("--defaults-only", action="store_true",
                    help="only the default method's rows (and CMA-ES) of both tables, plus the extra rows")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/hmdo_objpose_bench"))
    ap.add_argument("--dolls", default="tiger,rabbit")
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=4, help="frames per synthetic session")
    ap.add_argument("--interaction", type=Path, default=Path("/tmp/fixtures/squeeze_tiger"),
                    help="an interaction session with truth/hand (hand-occlusion rows)")
    ap.add_argument("--no-classical", action="store_true")
    ap.add_argument("--no-temple", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args()
    dolls = args.dolls.split(",")[: 1 if args.quick else None]
    roots = render_sessions(args.cache, dolls, args.frames)
    problems = [Problem(r) for r in roots]
    init_frames = [0, args.frames - 1] if not args.quick else [0]
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# {len(problems)} synthetic rigid sessions ({', '.join(dolls)}), 10 views 512×384, "
          f"{affinity} CPU cores usable; paper: RTX 3090. mIoU vs TRUE masks at 512×384.")
    results = {}
    if args.quick:
        grid = [(100, 20, "uniform", "ga"), (500, 5, "uniform", "ga"), (500, 20, "uniform", "ga"),
                (500, 20, "normal", "ga"), (500, 20, "uniform", "ga+refine"), (500, 20, "uniform", "cma")]
    else:
        grid = [(p, 20, "uniform", "ga") for p in (100, 300, 500, 700)]
        grid += [(500, i, "uniform", "ga") for i in (5, 10, 30)]
        grid += [(500, 20, "normal", "ga"), (500, 20, "uniform", "ga+refine"), (500, 20, "uniform", "cma"),
                 (500, 20, "normal", "ga+refine")]
    if args.defaults_only:
        grid = [(500, 20, "uniform", "ga+refine"), (500, 20, "uniform", "cma"), (500, 20, "normal", "ga+refine")]
    print(f"\n## Table 2: initial frames (frames {init_frames} of each session as independent first frames), "
          "true masks\n")
    print(HEADER)
    results["table2"] = table2(problems, init_frames, grid, args.seed)
    print("\n## Table 4: non-initial frames (frame 0 by the default first-frame search, then tracking), true masks\n")
    print(HEADER)
    settings = [(500, 1, "ga"), (500, 3, "ga"), (D_POP, 1, "ga+refine"), (500, 1, "ga+refine"), (500, 3, "ga+refine")]
    if args.quick:
        settings = [(500, 1, "ga"), (D_POP, 1, "ga+refine"), (500, 1, "ga+refine")]
    if args.defaults_only:
        settings = [(D_POP, 1, "ga+refine"), (500, 1, "ga+refine"), (500, 3, "ga+refine")]
    results["table4"] = table4(problems, args.frames, settings, args.seed)
    speed_ratio(results["table4"], "rigid sessions")
    if not args.no_classical:
        fn, mod = classical_masks_fn()
        if fn is not None:
            print("\n## Classical segmenter's masks (engineer C's segment_classical), mIoU still vs TRUE masks\n")
            print(HEADER)
            results["classical_t2"] = table2(problems, init_frames, [(500, 20, "uniform", "ga+refine")], args.seed,
                                             masks_fn=fn)
            results["classical_t4"] = table4(problems, args.frames, [(D_POP, 1, "ga+refine")], args.seed,
                                             masks_fn=fn)
            print(f"\n## Segmentation mIoU: classical masks used above vs true masks, rigid sessions: "
                  f"{100 * np.mean(fn.ious):.2f}% over {len(fn.ious)} views\n")
            results["segmentation_rigid_miou"] = [("classical, rigid sessions", {"miou": float(np.mean(fn.ious))},
                                                   None)]
            print("Segmentation rows of the interaction sessions (engineer C's segmentation_rows):\n")
            try:
                inter = [p for p in (args.interaction, Path("/tmp/fixtures/poke_rabbit")) if p.is_dir()]
                rows = mod.segmentation_rows([str(r) for r in inter], methods=("classical",))
                for r in rows:
                    print(f"| {r.get('session')} | {r.get('method')} | mIoU {100 * r.get('miou', 0):.2f}% "
                          f"| min {100 * r.get('min_iou', 0):.2f}% | {r.get('seconds_per_view', 0):.3f} s/view |")
                results["segmentation"] = rows
            except Exception as exc:  # noqa: BLE001 - another engineer's code
                print(f"# segmentation_rows failed: {type(exc).__name__}: {exc}")
    if args.interaction.is_dir() and (args.interaction / "truth" / "hand").is_dir():
        pb = Problem(args.interaction)
        n = min(len(pb.poses), 4 if args.quick else 8)
        print(f"\n## Interaction sequence {args.interaction.name} (deformed doll, hand occluding; "
              f"ground-truth hands stand in for tracked ones), {n} frames, non-initial rows\n")
        print(HEADER)
        a = table4([pb], n, [(D_POP, 1, "ga+refine"), (500, 1, "ga+refine")], args.seed, hands=True, suffix=" +hand")
        b = table4([pb], n, [(D_POP, 1, "ga+refine")], args.seed, hands=False, suffix=" no hand")
        speed_ratio(a, "interaction, hand occlusion", suffix=" +hand")
        results["interaction"] = a + b
    if not args.no_temple:
        print("\n## Real silhouettes: templeSparseRing visual hull displaced by known poses (2 poses)\n")
        print(HEADER)
        row = temple_row(0.5, args.seed)
        if row:
            print(_row(*row))
            results["temple"] = [row]
    if args.json:
        args.json.write_text(json.dumps({k: [{"label": a, **m} for a, m, _ in v] if k != "segmentation" else v
                                         for k, v in results.items()}, indent=2))


if __name__ == "__main__":
    main()
