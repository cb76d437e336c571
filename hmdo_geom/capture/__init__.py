"""Serial-triggered multi-camera capture (paper §3.1): trigger protocol and client, device emulator,
camera backends, recorder and audit.

The paper's rig fires 10 industrial cameras from a signal generator configured over Bluetooth
serial; here :mod:`~hmdo_geom.capture.protocol` defines the generator's line protocol,
:mod:`~hmdo_geom.capture.client` drives it over any pyserial port, :mod:`~hmdo_geom.capture.emulator`
emulates it on a pty, :mod:`~hmdo_geom.capture.backends` holds the cameras (``sim``, ``opencv``,
``genicam``), :mod:`~hmdo_geom.capture.recorder` writes a session and :mod:`~hmdo_geom.capture.audit`
proves it complete and synchronous.
"""

from hmdo_geom.capture.audit import AuditOptions, AuditReport, audit_session, format_report
from hmdo_geom.capture.client import (
    ClientOptions,
    DeviceError,
    DisconnectedError,
    GarbageReplyError,
    NoDeviceError,
    NoReplyError,
    TriggerClient,
    TriggerError,
    WrongDeviceError,
)
from hmdo_geom.capture.emulator import DeviceLogic, EmulatorOptions, TriggerEmulator
from hmdo_geom.capture.recorder import FrameWriter, ImageFormat, RecordOptions, RecordResult, record_session

__all__ = [
    "AuditOptions", "AuditReport", "ClientOptions", "DeviceError", "DeviceLogic", "DisconnectedError",
    "EmulatorOptions", "FrameWriter", "GarbageReplyError", "ImageFormat", "NoDeviceError", "NoReplyError",
    "RecordOptions", "RecordResult", "TriggerClient", "TriggerEmulator", "TriggerError", "WrongDeviceError",
    "audit_session", "format_report", "record_session",
]
