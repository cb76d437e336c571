"""The project's triangle-mesh dataclass."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True, kw_only=True, eq=False)
class TriMesh:
    """A triangle mesh whose vertex order is fixed (object topology never changes across frames).

    Attributes
    ----------
    vertices : (N, 3) float64, metres
    faces : (F, 3) int64, indices into ``vertices``, counter-clockwise seen from outside
    vertex_colors : (N, 3) uint8 RGB, optional
    vertex_normals : (N, 3) float64 unit vectors, optional
    metadata : dict
        Free-form provenance (source file, generator, seed).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    vertex_normals: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"TriMesh.vertices: expected shape (N, 3), got {v.shape}")
        if f.size == 0:
            f = f.reshape(0, 3)
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"TriMesh.faces: expected shape (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"TriMesh.faces: indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        if self.vertex_colors is not None:
            c = np.asarray(self.vertex_colors)
            if c.shape != (len(v), 3):
                raise ValueError(f"TriMesh.vertex_colors: expected shape ({len(v)}, 3), got {c.shape}")
            if c.dtype != np.uint8:
                c = (np.clip(c, 0, 1) * 255 + 0.5).astype(np.uint8) if c.dtype.kind == "f" else c.astype(np.uint8)
            object.__setattr__(self, "vertex_colors", np.ascontiguousarray(c))
        if self.vertex_normals is not None:
            n = np.ascontiguousarray(self.vertex_normals, dtype=np.float64)
            if n.shape != (len(v), 3):
                raise ValueError(f"TriMesh.vertex_normals: expected shape ({len(v)}, 3), got {n.shape}")
            object.__setattr__(self, "vertex_normals", n)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def copy_with(self, **changes) -> TriMesh:
        """A new mesh with some fields replaced (the original is never modified)."""
        return replace(self, **changes)

    def transformed(self, R: np.ndarray, t: np.ndarray) -> TriMesh:
        """The mesh moved by ``x' = R @ x + t`` (normals rotated), as a new mesh."""
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        normals = None if self.vertex_normals is None else self.vertex_normals @ R.T
        return replace(self, vertices=self.vertices @ R.T + t, vertex_normals=normals)

    def face_normals(self) -> np.ndarray:
        """(F, 3) float64 unit face normals (right-hand rule on the face order)."""
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return n / np.where(norm > 0, norm, 1.0)

    def compute_vertex_normals(self) -> np.ndarray:
        """(N, 3) float64 area-weighted unit vertex normals."""
        tri = self.vertices[self.faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
        vn = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(vn, self.faces[:, k], fn)
        norm = np.linalg.norm(vn, axis=1, keepdims=True)
        return vn / np.where(norm > 0, norm, 1.0)

    def edges_unique(self) -> np.ndarray:
        """(E, 2) int64 undirected edges, each once, sorted per row."""
        e = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        return np.unique(e, axis=0)

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 min and max corners of the referenced vertices, metres."""
        used = self.vertices[np.unique(self.faces)] if self.n_faces else self.vertices
        return np.stack([used.min(axis=0), used.max(axis=0)])


def concatenate(meshes: list[TriMesh]) -> TriMesh:
    """One mesh holding ``meshes`` in order (vertices stacked, faces re-indexed; colours and normals dropped).

    A single mesh is returned as it is.
    """
    if not meshes:
        raise ValueError("concatenate: expected at least one mesh")
    if len(meshes) == 1:
        return meshes[0]
    offs = np.cumsum([0] + [m.n_vertices for m in meshes[:-1]])
    return TriMesh(vertices=np.concatenate([m.vertices for m in meshes]),
                   faces=np.concatenate([m.faces + o for m, o in zip(meshes, offs, strict=True)]))
