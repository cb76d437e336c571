"""The benchmark suite: the paper's Tables 1–4 of the PIPELINE's results over many synthetic sequences.

:func:`evaluate_suite` takes (SEQ, truth session) pairs reconstructed by ``hmdo reconstruct`` and measures,
per sequence (:mod:`hmdo_geom.suite.tables`) and pooled overall, per doll and per interaction form
(:mod:`hmdo_geom.suite.report`), beside the paper's numbers:

1. hand joint error with 4/6/8/10 views (the sequence's keypoints re-tracked on spread camera subsets);
2. the initial frames' object pose (mIoU vs the true masks, pose errors, seconds), optional reruns of the
   first-frame search at other population × iterations;
3. the deformation ablation (Initialization, E_cont, +E_reg, +E_rigid, +E_temp, +E_silh) re-solved on the
   pipeline's own poses, hands and masks: mIoU, intersection volume, penetration, true vertex errors;
4. the non-initial frames' object pose, optional tracking reruns.

Unlike the oracle benchmarks (``benchmarks/hand_views.py``, ``object_pose.py``, ``deformation.py``), which
feed each stage TRUE inputs to isolate it, every table here starts from what the pipeline itself produced
(tracked hands, segmented masks, searched poses), so errors of earlier stages carry into later tables.
A sequence that cannot be evaluated is a row carrying its error, not an exception.

``hmdo evaluate --suite ROOT`` runs it on an ``--out-root`` folder (``ROOT/suite.json``, ``ROOT/suite.md``);
``benchmarks/suite.py`` generates, reconstructs and evaluates the 12 dolls × 4 forms.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.suite.context import SequenceContext, SuitePair, find_pairs, sequence_context, spread_views
from hmdo_geom.suite.report import PAPER_T1, PAPER_T2, PAPER_T3, PAPER_T4, markdown_tables, pool_tables

log = logging.getLogger(__name__)

__all__ = ["TABLES", "SuiteOptions", "SuitePair", "SuiteResult", "SequenceContext", "evaluate_suite",
           "evaluate_pair", "find_pairs", "sequence_context", "spread_views", "markdown_tables",
           "PAPER_T1", "PAPER_T2", "PAPER_T3", "PAPER_T4"]

TABLES = ("1", "2", "3", "4")

#: progress(message, done, total): after each unit of work (a table of a sequence)
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, kw_only=True)
class SuiteOptions:
    """Options of :func:`evaluate_suite`.

    Attributes
    ----------
    tables : the tables to compute, a subset of ``("1", "2", "3", "4")``
    views : Table 1's view counts (a count above a rig's cameras is reported as unavailable)
    first_frame_settings : Table 2 reruns, ``(population, iterations, init)`` each (init ``"uniform"`` or
        ``"normal"``); empty (default): the pipeline's row only
    tracking_settings : Table 4 reruns, ``(population, iterations)`` each; empty (default): none
    resolve_full : Table 3: re-solve the full model too, instead of taking the pipeline's own meshes when it ran
        with every term (a check that the ablation reproduces the pipeline, or the current deformation on an
        older pipeline's poses, hands and masks)
    table3_rows : Table 3's rows to compute (labels of :data:`hmdo_geom.suite.tables.ABLATION`); None: all. The
        per-sequence end-to-end rows need ``"Initialization"`` and ``"+E_silh"``
    evaluate : hmdo_geom.evaluate.EvaluateOptions or None (defaults)
    workdir : folder for the re-runs' outputs (kept); None: a temporary folder, removed afterwards
    workers : sequences evaluated at once, each in its own process with one thread (1: in this process); the
        records do not depend on it
    """

    tables: tuple = TABLES
    views: tuple = (4, 6, 8, 10)
    first_frame_settings: tuple = ()
    tracking_settings: tuple = ()
    resolve_full: bool = False
    table3_rows: tuple | None = None
    evaluate: object = None
    workdir: Path | None = None
    workers: int = 1

    def __post_init__(self) -> None:
        if int(self.workers) < 1:
            raise ValueError(f"workers: expected at least 1, got {self.workers}")
        if self.table3_rows is not None:
            from hmdo_geom.suite.tables import ABLATION

            rows = tuple(self.table3_rows)
            bad = [r for r in rows if r not in ABLATION]
            if bad or not rows:
                raise ValueError(f"table3_rows: expected a non-empty subset of {ABLATION}, got {self.table3_rows!r}")
            object.__setattr__(self, "table3_rows", tuple(r for r in ABLATION if r in rows))
        tables = tuple(str(t) for t in self.tables)
        bad = [t for t in tables if t not in TABLES]
        if bad or not tables:
            raise ValueError(f"tables: expected a non-empty subset of {TABLES}, got {self.tables!r}")
        object.__setattr__(self, "tables", tuple(t for t in TABLES if t in tables))
        if any(int(v) < 2 for v in self.views):
            raise ValueError(f"views: expected view counts >= 2, got {self.views!r}")
        for s in self.first_frame_settings:
            if len(s) != 3 or int(s[0]) < 2 or int(s[1]) < 1 or s[2] not in ("uniform", "normal"):
                raise ValueError(f"first_frame_settings: expected (population >= 2, iterations >= 1, 'uniform' | "
                                 f"'normal'), got {s!r}")
        for s in self.tracking_settings:
            if len(s) != 2 or int(s[0]) < 2 or int(s[1]) < 1:
                raise ValueError(f"tracking_settings: expected (population >= 2, iterations >= 1), got {s!r}")


@dataclass(kw_only=True, eq=False)
class SuiteResult:
    """What :func:`evaluate_suite` measured.

    Attributes
    ----------
    sessions : list of dict, per sequence: ``name``, ``seq``, ``truth``, ``doll``, ``form``, ``n_frames``,
        ``seconds``, ``tables`` (``{table: {row label: record}}``, :mod:`hmdo_geom.suite.tables`) and ``error``
        (a one-line reason, when the sequence could not be evaluated)
    tables : dict, pooled: ``{table: {row label: {group: record}}}`` (groups ``all``, ``doll=…``, ``form=…``)
    options : dict, the options it ran with
    """

    sessions: list
    tables: dict
    options: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"schema": "hmdo-suite", "version": 1, "options": self.options, "paper": _paper(),
                "sessions": self.sessions, "tables": self.tables}

    def markdown(self) -> str:
        """Tables 1–4 (those computed) as markdown, beside the paper's numbers."""
        return markdown_tables(self.to_dict())


def _paper() -> dict:
    return {"1": {str(k): v for k, v in PAPER_T1.items()},
            "2": [{"population": p, "iterations": i, "init": d, "miou": m, "seconds": s}
                  for (p, i, d), (m, s) in PAPER_T2.items()],
            "3": {k: {"miou": m, "intersection_cm3": v} for k, (m, v) in PAPER_T3.items()},
            "4": [{"population": p, "iterations": i, "miou": m, "seconds": s} for (p, i), (m, s) in PAPER_T4.items()]}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def evaluate_pair(pair: SuitePair, options: SuiteOptions, workdir: Path,
                  progress: Callable[[str], None] | None = None) -> dict:
    """The selected tables of one sequence (see :func:`evaluate_suite`); raises on a sequence that cannot be read."""
    from hmdo_geom.suite import tables as T

    t0 = time.perf_counter()
    ctx = sequence_context(pair)
    rec: dict = {"name": pair.name, "seq": str(pair.seq), "truth": str(pair.truth), "doll": ctx.doll,
                 "form": ctx.form, "n_frames": len(ctx.frames), "n_cameras": len(ctx.rig), "tables": {}}
    workdir.mkdir(parents=True, exist_ok=True)
    for t in options.tables:
        if progress is not None:
            progress(f"{pair.name}: table {t}")
        if t == "1":
            rec["tables"]["1"] = T.table1(ctx, [int(v) for v in options.views], workdir)
        elif t == "2":
            rec["tables"]["2"] = T.table2(ctx, options.first_frame_settings)
        elif t == "3":
            rec["tables"]["3"] = T.table3(ctx, workdir, evaluate_options=options.evaluate,
                                          resolve_full=options.resolve_full, rows=options.table3_rows)
        elif t == "4":
            rec["tables"]["4"] = T.table4(ctx, options.tracking_settings)
    rec["pipeline_seconds_per_frame"] = _pipeline_seconds_per_frame(pair.seq)
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _pipeline_seconds_per_frame(seq: Path) -> dict | None:
    """``{stage: seconds per frame}`` and ``total`` of the pipeline's latest run (SEQ/reports/pipeline.json)."""
    from hmdo_geom.fileio import read_json

    path = SequenceLayout(seq).stage_report("pipeline")
    if not path.is_file():
        return None
    latest = read_json(path).get("latest") or {}
    out = {k: v["seconds"] / v["frames"] for k, v in latest.items()
           if isinstance(v, dict) and v.get("frames") and v.get("computed")}
    out["total"] = sum(out.values())
    return out


def _evaluate_or_reason(pair: SuitePair, options: SuiteOptions, workdir: Path, step=None) -> dict:
    """:func:`evaluate_pair`, or the row of a sequence that cannot be evaluated (its one-line reason)."""
    try:
        return evaluate_pair(pair, options, workdir, step)
    except Exception as exc:  # a sequence that cannot be evaluated is a row carrying its reason
        log.warning("%s: not evaluated: %s", pair.seq, _one_line(exc))
        return {"name": pair.name, "seq": str(pair.seq), "truth": str(pair.truth), "error": _one_line(exc),
                "tables": {}}


def _one_thread() -> None:
    """Worker initialiser: one BLAS / OpenMP thread per process (the workers share the cores)."""
    import os

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


def _evaluate_in_processes(pairs: list, options: SuiteOptions, root: Path, progress, total: int) -> list[dict]:
    """The sequences' records evaluated ``options.workers`` at a time in fresh processes, in ``pairs``' order."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    out: list = [None] * len(pairs)
    finished = 0
    with ProcessPoolExecutor(max_workers=options.workers, mp_context=mp.get_context("spawn"),
                             initializer=_one_thread) as pool:
        futures = {pool.submit(_evaluate_or_reason, p, options, root / p.name): i for i, p in enumerate(pairs)}
        for fut in as_completed(futures):
            i = futures[fut]
            out[i] = fut.result()
            finished += 1
            if progress is not None:
                progress(f"{pairs[i].name}: evaluated", finished * len(options.tables), total)
    return out


def evaluate_suite(pairs: Sequence[SuitePair], options: SuiteOptions | None = None, *,
                   progress: Progress | None = None) -> SuiteResult:
    """Tables 1–4 of the pipeline's results over many reconstructed synthetic sequences.

    Parameters
    ----------
    pairs : SuitePair per sequence (``find_pairs(ROOT)`` for an ``--out-root`` folder)
    options : SuiteOptions
    progress : callable(message, done, total), optional, before each table of each sequence and at the end

    Returns
    -------
    SuiteResult (``.markdown()``, ``.to_dict()``); a sequence that fails carries its one-line ``error``.
    """
    o = options or SuiteOptions()
    pairs = list(pairs)
    if not pairs:
        raise ValueError("pairs: no sequence to evaluate")
    names = [p.name for p in pairs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"pairs: several sequences are named {dup[0]!r}")
    total = len(pairs) * len(o.tables)
    done = [0]

    def step(msg: str) -> None:
        if progress is not None:
            progress(msg, done[0], total)
        done[0] += 1

    with tempfile.TemporaryDirectory(prefix="hmdo_suite_") as tmp:
        root = Path(o.workdir) if o.workdir is not None else Path(tmp)
        if o.workers == 1:
            sessions = []
            for i, pair in enumerate(pairs):
                done[0] = i * len(o.tables)
                sessions.append(_evaluate_or_reason(pair, o, root / pair.name, step))
        else:
            sessions = _evaluate_in_processes(pairs, o, root, progress, total)
    if progress is not None:
        progress("done", total, total)
    opts = asdict(o)
    opts["evaluate"] = None if o.evaluate is None else asdict(o.evaluate)
    opts["workdir"] = None if o.workdir is None else str(o.workdir)
    return SuiteResult(sessions=sessions, tables=pool_tables(sessions, o.tables), options=opts)
