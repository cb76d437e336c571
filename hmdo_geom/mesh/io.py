"""Read and write triangle meshes (PLY, OBJ, OFF) without ever reordering, merging or dropping vertices.

Object topology is fixed across frames (CONVENTIONS.md §9): :func:`load_mesh` returns exactly the file's
vertex array, unreferenced vertices included. Polygons are fan-triangulated ``(v0, vi, vi+1)`` in file
order, which changes the faces, never the vertices.

- PLY: ascii and binary little/big endian; any vertex properties (``x y z`` required, ``nx ny nz`` and
  ``red green blue [alpha]`` as uchar or float optional, alpha ignored); faces as a list property
  ``vertex_indices`` or ``vertex_index`` of any count/index types. Elements whose records all look like
  the first (all triangles) are read with one structured dtype, others record by record.
- OBJ: ``v x y z [r g b]`` (colours in [0, 1], or 0..255 when one exceeds 1); ``f`` corners ``v``,
  ``v/vt``, ``v//vn``, ``v/vt/vn``, negative indices allowed. Normals are read when there is one ``vn``
  per ``v`` and corner ``v`` i always pairs with ``vn`` i (what this module and MeshLab write).
- OFF: ``OFF``, ``COFF``, ``NOFF``, ``CNOFF``; vertex colours as 0..255 integers (or floats in [0, 1]
  when none exceeds 1); per-face colours ignored.

Writing picks the format from the extension. PLY is binary little-endian unless ``binary=False``, with
doubles for coordinates and normals (exact round trips) and uchar colours; OBJ writes colours on ``v``
lines and normals as ``vn`` with ``f a//a``; OFF writes ``COFF`` with colours (no normals).
"""

from __future__ import annotations

import logging
import os
import re
import struct
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hmdo_geom.fileio import atomic_path
from hmdo_geom.mesh.trimesh import TriMesh

log = logging.getLogger(__name__)

SUPPORTED_EXTENSIONS = (".ply", ".obj", ".off")

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|[-+]?(nan|inf|infinity)", re.I)
_FACE_LISTS = ("vertex_indices", "vertex_index")
_COLOR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"), ("r", "g", "b"))


# ---------------------------------------------------------------------------------------------- API


