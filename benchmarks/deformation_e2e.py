"""End-to-end deformation accuracy on plush draws: what the pipeline's own hands, poses and masks give.

For each draw of doll × form × seed: a plush interaction session with its checked truth (as
``benchmarks/suite.py`` makes it: 10 views at 512×384, simulated 2D keypoints — the simulated detector, not
mediapipe), its true-shape template, and ``hmdo reconstruct`` (hand tracking, classical masks, the genetic
pose search). The deformation stage is then re-run on the pipeline's own tracked hands, estimated poses and
classical masks twice, with and without the evidence bound (``SequenceDeformOptions.evidence_margin_mm``), and
scored against the truth on the vertices that truly moved (> 1 mm from rest, the contact region):

- **rigid**: the template rigidly posed by the estimated pose (what the deformation improves on);
- **deformed**: the deformation, mean vertex error over the moved vertices, per frame and over the sequence;
- **worse frames**: frames where the deformation is more than 0.5 mm worse than rigid.

The issue's goal: deformed ≤ 50 % of rigid on every sequence, no frame worse by more than 0.5 mm.

``--decompose`` explains a shortfall: the deformation (with the evidence bound) is re-run with the truth put in
for one input at a time — the true hand meshes (``truth/hand``), the true object poses, both — so a table
shows how much of the error each input costs and what the deformation reaches with perfect inputs (its own
floor). It also splits the truly moved vertices by their distance to the true hand: the far ones (> 20 mm)
moved by the soft body's volume restoration (a normal offset of every vertex out of contact), which no
input to the deformation shows. Run::

    .venv/bin/python benchmarks/deformation_e2e.py --draws tiger:squeeze:1,ox:pinch:201 --frames 12
    .venv/bin/python benchmarks/deformation_e2e.py --random 4 --seed 500
    .venv/bin/python benchmarks/deformation_e2e.py --random 4 --seed 500 --decompose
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

from suite import FORMS, make_template  # noqa: E402


def make_session(root: Path, doll: str, form: str, seed: int, a: argparse.Namespace) -> Path | None:
    """A plush session of one draw (kept when complete); None when no valid truth exists for it."""
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import PlanError, TruthInvalid, sequence_options, write_interaction_sequence

    out = root / "sessions" / f"{doll}_{form}_s{seed}"
    if (out / "truth" / "contact.json").is_file() and (out / "kp2d.json").is_file():
        return out
    try:
        write_interaction_sequence(out, make_rig(SynthRigOptions(n_cameras=10), seed=0),
                                   make_doll(doll, seed=seed, target_vertices=7000), seed=seed, doll_name=doll,
                                   options=sequence_options(a.material, form=form, n_frames=a.frames,
                                                            render=RenderOptions(scale=0.25, seed=seed)))
    except (PlanError, TruthInvalid) as exc:
        print(f"# NO TRUTH {out.name}: {exc}", file=sys.stderr, flush=True)
        return None
    return out


def moved_frames(session: Path, poses: Path, deformed_dir: Path):
    """Per deformed frame with truly moved vertices (> 1 mm from rest): ``(frame, moved (N,) bool, deepest dent mm,
    truth (N, 3) world metres, deformed (N, 3) world metres)``, over the frames of ``poses`` (SEQ or poses.json)."""
    from hmdo_geom.dataset import read_object_poses as read_poses
    from hmdo_geom.fileio import read_json
    from hmdo_geom.mesh.io import load_mesh

    rest = load_mesh(session / "truth" / "object.ply").vertices
    true_poses = {int(f["frame"]): (np.asarray(f["R"]), np.asarray(f["t"]))
                  for f in read_json(session / "truth" / "object_poses.json")["frames"]}
    for k in sorted(read_poses(poses)):
        path = deformed_dir / "object" / f"{k:06d}.ply"
        if not path.is_file():
            continue
        obj = load_mesh(session / "truth" / "object" / f"{k:06d}.ply").vertices
        disp = np.linalg.norm(obj - rest, axis=1)
        moved = disp > 1e-3
        if moved.any():
            R, t = true_poses[k]
            yield k, moved, float(disp.max() * 1e3), obj @ R.T + t, load_mesh(path).vertices


def moved_vertex_errors(session: Path, template_dir: Path, seq: Path, deformed_dir: Path) -> list[dict]:
    """Per frame: mean error (mm) over the truly moved vertices of the rigid template and of the deformation."""
    from hmdo_geom.dataset import read_object_poses as read_poses
    from hmdo_geom.mesh.io import load_mesh

    template = load_mesh(template_dir / "template.ply").vertices
    est = read_poses(seq)
    rows = []
    for k, moved, dent_mm, true_w, deformed in moved_frames(session, seq, deformed_dir):
        Re, te = est[k]
        rigid = template @ Re.T + te
        rows.append({"frame": k, "n_moved": int(moved.sum()), "dent_mm": dent_mm,
                     "rigid_mm": float(np.linalg.norm(rigid - true_w, axis=1)[moved].mean() * 1e3),
                     "deformed_mm": float(np.linalg.norm(deformed - true_w, axis=1)[moved].mean() * 1e3)})
    return rows


def redeform(session: Path, template: Path, seq: Path, out: Path, margin_mm: float | None, *,
             poses: Path | None = None, hands: Path | None = None) -> None:
    """The deformation stage alone on the pipeline's hands, poses and masks (kept when complete).

    ``poses`` / ``hands`` replace the pipeline's poses.json / hand meshes (a folder as ``seq`` holds them).
    """
    from hmdo_geom.deform.track import SequenceDeformOptions, deform_sequence

    deform_sequence(session, session / "truth" / "rig.json", template, poses or seq, hands or seq, out,
                    options=SequenceDeformOptions(evidence_margin_mm=margin_mm, metrics=False),
                    masks_dir=seq / "masks")


def true_inputs(session: Path, dest: Path) -> tuple[Path, Path]:
    """Folders with the truth as deformation inputs: (poses folder with poses.json, hands folder with hand/)."""
    import shutil

    from hmdo_geom.dataset import write_poses
    from hmdo_geom.fileio import read_json

    poses, hands = dest / "true_poses", dest / "true_hands"
    if not (poses / "poses.json").is_file():
        poses.mkdir(parents=True, exist_ok=True)
        truth = read_json(session / "truth" / "object_poses.json")["frames"]
        write_poses(poses / "poses.json", [{"frame": f["frame"], "R": f["R"], "t": f["t"]} for f in truth],
                    {"source": "truth/object_poses.json"})
    if not (hands / "hand").is_dir():
        tmp = hands / "hand.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(session / "truth" / "hand", tmp)
        tmp.rename(hands / "hand")
    return poses, hands


#: the input sets of ``--decompose``: name → (true poses, true hands)
DECOMPOSITION = {"pipeline": (False, False), "true hand": (False, True), "true pose": (True, False),
                 "true hand + pose": (True, True)}
#: moved vertices farther than this from the true hand are the "far field" of ``--decompose``
FAR_MM = 20.0


def far_field(session: Path, poses: Path, deformed_dir: Path) -> tuple[float, float]:
    """Share of the truly moved vertices > :data:`FAR_MM` from the true hand and their mean error (mm), all frames."""
    from hmdo_geom.mesh.closest import closest_surface_points
    from hmdo_geom.mesh.io import load_mesh

    n_far = n_moved = 0
    err_far = []
    for k, moved, _, true_w, deformed in moved_frames(session, poses, deformed_dir):
        hand = load_mesh(session / "truth" / "hand" / f"{k:06d}.ply")
        far = closest_surface_points(hand, true_w[moved]).distance * 1e3 > FAR_MM
        n_far += int(far.sum())
        n_moved += int(moved.sum())
        err_far.append(np.linalg.norm(deformed[moved][far] - true_w[moved][far], axis=1) * 1e3)
    errs = np.concatenate(err_far) if err_far else np.zeros(0)
    return (n_far / n_moved if n_moved else float("nan")), (float(errs.mean()) if errs.size else float("nan"))


def decompose(root: Path, session: Path, template: Path, seq: Path, margin: float) -> dict:
    """Mean rigid and deformed moved-vertex error (mm) per input set of :data:`DECOMPOSITION`, and the far field."""
    true_poses, true_hands = true_inputs(session, root / "truth_inputs" / session.name)
    out = {}
    for name, (tp, th) in DECOMPOSITION.items():
        dest = root / ("deform_bound" if name == "pipeline" else f"deform_{name.replace(' ', '_').replace('+', 'and')}")
        dest = dest / session.name
        poses = true_poses if tp else seq
        redeform(session, template, seq, dest, margin, poses=poses, hands=true_hands if th else None)
        rows = moved_vertex_errors(session, template, poses, dest)
        out[name] = (float(np.mean([r["rigid_mm"] for r in rows])), float(np.mean([r["deformed_mm"] for r in rows])))
        if name == "true hand + pose":
            out["far"] = far_field(session, poses, dest)
    return out


def print_decomposition(table: list) -> None:
    """The ``--decompose`` table: deformed (rigid) mm per input set, and the far field."""
    print("\n# decomposition: the deformation (evidence bound on) with the truth in place of one input at a time; "
          f"deformed mm (rigid mm under the same pose); far field = moved vertices > {FAR_MM:.0f} mm from the "
          "true hand, share and deformed error with perfect inputs")
    print("| doll | form | seed | " + " | ".join(DECOMPOSITION) + " | far share | far err mm |")
    print("|---|---|---:|" + "---:|" * (len(DECOMPOSITION) + 2))
    for doll, form, seed, dec in table:
        if dec is None:
            continue
        cells = [f"{dec[n][1]:.2f} ({dec[n][0]:.2f})" for n in DECOMPOSITION]
        share, err = dec["far"]
        print(f"| {doll} | {form} | {seed} | " + " | ".join(cells) + f" | {share:.2f} | {err:.2f} |")


def main(argv=None) -> int:
    from hmdo_geom.cli import main as hmdo
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.synth.dolls import DOLL_KINDS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/hmdo_deform_e2e"))
    ap.add_argument("--draws", default="", help="doll:form:seed,... (default: --random draws)")
    ap.add_argument("--random", type=int, default=4, help="draw this many doll × form × seed at random")
    ap.add_argument("--seed", type=int, default=500, help="seed of the random draws")
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=12)
    ap.add_argument("--material", default="plush", choices=("plush", "stiff"))
    ap.add_argument("--decompose", action="store_true",
                    help="also re-run the deformation with the true hand, the true pose and both (see the docstring)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if a.draws:
        draws = [(d, f, int(s)) for d, f, s in (x.split(":") for x in a.draws.split(","))]
    else:
        rng = np.random.default_rng(a.seed)
        draws = [(str(rng.choice(DOLL_KINDS)), str(rng.choice(FORMS)), int(rng.integers(1000, 9999)))
                 for _ in range(a.random)]
    root = a.cache / f"f{a.frames}_{a.material}"
    margin = SequenceDeformOptions().evidence_margin_mm
    table = []
    decompositions = []
    for doll, form, seed in draws:
        t0 = time.perf_counter()
        session = make_session(root, doll, form, seed, a)
        if session is None:
            table.append((doll, form, seed, None))
            decompositions.append((doll, form, seed, None))
            continue
        template = make_template(root, session, 600)
        seq = root / "seqs" / session.name
        if not (seq / "poses.json").is_file() or not (seq / "object").is_dir():
            rc = hmdo(["reconstruct", str(session), "--rig", str(session / "truth" / "rig.json"), "--template",
                       str(template), "--out", str(seq), "--no-report", "--overlays", "0"])
            if rc != 0:
                raise SystemExit(f"hmdo reconstruct failed on {session} (exit {rc})")
        res = {}
        for name, m in (("bound", margin), ("unbounded", None)):
            out = root / f"deform_{name}" / session.name
            redeform(session, template, seq, out, m)
            res[name] = moved_vertex_errors(session, template, seq, out)
        table.append((doll, form, seed, res))
        if a.decompose:
            decompositions.append((doll, form, seed, decompose(root, session, template, seq, margin)))
        print(f"# {session.name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    print(f"# end-to-end deformation, {a.material}, {a.frames} frames; tracked hands (simulated keypoints), "
          f"estimated poses, classical masks; errors over the truly moved vertices, mean of frames")
    print("| doll | form | seed | dent mm | rigid mm | deformed (bound) mm | ratio | worse frames | "
          "deformed (unbounded) mm | ratio | worse frames |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for doll, form, seed, res in table:
        if res is None:
            print(f"| {doll} | {form} | {seed} | no valid truth | | | | | | | |")
            continue
        cells = []
        b = res["bound"]
        rigid = float(np.mean([r["rigid_mm"] for r in b])) if b else float("nan")
        for name in ("bound", "unbounded"):
            rows = res[name]
            dm = float(np.mean([r["deformed_mm"] for r in rows])) if rows else float("nan")
            worse = sum(r["deformed_mm"] > r["rigid_mm"] + 0.5 for r in rows)
            cells += [f"{dm:.2f}", f"{dm / rigid:.2f}", f"{worse}/{len(rows)}"]
        dent = max((r["dent_mm"] for r in b), default=0.0)
        print(f"| {doll} | {form} | {seed} | {dent:.1f} | {rigid:.2f} | " + " | ".join(cells) + " |")
    if a.decompose:
        print_decomposition(decompositions)
    return 0


if __name__ == "__main__":
    sys.exit(main())
