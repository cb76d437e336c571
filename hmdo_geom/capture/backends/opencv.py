"""``opencv`` cameras: USB/V4L2 devices (or video files) through ``cv2.VideoCapture``, software-triggered.

USB cameras have no trigger input; each pulse makes the host grab the newest frame
(``grab`` then ``retrieve``), so synchronisation is only as good as the USB latency, typically
a frame period: fine for tests and bench set-ups, not for the paper's rig (use ``genicam``).
A grab thread serves the pulses so the trigger thread never blocks on a device.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

from hmdo_geom.capture.backends.base import CameraBackend, CameraConfig, Frame, TriggerMode

log = logging.getLogger(__name__)


def parse_source(source: str | int) -> int | str:
    """``"0"`` → 0 (a device index), anything else stays a path or URL."""
    if isinstance(source, int):
        return source
    s = str(source).strip()
    return int(s) if s.isdigit() else s


class OpenCVCamera(CameraBackend):
    """A ``cv2.VideoCapture`` source grabbed once per trigger pulse.

    Parameters
    ----------
    name : camera name (the rig's)
    source : device index, ``/dev/videoN``, a video file or a stream URL
    api : OpenCV capture API preference (``cv2.CAP_ANY``; ``cv2.CAP_V4L2`` on Linux)
    """

    kind = "opencv"

    def __init__(self, name: str, source: str | int, *, api: int | None = None) -> None:
        super().__init__(name, serial=str(source))
        self.source = parse_source(source)
        self.api = api
        self._cap = None
        self._pulses: queue.Queue[int | None] = queue.Queue()
        self._frames: queue.Queue[Frame] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._n_frames = 0
        self.applied: dict[str, float] = {}
        self.exhausted = False

    def open(self) -> None:
        import cv2

        if self._cap is not None:
            return
        cap = cv2.VideoCapture(self.source, self.api if self.api is not None else cv2.CAP_ANY)
        if not cap.isOpened():
            cap.release()
            raise FileNotFoundError(f"camera {self.name}: OpenCV cannot open video source {self.source!r}")
        self._cap = cap

    def configure(self, config: CameraConfig) -> None:
        """Manual exposure where the driver allows it; what it accepted is kept in ``applied``."""
        import cv2

        super().configure(config)
        if config.trigger_mode is TriggerMode.HARDWARE:
            log.warning("camera %s: OpenCV sources have no trigger input; using software triggering", self.name)
        cap = self._cap
        if cap is None:
            raise ValueError(f"camera {self.name}: configure() before open()")
        # V4L2: 1 = manual exposure, exposure in units of 100 µs; other back ends ignore what they lack.
        cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)
        cap.set(cv2.CAP_PROP_EXPOSURE, config.exposure_s * 1e4)
        if config.gain_db is not None:
            cap.set(cv2.CAP_PROP_GAIN, config.gain_db)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self.applied = {"exposure": float(cap.get(cv2.CAP_PROP_EXPOSURE)),
                        "auto_exposure": float(cap.get(cv2.CAP_PROP_AUTO_EXPOSURE))}

    def arm(self, n_frames: int) -> None:
        if self._cap is None:
            raise ValueError(f"camera {self.name}: arm() before open()")
        self._n_frames = n_frames
        self._thread = threading.Thread(target=self._grab_loop, name=f"opencv-{self.name}", daemon=True)
        self._thread.start()

    def on_pulse(self, index: int, host_time_s: float = 0.0) -> None:
        if index < self._n_frames:
            self._pulses.put(index)

    def _grab_loop(self) -> None:
        while True:
            index = self._pulses.get()
            if index is None:
                return
            if self.exhausted:
                continue
            t = time.perf_counter()
            ok = self._cap.grab()
            ok, img = self._cap.retrieve() if ok else (False, None)
            if not ok or img is None:
                log.warning("camera %s: no frame for pulse %d (device gone or end of stream)", self.name, index)
                self.exhausted = True
                continue
            if img.ndim == 3 and img.shape[2] == 3:
                img = img[:, :, ::-1].copy()
            self._frames.put(Frame(camera=self.name, index=index, timestamp_s=t, image=img))

    def get_frame(self, timeout_s: float) -> Frame | None:
        try:
            return self._frames.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        if self._thread is not None:
            self._pulses.put(None)
            self._thread.join(timeout=2)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None
