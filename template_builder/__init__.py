"""Template builder: RGB-D scan fusion, repair to a watertight genus-0 mesh, remeshing, deformation graph.

Modules
-------
fuse
    RGB-D frames → coarse coloured mesh (Open3D ``VoxelBlockGrid`` TSDF), with pose estimation
    when no poses are given, object isolation (crop box, depth range, table plane, largest piece).
repair
    Cleaning, hole filling, genus-0 enforcement (volumetric pass), orientation, isotropic remeshing
    and the final validity check (:func:`repair.check_template`).
report
    ``template.json``: topology before/after, Hausdorff distances, edge-length statistics, timings.
graph
    Embedded-deformation graph (Sumner et al. 2007) saved as ``graph.npz``.
cli
    ``hmdo template fuse | repair | check``.
"""

from template_builder.graph import DeformationGraph, GraphOptions, build_deformation_graph
from template_builder.repair import CheckResult, RepairOptions, RepairResult, check_template, repair_mesh

__all__ = [
    "CheckResult", "DeformationGraph", "GraphOptions", "RepairOptions", "RepairResult",
    "build_deformation_graph", "check_template", "repair_mesh",
]
