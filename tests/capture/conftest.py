"""A 10-camera synthetic world at 1/16 scale (128×96), rendered once for every capture test."""

from __future__ import annotations

import pytest

from hmdo_geom.synth.camera_backend import SimCamera, SimOptions, SimWorld

N_FRAMES = 8


@pytest.fixture(scope="session")
def sim_world():
    from hmdo_geom.synth.rig import make_rig

    world = SimWorld(make_rig(), SimOptions(scale=0.0625, fps=40.0, seed=3))
    world.prepare(N_FRAMES)
    return world


@pytest.fixture
def sim_cameras(sim_world):
    def make(stop_after: dict | None = None, onboard_buffer: bool = False):
        stop_after = stop_after or {}
        return [SimCamera(sim_world, i, stop_after=stop_after.get(n), onboard_buffer=onboard_buffer)
                for i, n in enumerate(sim_world.rig.names)]
    return make
