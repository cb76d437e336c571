"""Shared fixtures: the real data in ../shared/data (skipped with a reason when absent), and the comparison of
two reconstructed-sequence folders used by the pipeline and scale-out tests."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """``$HMDO_SHARED_DATA`` or ``<repo>/../shared/data``."""
    env = os.environ.get("HMDO_SHARED_DATA")
    return Path(env) if env else (REPO_ROOT.parent / "shared" / "data")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real data folder {d} is absent (set HMDO_SHARED_DATA or check out ../shared)")
    return d


# --------------------------------------------------------------------- comparing two sequence folders
# JSON keys that legitimately differ between runs (timings are dropped by name below)
_STRIP = ("provenance", "created_utc", "resumed", "views_written", "views_kept", "started_utc", "out_root")


def _strip(obj):
    """JSON content without what legitimately differs between runs (timings, provenance, resume counts)."""
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items()
                if k not in _STRIP and "seconds" not in k and "timings" not in k and not k.endswith("_ms")}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


# Runs in different interpreters (a worker, a fresh CLI process, this test process after the rest of the suite)
# were seen to differ in the last bit of some hand-mesh coordinates (1e-16 m); everything is compared to
# 1e-9 relative, far below any quantity a stage reports, and integers and strings exactly.
RTOL, ATOL = 1e-9, 1e-12


def _close(a, b, where: str) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert isinstance(b, (int, float)) and isinstance(a, (int, float)), where
        assert a == b or abs(a - b) <= ATOL + RTOL * abs(b), f"{where}: {a} != {b}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _close_arrays(a, b, where: str) -> None:
    if a is None or b is None or a.dtype.kind != "f":
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=where)


def _arrays(path: Path, root: Path):
    """The content of an output file as comparable values (arrays of meshes, images, npz; stripped JSON)."""
    from hmdo_geom.fileio import read_image
    from hmdo_geom.mesh.io import load_mesh

    if path.suffix == ".ply":
        m = load_mesh(path)
        return {"v": m.vertices, "f": m.faces, "c": m.vertex_colors}
    if path.suffix == ".png":
        return {"img": read_image(path, unchanged=True)}
    if path.suffix == ".npz":
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    if path.suffix == ".json":
        doc = _strip(json.loads(path.read_text().replace(str(root), "SEQ")))
        if path.name == "segmentation.json":  # its per-view areas cover only the views of the last run
            doc.pop("views", None)
        return {"json": doc}
    return {"bytes": path.read_bytes()}


def _stage_output(rel: Path) -> bool:
    """Files the stages write (not the run records, nor the quality report a test may add)."""
    if str(rel) in ("reports/pipeline.json", "manifest.json", "hand/manifest.json", "report.json", "report.html"):
        return False
    return rel.parts[0] != "report" and not (rel.parts[0] == "overlays" and rel.parts[1] != "pose")


def assert_same_outputs(a: Path, b: Path) -> int:
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and _stage_output(p.relative_to(a)))
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and _stage_output(p.relative_to(b)))
    assert files_a == files_b
    for rel in files_a:
        va, vb = _arrays(a / rel, a), _arrays(b / rel, b)
        assert va.keys() == vb.keys(), rel
        for k in va:
            if isinstance(va[k], np.ndarray) or va[k] is None:
                _close_arrays(va[k], vb[k], str(rel))
            elif k == "json":
                _close(va[k], vb[k], str(rel))
            else:
                assert va[k] == vb[k], f"{rel}: {k} differs"
    return len(files_a)


@pytest.fixture
def same_outputs():
    """``same_outputs(a, b) -> n_files``: assert two SEQ folders hold the same stage outputs (see above)."""
    return assert_same_outputs


def make_pipeline_case(root: Path, *, n_frames: int = 3, oracle: bool = False) -> dict:
    """A 4-camera 256×192 synthetic tiger session (with truth/), its true-shape template (template.ply + a
    120-node graph) and the open hand model (hand.npz) under ``root``; the paths as a dict.

    ``oracle``: the session's kp2d.json from the simulated detector's oracle model (the honest one otherwise).
    """
    from hmdo_geom.dataset import provenance, write_template
    from hmdo_geom.hand.model import HandModel
    from hmdo_geom.mesh.topology import topology_report
    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.keypoints import SimulatedDetectorOptions
    from hmdo_geom.synth.render import RenderOptions
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.synth.sequence import SequenceOptions, write_interaction_sequence
    from template_builder.graph import GraphOptions, build_deformation_graph

    model = HandModel.build("right")
    model.save(root / "hand.npz")
    rig = make_rig(SynthRigOptions(n_cameras=4), seed=0)
    doll = make_doll("tiger", seed=0, target_vertices=6000)
    session = root / "session"
    write_interaction_sequence(session, rig, doll, hand=model, seed=0,
                               options=SequenceOptions(n_frames=n_frames, render=RenderOptions(scale=0.125),
                                                       detector=SimulatedDetectorOptions(oracle=oracle)))
    graph = build_deformation_graph(doll, GraphOptions(n_nodes=120))
    write_template(root / "template", doll, topology_report(doll).to_dict(), graph=graph.to_npz_dict(),
                   prov=provenance("test: synthetic tiger template"))
    return {"root": root, "session": session, "rig": session / "truth" / "rig.json", "template": root / "template",
            "hand_model": root / "hand.npz", "keypoints": session / "kp2d.json"}


@pytest.fixture(scope="session")
def pipeline_case():
    """:func:`make_pipeline_case`, for module fixtures that build their own case."""
    return make_pipeline_case
