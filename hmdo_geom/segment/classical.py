"""Classical object segmentation for a studio rig: background plates, shadow-robust differencing, skin removal.

The mask ``S_n`` of a view (paper §4.2) is the *object's* visible pixels: the doll, without the hand that
holds it. For a fixed studio rig with an empty-studio plate per camera this is found in four steps:

1. **Foreground** by differencing against the plate in a shadow-robust way (Horprasert et al., ICCV-W
   1999): a pixel ``I`` is explained by the plate ``B`` when ``I ≈ ρ B`` with the brightness ratio
   ``ρ = I·B / B·B`` in ``[shadow_ratio_min, highlight_ratio_max]`` and a small colour distortion
   ``‖I − ρB‖`` (an absolute floor in digital numbers plus a fraction of ``‖ρB‖``, i.e. an angle). Cast
   shadows of the doll and hand only scale the table's radiance, so they stay background; sensor noise is
   lowered by a small Gaussian blur of both images first.
2. **Clean-up**: opening removes speckle, closing and filling of holes up to ``max_hole_frac`` of the
   foreground area bridge dark stripes and shading, components under ``min_area_frac`` are dropped.
3. **Hand removal** by a skin-colour model in YCrCb (a box in Cr, Cb with a luminance floor, the classic
   Chai–Ngan ranges, tested on the chroma rescaled to a reference luma so shading does not move a
   colour). When the object's own colours are known (the template's vertex colours: a real input of the
   pipeline), a pixel is only called skin when its shading-invariant rg chromaticity is nearer to a skin
   reference than to every object colour, which keeps skin-like doll regions (a pink snout, a beige
   muzzle) in the mask. Skin components under ``skin_min_area_px`` are dropped: blends of two object
   colours along an edge can look skin-like, a hand is a blob.
4. Optional **GrabCut** refinement (``cv2.grabCut`` seeded from the mask: eroded mask = sure object,
   far outside and skin = sure background, the band between = probable) inside the mask's bounding box.

Everything is a pure function of the two images and :class:`ClassicalOptions`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

#: Reference skin albedos (sRGB, uint8) for the chromaticity test: a light-to-dark range of common tones;
#: (224, 172, 150) is also the synthetic hand model's albedo (``hmdo_geom.hand.surface.SKIN_RGB``).
DEFAULT_SKIN_COLORS = ((255, 224, 196), (241, 194, 165), (224, 172, 150), (234, 192, 134), (198, 134, 96),
                       (160, 110, 80), (141, 85, 60))


@dataclass(frozen=True, kw_only=True, eq=False)
class ClassicalOptions:
    """Parameters of :func:`segment_classical` (values in 8-bit digital numbers, DN, unless stated).

    Attributes
    ----------
    blur_sigma : float, pixels, Gaussian pre-blur of image and plate (0: none)
    diff_threshold : float, DN, RGB distance to the plate below which a pixel is background outright
    shadow_ratio_min : float, smallest brightness ratio ρ a cast shadow may have (the synthetic key-light
        shadow is ρ ≈ 0.37)
    highlight_ratio_max : float, largest ρ still called background
    distortion_floor : float, DN, colour distortion ``‖I − ρB‖`` always tolerated
    distortion_frac : float, colour distortion tolerated as a fraction of ``‖ρB‖`` (≈ an angle, radians)
    open_radius, close_radius : int, pixels, morphological opening and closing of the foreground
    max_hole_frac : float, holes smaller than this fraction of the foreground area are filled
    min_area_frac : float, components smaller than this fraction of the largest one are dropped
    min_area_px : int, and components smaller than this many pixels
    remove_hand : bool, cut skin-coloured pixels out of the mask
    skin_cr, skin_cb : (lo, hi), YCrCb chroma box of skin, at luma ``skin_ref_luma`` (see :func:`normalized_ycrcb`)
    skin_ref_luma : float, the luma the chroma is rescaled to before the box test
    skin_min_luma : float, skin needs Y above this (very dark pixels have no reliable chroma)
    skin_colors : (M, 3) uint8 RGB reference skin albedos for the chromaticity test
    object_colors : (K, 3) uint8 RGB object albedos (e.g. template vertex colours) or None (box test only)
    object_color_support : float, an object colour (rg bin of 1/128) counts when this fraction of the
        template's vertices has it (drops blends between colour regions)
    skin_margin : float, rg-chromaticity distance by which skin must be nearer than the object to win (negative:
        skin wins near-ties; noisy template colours reach into skin tones)
    skin_open_radius : int, pixels, opening of the skin mask (removes 1-px blend lines between object colours)
    skin_min_area_px : int, skin components smaller than this are not a hand
    skin_dilate : int, pixels, growth of the skin region over blended hand-edge pixels
    rim_object_tol : float, rg distance within which a rim pixel matches an object colour and stays object
    grabcut : bool, refine with ``cv2.grabCut``
    grabcut_iterations : int
    grabcut_band : int, pixels, half-width of the probable band around the mask's edge
    """

    blur_sigma: float = 0.5
    diff_threshold: float = 8.0
    shadow_ratio_min: float = 0.25
    highlight_ratio_max: float = 1.05
    distortion_floor: float = 4.0
    distortion_frac: float = 0.015
    open_radius: int = 1
    close_radius: int = 2
    max_hole_frac: float = 0.02
    min_area_frac: float = 0.02
    min_area_px: int = 30
    remove_hand: bool = True
    skin_cr: tuple[float, float] = (135.0, 185.0)
    skin_cb: tuple[float, float] = (85.0, 135.0)
    skin_ref_luma: float = 170.0
    skin_min_luma: float = 40.0
    skin_colors: tuple = DEFAULT_SKIN_COLORS
    object_colors: np.ndarray | None = field(default=None, repr=False)
    skin_margin: float = -0.003
    object_color_support: float = 0.002
    skin_dilate: int = 0
    skin_open_radius: int = 0
    skin_min_area_px: int = 12
    rim_object_tol: float = 0.012
    grabcut: bool = False
    grabcut_iterations: int = 4
    grabcut_band: int = 4

    def __post_init__(self) -> None:
        if not 0 <= self.shadow_ratio_min < 1 <= self.highlight_ratio_max:
            raise ValueError("ClassicalOptions: expected 0 <= shadow_ratio_min < 1 <= highlight_ratio_max, got "
                             f"{self.shadow_ratio_min}, {self.highlight_ratio_max}")
        for name in ("blur_sigma", "diff_threshold", "distortion_floor", "distortion_frac", "max_hole_frac",
                     "min_area_frac"):
            if getattr(self, name) < 0:
                raise ValueError(f"ClassicalOptions.{name}: expected >= 0, got {getattr(self, name)}")
        if self.object_colors is not None:
            oc = np.asarray(self.object_colors)
            if oc.ndim != 2 or oc.shape[1] != 3 or len(oc) == 0:
                raise ValueError(f"ClassicalOptions.object_colors: expected (K, 3) RGB, got shape {oc.shape}")

    def to_dict(self) -> dict:
        """JSON-ready record (object colours summarised by their count)."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "object_colors"}
        d["skin_colors"] = [list(c) for c in self.skin_colors]
        d["object_colors"] = None if self.object_colors is None else int(len(self.object_colors))
        return d


