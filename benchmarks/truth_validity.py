"""Validity of the synthetic interaction truth over dolls × forms × seeds (no rendering, no reconstruction).

For every doll × form the motion is planned and the soft-body truth simulated and checked frame by frame, re-planned
with the next contact layout while a frame fails (:func:`hmdo_geom.synth.sequence.plan_and_simulate`, the checks of
:mod:`hmdo_geom.synth.truth_check`), exactly as ``hmdo synth sequence`` does before it writes anything. Per
sequence: whether a truth was written (or the one line that refused it), the layout used, the deepest dent, the
largest edge stretch, and the largest intersection of the TRUE hand with the RIGIDLY posed template in the
full-press frames (``hmdo_geom.metrics.intersection_volume_cm3``, 1 mm voxels) — what the deformation stage has to
remove. Seeds are drawn per sequence (``--seed`` + index), so no doll is tied to one
draw. Run::

    .venv/bin/python benchmarks/truth_validity.py --frames 12 --workers 2
    .venv/bin/python benchmarks/truth_validity.py --dolls goat,rabbit --forms squeeze,pinch --material stiff
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # ahead of this script's folder: benchmarks/calibration.py must not shadow the package

FORMS = ("poke", "pinch", "squeeze", "rotate")


def one(job: tuple) -> dict:
    """Plan, simulate and check one doll × form × seed."""
    import numpy as np

    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.mesh.trimesh import TriMesh
    from hmdo_geom.metrics import intersection_volume_cm3
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.sequence import PlanError, TruthInvalid, plan_and_simulate, sequence_options

    doll_name, form, seed, frames, material = job
    t0 = time.perf_counter()
    model = HandModel.build("right")
    doll = make_doll(doll_name, seed=seed, target_vertices=7000)
    o = sequence_options(material, form=form, n_frames=frames)
    rec = {"doll": doll_name, "form": form, "seed": seed}
    try:
        motion, _, checks, planned = plan_and_simulate(model, doll, o, seed)
    except (PlanError, TruthInvalid) as exc:
        return {**rec, "valid": False, "reason": str(exc), "seconds": time.perf_counter() - t0}
    # the deepest frames (full press): the true hand inside the rest doll, both in the doll frame
    inter = max(intersection_volume_cm3(doll, TriMesh(vertices=(model.skin(motion.theta[k]) - motion.object_t[k])
                                                      @ motion.object_R[k], faces=model.faces))
                for k in np.flatnonzero(motion.press >= motion.press.max() - 1e-9))
    return {**rec, "valid": True, "reason": "", "layout": motion.layout, "press_mm": 1e3 * planned.press_depth,
            "frames_valid": sum(c.ok for c in checks),
            "frames": len(checks),
            "dent_mm": max(c.max_displacement_mm for c in checks),
            "stretch": max(c.max_edge_stretch for c in checks), "rigid_intersection_cm3": inter,
            "seconds": time.perf_counter() - t0}


def main() -> int:
    from hmdo_geom.synth.dolls import DOLL_KINDS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dolls", default=",".join(DOLL_KINDS))
    ap.add_argument("--forms", default=",".join(FORMS))
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=100, help="first seed; sequence i gets seed + i")
    ap.add_argument("--material", default="plush", choices=("plush", "stiff"))
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    jobs = [(d, f, a.seed + i, a.frames, a.material)
            for i, (d, f) in enumerate((d, f) for d in a.dolls.split(",") for f in a.forms.split(","))]
    t0 = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        for r in pool.map(one, jobs):  # in order, as they finish
            rows.append(r)
            print(f"# [{len(rows)}/{len(jobs)}] {r['doll']} {r['form']} seed {r['seed']}: "
                  f"{'valid' if r['valid'] else 'refused: ' + r['reason']} ({r['seconds']:.0f} s)",
                  file=sys.stderr, flush=True)
    print(f"# truth validity, material {a.material}, {a.frames} frames, seeds {a.seed}..{a.seed + len(jobs) - 1}, "
          f"{time.perf_counter() - t0:.0f} s wall with {a.workers} workers")
    print("| doll | form | seed | truth | layout | press mm | dent mm | stretch | rigid ∩ true hand cm³ | s |")
    print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        if r["valid"]:
            print(f"| {r['doll']} | {r['form']} | {r['seed']} | valid {r['frames_valid']}/{r['frames']} | "
                  f"{r['layout']} | {r['press_mm']:.0f} | {r['dent_mm']:.1f} | {r['stretch']:.2f} | "
                  f"{r['rigid_intersection_cm3']:.1f} | {r['seconds']:.0f} |")
        else:
            print(f"| {r['doll']} | {r['form']} | {r['seed']} | refused: {r['reason']} | | | | | | "
                  f"{r['seconds']:.0f} |")
    ok = [r for r in rows if r["valid"]]
    print(f"\nvalid truth: {len(ok)}/{len(rows)} sequences")
    for form in dict.fromkeys(r["form"] for r in rows):
        fr = [r for r in ok if r["form"] == form]
        if fr:
            dents = sorted(r["dent_mm"] for r in fr)
            print(f"- {form}: {len(fr)} valid, dent {dents[0]:.1f}–{dents[-1]:.1f} mm (median "
                  f"{dents[len(dents) // 2]:.1f}), rigid intersection up to "
                  f"{max(r['rigid_intersection_cm3'] for r in fr):.1f} cm³")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
