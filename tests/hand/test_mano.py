"""MANO import with a MANO-structured file the test generates (no MANO data is shipped or read)."""

import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse as sp

from hmdo_geom.hand.mano import MANO_FROM_SKELETON, load_mano
from hmdo_geom.hand.model import HandModel, PoseMode
from hmdo_geom.hand.skeleton import rodrigues

MANO_PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])


def _mano_like(model: HandModel, rng: np.random.Generator) -> dict:
    """Arrays laid out as in a MANO file, built from the open model plus random blend shapes."""
    n = len(model.vertices)
    W = np.empty_like(model.weights)
    W[:, MANO_FROM_SKELETON] = model.weights
    # a regressor averaging the 6 vertices nearest each joint, so the joints differ from the model's
    rows, cols, vals = [], [], []
    J_mano = np.empty((16, 3))
    J_mano[MANO_FROM_SKELETON] = model.joints
    for m in range(16):
        idx = np.argsort(np.linalg.norm(model.vertices - J_mano[m], axis=1))[:6]
        rows += [m] * 6
        cols += idx.tolist()
        vals += [1 / 6] * 6
    return {"v_template": model.vertices.copy(), "f": model.faces.astype(np.uint32), "weights": W,
            "kintree_table": np.stack([np.where(MANO_PARENTS < 0, 2 ** 32 - 1, MANO_PARENTS),
                                       np.arange(16)]).astype(np.int64),
            "J_regressor": sp.csc_matrix((vals, (rows, cols)), shape=(16, n)),
            "shapedirs": rng.normal(0, 1e-3, (n, 3, 10)), "posedirs": rng.normal(0, 2e-3, (n, 3, 135))}


def _mano_reference(a: dict, pose: np.ndarray, trans: np.ndarray, betas: np.ndarray) -> tuple[np.ndarray, ...]:
    """The MANO forward pass written from its paper (independent of hmdo_geom.hand.model)."""
    v = a["v_template"] + a["shapedirs"] @ betas
    J = a["J_regressor"] @ v
    R = rodrigues(pose.reshape(16, 3))
    v = v + a["posedirs"] @ (R[1:] - np.eye(3)).reshape(-1)
    G = np.zeros((16, 4, 4))
    for m in range(16):
        L = np.eye(4)
        L[:3, :3] = R[m]
        L[:3, 3] = J[m] - (J[MANO_PARENTS[m]] if m else 0)
        G[m] = L if m == 0 else G[MANO_PARENTS[m]] @ L
    joints = G[:, :3, 3] + trans
    Gr = G.copy()
    Gr[:, :3, 3] -= np.einsum("mab,mb->ma", G[:, :3, :3], J)
    T = np.einsum("nm,mab->nab", a["weights"], Gr)
    verts = np.einsum("nab,nb->na", T[:, :3, :3], v) + T[:, :3, 3] + trans
    return verts, joints


class _FakeCh:
    """Pickles as ``chumpy.ch.Ch`` (registered in sys.modules only while dumping)."""

    def __init__(self, x):
        self.x = x
        self._dirty = True


def _dump_with_chumpy(path, arrays: dict) -> None:
    mod = types.ModuleType("chumpy.ch")
    pkg = types.ModuleType("chumpy")
    _FakeCh.__module__, _FakeCh.__qualname__ = "chumpy.ch", "Ch"
    mod.Ch = _FakeCh
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = pkg, mod
    try:
        d = dict(arrays)
        d["v_template"] = _FakeCh(arrays["v_template"])
        d["shapedirs"] = _FakeCh(arrays["shapedirs"])
        with open(path, "wb") as fh:
            pickle.dump(d, fh, protocol=2)
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]


@pytest.mark.parametrize("fmt", ["pkl", "npz"])
def test_mano_import_matches_reference(right_hand, tmp_path, fmt):
    rng = np.random.default_rng(0)
    a = _mano_like(right_hand, rng)
    path = tmp_path / f"MANO_RIGHT.{fmt}"
    if fmt == "pkl":
        _dump_with_chumpy(path, a)
        assert "chumpy" not in sys.modules
    else:
        np.savez(path, **{k: (v.toarray() if sp.issparse(v) else v) for k, v in a.items()})
    betas = rng.normal(0, 1, 10)
    model = load_mano(path, betas=betas)
    assert model.side == "right" and model.metadata["source"] == "mano"
    assert model.vertices.shape == right_hand.vertices.shape
    pose = rng.normal(0, 0.4, 48)
    trans = rng.normal(0, 0.05, 3)
    theta = np.zeros(HandModel.n_params(PoseMode.FREE))
    theta[:3], theta[3:6] = pose[:3], trans
    for j in range(1, 16):
        theta[6 + 3 * (j - 1):9 + 3 * (j - 1)] = pose[3 * MANO_FROM_SKELETON[j]:3 * MANO_FROM_SKELETON[j] + 3]
    ref_v, ref_j = _mano_reference(a, pose, trans, betas)
    np.testing.assert_allclose(model.skin(theta, PoseMode.FREE), ref_v, atol=1e-12)
    np.testing.assert_allclose(model.joints_posed(theta, PoseMode.FREE), ref_j[MANO_FROM_SKELETON], atol=1e-12)
    # anatomical poses and Jacobians work on the imported model too
    th = HandModel.sample_pose(rng)
    X, J = model.keypoint_jacobian(th)
    assert np.isfinite(J).all() and X.shape == (21, 3)


def test_mano_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="MANO"):
        load_mano(tmp_path / "missing.pkl")
    bad = tmp_path / "bad.npz"
    np.savez(bad, v_template=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="f"):
        load_mano(bad)
