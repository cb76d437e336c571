"""The recorder: arm the cameras, start the trigger, write every frame, list it, keep it on faults.

Data flow: one grabber thread per camera pulls :class:`Frame` s into one bounded queue; a pool of
writer threads encodes (PNG, JPEG, or raw ``.npy``) and writes each file atomically, so a file on
disk is always complete. Trigger pulses reach the cameras from ``pulse_source`` (an in-process
emulator's ``subscribe``: the trigger cables) or, without one, from the ``PULSE`` reports of the
trigger client; either way every camera is handed the pulse's edge time on the device's clock (mapped
to the host's at START, as PTP-synchronised cameras would latch it). Each camera declares which clock
its frame timestamps come from (``timestamp_source``, :class:`TimestampSource`; ``host`` when it says
nothing) and the manifest records it, so the audit knows a capture time from a receive time. Whatever ends the
capture (done, Ctrl-C, the link lost, a camera gone quiet, a full disk), the ``finally`` path stops
the trigger, drains what it can, and writes ``timestamps.csv`` and ``manifest.json`` listing exactly
the frames on disk.
"""

from __future__ import annotations

import errno
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from hmdo_geom.capture.backends.base import CameraBackend, CameraConfig, Frame
from hmdo_geom.capture.client import TriggerClient, TriggerError
from hmdo_geom.dataset import SessionLayout, SessionManifest, provenance, write_session_manifest, write_timestamps
from hmdo_geom.fileio import atomic_path

log = logging.getLogger(__name__)


class TimestampSource(StrEnum):
    """The clock of a camera's frame timestamps, as the manifest's ``capture.timestamp_source`` records it.

    ``TRIGGER``: the camera latched its clock at the trigger edge, the clock synchronised to the
    generator's at START (the capture time of the frame, on the trigger log's clock). ``CAMERA``: a
    free-running camera clock latched at exposure (an unknown offset from the log's). ``HOST``: the host
    time the frame or pulse arrived (transport latency and host jitter included; not the capture time).
    """

    TRIGGER = "trigger"
    CAMERA = "camera"
    HOST = "host"


def timestamp_source(camera: CameraBackend) -> TimestampSource:
    """The clock ``camera`` stamps its frames with (its ``timestamp_source`` attribute; ``HOST`` without one)."""
    return TimestampSource(getattr(camera, "timestamp_source", TimestampSource.HOST))


class ImageFormat(StrEnum):
    PNG = "png"
    JPEG = "jpg"
    RAW = "npy"


@dataclass(frozen=True, kw_only=True)
class RecordOptions:
    """Capture settings.

    Attributes
    ----------
    n_frames : int, pulses to fire (frames per camera)
    rate_hz : float, trigger rate
    image_format : ImageFormat
    jpeg_quality : int, 1..100
    png_compression : int, 0..9 (OpenCV's IMWRITE_PNG_COMPRESSION)
    writers : int, writer threads
    queue_size : int, frames buffered between grabbers and writers (bounded memory)
    fsync : bool, fsync each file before its rename (durable; slower on some disks)
    camera : CameraConfig
    settle_s : float, how long to wait for late frames after the trigger finished
    """

    n_frames: int
    rate_hz: float
    image_format: ImageFormat = ImageFormat.PNG
    jpeg_quality: int = 95
    png_compression: int = 1
    writers: int = 2
    queue_size: int = 64
    fsync: bool = True
    camera: CameraConfig = field(default_factory=CameraConfig)
    settle_s: float = 1.0

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"n_frames: expected >= 1, got {self.n_frames}")
        if self.writers < 1 or self.queue_size < 1:
            raise ValueError(f"writers, queue_size: expected >= 1, got {self.writers}, {self.queue_size}")
        ImageFormat(self.image_format)


class FrameWriter:
    """Encodes and writes one frame file atomically; subclass to inject faults or other encoders."""

    def __init__(self, options: RecordOptions) -> None:
        self.options = options
        self.encode(np.zeros((8, 8, 3), np.uint8))  # import and initialise the encoder before the trigger runs

    def encode(self, image: np.ndarray) -> bytes | None:
        """File bytes for PNG/JPEG; None for raw (written by :meth:`write` with ``np.save``)."""
        import cv2

        o = self.options
        img = image[:, :, ::-1] if image.ndim == 3 and image.shape[2] == 3 else image
        img = np.ascontiguousarray(img)
        if o.image_format is ImageFormat.PNG:
            ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, o.png_compression])
        elif o.image_format is ImageFormat.JPEG:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, o.jpeg_quality])
        else:
            return None
        if not ok:
            raise ValueError(f"cannot encode an image of shape {image.shape}, {image.dtype}")
        return buf.tobytes()

    def write(self, path: Path, image: np.ndarray) -> None:
        data = self.encode(image)
        write_file(path, data, image, fsync=self.options.fsync)


