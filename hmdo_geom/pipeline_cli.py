"""``hmdo reconstruct`` and ``hmdo evaluate``: the whole pipeline on a session, and its accuracy.

``reconstruct`` checks every input first (one line on stderr, exit 2, before any work), then runs the
stages of :func:`hmdo_geom.pipeline.reconstruct` with a progress bar per stage and writes the quality
report (``SEQ/report.json``, ``SEQ/report.html``). Rerunning the same command resumes a killed run.
``evaluate`` compares a sequence with a synthetic session's ``truth/`` (:mod:`hmdo_geom.evaluate`).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

log = logging.getLogger("hmdo.pipeline")

RECONSTRUCT_EXAMPLE = ("hmdo reconstruct session/ --rig session/truth/rig.json --template template/ --out seq/ "
                       "--keypoints session/kp2d.json --segment classical\n"
                       "  hmdo reconstruct s1/ s2/ s3/ --rig '{session}/truth/rig.json' --template template/ "
                       "--out-root seqs/ --dask-workers 2\n"
                       "  hmdo reconstruct s1/ --rig s1/truth/rig.json --template template/ --out seq/ "
                       "--detector mediapipe --dask-workers 2 --chunk 4 --generations 20")
EVALUATE_EXAMPLE = ("hmdo evaluate seq/ --truth session/ --json seq/evaluation.json\n"
                    "  hmdo evaluate --suite seqs/ --tables 1,2,3,4 --first-frame 100x20U,500x20O --tracking 500x3")


def register(groups: argparse._SubParsersAction) -> None:
    """Add the top-level ``reconstruct`` and ``evaluate`` commands."""
    _register_reconstruct(groups)
    _register_evaluate(groups)


def _register_reconstruct(groups: argparse._SubParsersAction) -> None:
    import inspect

    from hmdo_geom.cli import add_command, add_deprecated_alias, add_frames_argument, option_default
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions
    from hmdo_geom.scale import prefetch_session

    pose = PoseSearchOptions()

    def ro(name: str):  # ReconstructOptions needs keypoints or a detector to be built: read its field defaults
        return option_default(ReconstructOptions, name)

    p = add_command(groups, "reconstruct", cmd_reconstruct,
                    help="reconstruct a session: hand tracking, masks, object pose and deformation per frame "
                         "(resumes a killed run)", example=RECONSTRUCT_EXAMPLE)
    p.add_argument("session", type=Path, nargs="+",
                   help="capture session folder (several: with --out-root, one sequence per session)")
    p.add_argument("--rig", required=True, type=Path,
                   help="rig.json at the images' scale ('{session}' in the path: each session's own, e.g. "
                        "'{session}/truth/rig.json')")
    p.add_argument("--template", required=True, type=Path, help="template folder (template.ply + graph.npz)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--out", type=Path, help="sequence folder SEQ (complete frames are kept)")
    g.add_argument("--out-root", type=Path, help="many sessions: write DIR/<session name> per session")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--dask-workers", type=int, nargs="?", const=-1, metavar="N",
                   help="run the sessions (one session: its mediapipe detection and segmentation, in frame chunks) "
                        "as Dask tasks on a local cluster of N worker processes (no N: one per core, the faster "
                        "choice measured on 2 cores, see hmdo_geom/scale.py; extra: pip install 'hmdo-geom[scale]')")
    add_deprecated_alias(g, "--workers", "--dask-workers", dest="dask_workers", type=int, nargs="?", const=-1)
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="the same on an existing Dask cluster (tcp://host:8786: `dask scheduler` + `dask worker`, "
                        "dask-jobqueue SLURMCluster or dask-kubernetes KubeCluster; shared paths; see "
                        "hmdo_geom/scale.py)")
    p.add_argument("--threads", type=int,
                   help="library threads (OpenMP, BLAS, numba, Open3D) per local Dask worker; unset: cores / "
                        "workers")
    p.add_argument("--chunk", type=int, default=inspect.signature(prefetch_session).parameters["chunk"].default,
                   help="frames per detection / segmentation task (one session with --dask-workers or --scheduler)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--keypoints", type=Path, help="kp2d.json of the session (default: SESSION/kp2d.json if present; "
                   "'{session}' as in --rig)")
    g.add_argument("--detector", choices=("mediapipe", "simulated"),
                   help="detect keypoints into SEQ/kp2d.json (simulated: synthetic sessions, reads truth/)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--masks", type=Path, help="object masks MASKS/<camera>/<frame:06d>.png (e.g. SESSION/truth/masks; "
                   "'{session}' as in --rig)")
    g.add_argument("--segment", choices=("classical", "net"), default=ro("segment"),
                   help="segment the images into SEQ/masks when --masks is not given")
    p.add_argument("--segment-model", type=Path, help="ONNX network of --segment net")
    p.add_argument("--background", type=Path,
                   help="empty-studio plates: a folder of <camera>.png or a capture session of the empty studio "
                        "(its first frame per camera; default SESSION/background; '{session}' as in --rig)")
    add_frames_argument(p)
    p.add_argument("--hand-model", type=Path, help="hand model .npz (HandModel.save); default the open hand model")
    p.add_argument("--noise-px", type=float, default=ro("noise_px"), help="2D keypoint noise σ, pixels")
    p.add_argument("--population", type=int, default=pose.population, help="object pose: first-frame population")
    p.add_argument("--generations", type=int, default=pose.iterations, help="object pose: first-frame GA generations")
    add_deprecated_alias(p, "--iterations", "--generations", dest="generations", type=int)
    p.add_argument("--tracking-population", type=int, default=pose.tracking_population,
                   help="object pose: later-frame population (the paper's 500 measured no better, "
                        "benchmarks/object_pose.py)")
    p.add_argument("--deform-iterations", type=int, default=DeformOptions().max_iterations,
                   help="deformation: outer iterations of the solve per frame")
    p.add_argument("--no-deform-metrics", action="store_true",
                   help="skip the per-frame intersection volume of the deform report")
    p.add_argument("--working-width", type=int, default=ro("working_width"), metavar="PX",
                   help="masks, object pose and the silhouette term run on images at most PX wide (a wider rig is "
                        "scaled down, images area-averaged; 0: the images' own resolution); the hands use the "
                        "full-resolution keypoints")
    p.add_argument("--overlays", type=int, default=ro("overlay_frames"),
                   help="frames with mask/silhouette overlays of the pose stage")
    p.add_argument("--no-report", action="store_true", help="skip report.json / report.html")
    p.add_argument("--seed", type=int, default=ro("seed"))


def _register_evaluate(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.cli import add_command
    from hmdo_geom.evaluate import EvaluateOptions
    from hmdo_geom.suite import SuiteOptions

    suite = SuiteOptions()
    p = add_command(groups, "evaluate", cmd_evaluate,
                    help="every accuracy metric of a reconstructed sequence against a synthetic session's truth/ "
                         "(--suite: the paper's Tables 1-4 over many sequences)", example=EVALUATE_EXAMPLE)
    p.add_argument("seq", type=Path, nargs="?", help="reconstructed sequence folder SEQ (not with --suite)")
    p.add_argument("--truth", type=Path, help="synthetic session folder (with truth/); required with SEQ")
    p.add_argument("--json", type=Path, help="write the metrics here (default SEQ/evaluation.json; --suite: "
                   "ROOT/suite.json)")
    p.add_argument("--voxel-mm", type=float, default=EvaluateOptions().voxel_mm,
                   help="voxel edge of the intersection volume, mm")
    p.add_argument("--working-width", type=int, default=EvaluateOptions().working_width, metavar="PX",
                   help="mask mIoU on views at most PX wide (truth masks area-averaged; 0: the truth's full "
                        "resolution)")
    g = p.add_argument_group("benchmark suite (Tables 1-4 of the pipeline's results beside the paper's)")
    g.add_argument("--suite", type=Path, metavar="ROOT",
                   help="every sequence ROOT/<name> made by `hmdo reconstruct S1 S2 ... --out-root ROOT`; writes "
                        "ROOT/suite.json and ROOT/suite.md")
    g.add_argument("--truth-root", type=Path, help="sessions TRUTH_ROOT/<name> (otherwise each sequence manifest's "
                   "session)")
    g.add_argument("--tables", default=",".join(suite.tables), help="tables to compute, comma-separated")
    g.add_argument("--views", default=",".join(map(str, suite.views)), help="Table 1: view counts")
    g.add_argument("--first-frame", default="", metavar="PxI[U|O],...",
                   help="Table 2: reruns of the first-frame search, population x generations and U(niform) or "
                        "O (normal) first generation, e.g. 100x20U,500x5U")
    g.add_argument("--tracking", default="", metavar="PxI,...",
                   help="Table 4: tracking reruns, population x generations, e.g. 500x3")
    g.add_argument("--resolve-full", action="store_true",
                   help="Table 3: re-solve the full model too (otherwise its row is the pipeline's own meshes when "
                        "it ran with every term)")
    g.add_argument("--table3-rows", metavar="ROW,...",
                   help="Table 3: only these rows (default all), e.g. Initialization,+E_silh: the per-sequence "
                        "end-to-end rows without the ablation's re-solves")
    g.add_argument("--workdir", type=Path, help="keep the re-runs' outputs here (default: a temporary folder)")
    g.add_argument("--workers", type=int, default=suite.workers, metavar="N",
                   help="sequences evaluated at once, one process and one thread each")


def parse_range(spec: str | None) -> tuple[int, int] | None:
    """``--frames a:b`` (:func:`hmdo_geom.cli.parse_frames`) as ReconstructOptions' (a, b); None → None."""
    from hmdo_geom.frame_range import parse_frames

    r = parse_frames(spec)
    return None if r is None else (r.start or 0, (1 << 30) if r.stop is None else r.stop)


