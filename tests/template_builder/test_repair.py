"""Repair into valid templates: shared real meshes, analytic genus reduction, the checker itself."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.mesh.topology import topology_report
from hmdo_geom.mesh.trimesh import TriMesh
from template_builder.repair import RepairOptions, check_template, repair_mesh
from template_builder.report import build_report, surface_distances


def torus(R: float = 0.05, r: float = 0.02, n: int = 48, m: int = 24) -> TriMesh:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(0, 2 * np.pi, m, endpoint=False),
                       indexing="ij")
    x = (R + r * np.cos(v)) * np.cos(u)
    y = (R + r * np.cos(v)) * np.sin(u)
    z = r * np.sin(v)
    verts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange(n * m).reshape(n, m)
    a, b = idx, np.roll(idx, -1, axis=0)
    c, d = np.roll(b, -1, axis=1), np.roll(a, -1, axis=1)
    f = np.concatenate([np.stack([a.ravel(), b.ravel(), c.ravel()], 1), np.stack([a.ravel(), c.ravel(), d.ravel()], 1)])
    return TriMesh(vertices=verts, faces=f.astype(np.int64))


@pytest.mark.parametrize("name", ["cow.off", "camelhead.off", "plane_holes.obj", "halftunnel.off"])
def test_shared_meshes_become_valid_templates(shared_data, name):
    from hmdo_geom.mesh.io import load_mesh

    mesh = load_mesh(shared_data / "meshes" / name)
    res = repair_mesh(mesh, RepairOptions(target_vertices=3000))
    assert res.valid, res.check.problems
    rep = topology_report(res.mesh)
    assert rep.n_components == 1 and rep.is_watertight and rep.genus == 0 and rep.volume > 0
    assert 2000 <= rep.n_vertices <= 4000
    # Only cleaning and hole filling: the input surface moved by well under 0.5 % of the diagonal.
    d = surface_distances(res.mesh, mesh, n_samples=20000)
    assert d["b_to_a_mean"] <= 0.005 * res.input_report.bbox_diagonal
    assert res.volumetric is None


def test_torus_genus_is_removed_by_the_volumetric_pass():
    mesh = torus()
    assert topology_report(mesh).genus == 1
    res = repair_mesh(mesh, RepairOptions(target_vertices=1500, voxel_resolution=48))
    assert res.valid, res.check.problems
    assert topology_report(res.mesh).genus == 0
    vol = res.volumetric
    assert vol is not None and vol["closing_radius_voxels"] >= 1 and vol["voxels_added"] > 0
    # The hole (radius R - r = 3 cm) is plugged: the surface moved there, by at most the hole radius.
    assert 0 < vol["moved_max"] <= 0.05


def test_fertility_genus4_reduced(shared_data):
    from hmdo_geom.mesh.io import load_mesh

    mesh = load_mesh(shared_data / "meshes" / "fertility.off")
    res = repair_mesh(mesh, RepairOptions(target_vertices=2000, voxel_resolution=64))
    assert res.input_report.genus == 4
    assert res.valid, res.check.problems
    assert res.volumetric["solid_genus_before"] == 4


def test_check_flags_open_inward_and_empty_meshes():
    t = torus()
    assert "genus 1 (expected 0)" in check_template(t).problems
    open_mesh = TriMesh(vertices=t.vertices, faces=t.faces[:-10])
    assert any("boundary" in p for p in check_template(open_mesh).problems)
    good = repair_mesh(t, RepairOptions(target_vertices=800, voxel_resolution=40)).mesh
    inward = TriMesh(vertices=good.vertices, faces=good.faces[:, ::-1].copy())
    assert check_template(good).valid
    assert any("negative volume" in p for p in check_template(inward).problems)
    with pytest.raises(ValueError, match="faces"):
        repair_mesh(TriMesh(vertices=np.zeros((3, 3)), faces=np.zeros((0, 3), dtype=np.int64)))


def test_report_fields():
    t = torus()
    res = repair_mesh(t, RepairOptions(target_vertices=800, voxel_resolution=40))
    rep = build_report(input_mesh=t, output_mesh=res.mesh, input_report=res.input_report,
                       check=res.check.to_dict(), steps=res.steps, volumetric=res.volumetric, n_samples=5000)
    assert rep["valid"] and rep["topology_before"]["genus"] == 1 and rep["topology_after"]["genus"] == 0
    h = rep["hausdorff_to_input"]
    assert h["max"] >= h["mean"] > 0 and np.isclose(h["mean_pct_diag"], 100 * h["mean"] / h["bbox_diagonal"])
    e = rep["edge_length"]
    assert e["min"] <= e["mean"] <= e["max"] and e["count"] == len(res.mesh.edges_unique())
