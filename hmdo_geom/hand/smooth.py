"""Temporal smoothing of the hand pose θ before skinning (§4.1, before Eq. 4): the One-Euro filter.

The One-Euro filter (Casiez, Roussel and Vogel, CHI 2012) is a first-order low-pass whose cutoff
rises with the signal's speed: ``f_c = min_cutoff_hz + beta · |dx̂/dt|``, so jitter is removed when
the hand is still and lag stays small when it moves. Per dimension, at sampling interval ``Te``:
``α(f_c) = 1 / (1 + τ / Te)`` with ``τ = 1 / (2π f_c)``; ``dx̂ ← α(d_cutoff_hz) dx + (1 − α) dx̂`` with
``dx = (x − x̂_prev) / Te``; ``x̂ ← α(f_c) x + (1 − α) x̂_prev``.

Rotation vectors: θ[0:3] is the global rotation vector, defined up to ``r̂ (|r| + 2πk)``; a fit may
return either branch near |r| = π, so each incoming rotation vector is first replaced by the
equivalent one nearest the previous (unwrapped) input (``rotvec_slices`` marks them; joint angles are
small and filtered as plain numbers). Filtering rotation vectors linearly is exact in the limit of
small changes per frame, which holds at 110 fps. Outputs may exceed |r| = π; they remain valid
rotation vectors of the same rotation.

Missing data: NaN elements of an input (a failed fit) are skipped; the output holds the last
filtered value, and the next valid sample's interval spans the gap. Before the first valid sample
an element's output is NaN.

Parameters for 110 fps capture (``Te`` ≈ 9.1 ms; :meth:`OneEuroOptions.for_hand_pose`):

- ``min_cutoff_hz = 1.0``: at rest α = 0.054, which divides white jitter by about 6
  (``sqrt(α / (2 − α))`` = 0.17) for a lag of τ = 0.16 s on slow drift.
- ``beta``: 5.0 per rad for angles (``f_c`` in Hz per rad/s of speed): a finger closing at 3 rad/s gets
  ``f_c`` ≈ 16 Hz (τ ≈ 10 ms); 75 per metre for the translation θ[3:6] (fitted translations are
  about 15 times smaller than angles, in metres against radians, for the same relative noise):
  a wrist moving at 0.25 m/s gets ``f_c`` ≈ 20 Hz. Measured on a 0.5 Hz, 0.5 rad sinusoid at 110 fps,
  the RMS error against the clean signal goes from 0.030 to 0.021 rad at σ = 0.03 rad of white
  noise and from 0.060 to 0.032 rad at σ = 0.06, but from 0.010 up to 0.015 rad at σ = 0.01 (there
  the lag outweighs the jitter removed). Raise ``beta`` for fast motion with little noise, lower it for noisy fits.
- ``d_cutoff_hz = 1.0`` (Casiez et al.'s default): the speed estimate itself is smoothed.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["OneEuroFilter", "OneEuroOptions", "nearest_rotvec", "smooth_sequence"]

STATE_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class OneEuroOptions:
    """Parameters of :class:`OneEuroFilter`.

    Attributes
    ----------
    min_cutoff_hz : float or sequence of float (one per dimension), Hz, > 0
    beta : float or sequence of float (one per dimension), Hz per unit/s, >= 0
    d_cutoff_hz : float, Hz, cutoff of the speed estimate, > 0
    rotvec_slices : sequence of (start, stop) index pairs (stop − start = 3) holding rotation vectors
        to make continuous before filtering; default the global rotation θ[0:3]
    """

    min_cutoff_hz: float | tuple[float, ...] = 1.0
    beta: float | tuple[float, ...] = 5.0
    d_cutoff_hz: float = 1.0
    rotvec_slices: tuple[tuple[int, int], ...] = ((0, 3),)

    def __post_init__(self) -> None:
        mc = np.asarray(self.min_cutoff_hz, dtype=np.float64)
        be = np.asarray(self.beta, dtype=np.float64)
        if not np.all(mc > 0):
            raise ValueError(f"min_cutoff_hz: expected > 0, got {self.min_cutoff_hz}")
        if not np.all(be >= 0):
            raise ValueError(f"beta: expected >= 0, got {self.beta}")
        if not self.d_cutoff_hz > 0:
            raise ValueError(f"d_cutoff_hz: expected > 0, got {self.d_cutoff_hz}")
        for a, b in self.rotvec_slices:
            if b - a != 3 or a < 0:
                raise ValueError(f"rotvec_slices: expected (start, start + 3) pairs, got {self.rotvec_slices}")
        object.__setattr__(self, "rotvec_slices", tuple((int(a), int(b)) for a, b in self.rotvec_slices))
        for name in ("min_cutoff_hz", "beta"):
            v = getattr(self, name)
            if not np.isscalar(v):
                object.__setattr__(self, name, tuple(float(x) for x in np.ravel(v)))

    @classmethod
    def for_hand_pose(cls, n_dims: int, *, min_cutoff_hz: float = 1.0, beta_angle: float = 5.0,
                      beta_translation: float = 75.0, d_cutoff_hz: float = 1.0) -> OneEuroOptions:
        """Options for a hand pose θ (``θ[0:3]`` rotation vector, ``θ[3:6]`` translation in metres,
        the rest joint angles in radians), tuned for 110 fps (module notes)."""
        if n_dims < 6:
            raise ValueError(f"n_dims: a hand pose has at least 6 dimensions (rotation, translation), got {n_dims}")
        beta = np.full(n_dims, beta_angle)
        beta[3:6] = beta_translation
        return cls(min_cutoff_hz=min_cutoff_hz, beta=tuple(beta), d_cutoff_hz=d_cutoff_hz, rotvec_slices=((0, 3),))

    def per_dim(self, n_dims: int) -> tuple[np.ndarray, np.ndarray]:
        """(D,) float64 min cutoffs and betas, broadcast to ``n_dims``."""
        out = []
        for name in ("min_cutoff_hz", "beta"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.ndim and v.size != n_dims:
                raise ValueError(f"{name}: {v.size} values for a {n_dims}-dimensional signal")
            out.append(np.broadcast_to(v, (n_dims,)).copy())
        for a, b in self.rotvec_slices:
            if b > n_dims:
                raise ValueError(f"rotvec_slices: ({a}, {b}) out of range for a {n_dims}-dimensional signal")
        return out[0], out[1]


def nearest_rotvec(r: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The rotation vector equivalent to ``r`` (same rotation) nearest to ``reference``.

    Parameters
    ----------
    r, reference : (3,) float64, radians

    Returns
    -------
    (3,) float64: ``r̂ (|r| + 2πk)`` with the integer k minimising the distance to ``reference``.
    """
    r = np.asarray(r, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    th = float(np.linalg.norm(r))
    if th < 1e-12:  # the identity: 2πk about any axis; take the reference's axis
        nr = float(np.linalg.norm(ref))
        if nr < 1e-12:
            return r.copy()
        k = round(nr / (2 * np.pi))
        return ref / nr * (2 * np.pi * k)
    axis = r / th
    k = round((float(axis @ ref) - th) / (2 * np.pi))
    return axis * (th + 2 * np.pi * k)


def _alpha(cutoff_hz: np.ndarray, dt: float) -> np.ndarray:
    tau = 1.0 / (2 * np.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


def _to_list(a: np.ndarray | None) -> list | None:
    if a is None:
        return None
    return [None if not np.isfinite(v) else float(v) for v in a]


def _from_list(a: list | None) -> np.ndarray | None:
    if a is None:
        return None
    return np.array([np.nan if v is None else float(v) for v in a], dtype=np.float64)


class OneEuroFilter:
    """Online One-Euro filter of a D-dimensional signal, one sample per call (module notes).

    Parameters
    ----------
    options : OneEuroOptions
    fps : float, nominal frame rate, Hz (used when :meth:`step` gets no timestamp)

    The state (:meth:`state`, :meth:`from_state`) is a JSON-ready dict, so a tracking run can stop
    after any frame and resume with identical output.
    """

    def __init__(self, options: OneEuroOptions | None = None, fps: float = 110.0) -> None:
        if not fps > 0:
            raise ValueError(f"fps: expected > 0, got {fps}")
        self.options = options or OneEuroOptions()
        self.fps = float(fps)
        self._x: np.ndarray | None = None  # filtered value (D,), NaN where no sample yet
        self._dx: np.ndarray | None = None  # filtered speed (D,)
        self._raw: np.ndarray | None = None  # last (unwrapped) input, NaN where none
        self._t: np.ndarray | None = None  # time of each element's last valid sample (D,), s
        self._t_last: float | None = None  # time of the last call, s

    def reset(self) -> None:
        """Forget the history."""
        self._x = self._dx = self._raw = self._t = None
        self._t_last = None

    def _init(self, d: int) -> None:
        self._mc, self._beta = self.options.per_dim(d)
        self._x = np.full(d, np.nan)
        self._dx = np.zeros(d)
        self._raw = np.full(d, np.nan)
        self._t = np.full(d, np.nan)

    def step(self, x: np.ndarray, t: float | None = None) -> np.ndarray:
        """Filter one sample.

        Parameters
        ----------
        x : (D,) float64, the raw sample; NaN elements are missing (held)
        t : float, optional, timestamp in seconds; default the previous one + 1 / fps (0 at first)

        Returns
        -------
        (D,) float64 filtered sample (a new array).
        """
        x = np.array(x, dtype=np.float64).reshape(-1)
        if self._x is None:
            self._init(x.size)
        elif x.size != self._x.size:
            raise ValueError(f"x: expected shape ({self._x.size},) like the previous samples, got {x.shape}")
        if t is None:
            t = 0.0 if self._t_last is None else self._t_last + 1.0 / self.fps
        t = float(t)
        if self._t_last is not None and not t > self._t_last:
            raise ValueError(f"t: timestamps must increase, got {t} after {self._t_last}")
        self._t_last = t
        for a, b in self.options.rotvec_slices:
            seg = x[a:b]
            if np.all(np.isfinite(seg)):
                ref = self._raw[a:b]
                if np.all(np.isfinite(ref)):
                    x[a:b] = nearest_rotvec(seg, ref)
            else:
                x[a:b] = np.nan  # a rotation vector is valid whole or not at all
        ok = np.isfinite(x)
        first = ok & ~np.isfinite(self._x)
        upd = ok & ~first
        if first.any():
            self._x[first] = x[first]
            self._dx[first] = 0.0
            self._t[first] = t
        if upd.any():
            dt = t - self._t[upd]
            dx = (x[upd] - self._x[upd]) / dt
            a_d = _alpha(np.full(dt.shape, self.options.d_cutoff_hz), dt)
            self._dx[upd] = a_d * dx + (1 - a_d) * self._dx[upd]
            a = _alpha(self._mc[upd] + self._beta[upd] * np.abs(self._dx[upd]), dt)
            self._x[upd] = a * x[upd] + (1 - a) * self._x[upd]
            self._t[upd] = t
        self._raw[ok] = x[ok]
        return self._x.copy()

    # -- persistence ------------------------------------------------------------------------------
    def state(self) -> dict:
        """JSON-ready state (options, fps, history); NaN is written as None."""
        o = asdict(self.options)
        o["rotvec_slices"] = [list(s) for s in self.options.rotvec_slices]
        return {"state_version": STATE_VERSION, "fps": self.fps, "options": o,
                "x": _to_list(self._x), "dx": _to_list(self._dx), "raw": _to_list(self._raw),
                "t": _to_list(self._t), "t_last": self._t_last}

    @classmethod
    def from_state(cls, state: dict) -> OneEuroFilter:
        """Rebuild a filter from :meth:`state` (e.g. read back from JSON)."""
        if not isinstance(state, dict) or state.get("state_version") != STATE_VERSION:
            got = state.get("state_version") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"state: expected a dict with state_version {STATE_VERSION}, got {got!r}")
        o = dict(state["options"])
        for name in ("min_cutoff_hz", "beta"):
            if isinstance(o[name], list):
                o[name] = tuple(o[name])
        o["rotvec_slices"] = tuple(tuple(s) for s in o["rotvec_slices"])
        f = cls(OneEuroOptions(**o), fps=state["fps"])
        if state["x"] is not None:
            f._init(len(state["x"]))
            f._x, f._dx, f._raw, f._t = (_from_list(state[k]) for k in ("x", "dx", "raw", "t"))
            f._dx = np.nan_to_num(f._dx)
        f._t_last = state["t_last"]
        return f


def smooth_sequence(x: np.ndarray, fps: float, options: OneEuroOptions | None = None,
                    timestamps: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """One-Euro filter a whole sequence (the same output as :meth:`OneEuroFilter.step` frame by frame).

    Parameters
    ----------
    x : (T, D) float64, one sample per row; NaN rows or elements are missing
    fps : float, Hz
    options : OneEuroOptions
    timestamps : (T,) float64 seconds, optional (default ``arange(T) / fps``)

    Returns
    -------
    (T, D) float64
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"x: expected shape (T, D), got {x.shape}")
    if timestamps is not None:
        timestamps = np.asarray(timestamps, dtype=np.float64)
        if timestamps.shape != (len(x),):
            raise ValueError(f"timestamps: expected shape ({len(x)},), got {timestamps.shape}")
    filt = OneEuroFilter(options, fps)
    out = np.empty_like(x)
    for i in range(len(x)):
        out[i] = filt.step(x[i], None if timestamps is None else timestamps[i])
    return out