def write_file(path: Path, data: bytes | None, image: np.ndarray, *, fsync: bool) -> None:
    """Atomically write ``data`` (or ``image`` as ``.npy`` when None) to ``path``."""
    if fsync:
        with atomic_path(path) as tmp:
            _write_payload(tmp, data, image)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        _write_payload(tmp, data, image)
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_payload(tmp: Path, data: bytes | None, image: np.ndarray) -> None:
    with open(tmp, "wb") as f:
        if data is None:
            np.save(f, image, allow_pickle=False)
        else:
            f.write(data)


@dataclass(kw_only=True)
class RecordResult:
    """What a capture produced.

    Attributes
    ----------
    root : Path
    complete : bool, every camera wrote every frame and nothing failed
    faults : list of str, what went wrong (empty when complete)
    written : dict camera -> sorted list of frame indices on disk
    pulses : int, trigger pulses reported
    duration_s : float
    interrupted : bool, stopped by Ctrl-C
    """

    root: Path
    complete: bool
    faults: list[str]
    written: dict[str, list[int]]
    pulses: int
    duration_s: float
    interrupted: bool = False


class _State:
    """Capture state shared by the grabber, writer and main threads (guarded by ``lock``).

    ``t0`` is the host time (``time.perf_counter``, seconds) of the trigger's START; frame and pulse
    times are written relative to it.
    """

    def __init__(self, cameras: Sequence[CameraBackend]) -> None:
        self.lock = threading.RLock()  # fault() takes it too, also from a writer already holding it
        self.stop = threading.Event()         # stop grabbing
        self.writer_failed = threading.Event()
        self.faults: list[str] = []
        self.rows: list[tuple[int, str, float]] = []
        self.files: dict[str, dict[int, str]] = {c.name: {} for c in cameras}
        self.received: dict[str, list[int]] = {c.name: [] for c in cameras}
        self.last_frame_t = time.monotonic()
        self.dropped = 0
        self.t0 = time.perf_counter()

    def fault(self, text: str) -> None:
        with self.lock:
            if text not in self.faults:
                log.error("capture fault: %s", text)
                self.faults.append(text)


@dataclass(frozen=True, kw_only=True, eq=False)
class _Capture:
    """What the steps of one capture share: the session, its cameras and writer, the frame queue, the state.

    Attributes
    ----------
    layout : SessionLayout, the session folder
    cameras : sequence of CameraBackend, rig order
    options : RecordOptions
    writer : FrameWriter
    st : _State, the mutable state the threads share
    frames_q : queue.Queue of Frame or None, bounded (``options.queue_size``); None tells a writer to stop
    ext : str, the image files' extension with its dot (".png", ".jpg", ".npy")
    """

    layout: SessionLayout
    cameras: Sequence[CameraBackend]
    options: RecordOptions
    writer: FrameWriter
    st: _State
    frames_q: queue.Queue
    ext: str


