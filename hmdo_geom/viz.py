"""Pictures people look at: contact sheets, mask overlays, keypoint and contour drawings (RGB uint8)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _resize(img: np.ndarray, width: int) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if w == width:
        return img
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def as_rgb(img: np.ndarray) -> np.ndarray:
    """Any (H, W) bool/uint8/float or (H, W, 3) image as (H, W, 3) uint8 RGB."""
    a = np.asarray(img)
    if a.dtype == bool:
        a = a.astype(np.uint8) * 255
    elif a.dtype.kind == "f":
        finite = a[np.isfinite(a) & (a > 0)]
        hi = float(finite.max()) if finite.size else 1.0
        a = np.clip(np.nan_to_num(a) / hi * 255, 0, 255).astype(np.uint8)
    elif a.dtype != np.uint8:
        a = np.clip(a, 0, 255).astype(np.uint8)
    return np.repeat(a[..., None], 3, axis=2) if a.ndim == 2 else a


def contact_sheet(images: Sequence[np.ndarray], labels: Sequence[str] | None = None, *, cols: int = 5,
                  thumb_width: int = 320, pad: int = 4) -> np.ndarray:
    """Tile images into one (H, W, 3) uint8 RGB sheet with a label on each tile."""
    if not images:
        raise ValueError("contact_sheet: no images")
    thumbs = [_resize(as_rgb(im), thumb_width) for im in images]
    th = max(t.shape[0] for t in thumbs)
    cols = max(1, min(cols, len(thumbs)))
    rows = (len(thumbs) + cols - 1) // cols
    sheet = np.full((rows * (th + pad) + pad, cols * (thumb_width + pad) + pad, 3), 24, np.uint8)
    for i, t in enumerate(thumbs):
        r, c = divmod(i, cols)
        y, x = pad + r * (th + pad), pad + c * (thumb_width + pad)
        sheet[y:y + t.shape[0], x:x + t.shape[1]] = t
        if labels is not None:
            draw_label(sheet, str(labels[i]), (x + 6, y + 18))
    return sheet


def draw_label(image: np.ndarray, text: str, origin_xy: tuple[int, int], *, scale: float = 0.5) -> np.ndarray:
    """Draw ``text`` once, white on a dark box, with its baseline starting at ``origin_xy`` (pixels); in place.

    (An outline drawn as the same text at a greater thickness does not line up: OpenCV's Hershey glyphs
    advance by their thickness, so the outline drifts right of the letters.)

    Returns
    -------
    image : (H, W, 3) uint8, the same array
    """
    import cv2

    font = cv2.FONT_HERSHEY_SIMPLEX
    (w, h), base = cv2.getTextSize(text, font, scale, 1)
    x, y = int(origin_xy[0]), int(origin_xy[1])
    cv2.rectangle(image, (x - 3, y - h - 3), (x + w + 3, y + base + 1), (0, 0, 0), -1)
    cv2.putText(image, text, (x, y), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return image


def overlay_masks(image: np.ndarray, masks: Sequence[np.ndarray], colors: Sequence[tuple[int, int, int]],
                  *, alpha: float = 0.45, contour: bool = True) -> np.ndarray:
    """Blend boolean masks (H, W) over an RGB image in the given colours, with their outlines."""
    import cv2

    out = as_rgb(image).astype(np.float32)
    for mask, color in zip(masks, colors, strict=True):
        m = np.asarray(mask, bool)
        out[m] = (1 - alpha) * out[m] + alpha * np.asarray(color, np.float32)
    out = out.astype(np.uint8)
    if contour:
        for mask, color in zip(masks, colors, strict=True):
            cs, _ = cv2.findContours(np.asarray(mask, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(out, cs, -1, tuple(int(c) for c in color), 1, cv2.LINE_AA)
    return out


def draw_points(image: np.ndarray, uv: np.ndarray, color: tuple[int, int, int] = (255, 0, 0),
                radius: int = 2) -> np.ndarray:
    """Draw (N, 2) pixel positions (OpenCV origin) as dots on a copy of an RGB image."""
    import cv2

    out = as_rgb(image).copy()
    for u, v in np.asarray(uv, dtype=np.float64).reshape(-1, 2):
        if np.isfinite(u) and np.isfinite(v):
            cv2.circle(out, (round(u), round(v)), radius, tuple(int(c) for c in color), -1, cv2.LINE_AA)
    return out
