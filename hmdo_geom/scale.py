"""Scale-out on Dask: many capture sessions as Dask tasks, and a session's per-frame detection and segmentation.

``hmdo reconstruct S1 S2 ... --out-root DIR --workers N`` (or ``--scheduler ADDRESS``) runs
:func:`hmdo_geom.pipeline.reconstruct` once per session as one Dask task writing ``DIR/<session name>``.
Each task is idempotent and retry-safe: :func:`~hmdo_geom.pipeline.reconstruct` keeps every complete frame
of its folder (atomic files, identical resume) and refuses a folder made with another configuration, so a
task that Dask reschedules after a lost worker, or a whole rerun of the command, continues where it stopped
and yields the same output as a serial run. A failing session is reported by name with its one-line error;
the others finish (:class:`SessionStatus`).

One session (``hmdo reconstruct SESSION --out SEQ --workers N``): its detection and segmentation run as
Dask tasks before the pipeline starts (:func:`prefetch_session`): the MediaPipe hand detection
(``--detector mediapipe``) as one task (the pipeline's multi-view detection tracks each view's crop from
the previous frame, so it is sequential) beside the object segmentation in tasks of ``--chunk`` frames
(:func:`segment_distributed`, into ``SEQ/masks``); :func:`detect_distributed` is plain per-image MediaPipe in
chunks (one backend per task, merged in rig camera order). The pipeline's keypoints and masks stages then
keep those files, so the result equals a serial run's. The simulated detector stays in the pipeline (one
cheap pass over the truth); a resumed run (SEQ has a manifest) skips the prefetch and lets the stages fill
what is missing.

Clusters
--------
* ``--workers N``: a :class:`distributed.LocalCluster` on this machine, ``N`` worker processes of one task
  slot each (one task per process keeps the GIL out of the way and each task's memory bounded), each with
  its libraries bounded to ``--threads`` threads (default ``cores // N``, :func:`default_threads`):
  OpenMP, BLAS and numba through their environment variables set before the worker starts
  (:data:`THREAD_ENV`; Dask's nanny alone sets OpenMP/BLAS to 1 and leaves numba at every core), pools
  already loaded through threadpoolctl, and Open3D's TBB (ray casting), which reads no environment variable,
  through ``open3d.utility.set_max_threads`` (:func:`limit_threads`, run by :func:`dask_setup` at worker
  start). ``--workers`` without N: :func:`default_workers` (see *Throughput*).
* ``--scheduler ADDRESS`` (``tcp://host:8786``): any running Dask cluster, e.g.

  - by hand: ``dask scheduler`` on one machine and
    ``HMDO_WORKER_THREADS=4 dask worker tcp://host:8786 --nthreads 1 --preload hmdo_geom.scale`` on others
    (the preload applies the thread limit and the native-library order below);
  - SLURM through dask-jobqueue (``pip install dask-jobqueue``)::

        from dask_jobqueue import SLURMCluster
        cluster = SLURMCluster(cores=4, processes=1, memory="16GB", walltime="04:00:00",
                               worker_extra_args=["--preload", "hmdo_geom.scale"],
                               job_script_prologue=["export HMDO_WORKER_THREADS=4"])
        cluster.scale(jobs=8)
        print(cluster.scheduler_address)   # pass it to --scheduler (keep this Python process alive)

  - Kubernetes through dask-kubernetes (``pip install dask-kubernetes``)::

        from dask_kubernetes.operator import KubeCluster
        cluster = KubeCluster(name="hmdo", image="<an image with hmdo-geom installed>", n_workers=8,
                              env={"DASK_DISTRIBUTED__WORKER__PRELOAD": "hmdo_geom.scale"})
        print(cluster.scheduler_address)

  Every worker needs ``hmdo-geom`` installed and the session, rig, template and output paths visible at the
  same paths (a shared file system), since the tasks pass paths, not data.

Throughput (``benchmarks/pipeline.py --skip-stages --dask-sessions 4``: 4 sequences × 3 frames, 10 views
at scale 0.125, shared 2-core machine; each run measures its configurations side by side)::

    workers × library threads      sessions/min, runs 1-3   task CPU s, runs 1-3
    1 × 2                          3.75  2.90  3.43         43.3  45.9  46.7
    2 × 1                          3.50  5.01  4.26         38.8  35.4  40.7
    2 × Dask defaults              2.54  (run 1 only)       38.8

2 × 1 against 1 × 2: 0.93×, 1.72×, 1.25× (run 2 in the other order); 2 × Dask defaults (Open3D's TBB on
every core in each worker: oversubscribed) 0.68×, the figure measured before thread limits. Other jobs kept
the load at 6-10 on the 2 cores, so wall-clock ratios are noisy; the CPU seconds less so: two one-thread
workers spend ~13 % less CPU on the same sessions. Hence ``--workers`` without N is one worker per core
with one library thread each (:func:`default_workers`).

Shutdown. A worker process used to abort at exit (``malloc_consolidate(): unaligned fastbin chunk
detected``, after the results were gathered). Cause, reproduced outside Dask: pymeshlab loaded by a
non-main thread after libigl (``python -c`` with a ``threading.Thread`` importing ``igl`` then
``pymeshlab`` aborts at interpreter exit; a Dask worker imports them in its task thread). Fix: the
workers load this module as a preload, whose :func:`dask_setup` imports pymeshlab first, in the main
thread (:func:`preload_native`); local clusters are closed client first, then workers, then scheduler
(:func:`close_client`).

Needs the ``scale`` extra: ``pip install 'hmdo-geom[scale]'`` (``dask[distributed]``).
"""

