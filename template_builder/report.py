"""``template.json``: topology before/after, Hausdorff distances, edge-length statistics, timings.

Distances are measured by sampling points uniformly (area-weighted) on one surface and finding the
closest point on the other (Open3D ``RaycastingScene.compute_distance``, exact point-triangle
distance), in both directions; vertices are added to the samples so no corner is missed.
"""

from __future__ import annotations

import logging

import numpy as np

from hmdo_geom.mesh.topology import TopologyReport
from hmdo_geom.mesh.trimesh import TriMesh

log = logging.getLogger(__name__)

REPORT_SCHEMA_VERSION = 1


def sample_surface(mesh: TriMesh, n: int, *, seed: int = 0) -> np.ndarray:
    """(n, 3) float64 points uniformly distributed over the surface area of ``mesh``, metres."""
    v, f = mesh.vertices, mesh.faces
    if len(f) == 0:
        raise ValueError("sample_surface: mesh has no faces")
    a = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    rng = np.random.default_rng(seed)
    tot = a.sum()
    p = a / tot if tot > 0 else np.full(len(f), 1.0 / len(f))
    tri = rng.choice(len(f), size=n, p=p)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("nk,nkc->nc", w, v[f[tri]])


def _distance_to(mesh: TriMesh, pts: np.ndarray) -> np.ndarray:
    import igl  # exact float64 point-to-triangle distances (AABB tree); no Open3D import needed

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(pts, dtype=np.float64),
                                               np.ascontiguousarray(mesh.vertices, dtype=np.float64),
                                               np.ascontiguousarray(mesh.faces, dtype=np.int64))
    return np.sqrt(np.maximum(np.asarray(d2, dtype=np.float64), 0.0))


def surface_distances(a: TriMesh, b: TriMesh, *, n_samples: int = 50000, seed: int = 0) -> dict:
    """Symmetric surface distances between ``a`` and ``b``, metres.

    Returns
    -------
    dict
        ``a_to_b_mean``, ``a_to_b_max``, ``b_to_a_mean``, ``b_to_a_max``; ``mean`` (the average of the
        two means), ``max`` (Hausdorff distance: the larger max), ``rms``.
    """
    used_a = np.unique(a.faces.reshape(-1))
    used_b = np.unique(b.faces.reshape(-1))
    pa = np.concatenate([sample_surface(a, n_samples, seed=seed), a.vertices[used_a]])
    pb = np.concatenate([sample_surface(b, n_samples, seed=seed + 1), b.vertices[used_b]])
    dab, dba = _distance_to(b, pa), _distance_to(a, pb)
    return {"a_to_b_mean": float(dab.mean()), "a_to_b_max": float(dab.max()),
            "b_to_a_mean": float(dba.mean()), "b_to_a_max": float(dba.max()),
            "mean": float(0.5 * (dab.mean() + dba.mean())), "max": float(max(dab.max(), dba.max())),
            "rms": float(np.sqrt(0.5 * ((dab ** 2).mean() + (dba ** 2).mean())))}


def edge_length_stats(mesh: TriMesh) -> dict:
    """Edge lengths of ``mesh`` (unique edges), metres: min, max, mean, std, median, count."""
    e = mesh.edges_unique()
    length = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    if len(length) == 0:
        return {"count": 0}
    return {"count": int(len(length)), "min": float(length.min()), "max": float(length.max()),
            "mean": float(length.mean()), "std": float(length.std()), "median": float(np.median(length))}


def hausdorff_block(out: TriMesh, ref: TriMesh, diag: float, *, n_samples: int = 50000, seed: int = 0) -> dict:
    """Distances of ``out`` to ``ref`` in metres and as percent of ``diag``."""
    d = surface_distances(out, ref, n_samples=n_samples, seed=seed)
    pct = (lambda x: 100.0 * x / diag) if diag > 0 else (lambda x: float("nan"))
    return {**d, "mean_pct_diag": pct(d["mean"]), "max_pct_diag": pct(d["max"]), "bbox_diagonal": diag}


def build_report(*, input_mesh: TriMesh, output_mesh: TriMesh, input_report: TopologyReport,
                 check: dict, steps: list[dict], volumetric: dict | None = None,
                 timings: dict | None = None, n_samples: int = 50000) -> dict:
    """The ``template.json`` dictionary (provenance is added by the writer).

    Parameters
    ----------
    input_mesh, output_mesh : TriMesh
    input_report : TopologyReport
        Topology of the input.
    check : dict
        :meth:`CheckResult.to_dict` of the output.
    steps : list of dict
        Repair steps with their timings.
    volumetric : dict, optional
        Volumetric-pass summary (closing radius, how far the surface moved).
    timings : dict, optional
        Extra timings in seconds (``repair``, ``fuse``, ...).
    """
    diag = input_report.bbox_diagonal
    return {
        "schema_version": REPORT_SCHEMA_VERSION,
        "valid": bool(check["valid"]),
        "problems": list(check["problems"]),
        "topology_before": input_report.to_dict(),
        "topology_after": check,
        "hausdorff_to_input": hausdorff_block(output_mesh, input_mesh, diag, n_samples=n_samples),
        "edge_length": edge_length_stats(output_mesh),
        "volumetric_pass": volumetric,
        "steps": steps,
        "timings_s": timings or {},
    }
