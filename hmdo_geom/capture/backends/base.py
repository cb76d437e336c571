"""The camera backend interface shared by ``sim``, ``opencv`` and ``genicam``.

A backend is one camera. The recorder drives it as: ``open`` → ``configure(CameraConfig)`` →
``arm(n_frames)`` → ``on_pulse(index)`` per trigger pulse (a no-op for hardware-triggered cameras, which
see the electrical pulse themselves) while ``get_frame`` hands out :class:`Frame` s → ``download``
(frames cached onboard, when the camera has a buffer) → ``close``.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np


class TriggerMode(StrEnum):
    """How a camera starts an exposure."""

    HARDWARE = "hardware"   # an edge on an input line (the paper's rig)
    SOFTWARE = "software"   # the host asks for each frame
    FREE_RUN = "free_run"   # the camera's own clock (unsynchronised)


class Activation(StrEnum):
    RISING = "RisingEdge"
    FALLING = "FallingEdge"


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """Acquisition settings.

    Attributes
    ----------
    trigger_mode : TriggerMode
    exposure_s : float, seconds (the paper's rig at 110 fps leaves < 9 ms)
    trigger_source : str, the input line wired to the generator (GenICam name, e.g. ``Line0``)
    trigger_activation : Activation
    gain_db : float or None, None leaves the camera's gain
    pixel_format : str or None, GenICam pixel format (``Mono8``, ``BayerRG8``), None leaves it
    """

    trigger_mode: TriggerMode = TriggerMode.HARDWARE
    exposure_s: float = 0.004
    trigger_source: str = "Line0"
    trigger_activation: Activation = Activation.RISING
    gain_db: float | None = None
    pixel_format: str | None = None

    def __post_init__(self) -> None:
        if not 0 < self.exposure_s <= 10:
            raise ValueError(f"exposure_s: expected (0, 10] seconds, got {self.exposure_s}")
        TriggerMode(self.trigger_mode)
        Activation(self.trigger_activation)


@dataclass(frozen=True, kw_only=True, eq=False)
class Frame:
    """One captured image.

    Attributes
    ----------
    camera : str, camera name
    index : int, trigger pulse (frame) index, 0-based
    timestamp_s : float, seconds on the camera's clock (``time.perf_counter`` for sim/opencv)
    image : (H, W, 3) RGB or (H, W) uint8/uint16 array
    """

    camera: str
    index: int
    timestamp_s: float
    image: np.ndarray


class CameraBackend(abc.ABC):
    """One camera. Subclasses set ``name``, ``serial`` and ``kind``."""

    kind = "abstract"
    #: True when frames stay in the camera's memory during the take and come out in :meth:`download`
    onboard_buffer = False

    def __init__(self, name: str, serial: str = "") -> None:
        self.name = name
        self.serial = serial or name
        self.config = CameraConfig()

    @abc.abstractmethod
    def open(self) -> None:
        """Connect to the camera (raises ValueError/FileNotFoundError naming it when absent)."""

    def configure(self, config: CameraConfig) -> None:
        self.config = config

    @abc.abstractmethod
    def arm(self, n_frames: int) -> None:
        """Get ready for ``n_frames`` triggers."""

    def on_pulse(self, index: int, host_time_s: float) -> None:  # noqa: B027 (hardware triggers need nothing)
        """Trigger pulse ``index`` fired at ``host_time_s`` (``time.perf_counter`` seconds).

        Called from the trigger thread, once per pulse for every camera: must not block.
        """

    @abc.abstractmethod
    def get_frame(self, timeout_s: float) -> Frame | None:
        """The next captured frame, or None when none arrived within ``timeout_s`` seconds."""

    def download(self) -> list[Frame]:
        """Frames cached onboard, fetched after the capture (empty for streaming cameras)."""
        return []

    @abc.abstractmethod
    def close(self) -> None:
        """Release the camera (idempotent)."""

    def describe(self) -> dict:
        return {"name": self.name, "serial": self.serial, "backend": self.kind}


class CameraBackendPlugin(Protocol):
    """A plug-in camera backend (entry-point group ``hmdo_geom.camera_backends``, :mod:`hmdo_geom.plugins`).

    Attributes
    ----------
    options_type : the backend's ``*Options`` dataclass (its defaults are the command line's)
    """

    options_type: type

    def make_cameras(self, rig, options: object | None = None, *, stop_after: dict[str, int] | None = None,
                     onboard_buffer: bool = False,
                     progress: Callable[[int, int], None] | None = None) -> list[CameraBackend]:
        """One camera per camera of ``rig`` (:class:`hmdo_geom.rig.Rig`), in the rig's order.

        ``stop_after``: {camera name: frames it delivers} (fault injection); ``onboard_buffer``: cameras
        cache the take and hand it over in :meth:`CameraBackend.download`; ``progress(done, total)`` while
        the cameras prepare their frames.
        """