def _simulated_detector(seed: int):
    from hmdo_geom.scale import session_detector

    return session_detector("simulated", seed)


def _per_session(path: Path | None, session: Path) -> Path | None:
    """``path`` with ``{session}`` replaced by the session folder (None stays None)."""
    if path is None:
        return None
    return Path(str(path).replace("{session}", str(session)))


def _options(args: argparse.Namespace, session: Path, *, strict: bool = True):
    """ReconstructOptions of one session from the command line (strict: missing default keypoints raise here)."""
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions

    keypoints = _per_session(args.keypoints, session)
    if keypoints is None and args.detector is None:
        keypoints = session / "kp2d.json"
        if strict and not keypoints.is_file():
            raise FileNotFoundError(f"{keypoints}: no keypoints; pass --keypoints or --detector")
    if args.working_width < 0:
        raise ValueError(f"--working-width: expected a pixel width (0: full resolution), got {args.working_width}")
    if args.deform_iterations < 1 or args.population < 2 or args.generations < 1 or args.tracking_population < 2:
        raise ValueError("--population/--tracking-population (>= 2), --generations/--deform-iterations (>= 1)")
    pose = PoseSearchOptions(population=args.population, iterations=args.generations,
                             tracking_population=args.tracking_population)
    deform = SequenceDeformOptions(deform=DeformOptions(max_iterations=args.deform_iterations),
                                   metrics=not args.no_deform_metrics)
    masks = _per_session(args.masks, session)
    if masks is not None and masks.resolve().parent.name == "truth":
        log.info("object masks from ground truth (%s), standing in for segmented ones", masks)
    return ReconstructOptions(keypoints=keypoints, detector=args.detector, masks=masks, segment=args.segment,
                              segment_model=args.segment_model, background=_per_session(args.background, session),
                              frames=parse_range(args.frames),
                              noise_px=args.noise_px, hand_model=args.hand_model, pose=pose, deform=deform,
                              overlay_frames=args.overlays, seed=args.seed,
                              working_width=args.working_width or None)


