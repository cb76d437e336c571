"""Repair of multi-part models (issue 18, part 5): shells that touch or overlap become their union's boundary.

Distances are measured to the *visible* input (the union's boundary; the parts' buried faces excluded, see
``visible_surface_distances``), in both directions, as a fraction of the bounding-box diagonal. The bound
is 2 %; the old path (keep the largest shell) misses it by far on the same models, so the bound is checked
to be meaningful. Models from ``template_builder.primitives``: seeds 0 and 1 were used while tuning.
"""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.mesh.topology import topology_report
from template_builder.primitives import box, concatenate, cylinder, multipart_model, sphere
from template_builder.repair import RepairOptions, repair_mesh
from template_builder.union import find_parts, union_voxel_size, visible_surface_distances

BOUND = 0.02  # mean distance, fraction of the bounding-box diagonal, each direction
FAST = {"target_vertices": 1000, "voxel_resolution": 48}


def _assert_template(res) -> None:
    assert res.valid, res.check.problems
    rep = topology_report(res.mesh)
    assert rep.n_components == 1 and rep.is_watertight and rep.genus == 0 and rep.volume > 0


def _fractions(res, mesh) -> dict:
    diag = topology_report(mesh).bbox_diagonal
    d = visible_surface_distances(res.mesh, mesh, n_samples=20000)
    return {k: d[k] / diag for k in ("in_to_out_mean", "out_to_in_mean", "max")}


@pytest.mark.parametrize(("kind", "seed"), [("car", 0), ("snowman", 1)])
def test_touching_parts_fuse_into_one_close_surface(kind, seed):
    mesh = multipart_model(kind, seed)
    res = repair_mesh(mesh, RepairOptions(**FAST))
    _assert_template(res)
    assert res.volumetric["path"] == "union" and res.volumetric["parts_joined"] == topology_report(mesh).n_components
    new = _fractions(res, mesh)
    assert new["in_to_out_mean"] <= BOUND and new["out_to_in_mean"] <= BOUND, new
    assert new["max"] <= 0.08, new  # Hausdorff: within a few voxels everywhere
    # The bound is meaningful: keeping the largest shell (the old path) is valid but misses it.
    old = repair_mesh(mesh, RepairOptions(**FAST, parts="largest"))
    assert old.valid and old.volumetric is None
    assert _fractions(old, mesh)["in_to_out_mean"] > BOUND


def test_thin_plate_sets_the_voxel_and_survives():
    mesh = multipart_model("plate", 0)  # a 2 mm plate sunk into a block, a rod through the block
    res = repair_mesh(mesh, RepairOptions(**FAST, voxels_per_thickness=2.0))
    _assert_template(res)
    vol = res.volumetric
    assert vol["thickness_min"] == pytest.approx(0.002, rel=0.05)
    assert vol["voxel_size"] <= 0.002 / 2 * 1.001 and not vol["voxel_budget_capped"]
    new = _fractions(res, mesh)
    assert new["in_to_out_mean"] <= BOUND and new["out_to_in_mean"] <= BOUND, new
    # both faces of the plate are on the output, away from its edges (a plate thinner than the voxels would
    # be lost or thickened): points at mid-height on either face; its top (2 mm wide, rounded by remeshing
    # to ~4 mm edges) within 3 mm
    import igl

    top = float(mesh.vertices[:, 2].max())
    x = np.linspace(-0.02, 0.02, 9)
    pts = np.concatenate([np.stack([x, np.full(9, s * 0.001), np.full(9, top - 0.03)], 1) for s in (-1, 1)])
    d2, _, _ = igl.point_mesh_squared_distance(pts, res.mesh.vertices, res.mesh.faces)
    assert np.sqrt(d2).max() <= 0.0005
    assert top - 0.003 <= res.mesh.vertices[:, 2].max() <= top + 1e-6


def test_loop_of_parts_is_reduced_to_genus0():
    """Body, two wheels touching its sides and an axle below it: the union has a tunnel (genus 1)."""
    parts = [box([0, 0, 0.04], [0.1, 0.06, 0.03]), cylinder([0, 0.04, 0.025], [0, 1, 0], 0.025, 0.02),
             cylinder([0, -0.04, 0.025], [0, 1, 0], 0.025, 0.02), cylinder([0, 0, 0.01], [0, 1, 0], 0.004, 0.1)]
    mesh = concatenate(parts)
    res = repair_mesh(mesh, RepairOptions(target_vertices=1000, voxel_resolution=48))
    _assert_template(res)
    assert res.volumetric["solid_genus_before"] == 1 and res.volumetric["closing_radius_voxels"] >= 1
    assert _fractions(res, mesh)["out_to_in_mean"] <= BOUND


