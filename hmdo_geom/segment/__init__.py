"""Object segmentation (paper §4.2): masks ``S_n`` of the object's visible pixels in every view.

* :mod:`~hmdo_geom.segment.classical` — the default for a studio rig: background plates, shadow-robust colour
  differencing, morphological clean-up, skin removal, optional GrabCut (:func:`segment_classical`).
* :mod:`~hmdo_geom.segment.composites` — training composites of the template over backgrounds, cut by hands (§5.1).
* :mod:`~hmdo_geom.segment.net` — the encoder-decoder with multi-scale mask supervision (Fig. 4), torch, optional
  ``learn`` extra; exported to ONNX.
* :mod:`~hmdo_geom.segment.infer` — the exported net through ``cv2.dnn`` (no torch).
* :mod:`~hmdo_geom.segment.session` — the per-session driver writing ``MASKS/<cam>/<frame:06d>.png``.
* :mod:`~hmdo_geom.segment.resample` — images and masks at the pipeline's working resolution.

Never imports :mod:`hmdo_geom.synth` nor reads ``SESSION/truth``.
"""

from hmdo_geom.segment.classical import ClassicalOptions, iou, segment_classical
from hmdo_geom.segment.session import SegmentMethod, read_masks, segment_session

__all__ = ["ClassicalOptions", "SegmentMethod", "iou", "read_masks", "segment_classical", "segment_session"]
