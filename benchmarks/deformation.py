"""Object-deformation benchmark: the paper's Table 3 ablation on synthetic squeeze and poke sequences.

Run: ``.venv/bin/python benchmarks/deformation.py [--work DIR] [--pairs tiger:squeeze,rabbit:poke] [--frames 10]``
(or ``--sessions DIR ...`` for existing synthetic sessions)

The sequences are generated here with ``write_interaction_sequence`` (10 cameras, 512×384, the ``plush``
material by default: 25 mm presses; ``--material stiff`` for the earlier 8 mm ones) into
``--work`` (kept: a rerun reuses them), so the benchmark runs from a clean clone. Stand-ins, named as
such: the object poses are the **true** poses (in place of §4.2's pose search), the hands the **true**
hand meshes (in place of §4.1's tracking) and the silhouette term reads the **true** visible object
masks (in place of segmentation). The table therefore isolates the deformation stage.

Rows (cumulative, as Table 3): Initialization (the rigidly posed template), +E_cont, +E_reg, +E_rigid,
+E_temp, +E_silh, every frame solved in sequence order (E_temp reads the previous frame of the same
row). Scored on the frames where the rigidly posed template intersects the hand:

* mIoU (%) of the rendered deformed object (hand-occluded) against the true masks, all 10 views, at the
  masks' resolution (512×384);
* intersection volume (cm³) of object and hand, 1 mm voxels (Hasson et al. 2019), the mean over three
  voxel-grid origins; half the spread of a row's mean over them is its discretisation noise (two rows
  whose difference is within their noise together, or within one voxel, 0.001 cm³, are called tied; mIoU:
  within ±0.05 points);
* vertex error (mm) against the true deformed mesh: **contact region** = true vertices within 2 mm of
  the hand, and overall; beside it, as a diagnostic, the contact region without the vertices on faces
  the synthetic truth turned over (``metrics.folded_vertices``; the soft-body truth of
  :mod:`hmdo_geom.synth.contact_truth` folds no face on these sessions; its edges stretch up to ~1.2× under
  a squeeze and ~3.4× under a poking fingertip, both recorded per frame in ``truth/contact.json``);
* solve seconds per frame, wall and CPU (``time.process_time``, all threads: the figure that does not
  depend on the other jobs sharing the machine).

The deformation graph has 600 nodes by default (``--nodes``, template_builder's default): on
these 7k-vertex dolls that is ~11 mm node spacing, which a finger dent needs (measured on the earlier,
folding ARAP truth: the ED map fitted directly to the true deformation of the tiger squeeze's deepest frame
kept 4.6 mm of contact-region error with 300 nodes, 3.9 mm with 600, at the paper's weights).

``--target-update``, ``--contour-interval`` and ``--cg-tolerance`` set the corresponding
:class:`~hmdo_geom.deform.solver.DeformOptions` for every row (defaults: the options' defaults).

A "Truth (reference)" row scores the true deformed mesh itself (its intersection with the hand is
~0: the soft-body truth keeps both surfaces apart to 0.1 mm; its mIoU is the ceiling the renderer's
sampling and the masks' own pixels leave), and a per-sequence table compares initialisation, full model
and truth.

Then the speed row: one frame of a 10,000-vertex template (same doll, finer tessellation), full model,
CPU seconds split into contact detection (ContactDiffuser) and the rest of the solve, least CPU of 3; the
per-frame overhead of :func:`~hmdo_geom.deform.track.deform_sequence` outside the solve (contact map npz +
PLY + PNG, report metrics, state, mesh) for that template over the first sequence's frames, default
options and ``intersection=True`` side by side; and one contact-deformation map PNG per interaction form
under ``--work/maps``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hmdo_geom.deform.contact import ContactDiffuser  # noqa: E402
from hmdo_geom.deform.contact_map import write_contact_map  # noqa: E402
from hmdo_geom.deform.energy import Term  # noqa: E402
from hmdo_geom.deform.solver import DeformOptions, FrameDeformer  # noqa: E402
from hmdo_geom.fileio import read_image, read_json  # noqa: E402
from hmdo_geom.mesh.io import load_mesh  # noqa: E402
from hmdo_geom.mesh.trimesh import TriMesh  # noqa: E402
from hmdo_geom.metrics import folded_vertices, intersection_volume_cm3, mask_iou  # noqa: E402
from hmdo_geom.rig import load_rig  # noqa: E402
from template_builder.graph import GraphOptions, build_deformation_graph  # noqa: E402

ROWS = [
    ("Initialization", None),
    ("E_cont", (Term.CONTACT,)),
    ("+E_reg", (Term.CONTACT, Term.REG)),
    ("+E_rigid", (Term.CONTACT, Term.REG, Term.RIGID)),
    ("+E_temp", (Term.CONTACT, Term.REG, Term.RIGID, Term.TEMPORAL)),
    ("+E_silh", (Term.CONTACT, Term.REG, Term.RIGID, Term.TEMPORAL, Term.SILHOUETTE)),
]
TRUTH = "Truth (reference)"
PAPER = {"Initialization": (78.54, 15.10), "E_cont": (83.26, 6.13), "+E_reg": (84.92, 4.05),
         "+E_rigid": (85.44, 3.52), "+E_temp": (85.61, 3.64), "+E_silh": (87.53, 3.27)}


def make_sequence(work: Path, doll_kind: str, form: str, n_frames: int, seed: int, material: str = "plush") -> Path:
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import sequence_options, write_interaction_sequence

    out = work / f"{form}_{doll_kind}_{material}"
    if (out / "truth" / "contact.json").is_file() and (out / "kp2d.json").is_file():
        return out
    t0 = time.perf_counter()
    rig = make_rig(SynthRigOptions(), seed=0)
    doll = make_doll(doll_kind, seed=seed, target_vertices=7000)
    write_interaction_sequence(out, rig, doll, seed=seed, doll_name=doll_kind, options=sequence_options(
        material, form=form, n_frames=n_frames, render=RenderOptions(scale=0.25, seed=seed)))
    print(f"  generated {out.name}: {n_frames} frames in {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def _near_hand(points: np.ndarray, hand: TriMesh, mm: float) -> np.ndarray:
    import open3d as o3d

    from hmdo_geom.mesh.rays import build_scene

    d = build_scene([hand]).compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    return d <= mm / 1000.0


class Sequence:
    """One synthetic session's truth, loaded once."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.rig = load_rig(root / "truth" / "rig.json")
        self.template = load_mesh(root / "truth" / "object.ply")
        poses = read_json(root / "truth" / "object_poses.json")["frames"]
        self.poses = {int(f["frame"]): (np.asarray(f["R"]), np.asarray(f["t"])) for f in poses}
        self.frames = sorted(self.poses)
        self.hands = {k: load_mesh(root / "truth" / "hand" / f"{k:06d}.ply") for k in self.frames}
        self.truth = {k: load_mesh(root / "truth" / "object" / f"{k:06d}.ply").vertices for k in self.frames}
        self.masks = {k: [read_image(root / "truth" / "masks" / c.name / f"{k:06d}.png", unchanged=True) > 127
                          for c in self.rig] for k in self.frames}
        self.form = read_json(root / "manifest.json").get("interaction", "?")

    def world(self, k: int, V: np.ndarray) -> np.ndarray:
        R, t = self.poses[k]
        return V @ R.T + t


