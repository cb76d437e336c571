"""Rig converters: ``rig.json`` ↔ EasyMocap ``intri.yml``/``extri.yml`` ↔ COLMAP text model.

EasyMocap (OpenCV FileStorage): ``intri.yml`` holds ``names``, ``K_<name>`` (3×3), ``dist_<name>``
(1×5) and ``H_<name>``/``W_<name>``; ``extri.yml`` holds ``names``, ``R_<name>`` (3×1 Rodrigues),
``Rot_<name>`` (3×3) and ``T_<name>`` (3×1), cam_from_world, metres, OpenCV pixel origin.

COLMAP text (cameras, images, rigs, frames, points3D): pixel origin at the corner of the top-left
pixel, so principal points are shifted through :mod:`hmdo_geom.conventions` — nowhere else. Each
camera is one COLMAP camera with one image ``<name>/000000.png``; one rig whose reference sensor is the
first camera, and one frame with the rig's pose in the world. Camera model ``OPENCV`` (k1 k2 p1 p2)
or ``FULL_OPENCV`` (k1 k2 p1 p2 k3 k4 k5 k6) when k3..k6 are used; skew and thin-prism terms have no
COLMAP equivalent and are refused.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.conventions import colmap_K_from_opencv, opencv_K_from_colmap
from hmdo_geom.fileio import atomic_path, atomic_write_text
from hmdo_geom.rig import Rig
from hmdo_geom.transforms import compose, invert

# -- EasyMocap --------------------------------------------------------------------------------------


def _fs_write_names(fs, names: list[str]) -> None:
    import cv2

    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for n in names:
        fs.write("", n)
    fs.endWriteStruct()


def write_easymocap(folder: str | os.PathLike, rig: Rig) -> tuple[Path, Path]:
    """Write ``intri.yml`` and ``extri.yml`` into ``folder`` (atomically); returns both paths."""
    import cv2

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for cam in rig:
        if not cam.name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"camera name {cam.name!r}: EasyMocap keys need letters, digits, '_' or '-'")
    paths = []
    for fname in ("intri.yml", "extri.yml"):
        with atomic_path(folder / fname, suffix=".yml") as tmp:
            fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
            _fs_write_names(fs, rig.names)
            for cam in rig:
                if fname == "intri.yml":
                    fs.write(f"K_{cam.name}", cam.K)
                    d = np.zeros(5) if cam.dist.size == 0 else cam.dist
                    fs.write(f"dist_{cam.name}", d.reshape(1, -1))
                    fs.write(f"H_{cam.name}", int(cam.size_wh[1]))
                    fs.write(f"W_{cam.name}", int(cam.size_wh[0]))
                else:
                    fs.write(f"R_{cam.name}", cv2.Rodrigues(cam.R)[0])
                    fs.write(f"Rot_{cam.name}", cam.R)
                    fs.write(f"T_{cam.name}", cam.t.reshape(3, 1))
            fs.release()
        paths.append(folder / fname)
    return paths[0], paths[1]


def _fs_mat(fs, key: str, source: Path, shape: tuple[int, ...] | None = None) -> np.ndarray:
    node = fs.getNode(key)
    if node.empty():
        raise ValueError(f"{source}: {key}: missing")
    m = node.mat()
    if m is None:
        raise ValueError(f"{source}: {key}: not a matrix")
    m = np.asarray(m, np.float64)
    if shape is not None and m.size != int(np.prod(shape)):
        raise ValueError(f"{source}: {key}: expected {shape}, got {m.shape}")
    return m.reshape(shape) if shape is not None else m


def read_easymocap(intri: str | os.PathLike, extri: str | os.PathLike, *, size_wh: tuple[int, int] | None = None,
                   name: str = "rig") -> Rig:
    """Read EasyMocap ``intri.yml`` + ``extri.yml``; ``size_wh`` is used when the file has no H_/W_."""
    import cv2

    intri, extri = Path(intri), Path(extri)
    for p in (intri, extri):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such file")
    fi = cv2.FileStorage(str(intri), cv2.FILE_STORAGE_READ)
    fe = cv2.FileStorage(str(extri), cv2.FILE_STORAGE_READ)
    try:
        node = fi.getNode("names")
        if node.empty() or not node.isSeq():
            raise ValueError(f"{intri}: names: expected a list of camera names")
        names = [node.at(i).string() for i in range(node.size())]
        cams = []
        for n in names:
            K = _fs_mat(fi, f"K_{n}", intri, (3, 3))
            dist = _fs_mat(fi, f"dist_{n}", intri).reshape(-1)
            h_node, w_node = fi.getNode(f"H_{n}"), fi.getNode(f"W_{n}")
            if not h_node.empty() and not w_node.empty():
                size = (int(w_node.real()), int(h_node.real()))
            elif size_wh is not None:
                size = tuple(size_wh)
            else:
                raise ValueError(f"{intri}: H_{n}/W_{n}: missing image size (pass size_wh)")
            if not fe.getNode(f"Rot_{n}").empty():
                R = _fs_mat(fe, f"Rot_{n}", extri, (3, 3))
            else:
                R = cv2.Rodrigues(_fs_mat(fe, f"R_{n}", extri, (3, 1)))[0]
            t = _fs_mat(fe, f"T_{n}", extri, (3, 1)).reshape(3)
            cams.append(Camera(name=n, size_wh=size, K=K, dist=dist, R=R, t=t))
    finally:
        fi.release()
        fe.release()
    return Rig(cameras=tuple(cams), name=name)


# -- COLMAP text --------------------------------------------------------------------------------------

def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def _R_from_wxyz(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = (float(v) for v in q)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def _pose_str(R: np.ndarray, t: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in (*_quat_wxyz(R), *t))


def _colmap_camera_params(cam: Camera) -> tuple[str, list[float]]:
    if abs(cam.K[0, 1]) > 1e-12:
        raise ValueError(f"camera {cam.name!r}: K has skew {cam.K[0, 1]:g}; COLMAP cameras have none")
    d = np.zeros(12)
    d[: cam.dist.size] = cam.dist
    if np.any(d[8:]):
        raise ValueError(f"camera {cam.name!r}: thin-prism distortion (s1..s4) has no COLMAP model")
    Kc = colmap_K_from_opencv(cam.K)
    base = [Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2]]
    if np.any(d[4:8]):
        return "FULL_OPENCV", base + d[:8].tolist()
    return "OPENCV", base + d[:4].tolist()


def write_colmap_text(folder: str | os.PathLike, rig: Rig) -> Path:
    """Write ``cameras.txt``, ``images.txt``, ``rigs.txt``, ``frames.txt``, ``points3D.txt`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cams = ["# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    imgs = ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    ref = rig.cameras[0]
    rig_from_world = (ref.R, ref.t)
    world_from_rig = invert(*rig_from_world)
    sensors = []
    for i, cam in enumerate(rig, start=1):
        model, params = _colmap_camera_params(cam)
        cams.append(f"{i} {model} {cam.size_wh[0]} {cam.size_wh[1]} " + " ".join(repr(float(p)) for p in params))
        imgs.append(f"{i} {_pose_str(cam.R, cam.t)} {i} {cam.name}/000000.png")
        imgs.append("")
        if i > 1:
            sensors.append(f"CAMERA {i} 1 {_pose_str(*compose((cam.R, cam.t), world_from_rig))}")
    rigs = ["# RIG_ID, NUM_SENSORS, REF_SENSOR_TYPE, REF_SENSOR_ID, SENSORS[] as (SENSOR_TYPE, SENSOR_ID, "
            "HAS_POSE, [QW, QX, QY, QZ, TX, TY, TZ])", f"1 {len(rig)} CAMERA 1 " + " ".join(sensors)]
    frames = ["# FRAME_ID, RIG_ID, RIG_FROM_WORLD[QW, QX, QY, QZ, TX, TY, TZ], NUM_DATA_IDS, DATA_IDS[]",
              f"1 1 {_pose_str(*rig_from_world)} {len(rig)} " + " ".join(f"CAMERA {i} {i}"
                                                                          for i in range(1, len(rig) + 1))]
    for fname, lines in (("cameras.txt", cams), ("images.txt", imgs), ("rigs.txt", rigs), ("frames.txt", frames),
                         ("points3D.txt", ["# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]"])):
        atomic_write_text(folder / fname, "\n".join(lines).rstrip(" ") + "\n")
    return folder


def _data_lines(path: Path) -> list[list[str]]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def read_colmap_text(folder: str | os.PathLike, *, name: str = "rig", frame_id: int | None = None) -> Rig:
    """A rig from a COLMAP text model: the images of one frame (default: the first in frames.txt, or every
    image when there is no frames.txt); camera names from the image names' first folder (or file stem)."""
    folder = Path(folder)
    cam_rows = {}
    for row in _data_lines(folder / "cameras.txt"):
        cid, model, w, h, *params = row
        p = np.array([float(v) for v in params])
        if model in ("OPENCV", "FULL_OPENCV", "PINHOLE"):
            fx, fy, cx, cy = p[:4]
            dist = p[4:]
        elif model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
            fx = fy = p[0]
            cx, cy = p[1:3]
            dist = np.array([*p[3:5], 0, 0, 0])[:5] if len(p) > 3 else np.zeros(0)
            if model == "SIMPLE_RADIAL":
                dist = np.array([p[3], 0, 0, 0])
        else:
            raise ValueError(f"{folder / 'cameras.txt'}: camera {cid}: model {model} not supported "
                             f"(OPENCV, FULL_OPENCV, PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL)")
        if dist.size not in (0, 4, 5, 8):
            dist = np.concatenate([dist, np.zeros(8 - dist.size)])[:8]
        K = opencv_K_from_colmap(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]))
        cam_rows[int(cid)] = ((int(w), int(h)), K, dist)
    lines = _data_lines(folder / "images.txt")
    images = {}
    for row in lines:
        if len(row) == 10:  # image lines; POINTS2D lines hold 3 × k values
            images[int(row[0])] = (row[1:8], int(row[8]), row[9])
    wanted = list(images)
    if (folder / "frames.txt").is_file():
        frs = _data_lines(folder / "frames.txt")
        fr = frs[0] if frame_id is None else next((f for f in frs if int(f[0]) == frame_id), None)
        if fr is None:
            raise ValueError(f"{folder / 'frames.txt'}: no frame {frame_id}")
        n = int(fr[9])
        wanted = [int(fr[10 + 3 * k + 2]) for k in range(n) if fr[10 + 3 * k] == "CAMERA"]
    cams = []
    for iid in wanted:
        pose, cid, iname = images[iid]
        size, K, dist = cam_rows[cid]
        parts = Path(iname).parts
        cname = parts[0] if len(parts) > 1 else Path(iname).stem
        q, t = [float(v) for v in pose[:4]], np.array([float(v) for v in pose[4:]])
        cams.append(Camera(name=cname, size_wh=size, K=K, dist=dist, R=_R_from_wxyz(q), t=t))
    return Rig(cameras=tuple(cams), name=name)