def load_mesh(path: str | os.PathLike) -> TriMesh:
    """Read a PLY, OBJ or OFF file into a :class:`TriMesh`, keeping every vertex in file order.

    Parameters
    ----------
    path : path-like
        ``.ply``, ``.obj`` or ``.off`` file (case-insensitive extension).

    Returns
    -------
    TriMesh
        ``vertices`` (N, 3) float64 in the file's units (metres by convention), ``faces`` (F, 3) int64,
        optional ``vertex_colors`` (N, 3) uint8 and ``vertex_normals`` (N, 3) float64;
        ``metadata`` holds ``source`` (``str(path)``) and ``format``.

    Raises
    ------
    FileNotFoundError
        When ``path`` is not a file.
    ValueError
        Unknown extension or malformed file; the message names the file, the part and what was expected.
    """
    path, suffix = _checked_suffix(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    reader = {".ply": _read_ply, ".obj": _read_obj, ".off": _read_off}[suffix]
    vertices, lengths, flat, colors, normals, fmt = reader(path, path.read_bytes())
    faces = _fan_triangulate(path, lengths, flat, len(vertices))
    log.debug("%s: %d vertices, %d faces (%s)", path, len(vertices), len(faces), fmt)
    return TriMesh(vertices=vertices, faces=faces, vertex_colors=colors, vertex_normals=normals,
                   metadata={"source": str(path), "format": fmt})


def save_mesh(path: str | os.PathLike, mesh: TriMesh, *, binary: bool = True) -> Path:
    """Write ``mesh`` atomically as PLY, OBJ or OFF, chosen by the extension of ``path``.

    Parameters
    ----------
    path : path-like
        Destination; ``.ply``, ``.obj`` or ``.off``. Parent folders are created.
    mesh : TriMesh
        Vertices are written in order, unreferenced ones included.
    binary : bool
        PLY only: binary little-endian (default) or ascii.

    Returns
    -------
    Path
        ``path``.
    """
    path, suffix = _checked_suffix(path)
    with atomic_path(path) as tmp:  # a failure anywhere below leaves any old file untouched
        if suffix == ".ply":
            tmp.write_bytes(_ply_bytes(mesh, binary=binary))
        else:
            tmp.write_bytes(_obj_bytes(mesh) if suffix == ".obj" else _off_bytes(mesh))
    return path


# ------------------------------------------------------------------------------------------ helpers


def _checked_suffix(path: str | os.PathLike) -> tuple[Path, str]:
    path = Path(path)
    if path.suffix.lower() not in SUPPORTED_EXTENSIONS:
        raise ValueError(f"{path}: unsupported mesh format {path.suffix!r}, expected one of "
                         f"{', '.join(SUPPORTED_EXTENSIONS)}")
    return path, path.suffix.lower()


def _floats(path: Path, what: str, text: str) -> np.ndarray:
    """Whitespace-separated numbers → (K,) float64, or ValueError naming ``path`` and ``what``."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            bad = next((t for t in text.split() if not _NUMBER.fullmatch(t)), "?")
            raise ValueError(f"{path}: {what}: expected numbers, got {bad[:40]!r}") from None


def _fan_triangulate(path: Path, lengths: np.ndarray, flat: np.ndarray, n_vertices: int) -> np.ndarray:
    """Polygons given as (P,) lengths and concatenated indices → (T, 3) int64 fan triangles, in order."""
    lengths = np.asarray(lengths, dtype=np.int64)
    flat = np.asarray(flat)
    if flat.dtype.kind == "f":
        if not np.all(np.isfinite(flat)) or np.any(flat != np.round(flat)):
            raise ValueError(f"{path}: faces: expected integer vertex indices")
    flat = flat.astype(np.int64)
    if lengths.size and lengths.min() < 3:
        bad = int(np.argmin(lengths))
        raise ValueError(f"{path}: face {bad}: expected at least 3 vertex indices, got {lengths[bad]}")
    if flat.size and (flat.min() < 0 or flat.max() >= n_vertices):
        bad = int(flat.min()) if flat.min() < 0 else int(flat.max())
        raise ValueError(f"{path}: faces: vertex index {bad} (0-based) out of range, expected 0 <= index "
                         f"< {n_vertices}")
    if lengths.size and np.all(lengths == 3):
        return flat.reshape(-1, 3)
    n_tri = lengths - 2
    poly = np.repeat(np.arange(len(lengths)), n_tri)
    j = np.arange(int(n_tri.sum())) - (np.cumsum(n_tri) - n_tri)[poly]
    base = (np.cumsum(lengths) - lengths)[poly]
    return np.stack([flat[base], flat[base + j + 1], flat[base + j + 2]], axis=1)


def _colors_to_uint8(c: np.ndarray, scale_from: np.ndarray | None = None) -> np.ndarray:
    """Colours as integers 0..255, or floats in [0, 1] unless one (of ``scale_from``) exceeds 1 → uint8."""
    if c.dtype == np.uint8:
        return c
    s = c if scale_from is None else scale_from
    if c.dtype.kind in "iu" or (s.size and np.nanmax(s) > 1.0):
        return np.clip(np.round(c), 0, 255).astype(np.uint8)
    return (np.clip(c, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _fmt_rows(*columns: np.ndarray) -> list[str]:
    """Rows of space-separated shortest round-trip reprs (floats) or ints, one string per row."""
    cols = [list(map(repr, c.tolist())) for c in columns]
    return [" ".join(r) for r in zip(*cols, strict=True)]


# ---------------------------------------------------------------------------------------------- PLY


class _Prop(NamedTuple):
    name: str
    dtype: str                      # item type ("f4", "i4", ...)
    count_dtype: str | None = None  # list length type, None for a scalar property


class _Element(NamedTuple):
    name: str
    count: int
    props: list[_Prop]


def _parse_ply_header(path: Path, data: bytes) -> tuple[str, list[_Element], int]:
    """Return (format, elements, byte offset of the body)."""
    m = re.search(rb"end_header[ \t]*\r?\n", data)
    if not data.startswith(b"ply"):
        raise ValueError(f"{path}: header: expected 'ply' on the first line, got {data[:20]!r}")
    if m is None:
        raise ValueError(f"{path}: header: expected an 'end_header' line, found none")
    lines = data[: m.start()].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[_Element] = []
    for line in lines[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) != 3 or tok[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise ValueError(f"{path}: header: expected 'format ascii|binary_little_endian|"
                                 f"binary_big_endian 1.0', got {line!r}")
            fmt = tok[1]
        elif tok[0] == "element":
            name = tok[1] if len(tok) > 1 else "N"
            if len(tok) != 3 or not tok[2].isdigit():
                raise ValueError(f"{path}: header: expected 'element {name} N', got {line!r}")
            elements.append(_Element(name=name, count=int(tok[2]), props=[]))
        elif tok[0] == "property":
            if not elements:
                raise ValueError(f"{path}: header: expected 'element' before {line!r}")
            if len(tok) == 5 and tok[1] == "list" and tok[2] in _PLY_TYPES and tok[3] in _PLY_TYPES:
                prop = _Prop(name=tok[4], dtype=_PLY_TYPES[tok[3]], count_dtype=_PLY_TYPES[tok[2]])
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                prop = _Prop(name=tok[2], dtype=_PLY_TYPES[tok[1]])
            else:
                raise ValueError(f"{path}: header: expected 'property TYPE NAME' or 'property list "
                                 f"TYPE TYPE NAME' with TYPE in {sorted(set(_PLY_TYPES))}, got {line!r}")
            elements[-1].props.append(prop)
        else:
            raise ValueError(f"{path}: header: unexpected line {line!r}")
    if fmt is None:
        raise ValueError(f"{path}: header: expected a 'format' line, found none")
    if not any(e.name == "vertex" for e in elements):
        raise ValueError(f"{path}: header: expected 'element vertex N', got no vertex element")
    return fmt, elements, m.end()


def _walk_records(path: Path, el: _Element, take, n_records: int):
    """Read ``n_records`` records property by property; ``take(dtype, k)`` returns the next k values.

    The record-by-record fallback for elements whose list lengths vary (mixed polygons).
    """
    svals = {p.name: [] for p in el.props if p.count_dtype is None}
    lvals = {p.name: ([], []) for p in el.props if p.count_dtype}
    try:
        for _ in range(n_records):
            for p in el.props:
                if p.count_dtype is None:
                    svals[p.name].extend(take(p.dtype, 1))
                else:
                    k = int(take(p.count_dtype, 1)[0])
                    if k < 0:
                        raise IndexError
                    lvals[p.name][0].append(k)
                    lvals[p.name][1].extend(take(p.dtype, k))
    except (IndexError, struct.error):
        raise ValueError(f"{path}: {el.name}: expected {el.count} records of properties "
                         f"{[p.name for p in el.props]}, the data ends early (truncated file?)") from None
    return ({p.name: np.asarray(svals[p.name], dtype=p.dtype) for p in el.props if p.count_dtype is None},
            {k: (np.asarray(n, dtype=np.int64), np.asarray(f)) for k, (n, f) in lvals.items()})


def _first_counts(path: Path, el: _Element, take) -> list[int] | None:
    """List lengths of the first record (one per list property), or None when it cannot be read."""
    try:
        _, lists = _walk_records(path, el, take, 1)
    except ValueError:
        return None
    return [int(lists[p.name][0][0]) for p in el.props if p.count_dtype]


def _binary_take(data: bytes, off: int, e: str):
    pos = [off]

    def take(dtype: str, k: int) -> tuple:
        item = np.dtype(dtype)
        vals = struct.unpack_from(f"{e}{k}{item.char}", data, pos[0])
        pos[0] += k * item.itemsize
        return vals
    return take, pos


def _read_binary_element(path: Path, data: bytes, off: int, el: _Element, e: str):
    """One binary element → ({scalar name: (count,) array}, {list name: (lengths, flat)}, end offset)."""
    if el.count == 0:
        return {}, {}, off
    counts = _first_counts(path, el, _binary_take(data, off, e)[0])
    if counts is not None:  # fast path: every record laid out like the first (all triangles)
        it = iter(counts)
        fields = []
        for p in el.props:
            fields += ([(p.name, e + p.dtype)] if p.count_dtype is None else
                       [("__n_" + p.name, e + p.count_dtype), (p.name, e + p.dtype, (next(it),))])
        dt = np.dtype(fields)
        if off + el.count * dt.itemsize <= len(data):
            rec = np.frombuffer(data, dt, el.count, off)
            lens = {p.name: rec["__n_" + p.name].astype(np.int64) for p in el.props if p.count_dtype}
            if all(np.all(v == v[0]) for v in lens.values()):
                return ({p.name: rec[p.name] for p in el.props if p.count_dtype is None},
                        {k: (v, rec[k].reshape(-1)) for k, v in lens.items()},
                        off + el.count * dt.itemsize)
        if not any(p.count_dtype for p in el.props):
            raise ValueError(f"{path}: {el.name}: expected {el.count} records of {dt.itemsize} bytes, "
                             f"got {len(data) - off} bytes (truncated file?)")
    take, pos = _binary_take(data, off, e)
    scalars, lists = _walk_records(path, el, take, el.count)
    return scalars, lists, pos[0]


def _read_ascii_element(path: Path, lines: list[str], start: int, el: _Element):
    """``el.count`` lines of an ascii element → ({scalar name: array}, {list name: (lengths, flat)})."""
    rows = lines[start: start + el.count]
    if len(rows) < el.count:
        raise ValueError(f"{path}: {el.name}: expected {el.count} lines, got {len(rows)} "
                         "(truncated file?)")
    if el.count == 0:
        return {}, {}
    tok = _floats(path, el.name, " ".join(rows))

    def take_from(pos: list[int]):
        def take(dtype: str, k: int) -> np.ndarray:
            pos[0] += k
            if pos[0] > tok.size:
                raise IndexError
            return tok[pos[0] - k: pos[0]]
        return take
    counts = _first_counts(path, el, take_from([0]))
    if counts is not None:  # fast path: every line laid out like the first
        it = iter(counts)
        layout, col = [], 0  # (prop, column, list length)
        for p in el.props:
            n = 0 if p.count_dtype is None else next(it)
            layout.append((p, col, n))
            col += 1 if p.count_dtype is None else 1 + n
        if tok.size == el.count * col:
            table = tok.reshape(el.count, col)
            if all(p.count_dtype is None or np.all(table[:, c] == n) for p, c, n in layout):
                return ({p.name: table[:, c] for p, c, _ in layout if p.count_dtype is None},
                        {p.name: (np.full(el.count, n), table[:, c + 1: c + 1 + n].reshape(-1))
                         for p, c, n in layout if p.count_dtype})
    return _walk_records(path, el, take_from([0]), el.count)


def _read_ply(path: Path, data: bytes):
    fmt, elements, body = _parse_ply_header(path, data)
    parsed: dict[str, tuple[dict, dict]] = {}
    if fmt == "ascii":
        lines = [ln for ln in data[body:].decode("ascii", errors="replace").splitlines() if ln.strip()]
        pos = 0
        for el in elements:
            if {"vertex", "face"} <= parsed.keys():
                break
            parsed[el.name] = _read_ascii_element(path, lines, pos, el)
            pos += el.count
    else:
        off = body
        for el in elements:
            if {"vertex", "face"} <= parsed.keys():
                break
            scal, lst, off = _read_binary_element(path, data, off, el,
                                                  "<" if fmt == "binary_little_endian" else ">")
            parsed[el.name] = (scal, lst)
    vs, n = parsed["vertex"][0], next(el.count for el in elements if el.name == "vertex")
    if n and not all(k in vs for k in "xyz"):
        raise ValueError(f"{path}: vertex: expected properties x, y, z, got {list(vs)}")
    vertices = np.stack([vs[k] for k in "xyz"], axis=1).astype(np.float64) if n else np.zeros((0, 3))
    normals = None
    if n and {"nx", "ny", "nz"} <= vs.keys():
        normals = np.stack([vs[k] for k in ("nx", "ny", "nz")], axis=1)
    cnames = next((c for c in _COLOR_NAMES if set(c) <= vs.keys()), None)
    colors = None
    if n and cnames:  # integer colours are 0..255 whatever their values, float ones in [0, 1]
        c = np.stack([vs[k] for k in cnames], axis=1)
        ctype = next(p.dtype for e in elements if e.name == "vertex" for p in e.props if p.name == cnames[0])
        colors = _colors_to_uint8(c.astype(np.int64) if ctype[0] in "iu" else np.clip(c, 0.0, 1.0))
    lengths, flat = np.zeros(0, np.int64), np.zeros(0, np.int64)
    fel = next((el for el in elements if el.name == "face"), None)
    if fel is not None and fel.count:
        fl = parsed["face"][1]
        key = next((k for k in _FACE_LISTS if k in fl), None)
        if key is None:
            raise ValueError(f"{path}: face: expected a list property 'vertex_indices' or 'vertex_index', "
                             f"got {[p.name for p in fel.props]}")
        lengths, flat = fl[key]
    return vertices, lengths, flat, colors, normals, f"ply-{fmt}"


def _ply_bytes(mesh: TriMesh, *, binary: bool) -> bytes:
    parts = [(("x", "y", "z"), "double", mesh.vertices)]
    if mesh.vertex_normals is not None:
        parts.append((("nx", "ny", "nz"), "double", mesh.vertex_normals))
    if mesh.vertex_colors is not None:
        parts.append((("red", "green", "blue"), "uchar", mesh.vertex_colors))
    fields = [(name, "<f8" if t == "double" else "u1") for names, t, _ in parts for name in names]
    columns = [a[:, k] for _, _, a in parts for k in range(3)]
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", "comment hmdo_geom",
              f"element vertex {mesh.n_vertices}"]
    header += [f"property {t} {name}" for names, t, _ in parts for name in names]
    header += [f"element face {mesh.n_faces}", "property list uchar int vertex_indices", "end_header", ""]
    head = "\n".join(header).encode("ascii")
    if mesh.n_faces and mesh.faces.max() > np.iinfo(np.int32).max:
        raise ValueError("save_mesh: faces: PLY 'int' indices expected below 2**31")
    if binary:
        vrec = np.empty(mesh.n_vertices, dtype=fields)
        for (name, _), col in zip(fields, columns, strict=True):
            vrec[name] = col
        frec = np.empty(mesh.n_faces, dtype=[("n", "u1"), ("i", "<i4", (3,))])
        frec["n"], frec["i"] = 3, mesh.faces
        return head + vrec.tobytes() + frec.tobytes()
    body = _fmt_rows(*columns) + _fmt_rows(np.full(mesh.n_faces, 3), *mesh.faces.T)
    return head + "".join(r + "\n" for r in body).encode("ascii")


# ---------------------------------------------------------------------------------------------- OBJ


def _tokens_per_line(joined: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Newline-joined lines → (L,) tokens on each line and (T,) slashes in each token, vectorised."""
    if not joined:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    a = np.frombuffer(joined + b"\n", dtype=np.uint8)
    ws = a <= 32
    start = ~ws
    start[1:] &= ws[:-1]
    ends = np.flatnonzero(a == 10)
    per_line = np.add.reduceat(start.view(np.uint8), np.concatenate([[0], ends[:-1] + 1]), dtype=np.int64)
    starts = np.flatnonzero(start)
    slashes = np.add.reduceat((a == 47).view(np.uint8), starts, dtype=np.int64) if len(starts) else starts
    return per_line, slashes


def _obj_block(lines: list[bytes]) -> bytes:
    """Lines joined by newlines, inline ``#`` comments removed."""
    joined = b"\n".join(lines)
    return b"\n".join(ln.split(b"#", 1)[0] for ln in lines) if b"#" in joined else joined


def _read_obj(path: Path, data: bytes):
    lines = data.splitlines()
    vlines = [ln[2:] for ln in lines if ln[:2] in (b"v ", b"v\t")]
    vnlines = [ln[3:] for ln in lines if ln[:3] in (b"vn ", b"vn\t")]
    flines = [ln[2:] for ln in lines if ln[:2] in (b"f ", b"f\t")]
    vblock, fblock = _obj_block(vlines), _obj_block(flines)
    n = len(vlines)
    counts = _tokens_per_line(vblock)[0]
    tok = _floats(path, "v", vblock.decode("ascii", errors="replace"))
    vertices, colors = np.zeros((0, 3)), None
    if n:
        table = np.full((n, int(counts.max())), np.nan)  # short lines padded with NaN
        table[np.arange(table.shape[1]) < counts[:, None]] = tok
        if table.shape[1] < 3 or np.isnan(table[:, :3]).any():
            bad = int(np.argmax(counts < 3))
            raise ValueError(f"{path}: v {bad}: expected 'v x y z [r g b]', got {vlines[bad].strip()!r}")
        vertices = table[:, :3]
        if table.shape[1] >= 6 and not np.isnan(table[:, 3:6]).any():
            colors = _colors_to_uint8(table[:, 3:6])
        elif table.shape[1] >= 6:
            log.warning("%s: only some 'v' lines carry colours; colours ignored", path)
    fcounts, slashes = _tokens_per_line(fblock)
    ncorner = int(fcounts.sum())
    ftext = fblock.decode("ascii", errors="replace")
    form = None  # one corner form throughout: split on the slashes, else keep only the v indices
    if len(slashes) and np.all(slashes == slashes[0]):
        n_double = ftext.count("//")
        form = {0: ("", 1, None), 1: ("/", 2, None),
                2: ("//", 2, 1) if n_double == ncorner else ("/", 3, 2) if n_double == 0 else None,
                }.get(int(slashes[0]))
    sep, stride, ncol = form or ("", 1, None)
    text = (ftext.replace(sep, " ") if sep else ftext) if form else re.sub(r"/\S*", "", ftext)
    tok = _floats(path, "f", text)
    if tok.size != stride * ncorner:
        raise ValueError(f"{path}: f: expected 'f v[/vt][/vn] ...' corners, got unparsable face lines")
    flat, vn = tok[::stride], (tok[ncol::stride] if ncol is not None else None)
    if np.any(flat == 0):
        raise ValueError(f"{path}: f: vertex index 0 is not valid in OBJ (indices start at 1)")
    if np.any(flat < 0) or (vn is not None and np.any(vn < 0)):  # relative indices: count lines before
        seen = {"v": 0, "vn": 0}
        before = []
        for line in data.decode("utf-8", errors="replace").splitlines():
            kw = line.split(maxsplit=1)[0] if line.strip() else ""
            if kw in seen:
                seen[kw] += 1
            elif kw == "f":
                before.append((seen["v"], seen["vn"]))
        vb, nb = (np.repeat(np.asarray(before, dtype=np.int64).reshape(-1, 2)[:, k], fcounts) for k in (0, 1))
        flat = np.where(flat < 0, vb + flat + 1, flat)
        vn = None if vn is None else np.where(vn < 0, nb + vn + 1, vn)
    flat = flat - 1
    normals = None
    if vn is not None and len(vnlines) == n and np.array_equal(vn - 1, flat):
        ntok = _floats(path, "vn", _obj_block(vnlines).decode("ascii", errors="replace"))
        if ntok.size == 3 * n:
            normals = ntok.reshape(n, 3)
    return vertices, fcounts, flat, colors, normals, "obj"


def _obj_bytes(mesh: TriMesh) -> bytes:
    cols = [mesh.vertices[:, k] for k in range(3)]
    if mesh.vertex_colors is not None:
        # c + 0.25 (capped at 1.0): readers that truncate (MeshLab) and that round (here) both get c back
        cols += [*np.round(np.minimum((mesh.vertex_colors.T + 0.25) / 255.0, 1.0), 6)]
    out = ["# written by hmdo_geom"] + ["v " + r for r in _fmt_rows(*cols)]
    f1 = mesh.faces + 1
    if mesh.vertex_normals is not None:
        out += ["vn " + r for r in _fmt_rows(*mesh.vertex_normals.T)]
        out += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in f1.tolist()]
    else:
        out += ["f " + r for r in _fmt_rows(*f1.T)]
    return ("\n".join(out) + "\n").encode("ascii")


