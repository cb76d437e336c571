"""Pipeline benchmark: seconds per frame by stage, first frame and after, and Dask throughput, 1 vs 2 workers.

Run: ``.venv/bin/python benchmarks/pipeline.py [--work DIR] [--frames 10] [--scale 0.25] [--dask-sessions 4]
[--dask-frames 3]`` (``--skip-stages`` / ``--skip-dask`` run one half; ``--evaluate`` adds the errors against
the session's truth). Issue 18's measurement, the paper's resolution beside 512×384, on the shared 2-core machine:
``OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python benchmarks/pipeline.py --scale 0.25 1.0 --work W512 W2048
--frames 10 --skip-dask``: both sizes in one run, then side by side (one ``--work`` per scale: a cached session is
reused only when its frame count matches, and its scale is not checked).

Stage timings. A squeeze of the tiger doll at the paper's mesh sizes (object template 10,000 vertices from
``make_doll("tiger", 0, target_vertices=10000)``; the built hand model, ~7,000 vertices, against the paper's
~6,800), 10 views of the synthetic rig at scale 0.25 (512×384), ``--frames`` frames generated with
``write_interaction_sequence`` into ``--work`` (kept: a rerun reuses the session, template and hand model, and
reconstructs into a fresh folder). Inputs, named as such: the **simulated** keypoint detector's ``kp2d.json``
(in place of MediaPipe) and the **classical** segmenter. The pipeline runs with its defaults (object pose
500 × 20 on the first frame, 500 × 1 and refinement after; deformation's defaults). Per stage and frame the
wall and CPU seconds (``time.process_time``, all threads of this process: the figure that depends least on
the other jobs sharing the machine) are taken between consecutive progress callbacks of
:func:`hmdo_geom.pipeline.reconstruct` (a stage's first unit includes its set-up). The paper's object-pose
stage alone took 4.17 s per frame on a GPU; the goals here (issue 18, rows at the end of the table, judged on
CPU seconds) are ≤ 6 s for the whole first frame and ≤ 1.2 s per later frame, on 2 cores, at 2048×1536 with
10 views: masks, object pose and the silhouette term at the working resolution (``--working-width``, default
``ReconstructOptions.working_width`` = 512, so 2048×1536 runs at 512×384 and 512×384 is unchanged).

Dask throughput. ``--dask-sessions`` short sequences (``--dask-frames`` frames each, same rig, doll and
template, different seeds and interaction forms) reconstructed by :func:`hmdo_geom.scale.reconstruct_many` on
a local cluster, side by side in one run (fresh output folders each time), with a reduced pose budget
(``--dask-population``) to keep the run short, for each of :data:`DASK_CONFIGS`: one worker process whose
libraries use 2 threads, two worker processes of 1 library thread each, and two workers with Dask's own
defaults (OpenMP/BLAS at 1 thread but Open3D's TBB on every core: oversubscribed). Reported: sessions per
minute, frames per second, the ratio to the first row, wall and the tasks' summed CPU seconds.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hmdo_geom.cli import option_default  # noqa: E402
from hmdo_geom.pipeline import STAGES, ReconstructOptions, reconstruct  # noqa: E402

PAPER_POSE_S = 4.17
FORMS = ("squeeze", "poke", "pinch", "rotate")
#: issue 18's goals for the whole pipeline, seconds per frame on 2 cores (CPU seconds are compared: the machine
#: is shared), at the paper's 2048×1536 and at 512×384
GOAL_FIRST_S, GOAL_LATER_S = 6.0, 1.2
#: evaluation metrics the accuracy table shows (key of hmdo_geom.evaluate's summary, label)
ACCURACY = (("pose_rotation_error_deg", "object rotation error, deg"),
            ("pose_translation_error_mm", "object translation error, mm"),
            ("vertex_error_mm", "true vertex error, mm"),
            ("contact_vertex_error_mm", "true vertex error in the contact region, mm"),
            ("rigid_contact_vertex_error_mm", "  rigid template there, mm"),
            ("miou", "mask mIoU (hand-occluded)"),
            ("hand_joint_error_mm", "hand joint error, mm"))


def build_inputs(work: Path, frames: int, scale: float, form: str, seed: int, name: str) -> dict:
    """The cached session (``work/name``), template (``work/template``) and hand model (``work/hand.npz``)."""
    from hmdo_geom.dataset import provenance, read_session, write_template
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.mesh.topology import topology_report
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import InteractionForm, SequenceOptions, write_interaction_sequence
    from template_builder.graph import GraphOptions, build_deformation_graph

    work.mkdir(parents=True, exist_ok=True)
    hand_path = work / "hand.npz"
    if not hand_path.is_file():
        HandModel.build("right").save(hand_path)
    model = HandModel.load(hand_path)
    doll = None
    if not (work / "template" / "graph.npz").is_file():
        doll = make_doll("tiger", seed=0, target_vertices=10000)
        graph = build_deformation_graph(doll, GraphOptions())
        write_template(work / "template", doll, topology_report(doll).to_dict(), graph=graph.to_npz_dict(),
                       prov=provenance("benchmarks/pipeline.py: synthetic tiger template, 10k vertices"))
    session = work / name
    ok = (session / "manifest.json").is_file() and (session / "kp2d.json").is_file()
    if ok and read_session(session).n_frames != frames:
        ok = False
    if not ok:
        shutil.rmtree(session, ignore_errors=True)
        doll = doll if doll is not None else make_doll("tiger", seed=0, target_vertices=10000)
        rig = make_rig(SynthRigOptions(), seed=0)
        t0 = time.perf_counter()
        write_interaction_sequence(session, rig, doll, hand=model, seed=seed,
                                   options=SequenceOptions(form=InteractionForm(form), n_frames=frames,
                                                           render=RenderOptions(scale=scale)))
        print(f"generated {session} ({frames} frames, {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return {"session": session, "rig": session / "truth" / "rig.json", "template": work / "template",
            "hand_model": hand_path}


def stage_table(work: Path, frames: int, scale: float, working_width: int | None = 512,
                evaluate: bool = False, summary: dict | None = None) -> str:
    """The stage table of one size (``scale`` of the synthetic rig's 2048×1536); ``summary``, when given, receives
    {stage: (first-frame wall, CPU, later wall, CPU per frame)} and the size, for :func:`sizes_table`."""
    inp = build_inputs(work, frames, scale, "squeeze", 0, "squeeze_tiger")
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.rig import load_rig
    from hmdo_geom.segment.resample import working_scale

    rig = load_rig(inp["rig"])
    n_cams = len(rig.names)
    W, H = rig.cameras[0].size_wh
    ws = working_scale([c.size_wh for c in rig], working_width)
    out = work / "seq_stages"
    shutil.rmtree(out, ignore_errors=True)
    opts = ReconstructOptions(keypoints=inp["session"] / "kp2d.json", hand_model=inp["hand_model"],
                              segment="classical", working_width=working_width)
    marks: list[tuple[str, int, float, float]] = []
    t_start, c_start = time.perf_counter(), time.process_time()

    def progress(stage, done, total):
        marks.append((stage, done, time.perf_counter(), time.process_time()))

    reconstruct(inp["session"], inp["rig"], inp["template"], out, opts, progress=progress)
    wall_total, cpu_total = time.perf_counter() - t_start, time.process_time() - c_start
    per = defaultdict(lambda: defaultdict(lambda: np.zeros(2)))  # stage -> frame index -> (wall, cpu)
    prev_w, prev_c = t_start, c_start
    for stage, done, w, c in marks:
        k = (done - 1) // n_cams if stage == "masks" else done - 1
        per[stage][k] += (w - prev_w, c - prev_c)
        prev_w, prev_c = w, c
    hand_v = len(load_mesh(out / "hand" / "000000.ply").vertices)
    obj_v = len(load_mesh(inp["template"] / "template.ply").vertices)
    lines = [f"### Seconds per frame by stage: {n_cams} views of {W}×{H} (scale {scale}; masks, pose and "
             f"silhouettes at {round(W * ws)}×{round(H * ws)}), hand {hand_v:,} vertices, "
             f"object {obj_v:,} vertices, {frames} frames", "",
             "| stage | first frame wall s | first frame CPU s | later frames wall s/frame | later CPU s/frame |"
             " paper (GPU) s/frame |", "|---|---:|---:|---:|---:|---:|"]
    first, after = np.zeros(2), np.zeros(2)
    for stage in STAGES:
        if stage not in per:
            lines.append(f"| {stage} | (given) | | | | |")
            continue
        fr = per[stage]
        f0 = fr.get(0, np.zeros(2))
        rest = [v for k, v in fr.items() if k > 0]
        later = np.mean(rest, axis=0) if rest else np.full(2, np.nan)
        first += f0
        after += later
        paper = f"{PAPER_POSE_S:.2f}" if stage == "object_pose" else ""
        lines.append(f"| {stage} | {f0[0]:.2f} | {f0[1]:.2f} | {later[0]:.2f} | {later[1]:.2f} | {paper} |")
        if summary is not None:
            summary[stage] = (*f0, *later)
    from hmdo_geom.fileio import read_json

    for stage, path, label in (("object_pose", out / "poses.json", "object_pose: search only (poses.json)"),
                               ("deform", out / "reports" / "deform.json", "deform: solve only (deform.json)")):
        secs = {int(r["frame"]): r["seconds"] for r in read_json(path)["frames"] if "seconds" in r}
        if secs:
            k0 = min(secs)
            later_s = [v for k, v in secs.items() if k != k0]
            lines.append(f"| ↳ {label} | {secs[k0]:.2f} | | {np.mean(later_s) if later_s else float('nan'):.2f} | | "
                         f"{PAPER_POSE_S if stage == 'object_pose' else ''} |")
            if summary is not None:
                summary[f"↳ {stage} " + ("search" if stage == "object_pose" else "solve") + " only"] = (
                    secs[k0], np.nan, np.mean(later_s) if later_s else np.nan, np.nan)
    lines.append(f"| **all stages** | {first[0]:.2f} | {first[1]:.2f} | **{after[0]:.2f}** | **{after[1]:.2f}** | "
                 f"≥ {PAPER_POSE_S:.2f} |")
    if summary is not None:
        summary["all"] = (*first, *after)
        summary["size"] = f"{W}×{H}"

    def met(cpu: float, goal: float) -> str:
        return "**met**" if cpu <= goal else f"not met ({cpu / goal:.1f}× the goal)"

    lines += [f"| goal: first frame ≤ {GOAL_FIRST_S:g} s (CPU s) | | {met(first[1], GOAL_FIRST_S)} | | | |",
              f"| goal: later frames ≤ {GOAL_LATER_S:g} s/frame (CPU s) | | | | {met(after[1], GOAL_LATER_S)} | |",
              "", f"Whole run: {wall_total:.1f} s wall, {cpu_total:.1f} s CPU "
              f"(wall / CPU {wall_total / cpu_total:.2f}; "
              f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: the goals are judged on CPU "
              f"seconds, which depend least on the other jobs); later frames take {after[0]:.2f} s wall "
              f"({after[1]:.2f} s CPU) per frame, {PAPER_POSE_S / max(after[0], 1e-9):.1f}× the paper's GPU "
              "object-pose stage alone."]
    if evaluate:
        lines += ["", accuracy_table(out, inp["session"])]
    return "\n".join(lines)


def sizes_table(summaries: list[dict]) -> str:
    """The stages of several sizes side by side (one run of this script): wall s and CPU s, first frame and
    per later frame, each size in its own columns."""
    if not summaries:
        return ""
    sizes = [s["size"] for s in summaries]
    head = " | ".join(f"{z} first wall / CPU | {z} later wall / CPU" for z in sizes)
    rows = [f"### Stages side by side (wall s / CPU s; later: per frame; load average {os.getloadavg()[0]:.1f} on "
            f"{os.cpu_count()} cores)", "", f"| stage | {head} |", "|---|" + "---:|" * (2 * len(sizes))]
    keys = [k for k in summaries[0] if k != "size"]
    for k in keys:
        cells = []
        for s in summaries:
            fw, fc, lw, lc = s.get(k, (np.nan,) * 4)
            cells += [f"{fw:.2f}" + ("" if np.isnan(fc) else f" / {fc:.2f}"),
                      f"{lw:.2f}" + ("" if np.isnan(lc) else f" / {lc:.2f}")]
        rows.append(f"| {k} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def accuracy_table(seq: Path, session: Path) -> str:
    """The reconstruction's errors against the synthetic session's truth (:func:`hmdo_geom.evaluate.evaluate_sequence`,
    mask mIoU at its default working resolution)."""
    from hmdo_geom.evaluate import evaluate_sequence

    s = evaluate_sequence(seq, session)["summary"]
    rows = [f"| {label} | {'' if s.get(k) is None else f'{s[k]:.3f}'} |" for k, label in ACCURACY]
    return "\n".join([f"#### Accuracy against the session's truth ({seq.name})", "", "| metric | value |",
                      "|---|---:|", *rows])


#: (worker processes, library threads per worker) compared by the Dask table; threads 0: Dask's own defaults
#: (OpenMP/BLAS 1 thread, Open3D's TBB and numba every core: what --workers did before thread limits)
DASK_CONFIGS = ((1, 2), (2, 1), (2, 0))


def dask_table(work: Path, n_sessions: int, frames: int, scale: float, population: int,
               configs: tuple[tuple[int, int], ...] = DASK_CONFIGS) -> str:
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.scale import SessionJob, close_client, make_client, reconstruct_many

    inputs = [build_inputs(work, frames, scale, FORMS[i % len(FORMS)], 10 + i, f"short_{i}") for i in range(n_sessions)]
    rows, base = [], None
    for n, threads in configs:
        out_root = work / f"dask_{n}x{threads}"
        shutil.rmtree(out_root, ignore_errors=True)
        jobs = [SessionJob(session=inp["session"], rig=inp["rig"], template=inp["template"],
                           out=out_root / inp["session"].name,
                           options=ReconstructOptions(keypoints=inp["session"] / "kp2d.json",
                                                      hand_model=inp["hand_model"], segment="classical",
                                                      pose=PoseSearchOptions(population=population, iterations=10,
                                                                             tracking_population=population)))
                for inp in inputs]
        t0 = time.perf_counter()
        client = make_client(workers=n, threads=threads)
        t_start = time.perf_counter() - t0
        load0 = os.getloadavg()[0]
        try:
            t1 = time.perf_counter()
            st = reconstruct_many(jobs, client=client)
            wall = time.perf_counter() - t1
        finally:
            close_client(client)
        bad = [s.name + ": " + str(s.error) for s in st if not s.ok]
        if bad:
            raise RuntimeError(f"sessions failed: {bad}")
        n_frames = sum(s.frames for s in st)
        cpu = sum(s.cpu_seconds for s in st)
        spm = 60.0 * len(st) / wall
        base = spm if base is None else base
        load = 0.5 * (load0 + os.getloadavg()[0])
        label = f"{threads}" if threads else "Dask defaults"
        rows.append(f"| {n} | {label} | {len(st)} | {n_frames} | {t_start:.1f} | {wall:.1f} | {cpu:.1f} | "
                    f"{cpu / wall:.2f} | {spm:.2f} | {n_frames / wall:.3f} | **{spm / base:.2f}** | "
                    f"{load:.1f} / {os.cpu_count()} |")
    return "\n".join([f"### Dask throughput: {n_sessions} sequences × {frames} frames (10 views, scale {scale}; "
                      f"pose population {population}), local cluster, side by side", "",
                      "| workers | library threads per worker | sequences | frames | cluster start s | wall s | "
                      "task CPU s | CPU / wall | sessions/min | frames/s | ratio to the first row | "
                      "load (1 min) / cores |", "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", *rows,
                      "", "Library threads: OpenMP, BLAS (threadpoolctl), numba and Open3D's TBB "
                      "(open3d.utility.set_max_threads), set in each worker process at its start "
                      "(hmdo_geom.scale.make_client(threads=...)). Wall s excludes the cluster start."])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, nargs="+", default=[Path("/tmp/hmdo_bench_pipeline")],
                    help="work folder(s), one per --scale (a cached session's scale is not checked)")
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=10)
    ap.add_argument("--scale", type=float, nargs="+", default=[0.25],
                    help="render scale(s) of the 2048×1536 rig; several: their stage tables one after the other "
                         "and side by side, in one run")
    ap.add_argument("--dask-sessions", type=int, default=4)
    ap.add_argument("--dask-frames", type=int, default=3)
    ap.add_argument("--dask-scale", type=float, default=0.125)
    ap.add_argument("--dask-population", type=int, default=100)
    ap.add_argument("--dask-configs", default="1x2,2x1,2x0",
                    help="WORKERSxTHREADS,... (threads: library threads per worker; 0: Dask's defaults)")
    ap.add_argument("--working-width", type=int, default=option_default(ReconstructOptions, "working_width"),
                    metavar="PX",
                    help="ReconstructOptions.working_width (0: the images' own resolution)")
    ap.add_argument("--evaluate", action="store_true",
                    help="also print the pose and deformation errors against the session's truth")
    ap.add_argument("--skip-stages", action="store_true")
    ap.add_argument("--skip-dask", action="store_true")
    a = ap.parse_args(argv)
    if len(a.work) != len(a.scale) and not a.skip_stages:
        ap.error(f"--work: give one folder per --scale ({len(a.scale)}), got {len(a.work)}")
    if not a.skip_stages:
        summaries: list[dict] = []
        for work, scale in zip(a.work, a.scale, strict=True):
            summaries.append({})
            print(stage_table(work, a.frames, scale, a.working_width or None, a.evaluate, summaries[-1]), flush=True)
            print()
        if len(summaries) > 1:
            print(sizes_table(summaries), flush=True)
            print()
    if not a.skip_dask:
        try:
            configs = tuple(tuple(int(x) for x in c.split("x")) for c in a.dask_configs.split(","))
        except ValueError:
            ap.error(f"--dask-configs: expected WORKERSxTHREADS,..., got {a.dask_configs!r}")
        print(dask_table(a.work[0], a.dask_sessions, a.dask_frames, a.dask_scale, a.dask_population, configs),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
