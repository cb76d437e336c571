"""Triangle meshes: I/O that keeps vertex order, topology reports, rays, inside tests, geodesics."""

from hmdo_geom.mesh.trimesh import TriMesh

__all__ = ["TriMesh"]
