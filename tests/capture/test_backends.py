"""Camera backends: GenICam feature mapping (no hardware), OpenCV on a video file, sim replay."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.capture.backends.base import Activation, CameraConfig, TriggerMode
from hmdo_geom.capture.backends.genicam import GenICamCamera, apply_features, genicam_features
from hmdo_geom.capture.backends.opencv import OpenCVCamera, parse_source
from hmdo_geom.synth.camera_backend import SimOptions, SimWorld, make_sim_cameras


class _Node:
    def __init__(self, log, name, allowed=None):
        self._log, self._name, self._allowed, self._value = log, name, allowed, None

    @property
    def value(self):
        return self._value

    @value.setter
    def value(self, v):
        if self._allowed is not None and v not in self._allowed:
            raise RuntimeError(f"{v} not in enumeration")
        self._log.append((self._name, v))
        self._value = v


class _NodeMap:
    """A fake GenApi node map holding only the named nodes."""

    def __init__(self, names, enums=None):
        self.log: list = []
        for n in names:
            setattr(self, n, _Node(self.log, n, (enums or {}).get(n)))


SFNC = ["PixelFormat", "AcquisitionMode", "TriggerSelector", "TriggerMode", "TriggerSource", "TriggerActivation",
        "ExposureMode", "ExposureAuto", "ExposureTime", "GainAuto", "Gain"]


def test_hardware_trigger_mapping_order_and_units():
    cfg = CameraConfig(trigger_mode=TriggerMode.HARDWARE, exposure_s=0.0025, trigger_source="Line0",
                       trigger_activation=Activation.RISING, gain_db=3.0, pixel_format="BayerRG8")
    nm = _NodeMap(SFNC)
    applied = apply_features(nm, genicam_features(cfg))
    names = [n for n, _ in nm.log]
    assert names == ["PixelFormat", "AcquisitionMode", "TriggerSelector", "TriggerMode", "TriggerSource",
                     "TriggerActivation", "ExposureMode", "ExposureAuto", "ExposureTime", "GainAuto", "Gain"]
    assert applied["TriggerMode"] == "On" and applied["TriggerSource"] == "Line0"
    assert applied["TriggerActivation"] == "RisingEdge" and applied["ExposureTime"] == pytest.approx(2500.0)
    assert names.index("ExposureAuto") < names.index("ExposureTime")
    assert names.index("TriggerSelector") < names.index("TriggerMode")


def test_software_and_free_run_mapping():
    soft = {f.name: f.value for f in genicam_features(CameraConfig(trigger_mode=TriggerMode.SOFTWARE))}
    assert soft["TriggerMode"] == "On" and soft["TriggerSource"] == "Software" and "TriggerActivation" not in soft
    free = {f.name: f.value for f in genicam_features(CameraConfig(trigger_mode=TriggerMode.FREE_RUN))}
    assert free["TriggerMode"] == "Off" and "TriggerSource" not in free


def test_old_camera_aliases_optional_and_missing_features():
    old = _NodeMap(["AcquisitionMode", "TriggerMode", "TriggerSource", "ExposureTimeAbs"])
    applied = apply_features(old, genicam_features(CameraConfig(exposure_s=0.001)))
    assert applied["ExposureTimeAbs"] == pytest.approx(1000.0) and "TriggerActivation" not in applied
    with pytest.raises(ValueError, match="TriggerSource not found"):
        apply_features(_NodeMap(["AcquisitionMode", "TriggerMode"]), genicam_features(CameraConfig()))
    picky = _NodeMap(SFNC, enums={"TriggerSource": {"Line1", "Software"}})
    with pytest.raises(ValueError, match="cannot set TriggerSource = 'Line0'"):
        apply_features(picky, genicam_features(CameraConfig()), camera="cam_00")


def test_genicam_open_without_producer(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"\.cti"):
        GenICamCamera("cam_00", tmp_path / "missing.cti", "SN1").open()


def test_config_validation():
    with pytest.raises(ValueError, match="exposure_s"):
        CameraConfig(exposure_s=0)
    with pytest.raises(ValueError):
        CameraConfig(trigger_mode="sometimes")


def test_opencv_camera_on_a_video_file(tmp_path):
    import cv2

    path = tmp_path / "cam.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    assert w.isOpened()
    for k in range(6):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:, :, 2] = 40 * k  # red level encodes the frame (BGR)
        w.write(img)
    w.release()
    cam = OpenCVCamera("cam_00", str(path))
    cam.open()
    cam.configure(CameraConfig(trigger_mode=TriggerMode.SOFTWARE))
    cam.arm(8)
    for k in range(8):
        cam.on_pulse(k)
    frames = [f for f in (cam.get_frame(2.0) for _ in range(6)) if f is not None]
    assert cam.get_frame(0.2) is None  # the stream ended: pulses 6 and 7 have no frame
    cam.close()
    assert [f.index for f in frames] == list(range(6))
    red = [float(f.image[:, :, 0].mean()) for f in frames]  # RGB now
    assert np.allclose(red, 40 * np.arange(6), atol=4)
    assert np.all(np.diff([f.timestamp_s for f in frames]) >= 0)
    assert parse_source("0") == 0 and parse_source("/dev/video2") == "/dev/video2"
    with pytest.raises(FileNotFoundError, match="cannot open"):
        OpenCVCamera("x", str(tmp_path / "none.avi")).open()


def test_sim_replay_of_a_folder(tmp_path, sim_world):
    from hmdo_geom.fileio import write_png

    rig = sim_world.rig.subset(sim_world.rig.names[:2])
    for ci, name in enumerate(rig.names):
        for k in range(3):
            write_png(tmp_path / "cams" / name / f"{k:06d}.png", sim_world.image(k, ci))
    cams = make_sim_cameras(rig, SimOptions(replay=tmp_path))
    for c in cams:
        c.open()
        c.arm(5)
    for k in range(5):
        for c in cams:
            c.on_pulse(k)
    got = [[c.get_frame(1.0) for _ in range(5)] for c in cams]
    for ci, frames in enumerate(got):
        assert [f.index for f in frames] == list(range(5))
        np.testing.assert_array_equal(frames[4].image, sim_world.image(1, ci))  # cycled: 4 % 3
    with pytest.raises(FileNotFoundError, match="no images to replay"):
        SimWorld(sim_world.rig, SimOptions(replay=tmp_path / "empty")).prepare(2)
    with pytest.raises(ValueError, match="unknown cameras"):
        make_sim_cameras(rig, SimOptions(replay=tmp_path), stop_after={"cam_99": 1})


def test_genicam_without_harvesters_names_the_extra(tmp_path, monkeypatch):
    import sys

    cti = tmp_path / "vendor.cti"
    cti.write_bytes(b"\0")
    monkeypatch.setitem(sys.modules, "harvesters", None)  # as if not installed
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    with pytest.raises(ValueError, match="pip install harvesters"):
        GenICamCamera("cam_00", cti, "SN1").open()