def test_find_parts_joins_touching_and_nested_shells_only():
    s1, s2 = sphere([0, 0, 0], 0.05), sphere([0.08, 0, 0], 0.04)
    far = sphere([0.5, 0, 0], 0.05)
    inner = sphere([0, 0, 0], 0.02)
    speck = sphere([0.05, 0, 0], 0.002)
    tol, frac = 1e-4, 0.01

    def parts(ms):
        m = concatenate(ms)
        return find_parts(m.vertices, m.faces, contact_tolerance=tol, min_area_fraction=frac)

    assert parts([s1, s2]).is_multipart and parts([s1, s2]).n_joined == 2
    assert not parts([s1, far]).is_multipart
    assert parts([s1, inner]).n_joined == 2  # nested: the union is the outer sphere
    p = parts([s1, speck, far])
    assert p.n_parts == 3 and p.n_joined == 1  # a speck below the area share is never joined
    assert not parts([s1]).is_multipart


def test_parts_option_and_voxel_budget():
    with pytest.raises(ValueError, match="parts"):
        RepairOptions(parts="all")
    h, capped = union_voxel_size(np.zeros(3), np.ones(3) * 0.1, 0.001, voxel_resolution=64,
                                 voxels_per_thickness=3.0, max_voxels=10**6, pad_voxels=4)
    assert capped and h > 0.001 / 3 and (np.ceil(0.1 / h) + 10) ** 3 <= 10**6
    h, capped = union_voxel_size(np.zeros(3), np.ones(3) * 0.1, 0.03, voxel_resolution=64,
                                 voxels_per_thickness=3.0, max_voxels=10**7, pad_voxels=4)
    assert not capped and h == pytest.approx(0.1 / 64)
    # a single closed surface is not multi-part: the surface path, unchanged
    res = repair_mesh(sphere([0, 0, 0], 0.05, n=16), RepairOptions(target_vertices=500))
    assert res.valid and res.volumetric is None and [s for s in res.steps if s["step"] == "parts"][0]["union"] is False


def test_bunny_res4_two_pieces(shared_data):
    from hmdo_geom.mesh.io import load_mesh
    from template_builder.report import surface_distances

    mesh = load_mesh(shared_data / "meshes" / "bun_zipper_res4.ply")
    res = repair_mesh(mesh, RepairOptions(**FAST))
    _assert_template(res)
    d = surface_distances(res.mesh, mesh, n_samples=20000)
    diag = res.input_report.bbox_diagonal
    assert d["a_to_b_mean"] <= BOUND * diag and d["b_to_a_mean"] <= BOUND * diag


def test_cli_parts_flag(tmp_path):
    import json

    from hmdo_geom.cli import main
    from hmdo_geom.mesh.io import save_mesh

    src = save_mesh(tmp_path / "snowman.ply", multipart_model("snowman", 0))
    assert main(["-q", "template", "repair", str(src), "--out", str(tmp_path / "t"), "--vertices", "500",
                 "--voxels", "32", "--parts", "largest", "--graph-nodes", "0"]) == 0
    rep = json.loads((tmp_path / "t" / "template.json").read_text())
    assert rep["valid"] and rep["volumetric_pass"] is None


def test_a_part_cutting_into_another_is_joined_without_a_vertex_near_the_crossing():
    """A wheel sunk 7 mm into a box's side: no vertex or face centre of either part lies within the contact
    tolerance of the other's surface (closest 0.33 mm, tolerance 0.25 mm) and the wheel's first vertex is
    outside the box, so the former test (distance, or the first point inside) left the wheel out, as it did
    a wheel of car seed 101."""
    mesh = concatenate([box([0, 0, 0], [0.1, 0.06, 0.03]), cylinder([0, 0.033, 0], [0, -1, 0], 0.01, 0.02)])
    diag = topology_report(mesh).bbox_diagonal
    parts = find_parts(mesh.vertices, mesh.faces, contact_tolerance=0.002 * diag, min_area_fraction=0.01)
    assert parts.n_parts == 2 and parts.joined.all()
    # apart by 1 mm, the same shapes stay two models
    apart = concatenate([box([0, 0, 0], [0.1, 0.06, 0.03]), cylinder([0, 0.041, 0], [0, -1, 0], 0.01, 0.02)])
    far = find_parts(apart.vertices, apart.faces, contact_tolerance=0.002 * diag, min_area_fraction=0.01)
    assert not far.joined[1]