def cmd_reconstruct(args: argparse.Namespace) -> int:
    if args.dask_workers is not None and args.dask_workers < 1 and args.dask_workers != -1:  # -1: no N given
        raise ValueError(f"--dask-workers: expected at least 1 worker, got {args.dask_workers}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads: expected at least 1 library thread per worker, got {args.threads}")
    if args.chunk < 1:
        raise ValueError(f"--chunk: expected at least 1 frame per task, got {args.chunk}")
    if args.dask_workers is not None or args.scheduler is not None:
        from hmdo_geom.scale import require_distributed

        try:
            require_distributed()
        except ImportError as exc:  # one line naming the extra
            raise ValueError(str(exc)) from None
        if args.dask_workers == -1:  # --dask-workers without N
            from hmdo_geom.scale import default_workers

            args.dask_workers = default_workers()
    if args.out is not None:
        if len(args.session) > 1:
            raise ValueError(f"--out: {len(args.session)} sessions given; use --out-root DIR (DIR/<session name>)")
        return _reconstruct_one(args, args.session[0])
    return _reconstruct_many(args)


def _reconstruct_one(args: argparse.Namespace, session: Path) -> int:
    from tqdm import tqdm

    from hmdo_geom.pipeline import reconstruct

    t0 = time.perf_counter()
    rig = _per_session(args.rig, session)
    if not rig.is_file():
        raise FileNotFoundError(f"{rig}: no such rig file")
    opts = _options(args, session)
    if args.dask_workers is not None or args.scheduler is not None:
        _prefetch_on_cluster(args, session, rig, opts)
    bars: dict = {}

    def progress(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            for b in bars.values():
                b.close()
            bars.clear()
            bars[stage] = tqdm(total=total, desc=stage, unit="view" if stage == "masks" else "frame",
                               disable=not log.isEnabledFor(logging.INFO))
        bars[stage].total = total
        bars[stage].update(done - bars[stage].n)

    try:
        res = reconstruct(session, rig, args.template, args.out, opts, progress=progress,
                          detect=_simulated_detector(args.seed) if args.detector == "simulated" else None)
    finally:
        for b in bars.values():
            b.close()
    for stage, rec in res.stages.items():
        spf = rec["seconds_per_frame"]
        log.info("%-12s %3d frames (%d kept) %s", stage, rec["frames"], rec["kept"],
                 f"{spf:.2f} s/frame" if spf is not None else "")
    if not args.no_report:
        from hmdo_geom.report import write_report

        rep = write_report(args.out, session, rig)
        log.info("wrote %s and %s: %d frames flagged", rep["json"], rep["html"], rep["n_flagged"])
    log.info("reconstructed %s into %s (%.1f s)", session, args.out, time.perf_counter() - t0)
    return 0


def _prefetch_on_cluster(args: argparse.Namespace, session: Path, rig: Path, opts) -> None:
    """One session on a cluster: its mediapipe detection and segmentation as Dask tasks of --chunk frames.

    After the input checks (one line before any work, as the pipeline does); writes ``SEQ/kp2d.json``
    (``--detector mediapipe``) and ``SEQ/masks`` (no ``--masks``), which the pipeline's keypoints and masks
    stages then keep. The simulated detector stays in the pipeline (one cheap pass). Skipped when SEQ already
    has a manifest (a resumed run: the pipeline fills what is missing, after it has compared the configuration).
    """
    from hmdo_geom.dataset import SequenceLayout, TemplateLayout
    from hmdo_geom.pipeline import Detector, check_inputs
    from hmdo_geom.scale import close_client, make_client, prefetch_session

    detect = opts.keypoints is None and opts.detector == Detector.MEDIAPIPE
    segment = opts.masks is None
    if SequenceLayout(args.out).manifest.is_file() or not (detect or segment):
        return
    inputs = check_inputs(session, rig, args.template, opts)  # one line before any work, as reconstruct does
    if detect:
        from hmdo_geom.hand.detect.mediapipe_backend import mediapipe_available

        if args.dask_workers is not None and not mediapipe_available():  # the local workers share this environment
            raise ValueError("--detector mediapipe needs mediapipe 0.10.14: run `make detect`")
    t0 = time.perf_counter()
    client = make_client(args.dask_workers, args.scheduler, threads=args.threads)
    try:
        rep = prefetch_session(client, session, args.out, list(inputs.frames), detect=detect, segment=segment,
                               cameras=list(inputs.rig.names), chunk=args.chunk, method=opts.segment,
                               model=opts.segment_model, template=TemplateLayout(args.template).mesh,
                               background=getattr(opts, "background", None), rig=inputs.rig,
                               scale=inputs.scale)
    finally:
        close_client(client, cluster=args.dask_workers is not None)
    log.info("on the cluster: %d detection and %d segmentation tasks, %d views segmented (%.1f s)",
             rep["detect_tasks"], rep["segment_tasks"], rep["views_written"], time.perf_counter() - t0)


def _reconstruct_many(args: argparse.Namespace) -> int:
    import sys

    from hmdo_geom.scale import SessionJob, reconstruct_many, status_table

    t0 = time.perf_counter()
    names = [s.name for s in args.session]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"session: several sessions are named {dup[0]!r}; --out-root DIR/<session name> needs "
                         "distinct names")
    for s in args.session:
        if not s.is_dir():
            log.warning("%s: no such session folder (it will be reported as failed)", s)
    jobs = [SessionJob(session=s, rig=_per_session(args.rig, s), template=args.template, out=args.out_root / s.name,
                       options=_options(args, s, strict=False), report=not args.no_report,
                       simulated_seed=args.seed if args.detector == "simulated" else None,
                       config={"out_root": str(args.out_root)}) for s in args.session]

    def progress(st, done, total):
        log.info("[%d/%d] %s: %s", done, total, st.name, f"ok, {st.frames} frames in {st.seconds:.1f} s" if st.ok
                 else f"FAILED: {st.error}")

    statuses = reconstruct_many(jobs, workers=args.dask_workers, scheduler=args.scheduler, threads=args.threads,
                                progress=progress)
    sys.stdout.write(status_table(statuses) + "\n")
    failed = [s.name for s in statuses if not s.ok]
    log.info("reconstructed %d of %d sessions into %s (%.1f s)", len(statuses) - len(failed), len(statuses),
             args.out_root, time.perf_counter() - t0)
    if failed:
        log.error("failed sessions: %s", ", ".join(failed))
        return 1
    return 0


