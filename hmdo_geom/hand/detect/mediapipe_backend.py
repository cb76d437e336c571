"""The real 2D hand detector: MediaPipe Hands (palm detector + 21-landmark model), offline on the CPU.

mediapipe 0.10.14 ships the palm-detection and hand-landmark TFLite models inside the wheel
(``mediapipe/modules/palm_detection/palm_detection_full.tflite``,
``mediapipe/modules/hand_landmark/hand_landmark_{lite,full}.tflite``), used by the legacy solution
``mediapipe.solutions.hands.Hands``. The Tasks API (``mediapipe.tasks.python.vision.HandLandmarker``)
needs a ``hand_landmarker.task`` bundle that the wheel does *not* ship (it would be downloaded), so
this backend uses the legacy solution with ``static_image_mode=True``: every image is detected on
its own, nothing is downloaded. Install with ``make detect`` (mediapipe with ``--no-deps`` plus the
few deps it needs, keeping the project's OpenCV).

Conventions, checked on the labelled real images of ``../shared/data/hands`` (see
``tests/hand/test_detect_real.py``):

- **Handedness.** MediaPipe labels hands as if the image were a mirrored selfie: on an ordinary
  (unmirrored) camera image its ``"Left"`` is the subject's *right* hand. The backend swaps the
  label unless ``MediaPipeOptions.mirrored`` says the images are mirrored. (FreiHAND's right hands
  come out ``"Left"``; RHD's labelled left hands come out ``"Right"``.)
- **Confidence.** The legacy solution reports no per-landmark score (``visibility`` and ``presence``
  are 0 in 0.10.14), only the handedness classifier's score per hand, in [0.5, 1]. Each keypoint
  gets that hand score; keypoints that fall outside the image get ``score * outside_factor``
  (default 0: MediaPipe extrapolates them).
- **Pixels.** Landmarks come normalised by the image width and height with the origin at the
  image's top-left *corner*; the OpenCV convention (origin at the centre of the top-left pixel) is
  ``u = x * W - 0.5``, ``v = y * H - 0.5``.
"""

from __future__ import annotations

import logging
import os
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from hmdo_geom.hand.detect.base import DuplicatePolicy, HandDetection, KeypointBackend, check_image

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class MediaPipeOptions:
    """Options of the MediaPipe backend.

    Attributes
    ----------
    max_num_hands : int, hands per image at most
    model_complexity : 0 (lite landmark model) or 1 (full)
    min_detection_confidence : float in [0, 1], palm-detector threshold
    mirrored : bool, the images are mirrored (selfie view): keep MediaPipe's handedness labels as they are
    outside_factor : float in [0, 1], confidence factor of keypoints outside the image
    duplicates : DuplicatePolicy, a side found twice in one image
    """

    max_num_hands: int = 2
    model_complexity: int = 1
    min_detection_confidence: float = 0.5
    mirrored: bool = False
    outside_factor: float = 0.0
    duplicates: DuplicatePolicy = DuplicatePolicy.DROP

    def __post_init__(self) -> None:
        if self.max_num_hands < 1:
            raise ValueError(f"max_num_hands: expected at least 1, got {self.max_num_hands}")
        if self.model_complexity not in (0, 1):
            raise ValueError(f"model_complexity: expected 0 or 1, got {self.model_complexity}")
        if not 0.0 <= self.min_detection_confidence <= 1.0:
            raise ValueError(f"min_detection_confidence: expected a value in [0, 1], got "
                             f"{self.min_detection_confidence}")
        if not 0.0 <= self.outside_factor <= 1.0:
            raise ValueError(f"outside_factor: expected a value in [0, 1], got {self.outside_factor}")
        object.__setattr__(self, "duplicates", DuplicatePolicy(self.duplicates))


def import_mediapipe_hands():
    """``mediapipe.solutions.hands``, or ImportError telling how to install it."""
    os.environ.setdefault("GLOG_minloglevel", "2")  # MediaPipe's C++ logs to stderr
    try:
        from mediapipe.python.solutions import hands
    except ImportError as exc:
        raise ImportError("the mediapipe keypoint backend needs mediapipe 0.10.14: run `make detect` "
                          f"(pip install --no-deps mediapipe==0.10.14 and its deps); import failed: {exc}") from exc
    return hands


def mediapipe_available() -> bool:
    """True when :func:`import_mediapipe_hands` works."""
    try:
        import_mediapipe_hands()
    except ImportError:
        return False
    return True


def side_from_mediapipe(label: str, *, mirrored: bool = False) -> str:
    """The subject's side (``"right"``/``"left"``) from MediaPipe's handedness label.

    MediaPipe assumes a mirrored (selfie) image; for an unmirrored camera image the label is swapped.
    """
    side = label.strip().lower()
    if side not in ("left", "right"):
        raise ValueError(f"mediapipe handedness: expected 'Left' or 'Right', got {label!r}")
    if mirrored:
        return side
    return "right" if side == "left" else "left"


def landmarks_to_pixels(xy_normalised: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """(N, 2) MediaPipe normalised landmarks → pixels in the OpenCV convention (pixel-centre origin)."""
    w, h = size_wh
    xy = np.asarray(xy_normalised, dtype=np.float64)
    return np.stack([xy[:, 0] * w - 0.5, xy[:, 1] * h - 0.5], axis=1)


class MediaPipeBackend(KeypointBackend):
    """MediaPipe Hands on single images (see the module notes on handedness, confidence and pixels)."""

    name = "mediapipe"

    def __init__(self, options: MediaPipeOptions | None = None) -> None:
        self.options = options or MediaPipeOptions()
        hands = import_mediapipe_hands()
        o = self.options
        self._hands = hands.Hands(static_image_mode=True, max_num_hands=o.max_num_hands,
                                  model_complexity=o.model_complexity,
                                  min_detection_confidence=o.min_detection_confidence)

    def config(self) -> dict:
        import mediapipe

        return {"backend": self.name, "mediapipe": mediapipe.__version__, "api": "solutions.hands",
                **{k: str(v) if isinstance(v, DuplicatePolicy) else v for k, v in asdict(self.options).items()}}

    def detect(self, image: np.ndarray) -> list[HandDetection]:
        img = check_image(image)
        h, w = img.shape[:2]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # protobuf's GetPrototype deprecation
            res = self._hands.process(img)
        if not res.multi_hand_landmarks:
            return []
        out = []
        for lms, handed in zip(res.multi_hand_landmarks, res.multi_handedness, strict=True):
            cls = handed.classification[0]
            xy = np.array([(p.x, p.y) for p in lms.landmark], dtype=np.float64)
            pts = landmarks_to_pixels(xy, (w, h))
            inside = (pts[:, 0] >= -0.5) & (pts[:, 0] <= w - 0.5) & (pts[:, 1] >= -0.5) & (pts[:, 1] <= h - 0.5)
            score = float(np.clip(cls.score, 0.0, 1.0))
            conf = np.where(inside, score, score * self.options.outside_factor)
            out.append(HandDetection(hand=side_from_mediapipe(cls.label, mirrored=self.options.mirrored),
                                     points=pts, confidence=conf, score=score))
        return out

    def close(self) -> None:
        if getattr(self, "_hands", None) is not None:
            self._hands.close()
            self._hands = None
