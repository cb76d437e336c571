"""The benchmark suite: the paper's Tables 1–4 of the whole PIPELINE over synthetic dolls × interaction forms.

For every doll × form (``hmdo_geom.synth.dolls.DOLL_KINDS`` × poke, pinch, squeeze, rotate):

1. a synthetic interaction session (``write_interaction_sequence``: the paper's rig, ``--cameras`` views at
   ``--scale``, ``--frames`` frames, its simulated-detector ``kp2d.json``, background plates and ``truth/``)
   into ``--cache`` (kept: a rerun reuses complete sessions, templates and sequences);
2. its template as ``tools/capture_sequence.sh`` makes it: ``hmdo template repair S/truth/object.ply
   --out T --no-remesh --graph-nodes 600`` (the doll's true shape and vertex order, a stand-in for a scanned
   template);
3. ``hmdo reconstruct`` of all sessions (``hmdo_geom.scale.reconstruct_many``, serial or ``--workers N``):
   simulated keypoints, classical segmentation, the paper's pose-search budgets, 6 deformation iterations;
4. :func:`hmdo_geom.suite.evaluate_suite` on the sequences, printing Tables 1–4 beside the paper's numbers
   (and writing them as JSON and markdown next to the sequences).

Unlike ``benchmarks/hand_views.py``, ``object_pose.py`` and ``deformation.py`` (each stage fed TRUE inputs),
every table here starts from the pipeline's own outputs. Time: rendering is about 3 s per frame at 10 views
512×384, the pipeline about 4 s for a first frame plus ~1–2 s per later frame, the suite's re-solves of Table 3
about 5 × the deformation stage. The full run (12 × 4 sessions) is long; ``--quick`` runs 2 dolls × 2 forms × 3
frames. Run::

    .venv/bin/python benchmarks/suite.py --quick
    .venv/bin/python benchmarks/suite.py --dolls tiger,rabbit,dog,pig --forms squeeze,poke --frames 6
    .venv/bin/python benchmarks/suite.py --frames 8 --workers 2 --first-frame 100x20U,500x5U --tracking 500x3
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # ahead of this script's folder: benchmarks/calibration.py must not shadow the package

from hmdo_geom.deform.solver import DeformOptions  # noqa: E402
from hmdo_geom.objpose.estimate import PoseSearchOptions  # noqa: E402
from hmdo_geom.suite import SuiteOptions, SuitePair, evaluate_suite  # noqa: E402
from hmdo_geom.suite.cli import parse_settings  # noqa: E402

FORMS = ("poke", "pinch", "squeeze", "rotate")


def session_seed(doll: str, form: str, base: int) -> int:
    """The seed of one doll × form: ``base`` + its index in the full DOLL_KINDS × FORMS grid.

    The same whichever subset of dolls and forms a run selects, so split runs share one cache.
    """
    from hmdo_geom.synth.dolls import DOLL_KINDS

    return base + DOLL_KINDS.index(doll) * len(FORMS) + FORMS.index(form)


def make_session(root: Path, doll: str, form: str, a: argparse.Namespace) -> tuple[Path | None, str]:
    """Render one interaction session (kept when complete): (its folder, ""), or (None, why no valid truth exists
    for its draw)."""
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import PlanError, TruthInvalid, sequence_options, write_interaction_sequence

    out = root / "sessions" / f"{doll}_{form}"
    if (out / "truth" / "contact.json").is_file() and (out / "kp2d.json").is_file():
        return out, ""
    t0 = time.perf_counter()
    seed = session_seed(doll, form, a.seed)
    try:
        write_interaction_sequence(out, make_rig(SynthRigOptions(n_cameras=a.cameras), seed=0),
                                   make_doll(doll, seed=seed, target_vertices=7000), seed=seed, doll_name=doll,
                                   options=sequence_options(a.material, form=form, n_frames=a.frames,
                                                            render=RenderOptions(scale=a.scale, seed=seed)))
    except (PlanError, TruthInvalid) as exc:  # no valid truth: the sequence is reported, not reconstructed
        print(f"# NO TRUTH {out.name} (seed {seed}): {exc}", file=sys.stderr, flush=True)
        return None, f"seed {seed}: {exc}"
    print(f"# rendered {out.name}: {a.frames} frames in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return out, ""


def make_template(root: Path, session: Path, nodes: int) -> Path:
    """``hmdo template repair S/truth/object.ply --out T --no-remesh --graph-nodes N`` (kept when present)."""
    from hmdo_geom.cli import main

    out = root / "templates" / session.name
    if not (out / "graph.npz").is_file():
        rc = main(["template", "repair", str(session / "truth" / "object.ply"), "--out", str(out),
                   "--no-remesh", "--graph-nodes", str(nodes)])
        if rc != 0:
            raise SystemExit(f"hmdo template repair failed for {session} (exit {rc})")
    return out


def _complete(seq: Path) -> bool:
    """A sequence folder whose pipeline run completed (``manifest.json`` says so)."""
    from hmdo_geom.fileio import read_json

    m = seq / "manifest.json"
    return m.is_file() and bool(read_json(m).get("complete"))


def reconstruct_all(root: Path, sessions: list[Path], templates: list[Path], a: argparse.Namespace) -> list:
    """``hmdo reconstruct`` of every session (``--reuse-sequences``: complete ones kept); [(job, ok)]."""
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions
    from hmdo_geom.scale import SessionJob, reconstruct_many, status_table

    pose = PoseSearchOptions(population=a.population, iterations=a.iterations,
                             tracking_population=a.tracking_population)
    deform = SequenceDeformOptions(deform=DeformOptions(max_iterations=a.deform_iterations), metrics=False)
    jobs = [SessionJob(session=s, rig=s / "truth" / "rig.json", template=t, out=root / "seqs" / s.name,
                       options=ReconstructOptions(keypoints=s / "kp2d.json", segment="classical", pose=pose,
                                                  deform=deform, overlay_frames=1, seed=a.seed),
                       config={"tool": "benchmarks/suite.py"}) for s, t in zip(sessions, templates, strict=True)]
    t0 = time.perf_counter()

    def progress(st, done, total):
        print(f"# [{done}/{total}] reconstructed {st.name}: "
              f"{f'{st.frames} frames in {st.seconds:.0f} s' if st.ok else 'FAILED: ' + str(st.error)}",
              file=sys.stderr, flush=True)

    kept = [j for j in jobs if a.reuse_sequences and _complete(j.out)]
    todo = [j for j in jobs if j not in kept]
    if kept:
        print(f"# reusing {len(kept)} reconstructed sequences as they are", file=sys.stderr, flush=True)
    statuses = reconstruct_many(todo, workers=a.workers, progress=progress) if todo else []
    if statuses:
        print(status_table(statuses))
    print(f"\n(reconstruction {time.perf_counter() - t0:.0f} s wall)\n")
    ok = {id(j): st.ok for j, st in zip(todo, statuses, strict=True)}
    return [(j, ok.get(id(j), True)) for j in jobs]


def main(argv=None) -> int:
    from hmdo_geom.synth.dolls import DOLL_KINDS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/hmdo_suite_bench"))
    ap.add_argument("--dolls", default=",".join(DOLL_KINDS), help=f"comma-separated ({', '.join(DOLL_KINDS)})")
    ap.add_argument("--forms", default=",".join(FORMS), help=f"comma-separated ({', '.join(FORMS)})")
    ap.add_argument("--n-frames", "--frames", dest="frames", type=int, default=20)
    ap.add_argument("--material", default="plush", choices=("plush", "stiff"), help="doll material preset")
    ap.add_argument("--quick", action="store_true", help="2 dolls (tiger, rabbit) × 2 forms (squeeze, poke) × 3 frames")
    ap.add_argument("--scale", type=float, default=0.25, help="image scale (0.25: 512×384)")
    ap.add_argument("--cameras", type=int, default=10)
    ap.add_argument("--graph-nodes", type=int, default=600)
    ap.add_argument("--population", type=int, default=500)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--tracking-population", type=int, default=PoseSearchOptions().tracking_population)
    ap.add_argument("--deform-iterations", type=int, default=DeformOptions().max_iterations)
    ap.add_argument("--workers", type=int, help="reconstruct on a local Dask cluster of N workers, and evaluate N "
                    "sequences at once")
    ap.add_argument("--reuse-sequences", action="store_true",
                    help="take the sequences already reconstructed in the cache as they are (made by an earlier "
                         "version: the pipeline refuses to resume another configuration); reconstruct the others")
    ap.add_argument("--tables", default="1,2,3,4")
    ap.add_argument("--first-frame", default="", help="Table 2 reruns, e.g. 100x20U,500x5U")
    ap.add_argument("--tracking", default="", help="Table 4 reruns, e.g. 500x3")
    ap.add_argument("--resolve-full", action="store_true", help="Table 3: re-solve the full model too")
    ap.add_argument("--table3-rows", help="Table 3: only these rows, comma-separated (e.g. 'Initialization,+E_silh': "
                    "the per-sequence end-to-end rows without the ablation's re-solves)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if a.quick:
        a.dolls, a.forms, a.frames = "tiger,rabbit", "squeeze,poke", 3
    dolls = [d.strip() for d in a.dolls.split(",") if d.strip()]
    forms = [f.strip() for f in a.forms.split(",") if f.strip()]
    bad = [d for d in dolls if d not in DOLL_KINDS] + [f for f in forms if f not in FORMS]
    if bad:
        ap.error(f"unknown doll or form: {bad}")
    opts = SuiteOptions(tables=tuple(a.tables.split(",")), resolve_full=a.resolve_full, workers=a.workers or 1,
                        table3_rows=tuple(a.table3_rows.split(",")) if a.table3_rows else None,
                        first_frame_settings=parse_settings(a.first_frame, "--first-frame", True),
                        tracking_settings=parse_settings(a.tracking, "--tracking", False))
    root = a.cache / f"c{a.cameras}_s{a.scale:g}_f{a.frames}_{a.material}_seed{a.seed}"
    t_start = time.perf_counter()
    combos = [(d, f) for d in dolls for f in forms]
    print(f"# {len(combos)} sessions ({len(dolls)} dolls × {len(forms)} forms), {a.frames} frames, {a.cameras} views "
          f"at scale {a.scale:g}, cache {root}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    made = [make_session(root, d, f, a) for d, f in combos]
    refused = {f"{d}_{f}": why for (d, f), (s, why) in zip(combos, made, strict=True) if s is None}
    sessions = [s for s, _ in made if s is not None]
    if refused:
        print(f"# {len(refused)} of {len(combos)} sequences have no valid truth (not reconstructed): "
              f"{', '.join(refused)}", file=sys.stderr, flush=True)
    t_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    templates = [make_template(root, s, a.graph_nodes) for s in sessions]
    t_template = time.perf_counter() - t0
    done = reconstruct_all(root, sessions, templates, a)
    pairs = [SuitePair(seq=j.out, truth=j.session) for j, ok in done if ok]
    if not pairs:
        print("no session was reconstructed")
        return 1
    t0 = time.perf_counter()

    def progress(msg, d, n):
        print(f"# suite [{d}/{n}] {msg} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    res = evaluate_suite(pairs, opts, progress=progress)
    t_suite = time.perf_counter() - t0
    from hmdo_geom.fileio import atomic_write_text, write_json

    tag = f"suite_{len(dolls)}x{len(forms)}"
    write_json(root / f"{tag}.json", res.to_dict())
    md = res.markdown()
    md += (f"\n### Truth validity\n\n{len(sessions)} of {len(combos)} sequences have a valid truth (every frame "
           "checked, `hmdo_geom.synth.truth_check`)" + (": the others were refused before anything was written.\n\n"
                                                         "| sequence | why |\n|---|---|\n" if refused else ".\n"))
    md += "".join(f"| {name} | {why} |\n" for name, why in refused.items())
    atomic_write_text(root / f"{tag}.md", md)
    print(md)
    print(f"(sessions {t_render:.0f} s, templates {t_template:.0f} s, suite {t_suite:.0f} s, total "
          f"{time.perf_counter() - t_start:.0f} s wall; 2 shared cores: read the seconds columns as ratios; "
          f"written {root / (tag + '.md')})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