def record_session(out: str | Path, cameras: Sequence[CameraBackend], trigger: TriggerClient,
                   options: RecordOptions, *, rig_name: str = "rig",
                   pulse_source: Callable[[Callable[[int, float], None]], None] | None = None,
                   writer: FrameWriter | None = None, progress: Callable[[int, int], None] | None = None,
                   stop_event: threading.Event | None = None) -> RecordResult:
    """Capture ``options.n_frames`` triggered frames from every camera into the session ``out``.

    Parameters
    ----------
    out : session folder (must not already hold a manifest)
    cameras : opened-or-not backends, rig order
    trigger : an open TriggerClient
    options : RecordOptions
    pulse_source : ``subscribe(callback(index, t))`` of an in-process trigger (the emulator; ``t`` its device
        seconds since START); None: cameras are fed from the client's PULSE reports
    writer : FrameWriter (fault injection); default one from ``options``
    progress : callable(frames written, frames expected), called from the main thread
    stop_event : set it to stop early (as Ctrl-C does)

    Returns
    -------
    RecordResult. Trigger-link loss, silent cameras and write errors end the capture and are listed
    in ``faults``; ``KeyboardInterrupt`` is caught, the session finalised, ``interrupted`` set.
    """
    layout = SessionLayout(Path(out))
    names = _check_session_args(layout, cameras)
    writer = writer or FrameWriter(options)
    st = _State(cameras)
    n_exp = options.n_frames * len(cameras)
    cap = _Capture(layout=layout, cameras=cameras, options=options, writer=writer, st=st,
                   frames_q=queue.Queue(maxsize=options.queue_size), ext=f".{ImageFormat(options.image_format).value}")
    t_start = time.monotonic()
    interrupted = False
    writers = [threading.Thread(target=_write_loop, args=(cap,), name=f"writer-{i}", daemon=True)
               for i in range(options.writers)]
    grabbers = [threading.Thread(target=_grab, args=(cap, c), name=f"grab-{c.name}", daemon=True) for c in cameras]
    started = False
    _open_cameras(cameras, trigger, options)
    _make_session_folder(layout)
    try:
        _start_trigger(cap, trigger, pulse_source, writers + grabbers)
        started = True
        _acquire(cap, trigger, n_exp, progress, stop_event)
    except KeyboardInterrupt:
        interrupted = True
        st.fault("interrupted (Ctrl-C)")
    except TriggerError as exc:
        st.fault(str(exc))
    finally:
        _shut_down(cap, trigger, started, grabbers, writers)
        _finalise(layout, cameras, trigger, options, st, st.t0, rig_name, names)
    written = {c: sorted(st.files[c]) for c in names}
    complete = not st.faults and all(len(v) == options.n_frames for v in written.values())
    log.info("capture %s: %d/%d frames written, faults: %s", "complete" if complete else "INCOMPLETE",
             sum(len(v) for v in written.values()), n_exp, st.faults or "none")
    return RecordResult(root=layout.root, complete=complete, faults=list(st.faults), written=written,
                        pulses=len(trigger.pulses), duration_s=time.monotonic() - t_start,
                        interrupted=interrupted)


def _check_session_args(layout: SessionLayout, cameras: Sequence[CameraBackend]) -> list[str]:
    """Refuse an output folder that holds a session or is a file, no cameras, or repeated camera names.

    Returns
    -------
    list of str, the camera names in rig order

    Raises
    ------
    ValueError, naming the folder or the cameras
    """
    if layout.manifest.exists():
        raise ValueError(f"{layout.manifest}: the output folder already holds a session (choose a new --out)")
    if not cameras:
        raise ValueError("cameras: expected at least one camera backend")
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ValueError(f"cameras: names must be unique, got {names}")
    if layout.root.exists() and not layout.root.is_dir():
        raise ValueError(f"{layout.root}: output exists and is not a folder")
    return names


def _open_cameras(cameras: Sequence[CameraBackend], trigger: TriggerClient, options: RecordOptions) -> None:
    """Identify and configure the trigger, then open, configure and arm every camera.

    Set-up errors (no device, wrong device, a camera missing) raise before anything is written; a
    camera failure closes every camera (close errors are only logged) and re-raises.
    """
    trigger.identify()
    trigger.configure(rate_hz=options.rate_hz, count=options.n_frames)
    try:
        for cam in cameras:
            cam.open()
            cam.configure(options.camera)
            cam.arm(options.n_frames)
    except BaseException:
        for cam in cameras:
            try:
                cam.close()
            except Exception as exc:
                log.debug("closing %s after a failed set-up: %s", cam.name, exc)
        raise


def _make_session_folder(layout: SessionLayout) -> None:
    """Create the session folder; an OSError becomes a ValueError naming it."""
    try:
        layout.root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{layout.root}: cannot create the session folder ({exc.strerror})") from None


def _start_trigger(cap: _Capture, trigger: TriggerClient,
                   pulse_source: Callable[[Callable[[int, float], None]], None] | None,
                   threads: Sequence[threading.Thread]) -> None:
    """Wire the pulses to the cameras, start the writer and grabber threads, arm and start the trigger.

    Sets ``cap.st.t0`` (``time.perf_counter`` seconds) to the host time of START.
    """
    cameras, st = cap.cameras, cap.st

    def on_report(p) -> None:
        # The cameras see the electrical edge, not the report's arrival: the edge is at device time
        # p.device_time_s after START, which the host sent at t0.
        _feed(cameras, p.index, st.t0 + p.device_time_s)

    if pulse_source is not None:  # the same edge time as above: the generator's clock, not the callback's
        pulse_source(lambda k, t_device: _feed(cameras, k, st.t0 + t_device))
    else:
        trigger.on_pulse = on_report
    for t in threads:
        t.start()
    trigger.arm()
    st.t0 = time.perf_counter()
    trigger.start()


