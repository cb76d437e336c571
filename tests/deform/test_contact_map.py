"""Contact-deformation map files: npz values, coloured PLY readable by load_mesh, PNG with a colour bar."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hmdo_geom.camera import Camera
from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.deform.contact_map import colorize, contact_views, read_contact_map, write_contact_map
from hmdo_geom.fileio import read_image
from hmdo_geom.mesh.io import load_mesh
from hmdo_geom.mesh.primitives import icosphere
from hmdo_geom.transforms import look_at


@pytest.fixture(scope="module")
def dented():
    """A sphere and the same sphere with a 4 mm Gaussian dent at +x."""
    sphere = icosphere(0.05, 3)
    v = sphere.vertices
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    g = 0.004 * np.exp(-(np.linalg.norm(v - [0.05, 0, 0], axis=1) / 0.01) ** 2)
    return sphere, v, v - g[:, None] * n


def test_files_and_values(tmp_path, dented):
    sphere, rigid, deformed = dented
    out = write_contact_map(tmp_path, 3, sphere, rigid, deformed)
    layout = SequenceLayout(tmp_path)
    for ext in (".npz", ".ply", ".png"):
        assert layout.contact(3, ext).is_file()
    assert not list((tmp_path / "contact").glob(".*"))  # no temporary files left behind
    with np.load(layout.contact(3)) as z:
        np.testing.assert_allclose(z["displacement_mm"], (deformed - rigid) * 1000)
        np.testing.assert_allclose(z["magnitude_mm"], np.linalg.norm(deformed - rigid, axis=1) * 1000)
        np.testing.assert_allclose(z["range_mm"], [0.0, 5.0])  # 4 mm rounded up to 5
        assert str(z["colormap"]) == "turbo"
    assert out["max_mm"] == pytest.approx(4.0, rel=1e-6) and out["range_mm"] == [0.0, 5.0]
    back = read_contact_map(tmp_path, 3)
    np.testing.assert_allclose(back["displacement_mm"], (deformed - rigid) * 1000)
    assert back["colormap"] == "turbo"
    with pytest.raises(FileNotFoundError, match="000004.npz"):
        read_contact_map(tmp_path, 4)

    mesh = load_mesh(layout.contact(3, ".ply"))
    np.testing.assert_allclose(mesh.vertices, deformed)
    np.testing.assert_array_equal(mesh.faces, sphere.faces)
    mag = np.linalg.norm(deformed - rigid, axis=1) * 1000
    np.testing.assert_array_equal(mesh.vertex_colors, colorize(mag, (0.0, 5.0)))
    far = int(np.argmin(mag))
    assert not np.array_equal(mesh.vertex_colors[far], mesh.vertex_colors[int(np.argmax(mag))])

    img = read_image(layout.contact(3, ".png"))
    assert img.ndim == 3 and img.shape[0] == 400 and img.shape[1] > 2 * 480
    # the dent faces the first virtual camera: its hottest colour shows up in the rendering
    hot = colorize(np.array([4.0]), (0.0, 5.0))[0].astype(int)
    render = img[:, :480].astype(int)
    close = np.abs(render - hot).sum(axis=2) < 60
    assert close.sum() > 20
    # the colour bar (right edge) spans the colormap from 0 at the bottom to 5 mm at the top
    bar = img[:, -90:].astype(int)
    top_colour, bottom_colour = colorize(np.array([5.0, 0.0]), (0.0, 5.0)).astype(int)
    assert (np.abs(bar - top_colour).sum(axis=2) < 30).sum() > 50
    assert (np.abs(bar - bottom_colour).sum(axis=2) < 30).sum() > 50


def test_given_cameras_and_fixed_range(tmp_path, dented):
    sphere, rigid, deformed = dented
    R, t = look_at(np.array([0.4, 0.0, 0.0]), np.zeros(3))
    facing = Camera(name="facing", size_wh=(320, 240), K=[[300, 0, 159.5], [0, 300, 119.5], [0, 0, 1]], R=R, t=t)
    R2, t2 = look_at(np.array([-0.4, 0.0, 0.0]), np.zeros(3))
    behind = dataclasses.replace(facing, name="behind", R=R2, t=t2)
    R3, t3 = look_at(np.array([0.4, 0.0, 0.0]), np.array([0.8, 0.0, 0.0]))
    away = Camera(name="away", size_wh=(320, 240), K=facing.K, R=R3, t=t3)
    out = write_contact_map(SequenceLayout(tmp_path), 0, sphere, rigid, deformed,
                            cameras=[behind, away, facing], vmax_mm=10.0, n_views=1)
    assert out["views"] == ["facing"]  # best facing the dent; the one looking away is never chosen
    assert out["range_mm"] == [0.0, 10.0]
    img = read_image(out["png"])
    assert img.shape[0] == 240
    views = contact_views(sphere.copy_with(vertices=deformed), np.linalg.norm(deformed - rigid, axis=1),
                          cameras=[behind, away, facing])
    assert [c.name for c in views] == ["facing", "behind"]


def test_no_deformation_and_bad_input(tmp_path, dented):
    sphere, rigid, _ = dented
    out = write_contact_map(tmp_path, 1, sphere, rigid, rigid)
    assert out["max_mm"] == 0.0 and out["n_displaced"] == 0 and out["range_mm"] == [0.0, 1.0]
    assert read_image(out["png"]).shape[0] == 400
    with pytest.raises(ValueError, match=r"deformed: expected shape \(642, 3\)"):
        write_contact_map(tmp_path, 1, sphere, rigid, rigid[:-1])
    with pytest.raises(ValueError, match="colormap"):
        write_contact_map(tmp_path, 1, sphere, rigid, rigid, colormap="rainbowish")
    with pytest.raises(ValueError, match="frame"):
        write_contact_map(tmp_path, -1, sphere, rigid, rigid)


def test_render_casts_only_around_the_mesh_and_matches_a_full_cast(dented):
    """The rendering casts rays around the projected mesh only; every pixel equals a cast of the whole image."""
    from hmdo_geom.deform.contact_map import render_magnitude
    from hmdo_geom.mesh.rays import RayCaster
    from hmdo_geom.metrics import camera_rays

    sphere, rigid, deformed = dented
    mesh = sphere.copy_with(vertices=deformed)
    mag = np.linalg.norm(deformed - rigid, axis=1) * 1000
    R, t = look_at(np.array([0.3, 0.05, 0.02]), np.zeros(3))
    cam = Camera(name="c", K=np.array([[300.0, 0, 80], [0, 300, 60], [0, 0, 1]]), dist=np.zeros(5),
                 size_wh=(160, 120), R=R, t=t)
    img = render_magnitude(mesh, mag, cam, (0.0, 5.0))
    # the lens distortion is left out of the picture (a pinhole rendering)
    bent = dataclasses.replace(cam, dist=np.array([-0.3, 0.1, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(render_magnitude(mesh, mag, bent, (0.0, 5.0)), img)
    d = camera_rays(cam)
    dirs = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ cam.R.astype(np.float32)
    hit = RayCaster(mesh).cast(cam.center[None], dirs).hit.reshape(120, 160)
    assert 0.05 < hit.mean() < 0.9  # the sphere fills part of the view
    np.testing.assert_array_equal(np.any(img != 255, axis=2), hit)
    assert np.all(img[~hit] == 255)
