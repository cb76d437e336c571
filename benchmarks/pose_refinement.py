"""Object pose under hand contact, end to end: the final half-resolution refinement against none, side by side.

Input: a cache of plush interaction sessions already reconstructed by ``hmdo reconstruct`` — the layout of
``benchmarks/suite.py`` and ``benchmarks/deformation_e2e.py`` (``ROOT/sessions/NAME`` with its truth,
``ROOT/seqs/NAME`` with the pipeline's classical masks and tracked hands, ``ROOT/templates/NAME``). For each
sequence the object pose stage (:func:`hmdo_geom.objpose.track.track_object`) is re-run on the pipeline's own
masks and tracked hands (simulated keypoints — the simulated detector, not mediapipe) with each variant, in
one process, variants interleaved per sequence so that both see the same machine load:

- ``none``: ``final_evaluations = 0`` (the pose search as it was: 250 × 1 at 1/12, Nelder–Mead at 1/4 / 1/8);
- ``final``: the defaults (a last Nelder–Mead at half resolution on the silhouette-boundary rays only).

Columns, over the later frames (frame 0 is the global search): mean and max pose error (mm: the template's
vertices under the estimated vs the true pose), the *pose bound* (the true deformed shape placed by the
estimated pose, mean over the vertices that truly moved > 1 mm: the error a perfect deformation would keep),
and seconds per tracking frame, as a ratio to ``none`` measured in the same run. Run::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pose_refinement.py --root /tmp/hmdo_deform_e2e/f12_plush
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pose_refinement.py \\
        --root /tmp/hmdo_suite_bench/c10_s0.25_f20_plush_seed7000 --sequences dog_pinch,ox_poke --seeds 0,1
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # ahead of this script's folder: benchmarks/calibration.py must not shadow the package

VARIANTS = {"none": {"final_evaluations": 0}, "final": {}}


def pose_errors(session: Path, template, est: dict) -> dict:
    """Later-frame pose error (mm) of ``est`` ({frame: (R, t)}) against the session's truth."""
    from hmdo_geom.dataset import read_object_poses
    from hmdo_geom.mesh.io import load_mesh

    truth = read_object_poses(session / "truth" / "object_poses.json")
    rest = load_mesh(session / "truth" / "object.ply").vertices
    errs, bounds = [], []
    for k in sorted(est):
        if k == min(est) or k not in truth:
            continue
        (Re, te), (Rt, tt) = est[k], truth[k]
        v = template.vertices
        errs.append(float(np.linalg.norm((v @ Re.T + te) - (v @ Rt.T + tt), axis=1).mean() * 1e3))
        obj = load_mesh(session / "truth" / "object" / f"{k:06d}.ply").vertices
        moved = np.linalg.norm(obj - rest, axis=1) > 1e-3
        if moved.any():
            d = np.linalg.norm((obj @ Re.T + te) - (obj @ Rt.T + tt), axis=1)[moved]
            bounds.append(float(d.mean() * 1e3))
    return {"mean": float(np.mean(errs)), "max": float(np.max(errs)),
            "bound": float(np.mean(bounds)) if bounds else float("nan")}


def run_variant(root: Path, name: str, variant: str, seed: int, work: Path) -> dict:
    """Track one sequence's object pose with one variant; its errors and seconds per tracking frame."""
    from hmdo_geom.dataset import read_object_poses
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.objpose.track import track_object
    from hmdo_geom.rig import load_rig

    session, seq = root / "sessions" / name, root / "seqs" / name
    template = load_mesh(root / "templates" / name / "template.ply")
    out = work / name / f"{variant}_s{seed}"
    rep = track_object(session, load_rig(session / "truth" / "rig.json"), template, seq / "masks", out=out,
                       hands_dir=seq, options=PoseSearchOptions(**VARIANTS[variant]), seed=seed, overlay_frames=0)
    return {**pose_errors(session, template, read_object_poses(out)), "s": rep["seconds_tracking_mean"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, required=True, help="cache with sessions/, seqs/, templates/")
    ap.add_argument("--sequences", default="", help="comma-separated names (default: every sequence in ROOT/seqs)")
    ap.add_argument("--seeds", default="0", help="comma-separated pose-search seeds")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    names = a.sequences.split(",") if a.sequences else sorted(p.name for p in (a.root / "seqs").iterdir())
    seeds = [int(s) for s in a.seeds.split(",")]
    print(f"# object pose on {a.root}: the pipeline's classical masks and tracked hands (simulated keypoints); "
          "errors over later frames, mm")
    print("| sequence | seed | none mean | none max | none bound | final mean | final max | final bound | s ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    with tempfile.TemporaryDirectory(prefix="hmdo_pose_refine_") as tmp:
        for name in names:
            for seed in seeds:
                r = {v: run_variant(a.root, name, v, seed, Path(tmp)) for v in VARIANTS}
                rows.append(r)
                n, f = r["none"], r["final"]
                print(f"| {name} | {seed} | {n['mean']:.2f} | {n['max']:.2f} | {n['bound']:.2f} | {f['mean']:.2f} | "
                      f"{f['max']:.2f} | {f['bound']:.2f} | {f['s'] / n['s']:.2f} |", flush=True)
    for key in ("mean", "max", "bound"):
        n = np.array([r["none"][key] for r in rows])
        f = np.array([r["final"][key] for r in rows])
        print(f"# {key}: none median {np.nanmedian(n):.2f}, final median {np.nanmedian(f):.2f}; final lower in "
              f"{int(np.sum(f < n))} of {len(rows)}")
    ratio = np.array([r["final"]["s"] / r["none"]["s"] for r in rows])
    print(f"# seconds per tracking frame, final / none: median {np.median(ratio):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
