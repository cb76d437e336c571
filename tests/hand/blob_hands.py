"""A stand-in image backend for the search and multi-view tests: :class:`BlobHandBackend`.

A "hand" is drawn as three discs (red palm, green finger tips, blue thumb); the stand-in answers only when
the crop is right — the hand upright (within 35°) and neither filling the crop nor tiny in it — the way
MediaPipe's palm detector fails. Its 21 keypoints are a fixed template laid on the discs it finds. The tests
load it by path (pytest runs them in importlib mode: no test folder is on ``sys.path``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from hmdo_geom.hand.detect.base import HandDetection, KeypointBackend

#: keypoints in hand units: (along the fingers, towards the thumb); the palm disc is at (0, 0)
TEMPLATE = np.array([[-0.5, 0.0], [-0.3, 0.3], [-0.1, 0.5], [0.05, 0.6], [0.15, 0.65],
                     *[[a, b] for b in (0.25, 0.08, -0.08, -0.25) for a in (0.25, 0.5, 0.75, 0.95)]])
COLOURS = {"palm": (255, 0, 0), "tips": (0, 255, 0), "thumb": (0, 0, 255)}


def hand_points(palm, direction: float, length: float, side: str = "right") -> np.ndarray:
    """(21, 2) image keypoints of a blob hand: palm centre (px), finger direction (radians from image up,
    clockwise on screen), palm-to-tips length (px)."""
    u = np.array([math.sin(direction), -math.cos(direction)])
    t = np.array([-u[1], u[0]]) if side == "right" else np.array([u[1], -u[0]])
    return np.asarray(palm, float) + length * (TEMPLATE[:, :1] * u + TEMPLATE[:, 1:] * t)


def draw_hand(image: np.ndarray, palm, direction: float, length: float, side: str = "right") -> np.ndarray:
    """Draw a blob hand into ``image`` (in place); returns its true (21, 2) keypoints."""
    u = np.array([math.sin(direction), -math.cos(direction)])
    t = np.array([-u[1], u[0]]) if side == "right" else np.array([u[1], -u[0]])
    p = np.asarray(palm, float)
    r = max(2, round(0.12 * length))
    for name, c in (("palm", p), ("tips", p + length * u), ("thumb", p + 0.6 * length * t)):
        cv2.circle(image, (round(c[0]), round(c[1])), r, COLOURS[name], -1, lineType=cv2.LINE_AA)
    return hand_points(p, direction, length, side)


def blank(w: int, h: int) -> np.ndarray:
    return np.full((h, w, 3), 128, np.uint8)


class BlobHandBackend(KeypointBackend):
    """Stand-in image backend (see the module docstring); counts its calls."""

    name = "blob-stand-in"

    def __init__(self, score: float = 1.0, max_tilt: float = math.radians(35), size_range=(0.12, 0.45)):
        self.score, self.max_tilt, self.size_range, self.calls = score, max_tilt, size_range, 0

    @staticmethod
    def _blobs(img: np.ndarray, colour) -> np.ndarray:
        """(n, 2) centroids (px) of the blobs of one colour."""
        m = np.all(np.abs(img.astype(int) - np.array(colour)) < 60, axis=2).astype(np.uint8)
        n, _, stats, centroids = cv2.connectedComponentsWithStats(m)
        return centroids[1:][stats[1:, cv2.CC_STAT_AREA] >= 4]

    def detect(self, image: np.ndarray) -> list[HandDetection]:
        self.calls += 1
        tips, thumbs = self._blobs(image, COLOURS["tips"]), self._blobs(image, COLOURS["thumb"])
        if not len(tips) or not len(thumbs):
            return []
        out = []
        for palm in self._blobs(image, COLOURS["palm"]):
            d = tips[np.argmin(np.linalg.norm(tips - palm, axis=1))] - palm
            th = thumbs[np.argmin(np.linalg.norm(thumbs - palm, axis=1))] - palm
            length = float(np.linalg.norm(d))
            lo, hi = self.size_range
            direction = math.atan2(d[0], -d[1])
            if not lo * min(image.shape[:2]) <= length <= hi * min(image.shape[:2]) or abs(direction) > self.max_tilt:
                continue
            side = "right" if d[0] * th[1] - d[1] * th[0] > 0 else "left"
            # the template laid on the discs: palm + a · (tips − palm) + b / 0.6 · (thumb − palm); an affine map,
            # so in any view it is (to first order) the projection of the same 3D template
            pts = palm + TEMPLATE[:, :1] * d + TEMPLATE[:, 1:] / 0.6 * th
            out.append(HandDetection(hand=side, points=pts, confidence=np.ones(21), score=self.score))
        return out