def _check_pair(image: np.ndarray, background: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    image = np.asarray(image)
    background = np.asarray(background)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    if background.shape != image.shape or background.dtype != np.uint8:
        raise ValueError(f"background: expected {image.shape} uint8 like the image, got {background.shape} "
                         f"{background.dtype}")
    return image, background


def _disk(radius: int) -> np.ndarray:
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def foreground_mask(image: np.ndarray, background: np.ndarray, options: ClassicalOptions | None = None, *,
                    backend: str = "auto") -> np.ndarray:
    """(H, W) bool: pixels the plate does not explain, shadows and highlights of the plate excluded.

    Parameters
    ----------
    image, background : (H, W, 3) uint8 RGB, the frame and the empty-studio plate of the same camera
    options : ClassicalOptions
    backend : ``"auto"`` (the compiled kernel of :mod:`hmdo_geom.segment.plate_numba` when numba is
        installed, else NumPy) or ``"numpy"``; both give the same mask bit for bit
    """
    import cv2

    if backend not in ("auto", "numpy"):
        raise ValueError(f"backend: expected 'auto' or 'numpy', got {backend!r}")
    o = options or ClassicalOptions()
    image, background = _check_pair(image, background)
    img = image.astype(np.float32)
    if o.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), o.blur_sigma)
    bg, bb = _plate_terms(background, o.blur_sigma)
    kernel = None
    if backend == "auto":
        from hmdo_geom.segment.plate_numba import plate_kernel

        kernel = plate_kernel()
    if kernel is not None:  # one pass, the same float32 operations as below
        out = np.empty(bb.shape, bool)
        f32 = np.float32
        kernel(np.ascontiguousarray(img), bg, bb, f32(o.diff_threshold ** 2), f32(o.shadow_ratio_min),
               f32(o.highlight_ratio_max), f32(o.distortion_floor), f32(o.distortion_frac), out)
        return out
    # the same tests as on the norms, on squares (every side is >= 0): no square roots per pixel
    d = img - bg
    diff2 = np.einsum("hwc,hwc->hw", d, d)
    ib = np.einsum("hwc,hwc->hw", img, bg)
    rho = ib / np.maximum(bb, 1.0)
    # |img − ρ bg|² = |img|² − 2ρ img·bg + ρ² |bg|²
    distortion2 = np.maximum(np.einsum("hwc,hwc->hw", img, img) - 2.0 * rho * ib + rho * rho * bb, 0.0)
    tolerated = o.distortion_floor + o.distortion_frac * np.abs(rho) * np.sqrt(bb)
    explained = (rho >= o.shadow_ratio_min) & (rho <= o.highlight_ratio_max) & (distortion2 <= tolerated * tolerated)
    return ~((diff2 <= o.diff_threshold ** 2) | explained)


