"""The numba backend of :func:`hmdo_geom.hand.triangulate.triangulate`: the same algorithm point by point.

Compiled on first use (15–60 s, then cached on disk next to this file by numba) and identical in its
results to the NumPy path to rounding (tests/hand/test_triangulate.py). The kernel releases the GIL,
and the caller runs blocks of points in threads (``parallel=True`` would have doubled the compile
time). numba is optional (``pip install numba``); importing this module does not import it.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["has_numba", "numba_kernel"]


def _nb_solve(A, min_det, X):
    a, b, c, d, e, f, g0, g1, g2 = A[0], A[1], A[2], A[3], A[4], A[5], A[6], A[7], A[8]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    scale = (a + d + f) / 3.0
    bad = not (det > min_det * scale * scale * scale)
    inv = 1.0 if bad else 1.0 / det
    if bad:
        X[0] = X[1] = X[2] = np.nan
    else:
        X[0] = -(c00 * g0 + c01 * g1 + c02 * g2) * inv
        X[1] = -(c01 * g0 + c11 * g1 + c12 * g2) * inv
        X[2] = -(c02 * g0 + c12 * g1 + c22 * g2) * inv
    return bad, (c00 + c11 + c22) * inv


def _nb_add_view(s2, x, y, p, A):
    """A += s² (r1 r1ᵀ + r2 r2ᵀ) over the 9 entries, rows r1 = x p3 − p1, r2 = y p3 − p2."""
    a0, a1, a2, a3 = x * p[2, 0] - p[0, 0], x * p[2, 1] - p[0, 1], x * p[2, 2] - p[0, 2], x * p[2, 3] - p[0, 3]
    b0, b1, b2, b3 = y * p[2, 0] - p[1, 0], y * p[2, 1] - p[1, 1], y * p[2, 2] - p[1, 2], y * p[2, 3] - p[1, 3]
    A[0] += s2 * (a0 * a0 + b0 * b0)
    A[1] += s2 * (a0 * a1 + b0 * b1)
    A[2] += s2 * (a0 * a2 + b0 * b2)
    A[3] += s2 * (a1 * a1 + b1 * b1)
    A[4] += s2 * (a1 * a2 + b1 * b2)
    A[5] += s2 * (a2 * a2 + b2 * b2)
    A[6] += s2 * (a0 * a3 + b0 * b3)
    A[7] += s2 * (a1 * a3 + b1 * b3)
    A[8] += s2 * (a2 * a3 + b2 * b3)


def _nb_normal(s, x, y, Pn, A):
    A[:] = 0.0
    for v in range(len(s)):
        if s[v] != 0.0:
            _nb_add_view(s[v] * s[v], x[v], y[v], Pn[v], A)


def _nb_depth(Pn, v, X, bad):
    if bad:
        return Pn[v, 2, 3]
    return Pn[v, 2, 0] * X[0] + Pn[v, 2, 1] * X[1] + Pn[v, 2, 2] * X[2] + Pn[v, 2, 3]


def _nb_residuals(X, bad, x, y, f, Pn, e2):
    for v in range(len(x)):
        p = Pn[v]
        if bad:
            z, xc, yc = p[2, 3], p[0, 3], p[1, 3]
        else:
            z = p[2, 0] * X[0] + p[2, 1] * X[1] + p[2, 2] * X[2] + p[2, 3]
            xc = p[0, 0] * X[0] + p[0, 1] * X[1] + p[0, 2] * X[2] + p[0, 3]
            yc = p[1, 0] * X[0] + p[1, 1] * X[1] + p[1, 2] * X[2] + p[1, 3]
        if z > 0:
            dx = x[v] * z - xc
            dy = y[v] * z - yc
            e2[v] = (dx * dx + dy * dy) / (z * z) * (f[v] * f[v])
        else:
            e2[v] = np.inf


def _nb_fit(sel, w, x, y, f, Pn, iters, min_det, X, s0, s, A, Xk):
    """Weighted DLT of the views ``sel`` with ``iters`` depth reweightings; iters < 0: the algebraic fit only."""
    for v in range(len(w)):
        s0[v] = w[v] if sel[v] else 0.0
    _nb_normal(s0, x, y, Pn, A)
    bad, tr = _nb_solve(A, min_det, X)
    if iters < 0:
        return bad, tr
    for k in range(max(1, iters)):
        for v in range(len(w)):
            z = _nb_depth(Pn, v, X, bad)
            s[v] = s0[v] * f[v] / z if z > 1e-9 else 0.0
        _nb_normal(s, x, y, Pn, A)
        badk, tr = _nb_solve(A, min_det, Xk)
        if k < iters:
            X[:] = Xk
            bad = bad or badk
    return bad, tr


def _nb_undistort(u, v, K, d, distorted):
    fx, sk, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    ty = (v - cy) / fy
    tx = (u - cx - sk * ty) / fx
    if not distorted:
        return tx, ty
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], \
        d[10], d[11]
    x, y = tx, ty
    for _ in range(10):
        r2 = x * x + y * y
        num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        rad = num / den
        drad = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) * den - num * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (den * den)
        px = s1 + 2 * s2 * r2
        py = s3 + 2 * s4 * r2
        fx_ = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + r2 * (s1 + s2 * r2) - tx
        fy_ = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + r2 * (s3 + s4 * r2) - ty
        if max(abs(fx_), abs(fy_)) < 1e-15:
            break
        a = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x + 2 * x * px
        b = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * y * px
        c = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y + 2 * x * py
        e = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x + 2 * y * py
        det = a * e - b * c
        if abs(det) < 1e-15:
            det = 1e-15
        x -= (e * fx_ - b * fy_) / det
        y -= (-c * fx_ + a * fy_) / det
    return x, y


def _nb_project(X, K, d, R, t):
    xc = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
    yc = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
    z = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
    x, y = xc / z, yc / z
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + d[0] * r2 + d[1] * r4 + d[4] * r6) / (1 + d[5] * r2 + d[6] * r4 + d[7] * r6)
    xd = x * radial + 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x) + d[8] * r2 + d[9] * r4
    yd = y * radial + d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y + d[10] * r2 + d[11] * r4
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]


def _nb_kernel(uv, cf, Ks, dist, Rs, ts, Pn, f, tau2, pairs, min_conf, min_views, weighted, ransac,
               max_pairs, log_fail, iters, noise_floor2, min_det,
               X_out, used_out, err_out, unc_out, nviews_out, nvalid_out, status_out):
    """Triangulate F × K points seen in V views; writes the ``*_out`` arrays.

    uv (F, V, K, 2) pixels, cf (F, V, K) confidences, used_out (F, V, K), the other outputs flat over
    the F × K points (X_out (F K, 3)), Ks/dist/Rs/ts the stacked cameras (dist padded to 12),
    Pn (V, 3, 4) ``[R | t]``, f (V,) focal lengths, tau2 (V,) squared
    pixel thresholds, pairs (P, 2) in :func:`~hmdo_geom.hand.triangulate.pair_schedule` order,
    max_pairs 0 for no cap, log_fail ``log(1 − success_probability)``; the rest as in
    :class:`~hmdo_geom.hand.triangulate.TriangulationOptions`.
    """
    F, V, K = cf.shape
    P = len(pairs)
    distorted = np.zeros(V, dtype=np.bool_)
    for v in range(V):
        for k in range(dist.shape[1]):
            if dist[v, k] != 0.0:
                distorted[v] = True
    round_len = max(1, V // 2)
    x = np.zeros(V)
    y = np.zeros(V)
    w = np.zeros(V)
    usable = np.zeros(V, dtype=np.bool_)
    inl = np.zeros(V, dtype=np.bool_)
    inl2 = np.zeros(V, dtype=np.bool_)
    e2 = np.zeros(V)
    s0 = np.zeros(V)
    s = np.zeros(V)
    A = np.zeros(9)
    Ah = np.zeros(9)
    Av = np.zeros((V, 9))
    X = np.zeros(3)
    Xh = np.zeros(3)
    Xk = np.zeros(3)
    for n in range(F * K):
        fr, kp = n // K, n % K
        n_valid = 0
        for v in range(V):
            c = cf[fr, v, kp]
            ok = np.isfinite(uv[fr, v, kp, 0]) and np.isfinite(uv[fr, v, kp, 1]) and np.isfinite(c) \
                and c >= min_conf
            usable[v] = ok
            if ok:
                n_valid += 1
                x[v], y[v] = _nb_undistort(uv[fr, v, kp, 0], uv[fr, v, kp, 1], Ks[v], dist[v], distorted[v])
                w[v] = (c if c > 0 else 0.0) if weighted else 1.0
            else:
                x[v] = y[v] = w[v] = 0.0
        status = 1 if n_valid < min_views else 0
        # with RANSAC, the all-view fit is only hypothesis 0: the algebraic solve suffices
        go = ransac and n_valid >= 3
        if go:
            bad, tr = _nb_fit(usable, w, x, y, f, Pn, -1, min_det, X, s0, s, A, Xk)
            go = not bad
        if not go:
            bad, tr = _nb_fit(usable, w, x, y, f, Pn, iters, min_det, X, s0, s, A, Xk)
        for v in range(V):
            inl[v] = usable[v]
        if go:
            _nb_residuals(X, False, x, y, f, Pn, e2)
            best = 0.0
            n_best = 0
            for v in range(V):
                inl[v] = usable[v] and e2[v] < tau2[v]
                if usable[v]:
                    best += min(e2[v], tau2[v])
                n_best += inl[v]
            if n_best < n_valid:
                n_max = n_valid * (n_valid - 1) // 2
                if max_pairs > 0 and max_pairs < n_max:
                    n_max = max_pairs
                for v in range(V):
                    Av[v, :] = 0.0
                    if usable[v]:
                        _nb_add_view(w[v] * w[v], x[v], y[v], Pn[v], Av[v])
                tried = 0
                for start in range(0, P, round_len):
                    for p in range(start, min(P, start + round_len)):
                        i, j = pairs[p, 0], pairs[p, 1]
                        if not (usable[i] and usable[j] and tried < n_max):
                            continue
                        tried += 1
                        for c in range(9):
                            Ah[c] = Av[i, c] + Av[j, c]
                        badh, _ = _nb_solve(Ah, min_det, Xh)
                        _nb_residuals(Xh, badh, x, y, f, Pn, e2)
                        cost = 0.0
                        for v in range(V):
                            if badh:
                                e2[v] = np.inf
                            if usable[v]:
                                cost += min(e2[v], tau2[v])
                        if cost < best:
                            best = cost
                            n_best = 0
                            for v in range(V):
                                inl[v] = usable[v] and e2[v] < tau2[v]
                                n_best += inl[v]
                    ratio = n_best / n_valid
                    bound = tried * np.log1p(-min(ratio * ratio, 1 - 1e-16))
                    if bound <= log_fail or n_best >= n_valid or tried >= n_max:
                        break
            bad, tr = _nb_fit(inl, w, x, y, f, Pn, iters, min_det, X, s0, s, A, Xk)
            _nb_residuals(X, bad, x, y, f, Pn, e2)
            n2 = 0
            changed = False
            for v in range(V):
                inl2[v] = e2[v] < tau2[v] and usable[v] and not bad
                n2 += inl2[v]
                changed = changed or inl2[v] != inl[v]
            if changed and n2 >= min_views:
                for v in range(V):
                    inl[v] = inl2[v]
                bad, tr = _nb_fit(inl, w, x, y, f, Pn, iters, min_det, X, s0, s, A, Xk)
            n_inl = 0
            for v in range(V):
                n_inl += inl[v]
            if n_inl < min_views:
                status = max(status, 3)
                bad = True
            elif bad:
                status = max(status, 2)
        if status == 0 and bad:
            status = 2
        status_out[n] = status
        nvalid_out[n] = n_valid
        if status != 0:
            X_out[n, 0] = X_out[n, 1] = X_out[n, 2] = np.nan
            err_out[n] = unc_out[n] = np.nan
            nviews_out[n] = 0
            for v in range(V):
                used_out[fr, v, kp] = False
            continue
        X_out[n, 0], X_out[n, 1], X_out[n, 2] = X[0], X[1], X[2]
        _nb_residuals(X, False, x, y, f, Pn, e2)
        m = 0
        sw = 0.0
        se = 0.0
        sp = 0.0
        for v in range(V):
            used_out[fr, v, kp] = inl[v]
            if inl[v]:
                m += 1
                sw += w[v] * w[v]
                se += w[v] * w[v] * e2[v]
                pu, pv = _nb_project(X, Ks[v], dist[v], Rs[v], ts[v])
                sp += (pu - uv[fr, v, kp, 0]) ** 2 + (pv - uv[fr, v, kp, 1]) ** 2
        var = se / sw * (2 * m) / max(2 * m - 3, 1) if sw > 0 else 0.0
        if not np.isfinite(var):
            var = 0.0
        nviews_out[n] = m
        unc_out[n] = np.sqrt(max(noise_floor2, var) * tr)
        err_out[n] = np.sqrt(sp / m)


_NB_HELPERS = ("_nb_solve", "_nb_add_view", "_nb_normal", "_nb_depth", "_nb_residuals", "_nb_fit", "_nb_undistort",
               "_nb_project")


@functools.cache
def numba_kernel():
    """Compile the kernel (once per process; numba caches the machine code on disk)."""
    try:
        import numba
    except ImportError as exc:
        raise ImportError("triangulation backend 'numba' needs numba: pip install numba "
                          "(also in the 'bench' extra), or use backend='numpy'") from exc
    g = globals()
    for name in _NB_HELPERS:
        g[name] = numba.njit(cache=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)(g[name])
    return numba.njit(cache=True, nogil=True)(_nb_kernel)


def has_numba() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True