def _feed(cameras: Sequence[CameraBackend], index: int, host_time_s: float | None = None) -> None:
    """Deliver trigger pulse ``index`` to every camera at one edge time (``host_time_s``, perf_counter
    seconds; None: now)."""
    now = time.perf_counter() if host_time_s is None else host_time_s  # one edge time for every camera
    for cam in cameras:
        cam.on_pulse(index, now)


def _acquire(cap: _Capture, trigger: TriggerClient, n_exp: int, progress: Callable[[int, int], None] | None,
             stop_event: threading.Event | None) -> None:
    """The acquisition loop: poll every 20 ms until ``n_exp`` frames are on disk or the capture must end.

    It ends on a stop (a failed writer, ``stop_event``), a lost trigger link, the trigger done with
    streaming cameras silent for ``settle_s``, or the time budget (``n_frames / rate_hz + 5 + settle_s``
    seconds) spent; each but a writer's stop and a complete take is recorded as a fault.
    """
    st, options, cameras = cap.st, cap.options, cap.cameras
    t_trigger = st.last_frame_t = time.monotonic()
    budget = options.n_frames / options.rate_hz + 5.0 + options.settle_s
    while True:
        with st.lock:
            n_written = sum(len(v) for v in st.files.values())
        if progress is not None:
            progress(n_written, n_exp)
        if n_written >= n_exp:
            break
        if st.stop.is_set() or (stop_event is not None and stop_event.is_set()):
            if stop_event is not None and stop_event.is_set():
                st.fault("stopped on request")
            break
        if trigger.disconnected.is_set():
            st.fault(f"trigger link {trigger.port} lost after {len(trigger.pulses)} pulses")
            break
        idle = time.monotonic() - st.last_frame_t
        if trigger.done.is_set() and cap.frames_q.empty() and (idle > options.settle_s or _streaming_done(cap)):
            short = [c.name for c in cameras if not c.onboard_buffer and len(st.files[c.name]) < options.n_frames]
            if short:
                st.fault(f"trigger finished but cameras {short} stopped delivering")
            break  # onboard buffers are downloaded in _shut_down
        if time.monotonic() - t_trigger > budget:
            st.fault(f"capture did not finish in {budget:.1f} s")
            break
        time.sleep(0.02)


def _streaming_done(cap: _Capture) -> bool:
    """Whether every camera without an onboard buffer has ``n_frames`` files on disk."""
    st = cap.st
    with st.lock:
        return all(len(st.files[c.name]) >= cap.options.n_frames for c in cap.cameras if not c.onboard_buffer)


def _shut_down(cap: _Capture, trigger: TriggerClient, started: bool, grabbers: Sequence[threading.Thread],
               writers: Sequence[threading.Thread]) -> None:
    """Stop grabbing and the trigger, download the onboard buffers, close the cameras, drain the writers.

    Every failure here is recorded as a fault, none raised, so the session is always finalised.
    """
    st = cap.st
    st.stop.set()
    if started and not trigger.disconnected.is_set():
        try:
            trigger.stop()
        except TriggerError as exc:
            st.fault(f"trigger stop failed: {exc}")
    for t in grabbers:
        if t.is_alive():
            t.join(timeout=2)
    for cam in cap.cameras:
        try:
            for frame in cam.download():  # after the take: stop no longer applies, only a failed writer
                _put(cap, frame)
        except Exception as exc:
            st.fault(f"camera {cam.name}: download failed: {exc}")
        try:
            cam.close()
        except Exception as exc:
            st.fault(f"camera {cam.name}: close failed: {exc}")
    for _ in writers:
        cap.frames_q.put(None)
    for t in writers:
        if t.is_alive():
            t.join()


