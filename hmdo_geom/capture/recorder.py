"""The recorder: arm the cameras, start the trigger, write every frame, list it, keep it on faults.

Data flow: one grabber thread per camera pulls :class:`Frame` s into one bounded queue; a pool of
writer threads encodes (PNG, JPEG, or raw ``.npy``) and writes each file atomically, so a file on
disk is always complete. Trigger pulses reach the cameras from ``pulse_source`` (an in-process
emulator's ``subscribe``: the trigger cables) or, without one, from the ``PULSE`` reports of the
trigger client, stamped with the device's edge time (camera clocks synchronised to the generator's
at START, as PTP-synchronised cameras would be). Whatever ends the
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
    def __init__(self, cameras: Sequence[CameraBackend]) -> None:
        self.lock = threading.Lock()
        self.stop = threading.Event()         # stop grabbing
        self.writer_failed = threading.Event()
        self.faults: list[str] = []
        self.rows: list[tuple[int, str, float]] = []
        self.files: dict[str, dict[int, str]] = {c.name: {} for c in cameras}
        self.received: dict[str, list[int]] = {c.name: [] for c in cameras}
        self.last_frame_t = time.monotonic()
        self.dropped = 0

    def fault(self, text: str) -> None:
        with self.lock:
            if text not in self.faults:
                log.error("capture fault: %s", text)
                self.faults.append(text)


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
    pulse_source : ``subscribe(callback(index, t))`` of an in-process trigger (the emulator); None:
        cameras are fed from the client's PULSE reports
    writer : FrameWriter (fault injection); default one from ``options``
    progress : callable(frames written, frames expected), called from the main thread
    stop_event : set it to stop early (as Ctrl-C does)

    Returns
    -------
    RecordResult. Trigger-link loss, silent cameras and write errors end the capture and are listed
    in ``faults``; ``KeyboardInterrupt`` is caught, the session finalised, ``interrupted`` set.
    """
    layout = SessionLayout(Path(out))
    if layout.manifest.exists():
        raise ValueError(f"{layout.manifest}: the output folder already holds a session (choose a new --out)")
    if not cameras:
        raise ValueError("cameras: expected at least one camera backend")
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ValueError(f"cameras: names must be unique, got {names}")
    if layout.root.exists() and not layout.root.is_dir():
        raise ValueError(f"{layout.root}: output exists and is not a folder")
    writer = writer or FrameWriter(options)
    st = _State(cameras)
    n_exp = options.n_frames * len(cameras)
    frames_q: queue.Queue[Frame | None] = queue.Queue(maxsize=options.queue_size)
    ext = f".{ImageFormat(options.image_format).value}"
    t0 = time.perf_counter()
    t_start = time.monotonic()
    interrupted = False

    def feed(index: int, host_time_s: float | None = None) -> None:
        now = time.perf_counter() if host_time_s is None else host_time_s  # one edge time for every camera
        for cam in cameras:
            cam.on_pulse(index, now)

    def on_report(p) -> None:
        # The cameras see the electrical edge, not the report's arrival: the edge is at device time
        # p.device_time_s after START, which the host sent at t0.
        feed(p.index, t0 + p.device_time_s)

    def grab(cam: CameraBackend) -> None:
        while True:
            stopping = st.stop.is_set()  # once stopping, take what the camera already holds, then leave
            try:
                frame = cam.get_frame(0.0 if stopping else 0.05)
            except Exception as exc:  # a camera failure ends that camera, not the capture loop
                st.fault(f"camera {cam.name}: {exc}")
                return
            if frame is not None:
                _put(frame)
            elif stopping:
                return

    def _put(frame: Frame) -> None:
        while True:
            if st.writer_failed.is_set():
                with st.lock:
                    st.dropped += 1
                return
            try:
                frames_q.put(frame, timeout=0.1)
                return
            except queue.Full:
                continue

    def write_loop() -> None:
        while True:
            frame = frames_q.get()
            if frame is None:
                return
            if st.writer_failed.is_set():
                with st.lock:
                    st.dropped += 1
                continue
            path = layout.image(frame.camera, frame.index, ext)
            try:
                writer.write(path, frame.image)
            except OSError as exc:
                what = "disk full" if exc.errno == errno.ENOSPC else "cannot write"
                st.fault(f"{path}: {what} ({exc}); stopping the capture")
                st.writer_failed.set()
                st.stop.set()
                with st.lock:
                    st.dropped += 1
                continue
            with st.lock:
                if frame.index in st.files[frame.camera]:
                    st.fault(f"camera {frame.camera}: duplicate frame index {frame.index}")
                st.files[frame.camera][frame.index] = str(path.relative_to(layout.root))
                st.received[frame.camera].append(frame.index)
                st.rows.append((frame.index, frame.camera, frame.timestamp_s - t0))
                st.last_frame_t = time.monotonic()

    def streaming_done() -> bool:
        with st.lock:
            return all(len(st.files[c.name]) >= options.n_frames for c in cameras if not c.onboard_buffer)

    writers = [threading.Thread(target=write_loop, name=f"writer-{i}", daemon=True) for i in range(options.writers)]
    grabbers = [threading.Thread(target=grab, args=(c,), name=f"grab-{c.name}", daemon=True) for c in cameras]
    started = False
    # set-up errors (no device, wrong device, a camera missing) raise before anything is written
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
    try:
        layout.root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{layout.root}: cannot create the session folder ({exc.strerror})") from None
    try:
        if pulse_source is not None:
            pulse_source(lambda k, _t_device: feed(k))
        else:
            trigger.on_pulse = on_report
        for t in writers + grabbers:
            t.start()
        trigger.arm()
        t0 = time.perf_counter()
        trigger.start()
        started = True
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
            if trigger.done.is_set() and frames_q.empty() and (idle > options.settle_s or streaming_done()):
                short = [c.name for c in cameras if not c.onboard_buffer and len(st.files[c.name]) < options.n_frames]
                if short:
                    st.fault(f"trigger finished but cameras {short} stopped delivering")
                break  # onboard buffers are downloaded below
            if time.monotonic() - t_trigger > budget:
                st.fault(f"capture did not finish in {budget:.1f} s")
                break
            time.sleep(0.02)
    except KeyboardInterrupt:
        interrupted = True
        st.fault("interrupted (Ctrl-C)")
    except TriggerError as exc:
        st.fault(str(exc))
    finally:
        st.stop.set()
        if started and not trigger.disconnected.is_set():
            try:
                trigger.stop()
            except TriggerError as exc:
                st.fault(f"trigger stop failed: {exc}")
        for t in grabbers:
            if t.is_alive():
                t.join(timeout=2)
        for cam in cameras:
            try:
                for frame in cam.download():  # after the take: stop no longer applies, only a failed writer
                    _put(frame)
            except Exception as exc:
                st.fault(f"camera {cam.name}: download failed: {exc}")
            try:
                cam.close()
            except Exception as exc:
                st.fault(f"camera {cam.name}: close failed: {exc}")
        for _ in writers:
            frames_q.put(None)
        for t in writers:
            if t.is_alive():
                t.join()
        _finalise(layout, cameras, trigger, options, st, t0, rig_name, names)
    written = {c: sorted(st.files[c]) for c in names}
    complete = not st.faults and all(len(v) == options.n_frames for v in written.values())
    log.info("capture %s: %d/%d frames written, faults: %s", "complete" if complete else "INCOMPLETE",
             sum(len(v) for v in written.values()), n_exp, st.faults or "none")
    return RecordResult(root=layout.root, complete=complete, faults=list(st.faults), written=written,
                        pulses=len(trigger.pulses), duration_s=time.monotonic() - t_start,
                        interrupted=interrupted)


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
