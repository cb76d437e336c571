"""The encoder-decoder (Fig. 4): multi-scale outputs, a few SGD steps lower the loss, ONNX → cv2.dnn agrees."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.segment.composites import CompositeGenerator, CompositeOptions

from .conftest import finger, two_sphere_doll

torch = pytest.importorskip("torch", reason="the learn extra (torch) is not installed")

from hmdo_geom.segment.net import NetOptions, build_net, export_onnx, predict_torch, train_net  # noqa: E402


def _background(h=48, w=64, seed=0):
    rng = np.random.default_rng(seed)
    base = np.linspace(60, 200, w)[None, :, None] * np.array([0.9, 0.85, 0.7])[None, None]
    return np.clip(base + rng.normal(0, 8, (h, w, 3)), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def generator():
    return CompositeGenerator(two_sphere_doll(), [_background()], hand_meshes=[finger()],
                              options=CompositeOptions(size_wh=(32, 24)))


def test_multiscale_outputs():
    net = build_net(NetOptions(width=4, depth=3, scale_weights=(1.0, 1.0, 1.0)))
    net.train()
    outs = net(torch.rand(2, 3, 24, 32))
    assert [tuple(o.shape) for o in outs] == [(2, 1, 6, 8), (2, 1, 12, 16), (2, 1, 24, 32)]
    assert all(float(o.detach().min()) >= 0 and float(o.detach().max()) <= 1 for o in outs)
    net.eval()
    assert tuple(net(torch.rand(1, 3, 24, 32)).shape) == (1, 1, 24, 32)


def test_few_steps_lower_the_loss(generator):
    _, res = train_net(generator, NetOptions(width=4, steps=14, batch=4, threads=1), seed=0)
    assert len(res.losses) == 14 and all(np.isfinite(res.losses))
    assert np.mean(res.losses[-3:]) < 0.8 * np.mean(res.losses[:3])
    _, again = train_net(generator, NetOptions(width=4, steps=3, batch=4, threads=1), seed=0)
    # Seeded: the same composites and initial weights, so the same losses until the schedules (cosine over 3
    # vs 14 steps) part after the first update.
    np.testing.assert_allclose(again.losses[:2], res.losses[:2], rtol=1e-5)


def test_onnx_cv2_dnn_matches_torch(generator, tmp_path):
    pytest.importorskip("onnx", reason="onnx (learn extra) checks the exported graph")
    from hmdo_geom.segment.infer import OnnxSegmenter

    net, res = train_net(generator, NetOptions(width=4, steps=2, batch=2, threads=1), seed=1)
    path = export_onnx(net, tmp_path / "net.onnx", res.input_hw, meta={"training": {"steps": 2}})
    seg = OnnxSegmenter(path)
    assert seg.input_hw == (24, 32)
    images, _ = generator.batch(3, np.random.default_rng(5))
    np.testing.assert_allclose(seg.forward(images), predict_torch(net, images), atol=1e-4)
    big = np.repeat(np.repeat(images[0], 4, axis=0), 4, axis=1)  # a 128×96 frame: resized in and out
    assert seg.probability(big).shape == (96, 128)
    assert seg.segment(big).dtype == bool


def test_bad_model_names_the_file(tmp_path):
    from hmdo_geom.segment.infer import OnnxSegmenter

    bad = tmp_path / "garbage.onnx"
    bad.write_bytes(b"not a model")
    (tmp_path / "garbage.onnx.json").write_text('{"input_hw": [24, 32]}')
    with pytest.raises(ValueError, match="garbage.onnx"):
        OnnxSegmenter(bad)
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        OnnxSegmenter(tmp_path / "missing.onnx")