VOXEL_CM3 = 1e-3
"""One 1 mm voxel (cm³): the resolution of the intersection volume, the least difference called a change."""
GRID_OFFSETS = ((0.0, 0.0, 0.0), (1 / 3, 1 / 3, 1 / 3), (2 / 3, 2 / 3, 2 / 3))
"""Voxel-grid origins (fractions of a voxel) of the intersection volume: the value is their mean, the
spread of the row means over them the discretisation noise used to call two rows tied."""


def evaluate(seq: Sequence, k: int, V_world: np.ndarray) -> dict:
    mesh = seq.template.copy_with(vertices=V_world, vertex_normals=None)
    hand = seq.hands[k]
    # at the masks' own resolution: a subsampled mask (m[::2, ::2]) is half a pixel off the pixel centres of
    # a half-resolution render, which biases every row against the true contour
    iou = float(np.nanmean(mask_iou(mesh, list(seq.rig), np.stack(seq.masks[k]), occluder=hand)))
    inters = [intersection_volume_cm3(mesh, hand, voxel_mm=1.0, grid_offset=g) for g in GRID_OFFSETS]
    truth_w = seq.world(k, seq.truth[k])
    err = np.linalg.norm(V_world - truth_w, axis=1) * 1000.0
    region = _near_hand(truth_w, hand, 2.0)
    unfolded = region.copy()
    unfolded[folded_vertices(seq.template.vertices, seq.truth[k], seq.template.faces)] = False
    return {"iou": iou, "inter": float(np.mean(inters)), "inter_grid": inters,
            "err_contact": float(err[region].mean()) if region.any() else np.nan,
            "err_contact_unfolded": float(err[unfolded].mean()) if unfolded.any() else np.nan,
            "n_region": int(region.sum()), "n_folded": int(region.sum() - unfolded.sum()),
            "err_all": float(err.mean())}


