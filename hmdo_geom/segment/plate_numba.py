"""The numba backend of :func:`hmdo_geom.segment.classical.foreground_mask`: the plate test pixel by pixel.

The NumPy path spends ~10 full-image float32 passes (three channel dot products, the brightness ratio,
the distortion and its tolerance) per view; this kernel makes one pass with the same float32 operations
in the same order (no fused multiply-adds, no float64 promotion), so its mask is bit-identical to the
NumPy path's (tests/segment/test_classical.py), about 5× faster. It releases the GIL, so the session
driver's threads overlap it. Compiled on first use (~1 s, then cached on disk next to this file by numba;
importing numba costs the first frame another ~0.6 s);
numba is a dependency, but without it :func:`plate_kernel` returns None and the NumPy path runs.
Importing this module does not import numba.
"""

from __future__ import annotations

import functools
import threading

import numpy as np

__all__ = ["plate_kernel"]


def _nb_plate(img, bg, bb, thr2, smin, hmax, floor, frac, out):
    """``out[i, j]``: the pixel is foreground (see :func:`hmdo_geom.segment.classical.foreground_mask`).

    img, bg : (H, W, 3) float32 blurred image and plate; bb : (H, W) float32 the plate's squared norm;
    thr2, smin, hmax, floor, frac : float32 scalars; out : (H, W) bool, written.
    """
    H, W = bb.shape
    two = np.float32(2.0)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for i in range(H):
        for j in range(W):
            i0, i1, i2 = img[i, j, 0], img[i, j, 1], img[i, j, 2]
            b0, b1, b2 = bg[i, j, 0], bg[i, j, 1], bg[i, j, 2]
            d0, d1, d2 = i0 - b0, i1 - b1, i2 - b2
            if d0 * d0 + d1 * d1 + d2 * d2 <= thr2:
                out[i, j] = False
                continue
            ib = i0 * b0 + i1 * b1 + i2 * b2
            ii = i0 * i0 + i1 * i1 + i2 * i2
            q = bb[i, j]
            rho = ib / max(q, one)
            distortion2 = max(ii - two * rho * ib + rho * rho * q, zero)
            tolerated = floor + frac * abs(rho) * np.sqrt(q)
            out[i, j] = not (rho >= smin and rho <= hmax and distortion2 <= tolerated * tolerated)


_LOCK = threading.Lock()


def plate_kernel():
    """The compiled kernel (once per process, whichever thread asks first; numba caches the machine code on
    disk), or None without numba."""
    with _LOCK:
        return _kernel()


@functools.lru_cache(maxsize=1)
def _kernel():
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True, nogil=True)(_nb_plate)