def _grab(cap: _Capture, cam: CameraBackend) -> None:
    """Grabber thread of ``cam``: queue its frames until stopped, then what it already holds.

    A camera failure ends that camera's thread (recorded as a fault), not the capture.
    """
    st = cap.st
    while True:
        stopping = st.stop.is_set()  # once stopping, take what the camera already holds, then leave
        try:
            frame = cam.get_frame(0.0 if stopping else 0.05)
        except Exception as exc:  # a camera failure ends that camera, not the capture loop
            st.fault(f"camera {cam.name}: {exc}")
            return
        if frame is not None:
            _put(cap, frame)
        elif stopping:
            return


def _put(cap: _Capture, frame: Frame) -> None:
    """Queue ``frame`` for the writers, waiting while the queue is full; count it dropped once a writer failed."""
    st = cap.st
    while True:
        if st.writer_failed.is_set():
            with st.lock:
                st.dropped += 1
            return
        try:
            cap.frames_q.put(frame, timeout=0.1)
            return
        except queue.Full:
            continue


def _write_loop(cap: _Capture) -> None:
    """Writer thread: write queued frames until a None arrives; after a write failure, drop the rest."""
    st = cap.st
    while True:
        frame = cap.frames_q.get()
        if frame is None:
            return
        if st.writer_failed.is_set():
            with st.lock:
                st.dropped += 1
            continue
        _write_frame(cap, frame)


def _write_frame(cap: _Capture, frame: Frame) -> None:
    """Write one frame's file and list it (file, received index, timestamp row relative to ``st.t0``).

    An OSError (ENOSPC: "disk full") is recorded as a fault and stops the capture; the frame counts
    as dropped.
    """
    st, layout = cap.st, cap.layout
    path = layout.image(frame.camera, frame.index, cap.ext)
    try:
        cap.writer.write(path, frame.image)
    except OSError as exc:
        what = "disk full" if exc.errno == errno.ENOSPC else "cannot write"
        st.fault(f"{path}: {what} ({exc}); stopping the capture")
        st.writer_failed.set()
        st.stop.set()
        with st.lock:
            st.dropped += 1
        return
    with st.lock:
        if frame.index in st.files[frame.camera]:
            st.fault(f"camera {frame.camera}: duplicate frame index {frame.index}")
        st.files[frame.camera][frame.index] = str(path.relative_to(layout.root))
        st.received[frame.camera].append(frame.index)
        st.rows.append((frame.index, frame.camera, frame.timestamp_s - st.t0))
        st.last_frame_t = time.monotonic()


def _finalise(layout: SessionLayout, cameras, trigger: TriggerClient, options: RecordOptions, st: _State,
              t0: float, rig_name: str, names: list[str]) -> None:
    rows = sorted(st.rows, key=lambda r: (r[0], names.index(r[1])))
    log_entries = [{"index": p.index, "device_time_s": p.device_time_s, "host_time_s": p.host_time_s - t0}
                   for p in trigger.pulses]
    written = {c: sorted(st.files[c]) for c in names}
    complete = not st.faults and all(len(v) == options.n_frames for v in written.values())
    ident = trigger.identity
    capture = {
        "complete": complete,
        "faults": list(st.faults),
        "image_format": str(ImageFormat(options.image_format).value),
        "files": {c: [st.files[c][k] for k in written[c]] for c in names},
        "recorded": written,
        "received": {c: st.received[c] for c in names},
        "dropped_unwritten": st.dropped,
        "timestamp_source": {c.name: str(timestamp_source(c)) for c in cameras},
        "pulses_reported": len(trigger.pulses),
        "pulses_sent": trigger.sent_total,
        "trigger": {"port": trigger.port, **({"model": ident.model, "firmware": ident.firmware,
                                               "serial": ident.serial} if ident else {})},
    }
    config = {"n_frames": options.n_frames, "rate_hz": options.rate_hz, "image_format": capture["image_format"],
              "writers": options.writers, "queue_size": options.queue_size, "fsync": options.fsync,
              "exposure_s": options.camera.exposure_s, "trigger_mode": str(options.camera.trigger_mode)}
    manifest = SessionManifest(rig_name=rig_name, fps=float(options.rate_hz), n_frames=options.n_frames,
                               cameras=[c.describe() for c in cameras], trigger_log=log_entries, synthetic=False,
                               provenance=provenance("hmdo capture record", config=config),
                               extra={"capture": capture})
    try:
        write_timestamps(layout.root, rows)
        write_session_manifest(layout.root, manifest)
    except OSError as exc:
        st.fault(f"{layout.root}: cannot write the manifest ({exc})")
        raise