def run_rows(seq: Sequence, graph_nodes: int, iterations: int, update: str, extra: dict) -> dict[str, list[dict]]:
    graph = build_deformation_graph(seq.template, GraphOptions(n_nodes=graph_nodes))
    deformer = FrameDeformer(seq.template, graph)
    diffuser = ContactDiffuser(seq.template)
    scored = [k for k in seq.frames
              if intersection_volume_cm3(seq.template.copy_with(vertices=seq.world(k, seq.template.vertices)),
                                         seq.hands[k], voxel_mm=1.0) > 0]
    out: dict[str, list[dict]] = {TRUTH: [{"frame": k, "seconds": 0.0, "cpu": 0.0, "form": seq.form,
                                           "seq": seq.root.name,
                                           **evaluate(seq, k, seq.world(k, seq.truth[k])), "V": None}
                                          for k in seq.frames if k in scored]}
    for name, terms in ROWS:
        rows = []
        previous = None
        for k in seq.frames:
            if terms is None:
                V, secs = seq.world(k, seq.template.vertices), 0.0
                res = None
            else:
                opts = DeformOptions(terms=terms, max_iterations=iterations, target_update=update, **extra)
                c0 = time.process_time()
                res = deformer.deform(seq.poses[k], seq.hands[k], cameras=list(seq.rig), masks=seq.masks[k],
                                      previous=previous, diffuser=diffuser, options=opts)
                cpu = time.process_time() - c0
                V, secs = res.vertices, res.seconds
                previous = res
            if k in scored:
                rows.append({"frame": k, "seconds": secs, "cpu": cpu if terms else 0.0, "form": seq.form,
                             "seq": seq.root.name,
                             **evaluate(seq, k, V),
                             "V": V if name == "+E_silh" else None})
        out[name] = rows
    return out


def speed_row(kind: str, seq: Sequence, iterations: int, seed: int, extra: dict, nodes: int = 300) -> dict:
    """Seconds per frame for a 10,000-vertex template of the same doll on the sequence's deepest frame."""
    from hmdo_geom.synth.dolls import make_doll

    tpl = make_doll(kind, seed=seed, target_vertices=10000)
    graph = build_deformation_graph(tpl, GraphOptions(n_nodes=nodes))
    deformer = FrameDeformer(tpl, graph)
    diffuser = ContactDiffuser(tpl)
    k = max(seq.frames, key=lambda f: np.abs(seq.truth[f] - seq.template.vertices).max())

    class Timed:
        seconds = cpu = 0.0
        calls = 0

        def clear_cache(self):
            if hasattr(diffuser, "clear_cache"):
                diffuser.clear_cache()

        def targets(self, v, hand):
            t0, c0 = time.perf_counter(), time.process_time()
            r = diffuser.targets(v, hand)
            Timed.seconds += time.perf_counter() - t0
            Timed.cpu += time.process_time() - c0
            Timed.calls += 1
            return r

    times = []
    for _ in range(3):
        Timed.seconds = Timed.cpu = 0.0
        Timed.calls = 0
        c0 = time.process_time()
        # Timed is a stand-in with only ``targets``: 'anchored' (the default) needs a ContactDiffuser and is
        # refused, so the timed solve runs 'escalate' unless ``extra`` names another mode (as it always did)
        opts = {"target_update": "escalate", **extra}
        res = deformer.deform(seq.poses[k], seq.hands[k], cameras=list(seq.rig), masks=seq.masks[k],
                              diffuser=Timed(), options=DeformOptions(max_iterations=iterations, **opts))
        times.append((time.process_time() - c0, res.seconds, Timed.cpu, Timed.seconds, Timed.calls,
                      res.n_iterations))
    best = min(times)  # least CPU time: the run least disturbed by other jobs
    return {"n_vertices": tpl.n_vertices, "frame": k, "cpu": best[0], "seconds": best[1], "contact_cpu": best[2],
            "contact_s": best[3], "contact_calls": best[4], "iterations": best[5]}


