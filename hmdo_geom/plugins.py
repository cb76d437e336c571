"""Plug-ins registered through Python entry points: what a stage can use without importing its provider.

A stage names a plug-in group and a name; the package that provides the plug-in registers it in its
``pyproject.toml``. The synthetic studio (:mod:`hmdo_geom.synth`) sits above the reconstruction stages, so
its simulated 2D keypoint detector and its simulated cameras reach ``hmdo hand detect``, ``hmdo reconstruct``
and ``hmdo capture record`` this way (CONVENTIONS 15)::

    [project.entry-points."hmdo_geom.keypoint_detectors"]
    simulated = "hmdo_geom.synth.keypoints:SIMULATED_DETECTOR"

    [project.entry-points."hmdo_geom.camera_backends"]
    sim = "hmdo_geom.synth.camera_backend:SIM_BACKEND"

Entry points are read from the installed package's metadata: after editing them, reinstall
(``pip install -e .``; the Makefile does it when ``pyproject.toml`` changes).
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

#: 2D hand keypoint detectors run on a whole session (``hmdo hand detect --backend NAME``,
#: ``hmdo reconstruct --detector NAME``); see :class:`hmdo_geom.hand.detect.base.SessionDetector`
KEYPOINT_DETECTORS = "hmdo_geom.keypoint_detectors"
#: camera backends built from a rig (``hmdo capture record --cameras NAME``);
#: see :class:`hmdo_geom.capture.backends.base.CameraBackendPlugin`
CAMERA_BACKENDS = "hmdo_geom.camera_backends"

__all__ = ["CAMERA_BACKENDS", "KEYPOINT_DETECTORS", "load_plugin", "plugin_names"]


def _entry_points(group: str) -> dict[str, EntryPoint]:
    """The group's entry points by name (the first of a name wins: an editable install may list one twice)."""
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=group):
        found.setdefault(ep.name, ep)
    return found


def plugin_names(group: str) -> tuple[str, ...]:
    """Names of the plug-ins installed in ``group``, sorted (empty when none is registered)."""
    return tuple(sorted(_entry_points(group)))


def load_plugin(group: str, name: str) -> object:
    """The object the entry point ``name`` of ``group`` names (imported now).

    Raises
    ------
    ValueError
        One line naming the group, the name and the installed choices; with none installed, how to
        register them (``pip install -e .``).
    """
    found = _entry_points(group)
    if name not in found:
        if not found:
            raise ValueError(f"plug-in {name!r}: the entry-point group {group!r} is empty (no plug-in registered); "
                             "reinstall hmdo-geom (`pip install -e .`) to register its plug-ins")
        raise ValueError(f"plug-in {name!r}: not in entry-point group {group!r}; installed: {', '.join(sorted(found))}")
    return found[name].load()
