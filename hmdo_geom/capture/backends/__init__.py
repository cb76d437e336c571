"""Camera backends behind one interface (:class:`CameraBackend`): ``sim``, ``opencv``, ``genicam``.

``sim`` (the synthetic studio's cameras) is a plug-in: :mod:`hmdo_geom.synth.camera_backend` registers it
in the entry-point group ``hmdo_geom.camera_backends`` (:func:`hmdo_geom.plugins.load_plugin`).
"""

from hmdo_geom.capture.backends.base import Activation, CameraBackend, CameraConfig, Frame, TriggerMode

BACKENDS = ("sim", "opencv", "genicam")

__all__ = ["BACKENDS", "Activation", "CameraBackend", "CameraConfig", "Frame", "TriggerMode"]
