"""``sim`` cameras: the synthetic world (or a folder of images) released frame by frame on each pulse.

A camera-backend plug-in of the synthetic studio (:data:`SIM_BACKEND`, entry point ``sim`` of the group
``hmdo_geom.camera_backends``): ``hmdo capture record --cameras sim`` reaches it through
:func:`hmdo_geom.plugins.load_plugin`, so the capture stage never imports :mod:`hmdo_geom.synth`.

A :class:`SimWorld` renders the whole sequence once when armed (``RigRenderer`` on a procedural doll
moving with :func:`hmdo_geom.synth.session.object_trajectory`): the stand-in for sensor content, so
a pulse only hands out a ready image and the timing stays that of the trigger. With ``replay`` set,
the frames come from ``<replay>/cams/<camera>/*.png|jpg`` (or ``<replay>/<camera>/``, or one image
``<replay>/<camera>.png``: a folder of background plates) instead, cycled when shorter than the capture.
Each :class:`SimCamera` stamps a frame with the pulse's edge time, as a hardware-triggered camera latches
its clock at exposure start (``timestamp_source="trigger"``, the default): the simulated cameras are
perfectly synchronous, so the audit's skew and camera-vs-pulse residual are zero and the trigger log
carries the trigger's own timing. With ``timestamp_source="host"`` a camera stamps the host time the
pulse reached it instead (a camera timestamping frames on arrival): the audit then measures host-side
jitter against the trigger log.

With ``onboard_buffer=True`` a camera keeps its frames in memory during the take and hands them over
in :meth:`SimCamera.download` afterwards, as the paper's cameras cached theirs.

Fault injection: ``SimCamera(stop_after=k)`` delivers only the first ``k`` frames, then goes quiet.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.capture.backends.base import CameraBackend, Frame
from hmdo_geom.capture.recorder import TimestampSource
from hmdo_geom.rig import Rig

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SimOptions:
    """What the simulated cameras see.

    Attributes
    ----------
    scale : float, image size relative to the rig's (0.0625: 2048×1536 → 128×96)
    kind : str, doll kind (:data:`hmdo_geom.synth.dolls.DOLL_KINDS`)
    doll_vertices : int, target vertices of the doll
    seed : int
    fps : float, the motion's frame rate (the capture rate)
    replay : Path or None, a folder to replay instead of rendering
    timestamp_source : str, the cameras' clock (:class:`hmdo_geom.capture.recorder.TimestampSource`):
        "trigger" (the pulse's edge time) or "host" (the host time the pulse arrived)
    """

    scale: float = 0.0625
    kind: str = "tiger"
    doll_vertices: int = 6000
    seed: int = 0
    fps: float = 30.0
    replay: Path | None = None
    timestamp_source: str = TimestampSource.TRIGGER

    def __post_init__(self) -> None:
        _check_source(self.timestamp_source)


def _check_source(source: str) -> None:
    if source not in (TimestampSource.TRIGGER, TimestampSource.HOST):
        raise ValueError(f"timestamp_source: expected 'trigger' or 'host', got {source!r}")


class SimWorld:
    """The frames every simulated camera will release; rendered (or loaded) once, shared by all."""

    def __init__(self, rig: Rig, options: SimOptions | None = None,
                 progress: Callable[[int, int], None] | None = None) -> None:
        self.rig = rig
        self.options = options or SimOptions()
        self.progress = progress
        self._frames: list[list[np.ndarray]] = []  # [frame][camera]
        self._lock = threading.Lock()

    @property
    def n_prepared(self) -> int:
        return len(self._frames)

    def prepare(self, n_frames: int) -> None:
        """Render or load ``n_frames`` frames for every camera (idempotent; thread-safe)."""
        with self._lock:
            if len(self._frames) >= n_frames:
                return
            if self.options.replay is not None:
                self._load_replay(n_frames)
            else:
                self._render(n_frames)

    def image(self, frame: int, camera: int) -> np.ndarray:
        return self._frames[frame % len(self._frames)][camera]

    def _render(self, n_frames: int) -> None:
        # the doll generator and renderer load libigl and Open3D: only when a world is rendered, not when
        # `hmdo` builds its parser (which reads this module's option defaults)
        from hmdo_geom.synth.dolls import make_doll
        from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
        from hmdo_geom.synth.session import object_trajectory

        o = self.options
        doll = make_doll(o.kind, seed=o.seed, target_vertices=o.doll_vertices)
        renderer = RigRenderer(self.rig, RenderOptions(scale=o.scale, seed=o.seed))
        poses = object_trajectory(n_frames, fps=o.fps, seed=o.seed)
        self._frames = []
        for k, pose in enumerate(poses):
            views = renderer.render([SceneBody(mesh=doll, world_from_body=pose)], frame=k)
            self._frames.append([v.color for v in views])
            if self.progress is not None:
                self.progress(k + 1, n_frames)
        log.info("sim world: rendered %d frames × %d cameras at scale %g", n_frames, len(self.rig), o.scale)

    def _load_replay(self, n_frames: int) -> None:
        from hmdo_geom.dataset import IMAGE_EXTS
        from hmdo_geom.fileio import read_image

        root = Path(self.options.replay)
        base = root / "cams" if (root / "cams").is_dir() else root
        per_cam = []
        for name in self.rig.names:
            folder = base / name
            files = sorted(p for p in folder.glob("*") if p.suffix.lower() in IMAGE_EXTS) if folder.is_dir() else []
            if not files:  # a folder of one image per camera (background plates: <camera>.png)
                files = [p for p in (base / f"{name}{e}" for e in sorted(IMAGE_EXTS)) if p.is_file()][:1]
            if not files:
                raise FileNotFoundError(f"{folder}: no images to replay for camera {name!r}")
            per_cam.append(files)
        n_src = min(len(f) for f in per_cam)
        self._frames = [[read_image(files[k % n_src]) for files in per_cam] for k in range(min(n_frames, n_src))]
        log.info("sim world: replaying %d frames per camera from %s", len(self._frames), base)


class SimCamera(CameraBackend):
    """One simulated, hardware-triggered camera of a :class:`SimWorld`.

    Parameters
    ----------
    world : SimWorld
    index : int, camera index in the world's rig
    stop_after : int or None, fault injection: deliver only this many frames
    onboard_buffer : bool, cache frames in the camera and release them in :meth:`download`
    timestamp_source : str or None, "trigger" or "host" (see the module); None: the world's options'
    """

    kind = "sim"

    def __init__(self, world: SimWorld, index: int, *, stop_after: int | None = None,
                 onboard_buffer: bool = False, timestamp_source: str | None = None) -> None:
        super().__init__(world.rig.names[index], serial=f"SIM{index:04d}")
        self.timestamp_source = TimestampSource(timestamp_source or world.options.timestamp_source)
        _check_source(self.timestamp_source)
        self.world = world
        self.index = index
        self.stop_after = stop_after
        self.onboard_buffer = onboard_buffer
        self._onboard: list[Frame] = []
        self._queue: queue.Queue[Frame] = queue.Queue()
        self._n_frames = 0
        self._delivered = 0
        self._open = False

    def open(self) -> None:
        self._open = True

    def arm(self, n_frames: int) -> None:
        if not self._open:
            raise ValueError(f"camera {self.name}: arm() before open()")
        self.world.prepare(n_frames)
        self._n_frames = n_frames
        self._delivered = 0
        self._onboard = []

    def on_pulse(self, index: int, host_time_s: float | None = None) -> None:
        """Release frame ``index``, stamped with the pulse's edge time ``host_time_s`` (``perf_counter``
        seconds; now, when not given), or with now when the camera stamps host time."""
        host = self.timestamp_source == TimestampSource.HOST or host_time_s is None
        t = time.perf_counter() if host else host_time_s
        if not self._open or index >= self._n_frames:
            return
        if self.stop_after is not None and self._delivered >= self.stop_after:
            return
        self._delivered += 1
        frame = Frame(camera=self.name, index=index, timestamp_s=t, image=self.world.image(index, self.index))
        (self._onboard.append if self.onboard_buffer else self._queue.put)(frame)

    def download(self) -> list[Frame]:
        frames, self._onboard = self._onboard, []
        return frames

    def get_frame(self, timeout_s: float) -> Frame | None:
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        self._open = False


def make_sim_cameras(rig: Rig, options: SimOptions | None = None, *, stop_after: dict[str, int] | None = None,
                     onboard_buffer: bool = False,
                     progress: Callable[[int, int], None] | None = None) -> list[SimCamera]:
    """One :class:`SimCamera` per rig camera sharing one world; ``stop_after``: {camera name: frames}."""
    world = SimWorld(rig, options, progress)
    stop_after = stop_after or {}
    unknown = set(stop_after) - set(rig.names)
    if unknown:
        raise ValueError(f"stop_after: unknown cameras {sorted(unknown)}; rig has {rig.names}")
    return [SimCamera(world, i, stop_after=stop_after.get(n), onboard_buffer=onboard_buffer)
            for i, n in enumerate(rig.names)]


@dataclass(frozen=True)
class SimBackend:
    """The ``sim`` camera-backend plug-in (:class:`hmdo_geom.capture.backends.base.CameraBackendPlugin`)."""

    options_type: type = SimOptions

    def make_cameras(self, rig: Rig, options: SimOptions | None = None, *, stop_after: dict[str, int] | None = None,
                     onboard_buffer: bool = False,
                     progress: Callable[[int, int], None] | None = None) -> list[SimCamera]:
        """:func:`make_sim_cameras`."""
        return make_sim_cameras(rig, options, stop_after=stop_after, onboard_buffer=onboard_buffer, progress=progress)


#: the entry point ``sim`` of ``hmdo_geom.camera_backends`` (pyproject.toml)
SIM_BACKEND = SimBackend()

__all__ = ["SIM_BACKEND", "SimBackend", "SimCamera", "SimOptions", "SimWorld", "make_sim_cameras"]