from __future__ import annotations

import logging
import os
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["SessionJob", "SessionStatus", "close_client", "dask_setup", "default_threads", "default_workers",
           "detect_distributed", "limit_threads", "make_client", "merge_keypoints", "prefetch_session",
           "reconstruct_many", "require_distributed", "run_job", "segment_distributed", "session_detector",
           "status_table"]

EXTRA = "pip install 'hmdo-geom[scale]'"


def require_distributed():
    """The ``distributed`` module; ImportError naming the ``scale`` extra when it is not installed."""
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(f"Dask scale-out needs dask[distributed] ({exc}); install the scale extra: {EXTRA}") from None
    return distributed


#: environment variables that bound a worker process's library threads (set before it starts)
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
#: the library-thread limit a worker applies at start (:func:`dask_setup`)
WORKER_THREADS_ENV = "HMDO_WORKER_THREADS"


def preload_native() -> list[str]:
    """Import the native libraries in an order that exits cleanly; returns those imported.

    pymeshlab loaded by a non-main thread after libigl makes the process abort at exit
    (``malloc_consolidate(): unaligned fastbin chunk detected``): reproduced with ``python -c`` and a
    ``threading.Thread`` importing ``igl`` then ``pymeshlab``; a Dask worker runs its tasks in such a thread.
    Importing pymeshlab first, in the main thread, avoids it (:func:`dask_setup` does, at worker start).
    """
    import importlib

    done = []
    for name in ("pymeshlab", "igl"):
        try:
            importlib.import_module(name)
        except ImportError:
            continue
        done.append(name)
    return done


