"""Camera backends behind one interface (:class:`CameraBackend`): ``sim``, ``opencv``, ``genicam``."""

from hmdo_geom.capture.backends.base import Activation, CameraBackend, CameraConfig, Frame, TriggerMode

BACKENDS = ("sim", "opencv", "genicam")

__all__ = ["BACKENDS", "Activation", "CameraBackend", "CameraConfig", "Frame", "TriggerMode"]