# ---------------------------------------------------------------------------------------------- OFF


def _read_off(path: Path, data: bytes):
    text = data.decode("utf-8", errors="replace")
    lines = [ln.split("#", 1)[0] if "#" in ln else ln for ln in text.splitlines()]
    lines = [ln for ln in lines if ln.strip()]
    head = lines[0].split() if lines else ["<empty file>"]
    kind = head[0]
    if not kind.endswith("OFF") or set(kind[:-3]) - set("CN") or len(kind) > 5:
        raise ValueError(f"{path}: header: expected 'OFF', 'COFF', 'NOFF' or 'CNOFF', got {kind!r}")
    has_c, has_n = "C" in kind, "N" in kind
    count_tok, start = (head[1:], 1) if len(head) > 1 else ((lines[1].split() if len(lines) > 1 else []), 2)
    if len(count_tok) not in (2, 3) or not all(t.isdigit() for t in count_tok):
        raise ValueError(f"{path}: header: expected 'n_vertices n_faces [n_edges]', "
                         f"got {' '.join(count_tok)!r}")
    n, f = int(count_tok[0]), int(count_tok[1])
    vl, fl = lines[start: start + n], lines[start + n: start + n + f]
    if len(vl) < n or len(fl) < f:
        raise ValueError(f"{path}: expected {n} vertex and {f} face lines, got {len(vl)} and {len(fl)} "
                         f"(truncated file?)")
    vertices, colors, normals = np.zeros((0, 3)), None, None
    if n:
        k = len(vl[0].split())
        tok = _floats(path, "vertices", " ".join(vl))
        if tok.size != n * k or k < 3:
            raise ValueError(f"{path}: vertices: expected {n} lines of {k} numbers, got {tok.size} numbers")
        table = tok.reshape(n, k)
        vertices = table[:, :3]
        c0 = 6 if has_n else 3
        if k < c0 + (3 if has_c else 0):
            raise ValueError(f"{path}: vertices: {kind} expects 'x y z{' nx ny nz' * has_n}"
                             f"{' r g b [a]' * has_c}' per line, got {k} numbers")
        normals = table[:, 3:6] if has_n else None
        if k >= c0 + 3:
            colors = _colors_to_uint8(table[:, c0: c0 + 3], scale_from=table[:, c0:])
    lengths, flat = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if f:
        tok = _floats(path, "faces", " ".join(fl))
        c = int(tok[0]) if tok.size else 0
        if tok.size == f * (c + 1) and np.all(tok[:: c + 1] == c):
            table = tok.reshape(f, c + 1)
            lengths, flat = np.full(f, c, dtype=np.int64), table[:, 1:].reshape(-1)
        else:  # mixed polygons or per-face colours
            per = [_floats(path, f"face {i}", s) for i, s in enumerate(fl)]
            lengths = np.asarray([int(p[0]) for p in per], dtype=np.int64)
            short = [i for i, p in enumerate(per) if p.size < 1 + lengths[i]]
            if short:
                raise ValueError(f"{path}: face {short[0]}: expected {lengths[short[0]]} indices, "
                                 f"got {fl[short[0]].strip()!r}")
            flat = np.concatenate([p[1: 1 + int(p[0])] for p in per])
    return vertices, lengths, flat, colors, normals, "off"


def _off_bytes(mesh: TriMesh) -> bytes:
    cols = [mesh.vertices[:, k] for k in range(3)]
    kind = "OFF"
    if mesh.vertex_colors is not None:  # COFF: r g b a as 0..255 integers (what MeshLab writes)
        kind = "COFF"
        cols += [*mesh.vertex_colors.T.astype(np.int64), np.full(mesh.n_vertices, 255)]
    out = [kind, f"{mesh.n_vertices} {mesh.n_faces} 0"] + _fmt_rows(*cols)
    out += _fmt_rows(np.full(mesh.n_faces, 3), *mesh.faces.T)
    return ("\n".join(out) + "\n").encode("ascii")
