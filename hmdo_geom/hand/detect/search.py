"""Searching an image backend over crops, rotations and mirror images (what MediaPipe misses plain).

MediaPipe's palm detector, run once on a whole image, misses hands that fill the image (no margin
around the palm), hands far from upright (hands in a ring of cameras point every way), small hands in a
wide image (the image is letterboxed to 192×192 before the palm detector sees it) and some blurred
hands. :func:`search_hands` runs the backend plain first and, when that gives no hand (fewer than
``SearchOptions.n_hands``) or a hand of a score below ``min_score``, goes on through a fixed list of
tries, each :func:`detect_in_box` on a square crop:

1. **padding** (``pads``): a black border around the crop, so a hand that fills it gets the margin the
   palm detector was trained with;
2. **in-plane rotations** (``rotations``): the crop turned so a hand pointing sideways or down points up;
3. **mirror** (``mirror``): the crop flipped left–right (the side label is flipped back), which gives
   the palm detector a second, different look at the same hand;
4. **scales** (``scales``): square tiles whose side is a fraction of the image's shorter side, half a
   tile apart, so a small hand in a wide image is seen at a larger size.

The tries go from the least to the most changed view: unmirrored before mirrored; within each, the
whole image (``scales[0]``) at every rotation (upright first), padding and tile, then the smaller tiles
upright, then the smaller tiles turned. The search stops as soon as at least
``n_hands`` hands were found and every hand found reaches ``min_score`` (MediaPipe's score is its
handedness classifier's, in [0.5, 1]: a low one marks an ambiguous view of the hand), or after
``max_tries`` tries. Detections of one hand across tries are merged — same hand when the mean
distance of their keypoints is below ``merge_factor`` times the hand's size (``max(w, h)`` of its
keypoints' box) — keeping the detection of the best score (the first of equal scores, i.e. the least
transformed view).

Nothing in the list is tied to a data set: the paddings, turns, mirror and tile scales are the
invariances the palm detector lacks, and the defaults are a coarse grid of each (45° turns, a quarter
side of border, tiles of a half side).

Pixels follow the OpenCV convention (integer coordinates at pixel centres) everywhere: a crop is an
affine warp (:func:`crop_from_image`) and points found in it are mapped back with its inverse.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from hmdo_geom.hand.detect.base import HandDetection, KeypointBackend, check_image

logger = logging.getLogger(__name__)

#: rotations tried (radians), upright first, then the nearest turns both ways
DEFAULT_ROTATIONS = (0.0, math.pi / 4, -math.pi / 4, math.pi / 2, -math.pi / 2, 3 * math.pi / 4,
                     -3 * math.pi / 4, math.pi)


@dataclass(frozen=True, kw_only=True)
class SearchOptions:
    """What :func:`search_hands` tries when the plain detection is not enough.

    Attributes
    ----------
    pads : tuple of float ≥ 0, border added on each side of a crop, as a fraction of the crop's side
    scales : tuple of float in (0, 1], side of the square tiles as a fraction of the image's shorter side
        (1: the whole image made square, centred, or tiles along its longer side)
    rotations : tuple of float, radians, in-plane turns of the crop (positive: the crop's up is the
        image's direction ``(sin θ, -cos θ)``, i.e. clockwise on screen)
    mirror : bool, also try every crop flipped left–right (sides corrected back)
    min_score : float in [0, 1], while a hand found has a lower score the search goes on
    n_hands : int ≥ 1, the search goes on while fewer hands were found
    max_tries : int ≥ 0, backend calls after the plain one, at most
    merge_factor : float > 0, two detections are one hand when their mean keypoint distance is below
        this times the hand's size
    crop_px : int, side (pixels) of the crops handed to the backend (larger ones are downsampled)
    """

    pads: tuple[float, ...] = (0.25, 0.0)
    scales: tuple[float, ...] = (1.0, 0.5)
    rotations: tuple[float, ...] = DEFAULT_ROTATIONS
    mirror: bool = True
    min_score: float = 0.9
    n_hands: int = 1
    max_tries: int = 128
    merge_factor: float = 0.5
    crop_px: int = 512

    def __post_init__(self) -> None:
        for name in ("pads", "scales", "rotations"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if any(p < 0 for p in self.pads) or not self.pads:
            raise ValueError(f"SearchOptions.pads: expected fractions ≥ 0, got {self.pads}")
        if not self.scales or any(not 0 < s <= 1 for s in self.scales):
            raise ValueError(f"SearchOptions.scales: expected fractions in (0, 1], got {self.scales}")
        if not self.rotations:
            raise ValueError("SearchOptions.rotations: expected at least one angle (radians), e.g. 0")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"SearchOptions.min_score: expected a value in [0, 1], got {self.min_score}")
        if self.n_hands < 1 or self.max_tries < 0:
            raise ValueError(f"SearchOptions: expected n_hands ≥ 1 and max_tries ≥ 0, got {self.n_hands}, "
                             f"{self.max_tries}")
        if self.merge_factor <= 0 or self.crop_px < 32:
            raise ValueError(f"SearchOptions: expected merge_factor > 0 and crop_px ≥ 32, got "
                             f"{self.merge_factor}, {self.crop_px}")


@dataclass(frozen=True)
class Try:
    """One search step: a box of the image (pixels, ``x0, y0, x1, y1``), a turn (radians), mirror, padding."""

    box_xyxy: tuple[float, float, float, float]
    rotation: float = 0.0
    mirror: bool = False
    pad: float = 0.0


def crop_from_image(box_xyxy: Sequence[float], *, rotation: float = 0.0, mirror: bool = False, pad: float = 0.0,
                    crop_px: int = 512) -> tuple[np.ndarray, int]:
    """The affine map from image pixels to the pixels of a square crop around a box.

    Parameters
    ----------
    box_xyxy : (4,) float, pixels (OpenCV convention), ``x0, y0, x1, y1``; the crop is the square of side
        ``max(w, h) · (1 + 2 pad)`` centred on the box
    rotation : float, radians; the crop's up direction is the image's ``(sin θ, -cos θ)``
    mirror : bool, flip the crop left–right
    pad : float ≥ 0, border on each side, fraction of the box's longer side
    crop_px : int, most pixels of the crop's side (a smaller box is kept at its own resolution, ≥ 64 px)

    Returns
    -------
    crop_from_img : (2, 3) float64, ``[u', v'] = A @ [u, v, 1]``
    size : int, the crop's side, pixels
    """
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    if not (x1 > x0 and y1 > y0) or not np.isfinite([x0, y0, x1, y1]).all():
        raise ValueError(f"box_xyxy: expected x0 < x1 and y0 < y1, finite, got {tuple(box_xyxy)}")
    side = max(x1 - x0, y1 - y0) * (1.0 + 2.0 * pad)
    size = int(np.clip(round(side), 64, crop_px))
    k = size / side
    c, s = math.cos(rotation), math.sin(rotation)
    rot_t = np.array([[c, s], [-s, c]])  # crop axes from image axes: R(θ)ᵀ
    lin = k * rot_t
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    half = (size - 1) / 2.0
    t = np.array([half, half]) - lin @ centre
    if mirror:
        lin = np.array([[-1.0, 0.0], [0.0, 1.0]]) @ lin
        t = np.array([size - 1 - t[0], t[1]])
    return np.column_stack([lin, t]), size


def image_from_crop(crop_from_img: np.ndarray) -> np.ndarray:
    """The inverse (2, 3) affine map of :func:`crop_from_image`."""
    lin = np.asarray(crop_from_img)[:, :2]
    inv = np.linalg.inv(lin)
    return np.column_stack([inv, -inv @ crop_from_img[:, 2]])


def _flip_side(side: str) -> str:
    return "left" if side == "right" else "right"


def detect_in_box(backend: KeypointBackend, image: np.ndarray, box_xyxy: Sequence[float], *,
                  rotation: float = 0.0, mirror: bool = False, pad: float = 0.25,
                  crop_px: int = 512) -> list[HandDetection]:
    """Run an image backend on a square, possibly turned and mirrored crop; points back in the image.

    Parameters
    ----------
    backend : KeypointBackend
    image : (H, W, 3) uint8 RGB
    box_xyxy : (4,) float, pixels (OpenCV convention); may reach outside the image (black fill there)
    rotation, mirror, pad, crop_px : see :func:`crop_from_image`

    Returns
    -------
    list of HandDetection, points in the full image's pixels, the side flipped back when ``mirror``
    """
    import cv2

    img = check_image(image)
    a, size = crop_from_image(box_xyxy, rotation=rotation, mirror=mirror, pad=pad, crop_px=crop_px)
    crop = cv2.warpAffine(img, a, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=(0, 0, 0))
    back = image_from_crop(a)
    h, w = img.shape[:2]
    out = []
    for det in backend.detect(crop):
        pts = det.points @ back[:, :2].T + back[:, 2]
        inside = (pts[:, 0] >= -0.5) & (pts[:, 0] <= w - 0.5) & (pts[:, 1] >= -0.5) & (pts[:, 1] <= h - 0.5)
        conf = np.where(inside, det.confidence, 0.0)
        out.append(HandDetection(hand=_flip_side(det.hand) if mirror else det.hand, points=pts, confidence=conf,
                                 score=det.score))
    return out


def hand_size(points: np.ndarray) -> float:
    """``max(w, h)`` of the tight box of a hand's finite keypoints, pixels (0 when none)."""
    p = np.asarray(points)
    p = p[np.isfinite(p).all(axis=1)]
    return float(np.max(p.max(axis=0) - p.min(axis=0))) if len(p) else 0.0


def same_hand(a: HandDetection, b: HandDetection, merge_factor: float) -> bool:
    """True when the mean distance of the keypoints both have is below ``merge_factor`` × the larger size."""
    d = np.linalg.norm(a.points - b.points, axis=1)
    d = d[np.isfinite(d)]
    if not d.size:
        return False
    return bool(d.mean() < merge_factor * max(hand_size(a.points), hand_size(b.points)))


def merge_detections(found: list[HandDetection], new: Sequence[HandDetection], merge_factor: float
                     ) -> list[HandDetection]:
    """``found`` with ``new`` added: a detection of a hand already there replaces it only with a higher score."""
    out = list(found)
    for det in new:
        i = next((i for i, f in enumerate(out) if same_hand(f, det, merge_factor)), None)
        if i is None:
            out.append(det)
        elif det.score > out[i].score:
            out[i] = det
    return out


def square_tiles(size_wh: tuple[int, int], scale: float) -> list[tuple[float, float, float, float]]:
    """Square boxes of side ``scale · min(W, H)`` covering the image, half a side apart (pixels, xyxy)."""
    w, h = size_wh
    side = scale * min(w, h)

    def starts(extent: float) -> list[float]:
        if extent <= side + 1e-9:
            return [(extent - side) / 2]
        n = math.ceil((extent - side) / (side / 2)) + 1
        return list(np.linspace(0.0, extent - side, n))

    return [(x - 0.5, y - 0.5, x + side - 0.5, y + side - 0.5) for y in starts(h) for x in starts(w)]


def search_tries(size_wh: tuple[int, int], options: SearchOptions) -> Iterator[Try]:
    """The tries of :func:`search_hands` after the plain one, in order (see the module notes)."""
    full = (-0.5, -0.5, size_wh[0] - 0.5, size_wh[1] - 0.5)
    tries = []
    for si, scale in enumerate(options.scales):
        tiles = [full] if scale >= 1.0 and size_wh[0] == size_wh[1] else square_tiles(size_wh, scale)
        for mi, mirror in enumerate((False, True) if options.mirror else (False,)):
            for ri, rot in enumerate(options.rotations):
                for pi, pad in enumerate(options.pads):
                    for ti, box in enumerate(tiles):
                        if box == full and rot == 0.0 and pad == 0.0 and not mirror:
                            continue  # that is the plain detection
                        key = (mi, si > 0 and ri > 0, si, ri, pi, ti)
                        tries.append((key, Try(box_xyxy=tuple(float(v) for v in box), rotation=rot, mirror=mirror,
                                               pad=pad)))
    tries.sort(key=lambda kt: kt[0])
    yield from (t for _, t in tries[:options.max_tries])


def search_done(found: Sequence[HandDetection], options: SearchOptions) -> bool:
    """True when at least ``n_hands`` hands were found and every one reaches ``min_score``."""
    return len(found) >= options.n_hands and all(d.score >= options.min_score for d in found)


def search_hands(backend: KeypointBackend, image: np.ndarray, options: SearchOptions | None = None
                 ) -> list[HandDetection]:
    """Hands in one image: the plain detection, then the search while it is not enough.

    Parameters
    ----------
    backend : KeypointBackend, an image backend
    image : (H, W, 3) uint8 RGB
    options : SearchOptions, default ``SearchOptions()``

    Returns
    -------
    list of HandDetection, one per distinct hand (duplicates across tries merged), best score first
    """
    o = options or SearchOptions()
    img = check_image(image)
    found = merge_detections([], backend.detect(img), o.merge_factor)
    n_tries = 0
    if not search_done(found, o):
        for t in search_tries((img.shape[1], img.shape[0]), o):
            n_tries += 1
            new = detect_in_box(backend, img, t.box_xyxy, rotation=t.rotation, mirror=t.mirror, pad=t.pad,
                                crop_px=o.crop_px)
            found = merge_detections(found, new, o.merge_factor)
            if search_done(found, o):
                break
    logger.debug("search: %d hand(s) after %d tries", len(found), n_tries)
    return sorted(found, key=lambda d: -d.score)


class SearchingBackend(KeypointBackend):
    """An image backend with :func:`search_hands` around it (same name; the search goes in the config).

    Parameters
    ----------
    inner : KeypointBackend, closed with this one
    options : SearchOptions
    """

    def __init__(self, inner: KeypointBackend, options: SearchOptions | None = None) -> None:
        self.inner = inner
        self.options = options or SearchOptions()
        self.name = inner.name

    def detect(self, image: np.ndarray) -> list[HandDetection]:
        return search_hands(self.inner, image, self.options)

    def config(self) -> dict:
        return {**self.inner.config(), "search": asdict(self.options)}

    def close(self) -> None:
        self.inner.close()
