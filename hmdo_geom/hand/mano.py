"""Load a MANO model file (held by the user under MANO's own licence) into a :class:`HandModel`.

MANO (Romero et al. 2017) files are Python-2 pickles whose arrays may be chumpy objects; chumpy is
not needed here: its classes are replaced at unpickling time by a stand-in that keeps the pickled
state, from which the array is taken. ``.npz`` files with the same keys are read too. Keys used:
``v_template (778, 3)``, ``f (1538, 3)``, ``weights (778, 16)``, ``kintree_table (2, 16)``,
``J_regressor (16, 778)`` (dense or scipy sparse), optional ``shapedirs (778, 3, 10)`` and
``posedirs (778, 3, 135)``. No MANO data ships with this project.

MANO's joint order (wrist; index, middle, little, ring, thumb × 3) is permuted into the skeleton
order of :mod:`hmdo_geom.hand.skeleton` (wrist; thumb, index, middle, ring, little × 3), weights and
pose blend shapes with it, so the model has the same API as the open one: anatomical and free poses,
limits, FK, LBS (with MANO's pose correctives) and keypoint Jacobians. Fingertips are MANO's usual
tip vertices (745, 317, 444, 556, 673) for 778-vertex files, otherwise the vertex furthest along each
finger's last bone among the vertices it dominates.
"""

from __future__ import annotations

import logging
import pickle
from pathlib import Path

import numpy as np

from hmdo_geom.hand.model import HandModel
from hmdo_geom.hand.skeleton import N_JOINTS, default_parents, joint_frames, keypoints_from_joints

logger = logging.getLogger(__name__)

#: skeleton joint j is MANO joint MANO_FROM_SKELETON[j]
MANO_FROM_SKELETON = np.array([0, 13, 14, 15, 1, 2, 3, 4, 5, 6, 10, 11, 12, 7, 8, 9], dtype=np.int64)
#: MANO's conventional fingertip vertices, thumb to little (778-vertex topology)
MANO_TIP_VERTICES = np.array([745, 317, 444, 556, 673], dtype=np.int64)


class _ChumpyStandIn:
    """Replaces any chumpy class while unpickling; keeps the state to recover the array."""

    def __init__(self, *args, **kwargs) -> None:
        self._state = None

    def __setstate__(self, state) -> None:
        self._state = state

    def array(self) -> np.ndarray:
        st = self._state
        if isinstance(st, dict):
            for key in ("x", "a", "r"):
                if key in st and isinstance(st[key], np.ndarray):
                    return st[key]
            for v in st.values():
                if isinstance(v, np.ndarray):
                    return v
        if isinstance(st, np.ndarray):
            return st
        raise ValueError("a chumpy object in the MANO file holds no array")


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if module.split(".")[0] == "chumpy":
            return _ChumpyStandIn
        return super().find_class(module, name)


def _as_array(x) -> np.ndarray:
    if isinstance(x, _ChumpyStandIn):
        return np.asarray(x.array())
    if hasattr(x, "toarray"):
        return np.asarray(x.toarray())
    return np.asarray(x)


def read_mano_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a MANO pickle or npz as numpy (dense) arrays."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"MANO model file not found: {path}")
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    else:
        with open(path, "rb") as fh:
            raw = _Unpickler(fh, encoding="latin1").load()
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: expected a pickled dict of MANO arrays, got {type(raw).__name__}")
    out = {}
    for k, v in raw.items():
        try:
            out[k] = _as_array(v)
        except (ValueError, TypeError):
            continue
    for key in ("v_template", "f", "weights", "kintree_table", "J_regressor"):
        if key not in out:
            raise ValueError(f"{path}: MANO field {key!r} missing (found {sorted(out)})")
    return out


def load_mano(path: str | Path, *, betas: np.ndarray | None = None, side: str | None = None) -> HandModel:
    """A :class:`HandModel` from a MANO file.

    Parameters
    ----------
    path : .pkl or .npz MANO model
    betas : (≤10,) float64, optional shape coefficients (applied to ``v_template`` through ``shapedirs``)
    side : "right" or "left", optional; default from the file name (``MANO_LEFT``) or "right"

    Returns
    -------
    HandModel with ``metadata["source"] = "mano"`` and the vertex order of the file
    """
    path = Path(path)
    a = read_mano_arrays(path)
    V = np.asarray(a["v_template"], dtype=np.float64)
    n = len(V)
    if V.shape != (n, 3) or a["weights"].shape != (n, N_JOINTS) or a["J_regressor"].shape != (N_JOINTS, n):
        raise ValueError(f"{path}: expected v_template (N, 3), weights (N, 16), J_regressor (16, N); got "
                         f"{V.shape}, {a['weights'].shape}, {a['J_regressor'].shape}")
    kin = np.asarray(a["kintree_table"]).astype(np.int64)
    mano_parents = kin[0].copy()
    mano_parents[0] = -1
    expected = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])
    if not np.array_equal(mano_parents, expected):
        raise ValueError(f"{path}: kintree_table parents {mano_parents.tolist()}, expected MANO's "
                         f"{expected.tolist()}")
    if betas is not None:
        if "shapedirs" not in a:
            raise ValueError(f"{path}: betas given but the file has no shapedirs")
        betas = np.asarray(betas, dtype=np.float64)
        sd = np.asarray(a["shapedirs"], dtype=np.float64)
        V = V + sd[:, :, :len(betas)] @ betas
    if side is None:
        side = "left" if "left" in path.name.lower() else "right"
    J = (np.asarray(a["J_regressor"], dtype=np.float64) @ V)[MANO_FROM_SKELETON]
    W = np.asarray(a["weights"], dtype=np.float64)[:, MANO_FROM_SKELETON]
    if n == 778:
        tv = MANO_TIP_VERTICES.copy()
    else:
        tv = np.zeros(5, dtype=np.int64)
        dom = W.argmax(axis=1)
        for i, j in enumerate((3, 6, 9, 12, 15)):
            cand = np.flatnonzero(dom == j)
            if len(cand) == 0:
                raise ValueError(f"{path}: no vertex is dominated by joint {j}; cannot place the fingertip")
            d = J[j] - J[j - 1]
            tv[i] = cand[np.argmax((V[cand] - J[j]) @ d)]
    kp = keypoints_from_joints(J, V[tv])
    pc = None
    if "posedirs" in a:
        P = np.asarray(a["posedirs"], dtype=np.float64)
        if P.shape != (n, 3, 9 * (N_JOINTS - 1)):
            raise ValueError(f"{path}: posedirs: expected ({n}, 3, 135), got {P.shape}")
        P = P.reshape(n, 3, N_JOINTS - 1, 9)[:, :, MANO_FROM_SKELETON[1:] - 1]
        pc = P.reshape(n, 3, -1)
    faces = np.asarray(a["f"]).astype(np.int64)
    logger.info("MANO model %s: %d vertices, side %s", path.name, n, side)
    return HandModel(side=side, vertices=V, faces=faces, weights=W, joints=J, parents=default_parents(),
                     axes=joint_frames(kp, side), tips=V[tv].copy(), tip_vertices=tv, pose_correctives=pc,
                     metadata={"source": "mano", "file": str(path)})