_PLATES: dict = {}


def _plate_terms(background: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) float32 blurred plate and (H, W) its squared norm, cached: a camera's plate is the same for
    every frame of a session, so it is blurred once (keyed by its bytes' hash and the blur)."""
    import hashlib

    import cv2

    key = (hashlib.blake2b(background.tobytes(), digest_size=16).digest(), background.shape, float(sigma))
    hit = _PLATES.get(key)
    if hit is None:
        bg = background.astype(np.float32)
        if sigma > 0:
            bg = cv2.GaussianBlur(bg, (0, 0), sigma)
        hit = (bg, np.einsum("hwc,hwc->hw", bg, bg))
        if len(_PLATES) > 64:
            _PLATES.clear()
        _PLATES[key] = hit
    return hit


def _bounding_box(mask: np.ndarray, pad: int = 0) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) of the True pixels of a (H, W) bool mask grown by ``pad`` (clipped), None when empty."""
    import cv2

    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(mask, dtype=bool).view(np.uint8))
    if w == 0 or h == 0:
        return None
    H, W = mask.shape
    return max(y - pad, 0), min(y + h + pad, H), max(x - pad, 0), min(x + w + pad, W)


def _fill_small_holes(mask: np.ndarray, max_area: float) -> np.ndarray:
    import cv2

    # Only the mask's bounding box grown by a pixel is labelled: outside it all is background, connected to
    # the image border, and the ring of background around the box joins every hole that reaches it, so a
    # hole touches the box's border exactly when it touches the image's (the same fill as the whole image)
    box = _bounding_box(mask, 1)
    if box is None:
        return mask
    y0, y1, x0, x1 = box
    holes = (~mask[y0:y1, x0:x1]).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(holes, connectivity=4)
    if n <= 1:
        return mask
    h, w = holes.shape
    x, y, bw, bh, area = (stats[:, i] for i in range(5))
    touches = (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    fill = (area <= max_area) & ~touches
    fill[0] = False
    if not fill.any():
        return mask
    out = mask.copy()
    out[y0:y1, x0:x1] |= fill[lab]
    return out


def drop_small_components(mask: np.ndarray, min_frac: float, min_px: int) -> np.ndarray:
    """The mask without its small 8-connected components.

    Parameters
    ----------
    mask : (H, W) bool
    min_frac : float, a component smaller than this fraction of the largest one's area is dropped
    min_px : int, pixels, so is one smaller than this

    Returns
    -------
    (H, W) bool, a new mask (``mask`` itself when it is empty)
    """
    import cv2

    box = _bounding_box(mask)  # every component lies in the mask's bounding box: label that alone
    if box is None:
        return mask
    y0, y1, x0, x1 = box
    n, lab, stats, _ = cv2.connectedComponentsWithStats(np.asarray(mask)[y0:y1, x0:x1].astype(np.uint8),
                                                        connectivity=8)
    if n <= 1:
        return mask
    area = stats[:, cv2.CC_STAT_AREA].copy()
    area[0] = 0
    keep = (area >= max(min_px, min_frac * area.max())) & (np.arange(n) > 0)
    out = np.zeros(mask.shape, bool)
    out[y0:y1, x0:x1] = keep[lab]
    return out


def clean_mask(mask: np.ndarray, options: ClassicalOptions | None = None) -> np.ndarray:
    """Morphological clean-up of a (H, W) bool mask: open, close, fill small holes, drop small components."""
    import cv2

    o = options or ClassicalOptions()
    m = np.asarray(mask, bool).astype(np.uint8)
    if o.open_radius > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(o.open_radius))
    if o.close_radius > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(o.close_radius))
    out = m.astype(bool)
    if o.max_hole_frac > 0 and out.any():
        out = _fill_small_holes(out, o.max_hole_frac * out.sum())
    return drop_small_components(out, o.min_area_frac, o.min_area_px)


def _rg(rgb: np.ndarray) -> np.ndarray:
    """(..., 2) float32 shading-invariant rg chromaticity of (..., 3) RGB."""
    rgb = np.asarray(rgb, np.float32)
    s = np.maximum(rgb.sum(axis=-1, keepdims=True), 1.0)
    return rgb[..., :2] / s


def skin_mask(image: np.ndarray, options: ClassicalOptions | None = None, *, within: np.ndarray | None = None
              ) -> np.ndarray:
    """(H, W) bool: skin-coloured pixels (the hand), optionally only inside ``within``.

    The YCrCb box is tested first; when ``options.object_colors`` is given, a box pixel stays skin only if
    its rg chromaticity is nearer (by ``skin_margin``) to a reference skin colour than to every object colour.
    """
    o = options or ClassicalOptions()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    if within is None:
        return _skin(image, o, None)
    # every step is local (3×3 blur, openings, the rim's dilation) and ends inside ``within``: work on its
    # bounding box plus a margin wider than their reach, which gives the same mask, and paste it back
    within = np.asarray(within, bool)
    if within.shape != image.shape[:2]:
        raise ValueError(f"within: expected shape {image.shape[:2]}, got {within.shape}")
    rows, cols = np.flatnonzero(within.any(axis=1)), np.flatnonzero(within.any(axis=0))
    out = np.zeros(within.shape, bool)
    if not rows.size:
        return out
    m = 4 + 2 * (o.skin_open_radius + o.skin_dilate)
    y0, y1 = max(rows[0] - m, 0), min(rows[-1] + 1 + m, within.shape[0])
    x0, x1 = max(cols[0] - m, 0), min(cols[-1] + 1 + m, within.shape[1])
    out[y0:y1, x0:x1] = _skin(np.ascontiguousarray(image[y0:y1, x0:x1]), o, within[y0:y1, x0:x1])
    return out


def _skin(image: np.ndarray, o: ClassicalOptions, within: np.ndarray | None) -> np.ndarray:
    """:func:`skin_mask` on a whole image (``within`` the same size, or None)."""
    import cv2

    blurred = cv2.GaussianBlur(image, (3, 3), 0)
    y, cr, cb = normalized_ycrcb(blurred, o.skin_ref_luma)
    skin = ((cr >= o.skin_cr[0]) & (cr <= o.skin_cr[1]) & (cb >= o.skin_cb[0]) & (cb <= o.skin_cb[1])
            & (y >= o.skin_min_luma))
    if within is not None:
        skin &= np.asarray(within, bool)
    obj_rg = None if o.object_colors is None else _object_rg(np.asarray(o.object_colors), o.object_color_support)
    if obj_rg is not None and skin.any():
        idx = np.flatnonzero(skin.ravel())
        pix = _rg(blurred.reshape(-1, 3)[idx])
        flat = skin.ravel().copy()
        d_skin = _nearest(pix, _rg(np.asarray(o.skin_colors, np.float32)))
        flat[idx] = d_skin + o.skin_margin < _nearest(pix, obj_rg)
        skin = flat.reshape(skin.shape)
    if skin.any():
        # Blends of two object colours (white muzzle on orange fur, fur on the table) can look skin-like
        # along 1-px lines; a hand is a blob. Open (optionally), then keep components of skin_min_area_px.
        skin = _open(skin, o.skin_open_radius)
        skin = drop_small_components(skin, 0.0, o.skin_min_area_px)
    if o.skin_dilate > 0 and skin.any():
        rim = cv2.dilate(skin.astype(np.uint8), _disk(o.skin_dilate)).astype(bool) & ~skin
        if within is not None:
            rim &= np.asarray(within, bool)
        if obj_rg is not None and rim.any():
            # Blended hand-edge pixels join the hand unless their chromaticity is an object colour's.
            idx = np.flatnonzero(rim.ravel())
            flat = rim.ravel().copy()
            flat[idx] = _nearest(_rg(image.reshape(-1, 3)[idx]), obj_rg) > o.rim_object_tol
            rim = flat.reshape(rim.shape)
        skin = skin | rim
    return skin


def normalized_ycrcb(image: np.ndarray, ref_luma: float = 170.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Luma Y and chroma Cr, Cb (BT.601, 8-bit, offset 128) of (H, W, 3) uint8 RGB, rescaled to luma ``ref_luma``.

    Shading multiplies RGB by a scalar, which scales ``Cr − 128`` and ``Cb − 128`` with Y; rescaling the
    chroma to a reference luma makes the skin box shading-invariant (a lit and a shadowed orange stay orange).
    Returns (H, W) float32 arrays Y (unscaled), Cr, Cb.
    """
    rgb = np.asarray(image, np.float32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    y = 0.299 * r + 0.587 * g + 0.114 * b
    k = ref_luma / np.maximum(y, 1.0)
    cr = 128.0 + 0.713 * (r - y) * k
    cb = 128.0 + 0.564 * (b - y) * k
    return y, cr, cb


def _unique_rg(colors: np.ndarray, bins: int = 128, min_frac: float = 0.0) -> np.ndarray:
    """Distinct rg chromaticities of (K, 3) colours, quantised to ``1/bins``, each held by ``min_frac`` of them.

    The support threshold drops the few vertices whose colours blend two regions (orange fur into a white
    muzzle passes through skin tones) while keeping every real colour region of a template.
    """
    rg = _rg(colors)
    q, counts = np.unique(np.round(rg * bins).astype(np.int32), axis=0, return_counts=True)
    keep = counts >= max(1.0, min_frac * len(rg))
    return (q[keep] if keep.any() else q).astype(np.float32) / bins


_OBJECT_RG: dict = {}


def _object_rg(colors: np.ndarray, min_frac: float) -> np.ndarray:
    """:func:`_unique_rg` of a template's colours, cached (the same template segments every view)."""
    import hashlib

    key = (hashlib.blake2b(np.ascontiguousarray(colors).tobytes(), digest_size=16).digest(), colors.shape,
           float(min_frac))
    if key not in _OBJECT_RG:
        if len(_OBJECT_RG) > 16:
            _OBJECT_RG.clear()
        _OBJECT_RG[key] = _unique_rg(colors, min_frac=min_frac)
    return _OBJECT_RG[key]


def _nearest(points: np.ndarray, refs: np.ndarray, *, block: int = 32768) -> np.ndarray:
    """(N,) float32 distance of each (N, 2) point to its nearest of (M, 2) references.

    By brute force over the few references (a skin palette, a template's colour bins), in float64 as
    ``scipy.spatial.cKDTree`` computes it (the same distances bit for bit, without building a tree per call),
    ``block`` points at a time.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(refs, dtype=np.float64).reshape(-1, 2)
    if len(r) == 0:
        return np.full(len(p), np.inf, np.float32)
    out = np.empty(len(p), np.float32)
    for a in range(0, len(p), block):
        q = p[a:a + block]
        dx = q[:, None, 0] - r[None, :, 0]
        dy = q[:, None, 1] - r[None, :, 1]
        out[a:a + block] = np.sqrt((dx * dx + dy * dy).min(axis=1))
    return out


def grabcut_refine(image: np.ndarray, mask: np.ndarray, options: ClassicalOptions | None = None, *,
                   exclude: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """Refine a (H, W) bool mask with ``cv2.grabCut`` seeded from it; ``exclude`` pixels are sure background.

    Works inside the mask's bounding box grown by ``4 × grabcut_band``; returns the input mask when it is
    empty or GrabCut finds no object.
    """
    import cv2

    o = options or ClassicalOptions()
    mask = np.asarray(mask, bool)
    if not mask.any():
        return mask
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    m = 4 * o.grabcut_band + 2
    y0, y1 = max(ys.min() - m, 0), min(ys.max() + m + 1, h)
    x0, x1 = max(xs.min() - m, 0), min(xs.max() + m + 1, w)
    sub = mask[y0:y1, x0:x1].astype(np.uint8)
    k = _disk(o.grabcut_band)
    inner = cv2.erode(sub, k).astype(bool)
    outer = cv2.dilate(sub, k).astype(bool)
    gc = np.full(sub.shape, cv2.GC_BGD, np.uint8)
    gc[outer] = cv2.GC_PR_BGD
    gc[sub.astype(bool)] = cv2.GC_PR_FGD
    gc[inner] = cv2.GC_FGD
    if exclude is not None:
        gc[np.asarray(exclude, bool)[y0:y1, x0:x1]] = cv2.GC_BGD
    if not (gc == cv2.GC_FGD).any() and not (gc == cv2.GC_PR_FGD).any():
        return mask
    crop = np.ascontiguousarray(image[y0:y1, x0:x1, ::-1])  # BGR for OpenCV
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(int(seed))
    try:
        cv2.grabCut(crop, gc, None, bgd, fgd, int(o.grabcut_iterations), cv2.GC_INIT_WITH_MASK)
    except cv2.error as exc:  # degenerate colour models (e.g. a flat crop)
        log.warning("grabCut failed (%s); keeping the thresholded mask", str(exc).splitlines()[0])
        return mask
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return out if out.any() else mask


def segment_classical(image: np.ndarray, background: np.ndarray, options: ClassicalOptions | None = None
                      ) -> np.ndarray:
    """Object mask ``S_n`` of one view: foreground against the plate, cleaned, hand removed, optionally GrabCut.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB, the camera frame
    background : (H, W, 3) uint8 RGB, the same camera's empty-studio plate
    options : ClassicalOptions

    Returns
    -------
    (H, W) bool, True on visible object pixels.
    """
    return segment_classical_labels(image, background, options)[0]


def segment_classical_labels(image: np.ndarray, background: np.ndarray, options: ClassicalOptions | None = None
                             ) -> tuple[np.ndarray, np.ndarray]:
    """The object mask of :func:`segment_classical` and the skin seen in front of everything else.

    Returns
    -------
    (object, skin) : (H, W) bool each, disjoint. ``skin``: foreground pixels the skin model took out of the
        object (the hand, and the forearm that the tracked hand mesh does not model); the object may lie behind
        them. All False with ``remove_hand`` off.
    """
    o = options or ClassicalOptions()
    fg = clean_mask(foreground_mask(image, background, o), o)
    skin = None
    obj = fg
    if o.remove_hand and fg.any():
        skin = skin_mask(image, o, within=fg)
        obj = drop_small_components(_open(fg & ~skin, o.open_radius), o.min_area_frac, o.min_area_px)
    if o.grabcut and obj.any():
        exclude = ~_dilate(fg, 2 * o.grabcut_band)
        if skin is not None:
            exclude |= skin
        obj = drop_small_components(grabcut_refine(image, obj, o, exclude=exclude), o.min_area_frac, o.min_area_px)
    return obj, (np.zeros_like(obj) if skin is None else skin & ~obj)


def _open(mask: np.ndarray, radius: int) -> np.ndarray:
    import cv2

    if radius <= 0:
        return mask
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, _disk(radius)).astype(bool)


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    import cv2

    return cv2.dilate(mask.astype(np.uint8), _disk(max(radius, 1))).astype(bool)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (1.0 when both are empty)."""
    a = np.asarray(a, bool)
    b = np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"iou: mask shapes differ: {a.shape} vs {b.shape}")
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)
