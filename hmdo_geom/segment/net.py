"""The paper's segmentation network (Fig. 4): an encoder-decoder supervised by masks at several scales.

Optional ``learn`` extra (torch, CPU is fine): ``pip install 'hmdo-geom[learn]'``. The network is a small
U-Net-style encoder-decoder: four encoder stages (two 3×3 conv + BN + ReLU, stride-2 downsampling), a decoder
that upsamples (bilinear) and fuses the skip connections, and a sigmoid side output at every decoder scale
(1/8, 1/4, 1/2, 1/1). Training minimises the MSE between each side output and the target mask resized to
its scale (area interpolation), summed over scales (§5.1: MSE loss, SGD). The paper's learning rate of 1e-5
is for its long schedule; the default here (SGD, momentum 0.9, lr 0.05, cosine decay) trains a usable net in
minutes on a CPU. Only the full-resolution output is exported to ONNX (``dynamo=False``, a static input
size) and run through ``cv2.dnn`` by :mod:`hmdo_geom.segment.infer`, so inference needs no torch.
"""

from __future__ import annotations

import logging
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

EXTRA_HINT = "pip install 'hmdo-geom[learn]'"


def _torch():
    try:
        import torch
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError(f"the segmentation network needs torch: {EXTRA_HINT}") from None
    return torch


@dataclass(frozen=True, kw_only=True)
class NetOptions:
    """Architecture and training parameters.

    Attributes
    ----------
    width : int, channels of the first encoder stage (doubled per stage)
    depth : int, number of downsampling stages (the input size must be divisible by 2**depth)
    steps : int, SGD steps
    batch : int, composites per step
    lr : float, initial SGD learning rate (cosine decay to 2 % of it)
    momentum : float
    weight_decay : float
    scale_weights : tuple of float, weight of each side output, coarsest first (len = depth)
    threads : int, torch CPU threads (0: torch's default)
    max_seconds : float, wall-clock budget of training (0: none); the learning-rate schedule follows
        whichever of steps and time runs out first, and training stops at the budget
    """

    width: int = 16
    depth: int = 3
    steps: int = 1500
    batch: int = 16
    lr: float = 0.05
    momentum: float = 0.9
    weight_decay: float = 1e-4
    scale_weights: tuple[float, ...] = (0.25, 0.5, 1.0)
    threads: int = 0
    max_seconds: float = 0.0

    def __post_init__(self) -> None:
        if self.depth < 1 or self.width < 2:
            raise ValueError(f"NetOptions: expected depth >= 1 and width >= 2, got {self.depth}, {self.width}")
        if len(self.scale_weights) != self.depth:
            raise ValueError(f"NetOptions.scale_weights: expected {self.depth} weights (one per decoder scale), "
                             f"got {len(self.scale_weights)}")


def build_net(options: NetOptions | None = None):
    """The encoder-decoder as a ``torch.nn.Module``: input (B, 3, H, W) float RGB in [0, 1]; in training mode
    it returns the list of side outputs (coarsest first) in [0, 1], in eval mode the full-resolution one."""
    torch = _torch()
    nn = torch.nn
    F = torch.nn.functional
    o = options or NetOptions()

    def block(cin, cout):
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    class SegNet(nn.Module):
        def __init__(self):
            super().__init__()
            ch = [o.width * 2 ** i for i in range(o.depth + 1)]
            self.stem = block(3, ch[0])
            self.down = nn.ModuleList([block(ch[i], ch[i + 1]) for i in range(o.depth)])
            self.up = nn.ModuleList([block(ch[i + 1] + ch[i], ch[i]) for i in reversed(range(o.depth))])
            self.heads = nn.ModuleList([nn.Conv2d(ch[i], 1, 1) for i in reversed(range(o.depth))])

        def forward(self, x):
            x = (x - 0.45) / 0.25
            skips = [self.stem(x)]
            for d in self.down:
                skips.append(d(F.max_pool2d(skips[-1], 2)))
            y = skips[-1]
            outs = []
            for k, (u, head) in enumerate(zip(self.up, self.heads, strict=True)):
                y = F.interpolate(y, scale_factor=2.0, mode="bilinear", align_corners=False)
                y = u(torch.cat([y, skips[-2 - k]], dim=1))
                outs.append(torch.sigmoid(head(y)))
            return outs if self.training else outs[-1]

    return SegNet()


