"""``genicam`` cameras: industrial cameras through ``harvesters`` and the vendor's GenTL producer (.cti).

The camera is put in hardware-trigger mode (one exposure per rising edge on ``Line0``, the input
wired to the signal generator), so ``on_pulse`` does nothing: the generator's cable triggers it.
:func:`genicam_features` turns a :class:`CameraConfig` into the ordered SFNC feature writes and
:func:`apply_features` performs them on any node map (tested with a fake one, no hardware needed);
older cameras' names (``ExposureTimeAbs``) are tried when the SFNC name is absent.

``harvesters`` is an optional dependency, imported lazily (``pip install harvesters``; extra
``capture``), and the GenTL producer comes from the camera vendor.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.capture.backends.base import CameraBackend, CameraConfig, Frame, TriggerMode

log = logging.getLogger(__name__)

#: Alternative node names tried, in order, when the SFNC name is missing (pre-SFNC-2 cameras).
ALIASES = {"ExposureTime": ("ExposureTimeAbs", "ExposureTimeRaw"), "Gain": ("GainAbs", "GainRaw")}


@dataclass(frozen=True, kw_only=True)
class Feature:
    """One GenICam feature write: node ``name`` := ``value``; ``required`` ones must exist."""

    name: str
    value: object
    required: bool = True


def genicam_features(config: CameraConfig) -> list[Feature]:
    """The ordered feature writes that put a camera in ``config``'s acquisition mode.

    Order matters in GenICam: the trigger is configured with acquisition stopped, the selector
    before what it selects, and ``ExposureAuto`` off before ``ExposureTime`` is writable.

    Returns
    -------
    list of Feature; ``ExposureTime`` in microseconds (SFNC unit).
    """
    feats = [Feature(name="AcquisitionMode", value="Continuous"),
             Feature(name="TriggerSelector", value="FrameStart", required=False)]
    mode = TriggerMode(config.trigger_mode)
    if mode is TriggerMode.FREE_RUN:
        feats.append(Feature(name="TriggerMode", value="Off"))
    else:
        feats.append(Feature(name="TriggerMode", value="On"))
        if mode is TriggerMode.HARDWARE:
            feats.append(Feature(name="TriggerSource", value=config.trigger_source))
            feats.append(Feature(name="TriggerActivation", value=str(config.trigger_activation), required=False))
        else:
            feats.append(Feature(name="TriggerSource", value="Software"))
    feats.append(Feature(name="ExposureMode", value="Timed", required=False))
    feats.append(Feature(name="ExposureAuto", value="Off", required=False))
    feats.append(Feature(name="ExposureTime", value=float(config.exposure_s * 1e6)))
    if config.gain_db is not None:
        feats.append(Feature(name="GainAuto", value="Off", required=False))
        feats.append(Feature(name="Gain", value=float(config.gain_db)))
    if config.pixel_format is not None:
        feats.insert(0, Feature(name="PixelFormat", value=config.pixel_format))
    return feats


def apply_features(node_map, features: list[Feature], *, camera: str = "camera") -> dict[str, object]:
    """Write ``features`` to a GenICam node map (``node_map.<Name>.value = v``).

    Returns
    -------
    dict node name actually written -> value read back; optional features the camera lacks are
    skipped (logged). A missing required feature or a rejected write raises ValueError naming it.
    """
    applied: dict[str, object] = {}
    for feat in features:
        node = None
        for name in (feat.name, *ALIASES.get(feat.name, ())):
            node = getattr(node_map, name, None)
            if node is not None:
                break
        if node is None:
            if feat.required:
                raise ValueError(f"{camera}: GenICam feature {feat.name} not found (expected an SFNC camera)")
            log.debug("%s: optional feature %s absent", camera, feat.name)
            continue
        try:
            node.value = feat.value
        except Exception as exc:  # GenApi raises its own exception types
            raise ValueError(f"{camera}: cannot set {name} = {feat.value!r} ({exc})") from None
        applied[name] = getattr(node, "value", feat.value)
    return applied


def _harvester():
    try:
        from harvesters.core import Harvester
    except ImportError:
        raise ValueError("the genicam backend needs harvesters: pip install harvesters "
                         "(extra 'capture') and the camera vendor's GenTL producer (.cti)") from None
    return Harvester


class GenICamCamera(CameraBackend):
    """A GenICam camera (GigE Vision / USB3 Vision) in hardware-trigger mode.

    Parameters
    ----------
    name : camera name (the rig's)
    cti : path of the GenTL producer
    serial : the camera's serial number (selects the device)
    harvester : an existing ``Harvester`` to share between cameras (optional)
    """

    kind = "genicam"

    def __init__(self, name: str, cti: str | Path, serial: str, *, harvester=None) -> None:
        super().__init__(name, serial=serial)
        self.cti = Path(cti)
        self._h = harvester
        self._own_h = harvester is None
        self._ia = None
        self._count = 0
        self._n_frames = 0
        self.applied: dict[str, object] = {}

    def open(self) -> None:
        if self._ia is not None:
            return
        if self._h is None:
            if not self.cti.is_file():
                raise FileNotFoundError(f"{self.cti}: no GenTL producer (.cti) file")
            self._h = _harvester()()
            self._h.add_file(str(self.cti))
            self._h.update()
        try:
            self._ia = self._h.create({"serial_number": self.serial})
        except Exception as exc:
            raise ValueError(f"camera {self.name}: no GenICam device with serial {self.serial!r} ({exc})") from None

    def configure(self, config: CameraConfig) -> None:
        super().configure(config)
        self.applied = apply_features(self._ia.remote_device.node_map, genicam_features(config), camera=self.name)

    def arm(self, n_frames: int) -> None:
        self._n_frames = n_frames
        self._count = 0
        self._ia.start()

    def get_frame(self, timeout_s: float) -> Frame | None:
        if self._ia is None or self._count >= self._n_frames:
            time.sleep(timeout_s)
            return None
        try:
            buffer = self._ia.fetch(timeout=timeout_s)
        except Exception:  # harvesters raises a TimeoutException on no frame
            return None
        with buffer:
            comp = buffer.payload.components[0]
            img = np.array(comp.data, copy=True).reshape(comp.height, comp.width, -1).squeeze()
            ts_ns = getattr(buffer, "timestamp_ns", None)
            ts = ts_ns * 1e-9 if ts_ns is not None else time.perf_counter()
        frame = Frame(camera=self.name, index=self._count, timestamp_s=ts, image=img)
        self._count += 1
        return frame

    def close(self) -> None:
        if self._ia is not None:
            try:
                self._ia.stop()
            finally:
                self._ia.destroy()
                self._ia = None
        if self._own_h and self._h is not None:
            self._h.reset()
            self._h = None
