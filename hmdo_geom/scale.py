"""Scale-out on Dask: many capture sessions reconstructed as Dask tasks, and a session's segmentation in chunks.

``hmdo reconstruct S1 S2 ... --out-root DIR --workers N`` (or ``--scheduler ADDRESS``) runs
:func:`hmdo_geom.pipeline.reconstruct` once per session as one Dask task writing ``DIR/<session name>``.
Each task is idempotent and retry-safe: :func:`~hmdo_geom.pipeline.reconstruct` keeps every complete frame
of its folder (atomic files, identical resume) and refuses a folder made with another configuration, so a
task that Dask reschedules after a lost worker, or a whole rerun of the command, continues where it stopped
and yields the same output as a serial run. A failing session is reported by name with its one-line error;
the others finish (:class:`SessionStatus`).

Clusters
--------
* ``--workers N``: a :class:`distributed.LocalCluster` on this machine, ``N`` worker processes of one thread
  each: one task per process keeps the GIL out of the way and each task's memory bounded (Dask's nanny
  starts workers with ``OMP_NUM_THREADS=MKL_NUM_THREADS=OPENBLAS_NUM_THREADS=1``; Open3D's ray casting still
  uses all cores). On a machine of C cores, N ≈ C workers; on a cluster, one worker per node core.
* ``--scheduler ADDRESS`` (``tcp://host:8786``): any running Dask cluster, e.g.

  - by hand: ``dask scheduler`` on one machine and ``dask worker tcp://host:8786 --nthreads 1`` on others;
  - SLURM through dask-jobqueue (``pip install dask-jobqueue``)::

        from dask_jobqueue import SLURMCluster
        cluster = SLURMCluster(cores=4, processes=1, memory="16GB", walltime="04:00:00")
        cluster.scale(jobs=8)
        print(cluster.scheduler_address)   # pass it to --scheduler (keep this Python process alive)

  - Kubernetes through dask-kubernetes (``pip install dask-kubernetes``)::

        from dask_kubernetes.operator import KubeCluster
        cluster = KubeCluster(name="hmdo", image="<an image with hmdo-geom installed>", n_workers=8)
        print(cluster.scheduler_address)

  Every worker needs ``hmdo-geom`` installed and the session, rig, template and output paths visible at the
  same paths (a shared file system), since the tasks pass paths, not data.

:func:`segment_distributed` maps a session's per-frame segmentation (the ``masks`` stage) over frame chunks
as Dask tasks into ``SEQ/masks``; the pipeline's masks stage then keeps those views (each view is computed
independently, so the masks equal a serial run's).

Needs the ``scale`` extra: ``pip install 'hmdo-geom[scale]'`` (``dask[distributed]``).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["SessionJob", "SessionStatus", "make_client", "reconstruct_many", "run_job", "segment_distributed",
           "status_table"]

EXTRA = "pip install 'hmdo-geom[scale]'"


def _distributed():
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(f"Dask scale-out needs dask[distributed] ({exc}); install the scale extra: {EXTRA}") from None
    return distributed


@dataclass(frozen=True, kw_only=True)
class SessionJob:
    """One session to reconstruct (all paths, so a task pickles small and runs on any worker).

    Attributes
    ----------
    session : Path, capture session folder
    rig : Path, ``rig.json`` at the images' scale
    template : Path, template folder
    out : Path, the sequence folder SEQ to write
    options : ReconstructOptions
    simulated_seed : int or None, build the synthetic world's simulated detector on the worker with this seed
        (``options.detector == "simulated"``)
    config : dict or None, extra provenance
    report : bool, write the quality report (``SEQ/report.json``, ``report.html``) after a complete run
    """

    session: Path
    rig: Path
    template: Path
    out: Path
    options: object
    simulated_seed: int | None = None
    config: dict | None = None
    report: bool = False

    @property
    def name(self) -> str:
        return Path(self.session).name


@dataclass(frozen=True, kw_only=True)
class SessionStatus:
    """What became of one :class:`SessionJob`.

    Attributes
    ----------
    name : str, the session folder's name
    out : str, the SEQ folder
    ok : bool
    error : str or None, one line (``ExceptionType: message``) when not ok
    frames : int, frames reconstructed
    seconds : float, wall seconds of the task
    cpu_seconds : float, CPU seconds of the process that ran the task, during the task (all its threads)
    worker : str or None, the Dask worker that ran it (None: in-process)
    stages : dict, the per-stage records of :class:`~hmdo_geom.pipeline.ReconstructResult`
    """

    name: str
    out: str
    ok: bool
    error: str | None = None
    frames: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    worker: str | None = None
    stages: dict | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _simulated(seed: int) -> Callable[[Path], object]:
    def detect(session_root: Path):
        from hmdo_geom.synth.keypoints import simulate_session_keypoints

        if not (Path(session_root) / "truth").is_dir():
            raise ValueError(f"{session_root}: --detector simulated needs a synthetic session with truth/")
        return simulate_session_keypoints(session_root, None, seed)

    return detect


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def run_job(job: SessionJob) -> SessionStatus:
    """Reconstruct one session (a Dask task, or in-process); never raises for a bad session.

    Returns
    -------
    SessionStatus, ``ok=False`` with the one-line error of a session that fails (inputs that do not check,
    a stage that raises).
    """
    from hmdo_geom.pipeline import reconstruct

    worker = None
    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):
        pass
    t0, c0 = time.perf_counter(), time.process_time()
    detect = _simulated(job.simulated_seed) if job.simulated_seed is not None else None
    try:
        res = reconstruct(job.session, job.rig, job.template, job.out, job.options, detect=detect,
                          config=job.config)
    except Exception as exc:  # a failed session is a result carrying its reason
        log.warning("session %s failed: %s", job.name, _one_line(exc))
        return SessionStatus(name=job.name, out=str(job.out), ok=False, error=_one_line(exc),
                             seconds=round(time.perf_counter() - t0, 3),
                             cpu_seconds=round(time.process_time() - c0, 3), worker=worker)
    if job.report:
        from hmdo_geom.report import write_report

        try:
            write_report(job.out, job.session, job.rig)
        except Exception as exc:  # the sequence is complete; a report that fails is only logged
            log.warning("session %s: report failed: %s", job.name, _one_line(exc))
    return SessionStatus(name=job.name, out=str(job.out), ok=True, frames=len(res.frames),
                         seconds=round(time.perf_counter() - t0, 3), cpu_seconds=round(time.process_time() - c0, 3),
                         worker=worker, stages=res.stages)


def make_client(workers: int | None = None, scheduler: str | None = None):
    """A Dask client: on ``scheduler`` (an address) or on a new local cluster of ``workers`` processes.

    The caller closes it (``client.close()``; a local cluster also ``client.cluster.close()``), or uses it as a
    context manager.
    """
    distributed = _distributed()
    if (workers is None) == (scheduler is None):
        raise ValueError(f"expected exactly one of workers or scheduler, got workers={workers}, scheduler={scheduler}")
    if scheduler is not None:
        return distributed.Client(scheduler)
    if workers < 1:
        raise ValueError(f"--workers: expected at least 1 worker, got {workers}")
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    return distributed.Client(cluster)


def reconstruct_many(jobs: Sequence[SessionJob], *, client=None, workers: int | None = None,
                     scheduler: str | None = None, retries: int = 1,
                     progress: Callable[[SessionStatus, int, int], None] | None = None) -> list[SessionStatus]:
    """Reconstruct many sessions, one Dask task each (or serially in-process when no cluster is named).

    Parameters
    ----------
    jobs : SessionJob per session (distinct ``out`` folders)
    client : an existing ``distributed.Client`` (not closed here), or
    workers : int, start a local cluster of this many one-thread worker processes, or
    scheduler : str, connect to the scheduler at this address; none of the three: run in this process
    retries : int, Dask retries of a task lost with its worker (safe: tasks resume)
    progress : callable(status, done, total), after each session finishes

    Returns
    -------
    list of SessionStatus, in the order of ``jobs``.
    """
    jobs = list(jobs)
    outs = [Path(j.out).resolve() for j in jobs]
    if len(set(outs)) != len(outs):
        dup = sorted({str(o) for o in outs if outs.count(o) > 1})
        raise ValueError(f"out: sessions share an output folder {dup[0]} (give sessions distinct names)")
    if client is None and workers is None and scheduler is None:
        out = []
        for i, job in enumerate(jobs):
            out.append(run_job(job))
            if progress is not None:
                progress(out[-1], i + 1, len(jobs))
        return out
    distributed = _distributed()
    own = client is None
    if own:
        client = make_client(workers, scheduler)
    try:
        futures = [client.submit(run_job, job, key=f"hmdo-reconstruct-{i}-{job.name}", pure=False, retries=retries)
                   for i, job in enumerate(jobs)]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[SessionStatus | None] = [None] * len(jobs)
        for done, fut in enumerate(distributed.as_completed(futures), 1):
            i = index[fut.key]
            try:
                results[i] = fut.result()
            except Exception as exc:  # the task itself died (a worker lost more often than retries)
                results[i] = SessionStatus(name=jobs[i].name, out=str(jobs[i].out), ok=False, error=_one_line(exc))
            if progress is not None:
                progress(results[i], done, len(jobs))
        return results
    finally:
        if own:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None and workers is not None:
                cluster.close()


def _segment_chunk(session: str, out: str, frames: list[int], method: str, model: str | None,
                   template: str | None) -> int:
    from hmdo_geom.segment.session import segment_session

    rep = segment_session(session, method=method, out=out, model=model, frames=frames, template=template)
    return int(rep["views_written"])


def segment_distributed(client, session_root: str | os.PathLike, out: str | os.PathLike, frames: Sequence[int], *,
                        method: str = "classical", model: str | os.PathLike | None = None,
                        template: str | os.PathLike | None = None, chunk: int = 4) -> int:
    """Segment a session's frames as Dask tasks of ``chunk`` frames each into the masks folder ``out``.

    The views are independent (one image and its plate), so the masks equal :func:`segment_session`'s in
    one process; views already on disk are kept. Returns the number of views written.
    """
    _distributed()
    if chunk < 1:
        raise ValueError(f"chunk: expected at least 1 frame per task, got {chunk}")
    frames = [int(f) for f in frames]
    chunks = [frames[i:i + chunk] for i in range(0, len(frames), chunk)]
    args = (str(session_root), str(out))
    futs = [client.submit(_segment_chunk, *args, c, str(method), None if model is None else str(model),
                          None if template is None else str(template), pure=False) for c in chunks]
    return int(sum(client.gather(futs)))


def status_table(statuses: Sequence[SessionStatus]) -> str:
    """A markdown table of per-session status (name, ok, frames, seconds, error)."""
    lines = ["| session | status | frames | wall s | CPU s | output / error |", "|---|---|---:|---:|---:|---|"]
    for s in statuses:
        lines.append(f"| {s.name} | {'ok' if s.ok else 'FAILED'} | {s.frames} | {s.seconds:.1f} | "
                     f"{s.cpu_seconds:.1f} | {s.out if s.ok else s.error} |")
    return "\n".join(lines)

