"""HMDO-geom: markerless multi-view capture and reconstruction of hands manipulating deformable objects.

Implements the system of "HMDO: Markerless Multi-view Hand Manipulation Capture with Deformable
Objects". Units are metres and radians; cameras follow OpenCV (see :mod:`hmdo_geom.conventions`).
"""

__version__ = "0.1.0"