def _evaluate_options(args: argparse.Namespace):
    """EvaluateOptions of ``hmdo evaluate`` (``--working-width 0``: masks measured at full resolution)."""
    from hmdo_geom.evaluate import EvaluateOptions

    if args.working_width < 0:
        raise ValueError(f"--working-width: expected a pixel width (0: full resolution), got {args.working_width}")
    return EvaluateOptions(voxel_mm=args.voxel_mm, working_width=args.working_width or None)


def cmd_evaluate(args: argparse.Namespace) -> int:
    import sys

    from hmdo_geom.dataset import SequenceLayout
    from hmdo_geom.evaluate import evaluate_sequence, markdown_table
    from hmdo_geom.fileio import write_json

    if not args.voxel_mm > 0:
        raise ValueError(f"--voxel-mm: expected a positive voxel edge, got {args.voxel_mm}")
    if args.suite is not None:
        if args.seq is not None or args.truth is not None:
            raise ValueError("evaluate: give either SEQ --truth SESSION or --suite ROOT, not both")
        from hmdo_geom.suite.cli import run_suite

        return run_suite(args, _evaluate_options(args))
    if args.seq is None or args.truth is None:
        raise ValueError("evaluate: expected SEQ --truth SESSION (one sequence) or --suite ROOT (many)")
    res = evaluate_sequence(args.seq, args.truth, _evaluate_options(args))
    out = args.json if args.json is not None else SequenceLayout(args.seq).evaluation
    write_json(out, res)
    sys.stdout.write(markdown_table(res) + "\n")
    log.info("wrote %s", out)
    return 0