def multiscale_mse(outputs, target, weights) -> object:
    """Σ_s w_s · MSE(output_s, target resized to output_s) — the multi-scale mask supervision of Fig. 4."""
    torch = _torch()
    F = torch.nn.functional
    loss = 0.0
    for out, w in zip(outputs, weights, strict=True):
        t = target if out.shape[-2:] == target.shape[-2:] else F.adaptive_avg_pool2d(target, out.shape[-2:])
        loss = loss + w * F.mse_loss(out, t)
    return loss


def to_tensor(images: np.ndarray):
    """(B, H, W, 3) uint8 RGB → (B, 3, H, W) float32 tensor in [0, 1]."""
    torch = _torch()
    return torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2), dtype=np.float32) / 255.0)


@dataclass(frozen=True, kw_only=True)
class TrainResult:
    """What training did: losses per step, wall time, options."""

    losses: list
    seconds: float
    options: dict
    input_hw: tuple[int, int]


def train_net(generator, options: NetOptions | None = None, *, seed: int = 0,
              progress: Callable[[int, int, float], None] | None = None):
    """Train the network on composites from ``generator`` (:class:`~hmdo_geom.segment.composites.CompositeGenerator`).

    Returns (model in eval mode, :class:`TrainResult`). Deterministic for a seed on one machine (torch CPU
    kernels and the composite stream are seeded).
    """
    torch = _torch()
    o = options or NetOptions()
    w, h = generator.options.size_wh
    if h % 2 ** o.depth or w % 2 ** o.depth:
        raise ValueError(f"composite size {w}×{h}: both sides must be divisible by 2**depth = {2 ** o.depth}")
    if o.threads > 0:
        torch.set_num_threads(o.threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = build_net(o)
    net.train()
    opt = torch.optim.SGD(net.parameters(), lr=o.lr, momentum=o.momentum, weight_decay=o.weight_decay)
    losses = []
    t0 = time.perf_counter()
    for step in range(o.steps):
        frac = step / max(o.steps, 1)
        if o.max_seconds > 0:
            elapsed = time.perf_counter() - t0
            if elapsed >= o.max_seconds:
                log.info("training stopped at its %.0f s budget after %d steps", o.max_seconds, step)
                break
            frac = max(frac, elapsed / o.max_seconds)
        for group in opt.param_groups:
            group["lr"] = o.lr * (0.02 + 0.98 * 0.5 * (1 + np.cos(np.pi * min(frac, 1.0))))
        images, masks = generator.batch(o.batch, rng)
        x = to_tensor(images)
        y = torch.from_numpy(masks[:, None].astype(np.float32))
        loss = multiscale_mse(net(x), y, o.scale_weights)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if progress is not None:
            progress(step + 1, o.steps, losses[-1])
        if not np.isfinite(losses[-1]):
            raise ValueError(f"training diverged at step {step} (loss {losses[-1]}); lower the learning rate")
    net.eval()
    return net, TrainResult(losses=losses, seconds=time.perf_counter() - t0, options=asdict(o), input_hw=(h, w))


def predict_torch(net, images: np.ndarray) -> np.ndarray:
    """(B, H, W) float32 object probability of (B, H, W, 3) uint8 images at the network's input size."""
    torch = _torch()
    net.eval()
    with torch.no_grad():
        return net(to_tensor(images))[:, 0].numpy()


def export_onnx(net, path: str | os.PathLike, input_hw: tuple[int, int], *, meta: dict | None = None) -> Path:
    """Export the eval-mode network to ONNX (opset 17, static input (1, 3, H, W)) plus a ``.json`` sidecar.

    The sidecar records the input size, the threshold and ``meta`` (training record); the ONNX graph is
    checked with ``onnx.checker`` when onnx is installed. Both files are written atomically.
    """
    torch = _torch()
    from hmdo_geom.fileio import atomic_path, write_json

    path = Path(path)
    h, w = input_hw
    net.eval()
    dummy = torch.zeros(1, 3, h, w)
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter is asked for on purpose
        torch.onnx.export(net, (dummy,), str(tmp), input_names=["image"], output_names=["mask"], opset_version=17,
                          dynamo=False)
        try:
            import onnx
        except ImportError:  # pragma: no cover
            log.info("onnx not installed; skipping the ONNX checker")
        else:
            onnx.checker.check_model(onnx.load(str(tmp)))
    write_json(sidecar_path(path), {"format": "hmdo-segnet", "input_hw": [h, w], "input": "RGB float [0, 1] NCHW",
                                    "threshold": 0.5, **(meta or {})})
    return path


def sidecar_path(model_path: str | os.PathLike) -> Path:
    """``net.onnx`` → ``net.onnx.json``."""
    p = Path(model_path)
    return p.with_name(p.name + ".json")