def limit_threads(n: int) -> dict:
    """Bound this process's library threads to ``n`` (OpenMP/BLAS via threadpoolctl, Open3D's TBB, torch).

    OpenMP, BLAS and numba read their limits at load from :data:`THREAD_ENV` (set before the process starts,
    as :func:`make_client` does); this also limits pools already loaded. Open3D uses TBB, which reads no
    environment variable: ``open3d.utility.set_max_threads`` bounds it (Embree's ray casting included).
    Returns what was limited.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"threads: expected at least 1, got {n}")
    done: dict = {}
    for k in THREAD_ENV:
        os.environ[k] = str(n)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=n)  # process-wide, kept (not used as a context)
        done["threadpoolctl"] = n
    except ImportError:
        pass
    try:
        import open3d

        open3d.utility.set_max_threads(n)
        done["open3d"] = n
    except (ImportError, AttributeError):  # open3d without set_max_threads: TBB uses every core
        pass
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
        done["torch"] = n
    return done


def dask_setup(worker=None) -> None:
    """Dask preload hook (``dask worker ... --preload hmdo_geom.scale``; local clusters load it themselves).

    At worker start, in the worker's main thread: :func:`preload_native`, then :func:`limit_threads` to
    ``$HMDO_WORKER_THREADS`` when set.
    """
    native = preload_native()
    n = os.environ.get(WORKER_THREADS_ENV)
    limited = limit_threads(int(n)) if n else {}
    log.debug("worker %s: preloaded %s, thread limits %s", getattr(worker, "address", None), native, limited)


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


def session_detector(name: str, seed: int) -> Callable[[Path], object]:
    """The plug-in detector ``name`` (:data:`hmdo_geom.plugins.KEYPOINT_DETECTORS`) with its default options.

    Parameters
    ----------
    name : str, the plug-in's name (``simulated``: the synthetic studio's detector)
    seed : int, the detector's seed

    Returns
    -------
    ``detect(session_root) -> Keypoints2D``, what :func:`hmdo_geom.pipeline.reconstruct` takes as ``detect``

    Raises
    ------
    ValueError
        No such plug-in (one line naming the installed ones); from ``detect``: a detector that reads the
        ground truth, given a session without ``truth/``.
    """
    from hmdo_geom.plugins import KEYPOINT_DETECTORS, load_plugin

    detector = load_plugin(KEYPOINT_DETECTORS, name)

    def detect(session_root: Path):
        if detector.needs_truth and not (Path(session_root) / "truth").is_dir():
            raise ValueError(f"{session_root}: --detector {name} needs a synthetic session with truth/")
        return detector.detect(session_root, None, seed)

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
    detect = session_detector("simulated", job.simulated_seed) if job.simulated_seed is not None else None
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


#: library threads per worker of ``--workers`` without N (see the module notes on throughput)
DEFAULT_THREADS_PER_WORKER = 1


def default_workers(cores: int | None = None) -> int:
    """Worker processes of ``--workers`` without N: ``max(1, cores // DEFAULT_THREADS_PER_WORKER)``."""
    cores = (os.cpu_count() or 1) if cores is None else int(cores)
    return max(1, cores // DEFAULT_THREADS_PER_WORKER)


def default_threads(workers: int) -> int:
    """Library threads per worker process on this machine: ``max(1, cores // workers)``."""
    return max(1, (os.cpu_count() or 1) // max(1, int(workers)))


def make_client(workers: int | None = None, scheduler: str | None = None, *, threads: int | None = None):
    """A Dask client: on ``scheduler`` (an address) or on a new local cluster of ``workers`` processes.

    Parameters
    ----------
    workers : int, worker processes of one task slot each (a local cluster), or
    scheduler : str, the address of a running scheduler (its workers keep their own settings; start them with
        ``dask worker ADDRESS --nthreads 1 --preload hmdo_geom.scale``)
    threads : int or None, library threads per local worker process (OpenMP, BLAS, numba, Open3D's TBB, torch);
        None: :func:`default_threads` (the cores shared out); 0: leave them as Dask sets them (OpenMP/BLAS 1,
        the others every core)

    The workers of a local cluster load this module as their preload (:func:`dask_setup`: native libraries
    in a safe order, thread limits). The caller closes the client (``client.close()``; a local cluster also
    ``client.cluster.close()``: :func:`close_client` does both), or uses it as a context manager.
    """
    distributed = require_distributed()
    if (workers is None) == (scheduler is None):
        raise ValueError(f"expected exactly one of workers or scheduler, got workers={workers}, scheduler={scheduler}")
    if scheduler is not None:
        return distributed.Client(scheduler)
    if workers < 1:
        raise ValueError(f"--workers: expected at least 1 worker, got {workers}")
    threads = default_threads(workers) if threads is None else int(threads)
    if threads < 0:
        raise ValueError(f"threads: expected >= 0 library threads per worker (0: Dask's defaults), got {threads}")
    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    if threads:
        env.update({k: str(threads) for k in THREAD_ENV}, **{WORKER_THREADS_ENV: str(threads)})
    saved = {k: os.environ.get(k) for k in env}
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                               dashboard_address=None, preload=[__name__])
    finally:  # the nanny exports these to its own environment before spawning; this process keeps its own
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return distributed.Client(cluster)


def close_client(client, *, cluster: bool = True) -> None:
    """Close ``client`` and then (``cluster``) its local cluster: workers first, then the scheduler."""
    local = getattr(client, "cluster", None) if cluster else None
    client.close()
    if local is not None:
        local.close()


def reconstruct_many(jobs: Sequence[SessionJob], *, client=None, workers: int | None = None,
                     scheduler: str | None = None, threads: int | None = None, retries: int = 1,
                     progress: Callable[[SessionStatus, int, int], None] | None = None) -> list[SessionStatus]:
    """Reconstruct many sessions, one Dask task each (or serially in-process when no cluster is named).

    Parameters
    ----------
    jobs : SessionJob per session (distinct ``out`` folders)
    client : an existing ``distributed.Client`` (not closed here), or
    workers : int, start a local cluster of this many worker processes (one task slot each), or
    scheduler : str, connect to the scheduler at this address; none of the three: run in this process
    threads : int or None, library threads per local worker (:func:`make_client`)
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
    distributed = require_distributed()
    own = client is None
    if own:
        client = make_client(workers, scheduler, threads=threads)
    try:
        run = uuid.uuid4().hex[:8]  # keys unique per call: a key still held by the scheduler would give its old result
        futures = [client.submit(run_job, job, key=f"hmdo-reconstruct-{run}-{i}-{job.name}", pure=False,
                                 retries=retries) for i, job in enumerate(jobs)]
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
            close_client(client, cluster=workers is not None)


def _segment_chunk(session: str, out: str, frames: list[int], method: str, model: str | None,
                   template: str | None, background: str | None, scale: float = 1.0) -> int:
    from hmdo_geom.segment.session import segment_session

    threads = os.environ.get(WORKER_THREADS_ENV)  # the worker's share of the cores (the masks do not depend on it)
    rep = segment_session(session, method=method, out=out, model=model, frames=frames, template=template,
                          background_dir=background, workers=int(threads) if threads else None, scale=scale)
    return int(rep["views_written"])


def _chunks(frames: Sequence[int], chunk: int) -> list[list[int]]:
    if chunk < 1:
        raise ValueError(f"chunk: expected at least 1 frame per task, got {chunk}")
    frames = [int(f) for f in frames]
    if not frames:
        raise ValueError("frames: no frames to distribute")
    return [frames[i:i + chunk] for i in range(0, len(frames), chunk)]


def submit_segment(client, session_root: str | os.PathLike, out: str | os.PathLike, frames: Sequence[int], *,
                   method: str = "classical", model: str | os.PathLike | None = None,
                   template: str | os.PathLike | None = None, background: str | os.PathLike | None = None,
                   chunk: int = 4, scale: float = 1.0) -> list:
    """The futures of :func:`segment_distributed` (each: the number of views its chunk wrote)."""
    args = (str(session_root), str(out))
    opt = [None if v is None else str(v) for v in (model, template, background)]
    return [client.submit(_segment_chunk, *args, c, str(method), *opt, float(scale), pure=False)
            for c in _chunks(frames, chunk)]


def segment_distributed(client, session_root: str | os.PathLike, out: str | os.PathLike, frames: Sequence[int], *,
                        method: str = "classical", model: str | os.PathLike | None = None,
                        template: str | os.PathLike | None = None, background: str | os.PathLike | None = None,
                        chunk: int = 4, scale: float = 1.0) -> int:
    """Segment a session's frames as Dask tasks of ``chunk`` frames each into the masks folder ``out``.

    The views are independent (one image and its plate), so the masks equal :func:`segment_session`'s in
    one process; views already on disk are kept. ``background``: the plates folder (default
    ``SESSION/background``); ``scale``: the working resolution (:func:`hmdo_geom.segment.session.segment_session`).
    Returns the number of views written.
    """
    require_distributed()
    futs = submit_segment(client, session_root, out, frames, method=method, model=model, template=template,
                          background=background, chunk=chunk, scale=scale)
    return int(sum(client.gather(futs)))


# ----------------------------------------------------------------------------------------- detection
def _detect_chunk(session: str, frames: list[int], cameras: list[str] | None, options: dict):
    """MediaPipe over ``frames`` × ``cameras`` of a session: one backend (model graph) per task."""
    from hmdo_geom.dataset import read_session
    from hmdo_geom.hand.detect.base import detect_images
    from hmdo_geom.hand.detect.mediapipe_backend import MediaPipeBackend, MediaPipeOptions

    try:
        backend = MediaPipeBackend(MediaPipeOptions(**options))
    except ImportError as exc:  # names the extra (detect) in one line, on whichever worker lacks it
        raise ValueError(str(exc).splitlines()[0]) from None
    with backend:
        return detect_images(backend, read_session(session), frames=frames, cameras=cameras)


def merge_keypoints(parts: Sequence) -> object:
    """One :class:`~hmdo_geom.hand.kp2d.Keypoints2D` from chunks of frames (same cameras and backend).

    The hand sides are the union of the chunks' (in :data:`~hmdo_geom.hand.kp2d.HAND_SIDES` order), a side
    a chunk lacks is missing there (NaN, confidence 0), frames ascend: what one
    :func:`~hmdo_geom.hand.detect.base.detect_images` call over all the frames gives.
    """
    import numpy as np

    from hmdo_geom.hand.kp2d import Keypoints2D, empty_keypoints, order_hands

    parts = list(parts)
    if not parts:
        raise ValueError("merge_keypoints: no chunks to merge")
    cams, backend = parts[0].cameras, parts[0].backend
    for p in parts[1:]:
        if p.cameras != cams or p.backend != backend:
            raise ValueError(f"merge_keypoints: chunks of other cameras/backend: {list(p.cameras)} ({p.backend}), "
                             f"expected {list(cams)} ({backend})")
    frames = np.concatenate([p.frames for p in parts])
    if len(np.unique(frames)) != len(frames):
        raise ValueError("merge_keypoints: chunks share frames")
    sides = order_hands([h for p in parts for h in p.hands])
    pts, conf = empty_keypoints(frames, cams, sides, backend=backend)
    row = 0
    for p in parts:
        for hi, side in enumerate(p.hands):
            pts[row:row + p.n_frames, :, sides.index(side)] = p.points[:, :, hi]
            conf[row:row + p.n_frames, :, sides.index(side)] = p.confidence[:, :, hi]
        row += p.n_frames
    order = np.argsort(frames, kind="stable")
    return Keypoints2D(frames=frames[order], cameras=cams, hands=sides, points=pts[order], confidence=conf[order],
                       backend=backend)


def submit_detect(client, session_root: str | os.PathLike, frames: Sequence[int], *, chunk: int = 4,
                  cameras: Sequence[str] | None = None, options=None) -> list:
    """The futures of :func:`detect_distributed` (each: a Keypoints2D of its chunk)."""
    opts = {} if options is None else {k: (str(v) if hasattr(v, "value") else v) for k, v in asdict(options).items()}
    cams = None if cameras is None else [str(c) for c in cameras]
    return [client.submit(_detect_chunk, str(session_root), c, cams, opts, pure=False)
            for c in _chunks(frames, chunk)]


def write_detected(out_kp2d: str | os.PathLike, parts: Sequence, cameras: Sequence[str] | None = None, *,
                   config: dict | None = None):
    """Merge chunk results (:func:`merge_keypoints`), reorder to ``cameras``, write ``out_kp2d`` atomically."""
    from hmdo_geom.dataset import provenance
    from hmdo_geom.hand.kp2d import write_kp2d

    kp = merge_keypoints(parts)
    if cameras is not None:
        kp = kp.for_cameras([str(c) for c in cameras])
    write_kp2d(out_kp2d, kp, provenance=provenance("hmdo reconstruct: keypoints",
                                                   config={"detector": "mediapipe", **(config or {})}))
    return kp


def _detect_session_multiview(session: str, frames: list[int], rig) -> object:
    """The pipeline's MediaPipe detection of a whole session (:func:`~hmdo_geom.hand.detect.multiview.
    detect_session_multiview`: each frame starts from the previous frame's track, so it is one task)."""
    from hmdo_geom.dataset import read_session
    from hmdo_geom.hand.detect.multiview import detect_session_multiview

    try:
        return detect_session_multiview(read_session(session), rig, frames=frames)
    except ImportError as exc:  # names the extra (detect) in one line, on whichever worker lacks it
        raise ValueError(str(exc).splitlines()[0]) from None


def detect_distributed(client, session_root: str | os.PathLike, out_kp2d: str | os.PathLike, frames: Sequence[int],
                       *, chunk: int = 4, cameras: Sequence[str] | None = None, options=None):
    """MediaPipe hand detection of a session's frames as Dask tasks of ``chunk`` frames each.

    Each task opens one :class:`~hmdo_geom.hand.detect.mediapipe_backend.MediaPipeBackend` (static-image
    mode: every image is detected on its own) and runs
    :func:`~hmdo_geom.hand.detect.base.detect_images` over its frames and all ``cameras``; the chunks are
    merged (:func:`merge_keypoints`) into one ``kp2d.json`` in ``cameras`` order, written atomically to
    ``out_kp2d``, equal to one serial ``detect_images`` call over the same frames. For a pipeline run,
    ``out_kp2d = SEQ/kp2d.json`` and ``cameras`` the rig's: the keypoints stage then keeps the file.

    Parameters
    ----------
    client : distributed.Client
    session_root : capture session folder (visible to the workers at this path)
    out_kp2d : the kp2d.json to write
    frames : frame numbers
    chunk : int, frames per task
    cameras : camera names, the file's order (default: the session's)
    options : MediaPipeOptions or None (defaults)

    Returns
    -------
    Keypoints2D, what was written
    """
    require_distributed()
    futs = submit_detect(client, session_root, frames, chunk=chunk, cameras=cameras, options=options)
    return write_detected(out_kp2d, client.gather(futs), cameras, config={"chunk": int(chunk), "tasks": len(futs)})


def prefetch_session(client, session_root: str | os.PathLike, seq: str | os.PathLike, frames: Sequence[int], *,
                     detect: bool, segment: bool, cameras: Sequence[str] | None = None, chunk: int = 4,
                     method: str = "classical", model: str | os.PathLike | None = None,
                     template: str | os.PathLike | None = None, background: str | os.PathLike | None = None,
                     rig=None, scale: float = 1.0) -> dict:
    """One session's detection (``SEQ/kp2d.json``) and per-frame segmentation (``SEQ/masks``) as Dask tasks.

    Both sets of tasks are submitted at once (detection first) so the workers stay busy; the pipeline then
    keeps both (a ``SEQ/kp2d.json``, the views on disk); a ``SEQ/kp2d.json`` already there is kept here too.
    With ``rig`` (:class:`~hmdo_geom.rig.Rig` at the images' scale) the detection is the pipeline's own
    multi-view detection, one task for the whole session (it tracks from frame to frame), so the keypoints
    equal a serial ``hmdo reconstruct --detector mediapipe``'s; without, plain MediaPipe in ``chunk``-frame tasks.
    ``scale``: the masks' working resolution (:attr:`hmdo_geom.pipeline.PipelineInputs.scale`).
    Returns ``{"kp2d": path or None, "detect_tasks", "segment_tasks", "views_written"}``.
    """
    from hmdo_geom.dataset import SequenceLayout

    require_distributed()
    seq = Path(seq)
    kp_path = SequenceLayout(seq).keypoints
    detect = detect and not kp_path.is_file()
    if detect and rig is not None:
        det = [client.submit(_detect_session_multiview, str(session_root), [int(f) for f in frames], rig, pure=False)]
    else:
        det = submit_detect(client, session_root, frames, chunk=chunk, cameras=cameras) if detect else []
    seg = submit_segment(client, session_root, SequenceLayout(seq).masks, frames, method=method, model=model,
                         template=template, background=background, chunk=chunk, scale=scale) if segment else []
    if det:
        write_detected(kp_path, client.gather(det), cameras, config={"chunk": int(chunk), "tasks": len(det)})
    views = int(sum(client.gather(seg))) if seg else 0
    return {"kp2d": str(kp_path) if detect else None, "detect_tasks": len(det), "segment_tasks": len(seg),
            "views_written": views}


def status_table(statuses: Sequence[SessionStatus]) -> str:
    """A markdown table of per-session status (name, ok, frames, seconds, error)."""
    lines = ["| session | status | frames | wall s | CPU s | output / error |", "|---|---|---:|---:|---:|---|"]
    for s in statuses:
        lines.append(f"| {s.name} | {'ok' if s.ok else 'FAILED'} | {s.frames} | {s.seconds:.1f} | "
                     f"{s.cpu_seconds:.1f} | {s.out if s.ok else s.error} |")
    return "\n".join(lines)

