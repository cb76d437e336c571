"""Triangle meshes: I/O that keeps vertex order, topology reports, rays, inside tests, geodesics.

Submodules (imported on demand, so the core stays light): :mod:`~hmdo_geom.mesh.io`,
:mod:`~hmdo_geom.mesh.topology`, :mod:`~hmdo_geom.mesh.rays`, :mod:`~hmdo_geom.mesh.inside`,
:mod:`~hmdo_geom.mesh.geodesics`.
"""

from hmdo_geom.mesh.trimesh import TriMesh

__all__ = ["TriMesh"]