def overhead_rows(kind: str, seq: Sequence, work: Path, seed: int, nodes: int = 300) -> list[dict]:
    """Per-frame time of ``deform_sequence`` outside the solve (contact map, metrics, state, mesh) for a
    10,000-vertex template of the same doll over the sequence's frames: default options, then with the
    voxelised intersection volumes (``SequenceDeformOptions.intersection``), side by side."""
    import shutil

    from hmdo_geom.dataset import provenance, write_template
    from hmdo_geom.deform.track import SequenceDeformOptions, deform_sequence
    from hmdo_geom.fileio import write_json
    from hmdo_geom.mesh.topology import topology_report
    from hmdo_geom.synth.dolls import make_doll

    tpl = make_doll(kind, seed=seed, target_vertices=10000)
    graph = build_deformation_graph(tpl, GraphOptions(n_nodes=nodes))
    root = work / "overhead"
    shutil.rmtree(root, ignore_errors=True)
    write_template(root / "template", tpl, topology_report(tpl).to_dict(), graph=graph.to_npz_dict(),
                   prov=provenance("benchmarks/deformation.py"))
    write_json(root / "poses" / "poses.json", {"frame_of": "world_from_object", "units": "metres", "frames": [
        {"frame": k, "R": R, "t": t} for k, (R, t) in seq.poses.items()]})
    out = []
    for label, opts in (("default (penetration depth only)", SequenceDeformOptions()),
                        ("intersection=True (voxelised volumes, as before)", SequenceDeformOptions(intersection=True))):
        rep = deform_sequence(seq.root, seq.root / "truth" / "rig.json", root / "template", root / "poses",
                              seq.root / "truth", root / f"seq_{len(out)}", options=opts,
                              masks_dir=seq.root / "truth" / "masks")
        fr = rep["frames"][1:]  # the first frame also fills the per-camera ray caches (once per process)
        out.append({"label": label, "n": len(fr), "solve": float(np.mean([f["seconds"] for f in fr])),
                    "outputs": float(np.mean([f["seconds_outputs"] for f in fr])),
                    "outputs_cpu": float(np.mean([f["cpu_seconds_outputs"] for f in fr])),
                    "total": float(np.mean([f["seconds_total"] for f in fr]))})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/hmdo_deform_bench"))
    ap.add_argument("--pairs", default="tiger:squeeze,rabbit:poke,dog:squeeze,pig:poke",
                    help="doll:form pairs (forms: squeeze, poke, pinch, rotate)")
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=10)
    ap.add_argument("--nodes", type=int, default=600,
                    help="deformation-graph nodes (the finger dents need the ~11 mm node spacing of 600 on these "
                         "dolls; template_builder's default)")
    ap.add_argument("--iterations", type=int, default=DeformOptions().max_iterations)
    ap.add_argument("--target-update", default=str(DeformOptions().target_update),
                    choices=("anchored", "escalate", "keep", "integrate", "replace"),
                    help="DeformOptions.target_update for the ablation rows (default: the options' default)")
    ap.add_argument("--contour-interval", type=int, help="DeformOptions.contour_interval (default: its default)")
    ap.add_argument("--cg-tolerance", type=float, help="DeformOptions.cg_tolerance (default: its default)")
    ap.add_argument("--sessions", nargs="*", type=Path, help="use these existing sessions instead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--material", default="plush", choices=("plush", "stiff"),
                    help="doll material preset of the generated sequences (plush: 25 mm presses, the paper's dolls)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    extra = {k: v for k, v in (("contour_interval", args.contour_interval), ("cg_tolerance", args.cg_tolerance))
             if v is not None}
    t_start = time.perf_counter()
    if args.sessions:
        roots = [(p, p.name.split("_")[-1]) for p in args.sessions]
    else:
        roots = []
        for i, pair in enumerate(args.pairs.split(",")):
            kind, form = pair.split(":")
            roots.append((make_sequence(args.work, kind, form, args.frames, args.seed + i, args.material), kind))
    per_row: dict[str, list[dict]] = {name: [] for name, _ in ROWS}
    per_row[TRUTH] = []
    maps: dict[str, str] = {}
    seqs = []
    for root, kind in roots:
        seq = Sequence(root)
        seqs.append((seq, kind))
        t0 = time.perf_counter()
        res = run_rows(seq, args.nodes, args.iterations, args.target_update, extra)
        print(f"  {root.name}: {len(res['E_cont'])} scored frames, all rows in {time.perf_counter() - t0:.0f} s",
              flush=True)
        for name, rows in res.items():
            per_row[name] += rows
        if seq.form not in maps and res["+E_silh"]:
            rigid = {r["frame"]: seq.world(r["frame"], seq.template.vertices) for r in res["+E_silh"]}
            best = max(res["+E_silh"], key=lambda r: np.abs(r["V"] - rigid[r["frame"]]).max())
            k = best["frame"]
            cm = write_contact_map(args.work / "maps" / f"{seq.form}_{root.name}", k, seq.template,
                                   seq.world(k, seq.template.vertices), best["V"], cameras=list(seq.rig))
            maps[seq.form] = cm["png"]

    def mean(rows, key):
        v = [r[key] for r in rows if np.isfinite(r[key])]
        return float(np.mean(v)) if v else float("nan")

    print(f"\n## Table 3 — deformation terms ({len(per_row['E_cont'])} scored frames over {len(roots)} sequences: "
          f"{', '.join(r.name for r, _ in roots)}; true poses, true hands, true masks as stand-ins; "
          f"target update {args.target_update!r}, {args.iterations} iterations, {args.nodes} nodes, options {extra})\n")
    print("| terms | mIoU % | Inter. cm³ (± grid noise) | Inter. vs init | vertex err contact mm "
          "| contact, unfolded truth mm "
          "| vertex err all mm | s/frame | CPU s/frame | paper mIoU % | paper Inter. cm³ |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    init_inter = mean(per_row["Initialization"], "inter")

    def grid_noise(rows):
        """Half the spread of the row's mean intersection over the voxel-grid origins (cm³)."""
        if not rows:
            return float("nan")
        by_grid = np.mean([r["inter_grid"] for r in rows], axis=0)
        return float(0.5 * (by_grid.max() - by_grid.min()))

    for name in [n for n, _ in ROWS] + [TRUTH]:
        rows = per_row[name]
        inter = mean(rows, "inter")
        pm, pi = PAPER.get(name, (float("nan"), float("nan")))
        print(f"| {name} | {100 * mean(rows, 'iou'):.2f} | {inter:.3f} ± {grid_noise(rows):.3f} "
              f"| {100 * (inter / init_inter - 1):+.0f} % | {mean(rows, 'err_contact'):.2f} "
              f"| {mean(rows, 'err_contact_unfolded'):.2f} | {mean(rows, 'err_all'):.2f} | {mean(rows, 'seconds'):.2f} "
              f"| {mean(rows, 'cpu'):.2f} | {pm:.2f} | {pi:.2f} |")
    full = per_row["+E_silh"]
    others = [n for n, _ in ROWS if n != "+E_silh"]
    # best, or tied within the noise: mIoU higher (or lower by < 0.05 points), intersection lower (or higher by
    # less than the two rows' grid noise together)
    verdict = []
    for n in others:
        d_iou = 100 * (mean(full, "iou") - mean(per_row[n], "iou"))
        d_int = mean(full, "inter") - mean(per_row[n], "inter")
        # never finer than one voxel per frame: a 1 mm voxelisation does not resolve less
        tol = max(grid_noise(full) + grid_noise(per_row[n]), VOXEL_CM3)
        # the frames are paired (the same frames in every row): the standard error of the mean difference
        paired = np.array([a["inter"] - b["inter"] for a, b in zip(full, per_row[n], strict=True)])
        se = float(paired.std(ddof=1) / np.sqrt(len(paired))) if len(paired) > 1 else float("nan")
        ok_iou = "better" if d_iou > 0.05 else ("tied" if d_iou >= -0.05 else "worse")
        ok_int = "better" if d_int < -tol else ("tied" if d_int <= tol else "worse")
        verdict.append((n, ok_iou, ok_int, d_iou, d_int, tol, se))
    best_both = all(v[1] != "worse" and v[2] != "worse" for v in verdict)
    cut = 1 - mean(full, "inter") / init_inter
    print(f"\nGoals: intersection cut {100 * cut:.0f} % from initialisation (goal >= 80 %, paper 78 %): "
          f"{'met' if cut >= 0.8 else 'NOT met'}; contact-region vertex error {mean(full, 'err_contact'):.2f} mm "
          f"(goal <= 2 mm): {'met' if mean(full, 'err_contact') <= 2 else 'NOT met'}; full model best on mIoU and "
          f"intersection together (or tied within noise): {'yes' if best_both else 'no'}")
    print("Full model against each row (mIoU: tied within ±0.05 points; intersection: tied within the two rows' "
          "grid noise or one voxel, 0.001 cm³; paired standard error over the frames beside it): "
          + "; ".join(f"{n}: mIoU {a} ({di:+.2f}), inter. {b} ({dv:+.3f} vs ±{t:.3f}, SE {se:.3f})"
                      for n, a, b, di, dv, t, se in verdict))
    print("Contact region: true vertices within 2 mm of the hand; 'unfolded truth' leaves out those on faces the "
          "synthetic truth turned over (folds no smooth deformation reaches), a diagnostic beside the goal's "
          f"figure: {sum(r['n_folded'] for r in full)} of {sum(r['n_region'] for r in full)} region vertices "
          "over the scored frames.")
    print("\n| sequence | form | frames | init Inter. cm³ | full Inter. cm³ | truth Inter. cm³ | init err contact mm "
          "| full err contact mm | full, unfolded truth mm | init mIoU % | full mIoU % | truth mIoU % |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for seq, _ in seqs:
        name = seq.root.name
        a = [r for r in per_row["Initialization"] if r["seq"] == name]
        b = [r for r in full if r["seq"] == name]
        c = [r for r in per_row[TRUTH] if r["seq"] == name]
        print(f"| {name} | {seq.form} | {len(b)} | {mean(a, 'inter'):.2f} | {mean(b, 'inter'):.2f} "
              f"| {mean(c, 'inter'):.2f} | {mean(a, 'err_contact'):.2f} | {mean(b, 'err_contact'):.2f} "
              f"| {mean(b, 'err_contact_unfolded'):.2f} | {100 * mean(a, 'iou'):.2f} | {100 * mean(b, 'iou'):.2f} "
              f"| {100 * mean(c, 'iou'):.2f} |")
    seq0, kind0 = seqs[0]
    print(f"\n## Speed, full model, 10,000-vertex template of {kind0}, deepest frame of "
          f"{seq0.root.name}, least CPU of 3 (goal <= 0.5 s per frame; 2 cores shared with other jobs: CPU "
          f"seconds are the load-independent figure, wall seconds include waiting for the cores)\n")
    print("| iterations | nodes | vertices | CPU s/frame | wall s/frame | contact detection + diffusion CPU s (calls) "
          "| rest of the solve CPU s |")
    print("|---|---|---|---|---|---|---|")
    previous = {"target_update": "escalate", "escalation": 2.0, "max_escalation": 16.0, "contour_interval": 2}
    runs = [(its, args.nodes, "", extra) for its in sorted({args.iterations, 3}, reverse=True)]
    if args.nodes != 300:
        runs.append((args.iterations, 300, "", extra))
    runs.append((6, 300, ", previous defaults (escalate ×2/×16, contours every 2)", previous))
    for its, nodes, label, ex in runs:
        sp = speed_row(kind0, seq0, its, args.seed, ex, nodes=nodes)
        print(f"| {its} (ran {sp['iterations']}){label} | {nodes} | {sp['n_vertices']} | {sp['cpu']:.2f} "
              f"| {sp['seconds']:.2f} | {sp['contact_cpu']:.2f} ({sp['contact_calls']}) "
              f"| {sp['cpu'] - sp['contact_cpu']:.2f} |")
    print(f"\n## Per-frame overhead of deform_sequence outside the solve, 10,000-vertex {kind0} over the frames of "
          f"{seq0.root.name} after the first (contact map npz + PLY + PNG, metrics, state, mesh; goal <= ~0.15 s)\n")
    print("| options | frames | solve wall s/frame | outputs wall s/frame | outputs CPU s/frame | total wall s/frame |")
    print("|---|---|---|---|---|---|")
    oh = overhead_rows(kind0, seq0, args.work, args.seed, nodes=args.nodes)
    for r in oh:
        print(f"| {r['label']} | {r['n']} | {r['solve']:.2f} | {r['outputs']:.3f} | {r['outputs_cpu']:.3f} "
              f"| {r['total']:.2f} |")
    ratio = oh[0]["outputs_cpu"] / max(oh[1]["outputs_cpu"], 1e-9)
    print(f"outputs CPU ratio default / intersection=True: {ratio:.2f}")
    for form, png in maps.items():
        print(f"contact-deformation map ({form}): {png}")
    print(f"\ntotal {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
