"""Running the exported segmentation network through OpenCV's DNN module (no torch needed).

``OnnxSegmenter(net.onnx)`` reads the model and its ``net.onnx.json`` sidecar (input size, threshold) written
by :func:`hmdo_geom.segment.net.export_onnx`; :meth:`OnnxSegmenter.probability` resizes a frame to the
network's input, runs it and resizes the object probability back to the frame (bilinear), and
:meth:`OnnxSegmenter.segment` thresholds it and drops small components.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from hmdo_geom.fileio import read_json, sha256_file

log = logging.getLogger(__name__)


class OnnxSegmenter:
    """An exported segmentation network loaded with ``cv2.dnn.readNetFromONNX``.

    Parameters
    ----------
    model_path : the ``.onnx`` file (its ``.onnx.json`` sidecar gives the input size; without one the input
        size is read from the graph through onnx when installed, else ``input_hw`` must be given)
    input_hw : (H, W), optional override of the input size
    """

    def __init__(self, model_path: str | os.PathLike, *, input_hw: tuple[int, int] | None = None) -> None:
        import cv2

        self.path = Path(model_path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such model file")
        side = self.path.with_name(self.path.name + ".json")
        self.meta = read_json(side) if side.is_file() else {}
        hw = input_hw or self.meta.get("input_hw") or _graph_input_hw(self.path)
        if hw is None:
            raise ValueError(f"{self.path}: input size unknown (no {side.name} sidecar); pass input_hw")
        self.input_hw = (int(hw[0]), int(hw[1]))
        self.threshold = float(self.meta.get("threshold", 0.5))
        try:
            self.net = cv2.dnn.readNetFromONNX(str(self.path))
        except cv2.error as exc:
            raise ValueError(f"{self.path}: OpenCV cannot load this ONNX model "
                             f"({str(exc).strip().splitlines()[-1]})") from None
        if self.net.empty():
            raise ValueError(f"{self.path}: OpenCV loaded an empty network")

    def describe(self) -> dict:
        return {"path": str(self.path), "sha256": sha256_file(self.path), "input_hw": list(self.input_hw),
                "threshold": self.threshold, "training": self.meta.get("training")}

    def forward(self, batch: np.ndarray) -> np.ndarray:
        """(B, h, w) float32 probabilities of (B, h, w, 3) uint8 RGB images already at the input size."""
        batch = np.asarray(batch)
        h, w = self.input_hw
        if batch.ndim != 4 or batch.shape[1:] != (h, w, 3):
            raise ValueError(f"forward: expected (B, {h}, {w}, 3) uint8 RGB, got {batch.shape}")
        out = []
        for img in batch:  # the exported graph has a static batch of 1
            blob = np.ascontiguousarray(img.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
            self.net.setInput(blob)
            res = self.net.forward()
            out.append(np.asarray(res, np.float32).reshape(h, w))
        return np.stack(out)

    def probability(self, image: np.ndarray) -> np.ndarray:
        """(H, W) float32 object probability of an (H, W, 3) uint8 RGB frame."""
        import cv2

        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"image: expected (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
        H, W = image.shape[:2]
        h, w = self.input_hw
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA) if (H, W) != (h, w) else image
        p = self.forward(small[None])[0]
        return cv2.resize(p, (W, H), interpolation=cv2.INTER_LINEAR) if (H, W) != (h, w) else p

    def segment(self, image: np.ndarray, *, options=None) -> np.ndarray:
        """(H, W) bool object mask: probability above the threshold, small components dropped."""
        from hmdo_geom.segment.classical import ClassicalOptions, drop_small_components

        o = options or ClassicalOptions()
        mask = self.probability(image) > self.threshold
        return drop_small_components(mask, o.min_area_frac, o.min_area_px)


def _graph_input_hw(path: Path) -> tuple[int, int] | None:
    try:
        import onnx
    except ImportError:
        return None
    try:
        dims = onnx.load(str(path)).graph.input[0].type.tensor_type.shape.dim
        return int(dims[2].dim_value), int(dims[3].dim_value)
    except Exception:  # noqa: BLE001 - any parse failure: the size is simply unknown
        return None
