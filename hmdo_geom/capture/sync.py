"""Frame synchronisation of imported recordings: timestamps CSVs and the common frame grid.

:func:`read_timestamps_csv` reads caliscope's ``frame_time_history.csv`` (``sync_index,port,frame_index,
frame_time``) or our own ``frame,camera,timestamp_s``; :func:`align_by_timestamps` puts every camera's frames on
one grid (nearest grid time, a frame a camera lacks left missing, never shifted), :func:`align_by_offsets` does
it from frame offsets; :class:`Alignment` is the result. Pure functions over arrays; no image is read here.
"""

from __future__ import annotations

import csv
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.frame_range import FrameRange

log = logging.getLogger(__name__)

__all__ = ["Alignment", "align_by_offsets", "align_by_timestamps", "apply_offsets", "read_timestamps_csv",
           "select_frames"]

_CAMERA_COLUMNS = ("camera", "port", "cam")
_FRAME_COLUMNS = ("frame", "frame_index")
_TIME_COLUMNS = ("timestamp_s", "frame_time", "time_s")


@dataclass(frozen=True, kw_only=True)
class Alignment:
    """Source frames on the common grid.

    Attributes
    ----------
    n_frames : int, grid frames
    sources : {camera: {grid frame: source frame index}}
    times_s : {camera: {grid frame: timestamp, seconds from the grid's frame 0}} (empty without timestamps)
    period_s : float, grid period, seconds
    method : "timestamps", "offsets" or "index"
    unassigned : {camera: source frames left out (two frames on one grid slot: the farther one)}
    residual_max_s : {camera: largest |timestamp - grid time|, seconds}
    """

    n_frames: int
    sources: dict[str, dict[int, int]]
    times_s: dict[str, dict[int, float]]
    period_s: float
    method: str
    unassigned: dict[str, list[int]] = field(default_factory=dict)
    residual_max_s: dict[str, float] = field(default_factory=dict)

    def missing(self, camera: str) -> list[int]:
        """Grid frames ``camera`` lacks, sorted."""
        return sorted(set(range(self.n_frames)) - set(self.sources[camera]))

    def offset_frames(self, camera: str) -> int:
        """Grid frame of the camera's first source frame minus its index: K of ``frame_offsets``."""
        g0 = min(self.sources[camera])
        return g0 - self.sources[camera][g0]



# -- timestamps -------------------------------------------------------------------------------------
def _column(header: list[str], choices: tuple[str, ...]) -> str | None:
    return next((c for c in choices if c in header), None)


def _number(path: Path, line: int, col: str, text: str | None, kind=float):
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: line {line}: {col}: expected a number, got {text!r}") from None
    if kind is float and not np.isfinite(v):
        raise ValueError(f"{path}: line {line}: {col}: expected a finite number, got {text!r}")
    return v


def read_timestamps_csv(path: str | os.PathLike) -> tuple[str, dict[str, list[tuple[int | None, float]]]]:
    """Per-camera frame timestamps of a CSV.

    Accepted columns: a camera (``camera``, or caliscope's ``port``, or ``cam``), a time in seconds
    (``timestamp_s``, caliscope's ``frame_time``, ``time_s``) and optionally a frame (``frame``,
    ``frame_index``); other columns (caliscope's ``sync_index``) are ignored.

    Returns
    -------
    style : "caliscope" (``port`` + ``frame_time``: a camera's frames are its rows ranked by time, its
        ``frame_index`` is a camera-internal counter) or "frame" (``frame`` is the source frame)
    rows : {camera key: [(frame or None, seconds), ...]} in file order

    Raises
    ------
    FileNotFoundError, ValueError naming the file, line and column
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such timestamps file")
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header = [h.strip().lower() for h in next(reader, [])]
        cam_c, frame_c, time_c = (_column(header, c) for c in (_CAMERA_COLUMNS, _FRAME_COLUMNS, _TIME_COLUMNS))
        if cam_c is None or time_c is None:
            raise ValueError(f"{path}: columns: expected a camera column ({' or '.join(_CAMERA_COLUMNS)}) and a "
                             f"time column ({' or '.join(_TIME_COLUMNS)}, seconds), got {header}")
        style = "caliscope" if cam_c == "port" and time_c == "frame_time" else "frame"
        if style == "frame" and frame_c is None:
            raise ValueError(f"{path}: columns: expected a frame column ({' or '.join(_FRAME_COLUMNS)}) beside "
                             f"{cam_c} and {time_c}, got {header}")
        idx = {c: header.index(c) for c in (cam_c, frame_c, time_c) if c is not None}
        rows: dict[str, list[tuple[int | None, float]]] = {}
        for line, rec in enumerate(reader, start=2):
            if not rec or not any(x.strip() for x in rec):
                continue
            if len(rec) < len(header):
                raise ValueError(f"{path}: line {line}: expected {len(header)} fields ({','.join(header)}), "
                                 f"got {len(rec)}")
            cam = rec[idx[cam_c]].strip()
            if not cam:
                raise ValueError(f"{path}: line {line}: {cam_c}: empty camera")
            frame = None if style == "caliscope" else _number(path, line, frame_c, rec[idx[frame_c]].strip(), int)
            rows.setdefault(cam, []).append((frame, _number(path, line, time_c, rec[idx[time_c]].strip())))
    if not rows:
        raise ValueError(f"{path}: no timestamp rows below the header")
    return style, rows


# -- alignment --------------------------------------------------------------------------------------
def _period(t: np.ndarray, guess: float | None = None) -> float:
    """Frame interval of increasing timestamps ``t`` (s): the median step, refined by a fit to integer steps."""
    p = guess if guess is not None else float(np.median(np.diff(t)))
    k = np.round((t - t[0]) / p)
    if k[-1] <= 0:
        return p
    return float(np.polyfit(k, t, 1)[0])


def _check_camera(cam: str, t: np.ndarray, period: float, ref: str, t_ref: np.ndarray, tol: float) -> None:
    if len(t) >= 3:
        p = _period(t)
        if abs(p / period - 1) > tol:
            raise ValueError(f"camera {cam}: cannot align its timestamps: frame rate {1 / p:.3f} Hz differs from "
                             f"the grid's {1 / period:.3f} Hz by {abs(p / period - 1):.1%} (tolerance {tol:.1%})")
    if t[-1] < t_ref[0] - period / 2 or t[0] > t_ref[-1] + period / 2:
        raise ValueError(f"camera {cam}: cannot align its timestamps: {t[0]:.3f}..{t[-1]:.3f} s do not overlap "
                         f"the reference camera {ref}'s {t_ref[0]:.3f}..{t_ref[-1]:.3f} s")


def align_by_timestamps(times: Mapping[str, np.ndarray], *, fps: float | None, reference: str | None,
                        max_rate_mismatch_frac: float) -> Alignment:
    """Put every frame on the grid frame nearest its timestamp.

    Parameters
    ----------
    times : {camera: (n_c,) float64 seconds by source frame, NaN: no timestamp (not imported)}
    fps : grid rate, Hz (None: the reference camera's, fitted)
    reference : camera setting the grid's phase (None: the first)
    max_rate_mismatch_frac : tolerance on each camera's frame interval against the grid's

    Returns
    -------
    Alignment; grid frame 0 is the earliest frame of any camera. Two frames on one grid slot keep the
    nearer (the other is listed ``unassigned``).

    Raises
    ------
    ValueError : one line naming the camera that cannot be aligned and why
    """
    names = list(times)
    ref = reference or names[0]
    if ref not in times:
        raise ValueError(f"--reference: no camera {ref!r}; cameras are {names}")
    valid = {c: np.flatnonzero(~np.isnan(times[c])) for c in names}
    t_ref = times[ref][valid[ref]]
    if len(t_ref) < 2 and fps is None:
        raise ValueError(f"camera {ref}: {len(t_ref)} timestamps: too few to measure the frame rate (give --fps)")
    period = 1.0 / fps if fps is not None else _period(t_ref)
    phase = float(np.median((t_ref - t_ref[0]) - np.round((t_ref - t_ref[0]) / period) * period))
    anchor = t_ref[0] + phase
    slots: dict[str, dict[int, tuple[int, float]]] = {}
    unassigned: dict[str, list[int]] = {}
    for c in names:
        t = times[c][valid[c]]
        _check_camera(c, t, period, ref, t_ref, max_rate_mismatch_frac)
        slots[c], unassigned[c] = _nearest_slots(valid[c], t, anchor, period)
    g0 = min(min(s) for s in slots.values())
    sources = {c: {g - g0: j for g, (j, _) in sorted(s.items())} for c, s in slots.items()}
    times_s = {c: {g - g0: float(times[c][j] - anchor - g0 * period) for g, (j, _) in sorted(s.items())}
               for c, s in slots.items()}
    resid = {c: max((abs(r) for _, r in s.values()), default=0.0) for c, s in slots.items()}
    n = max(max(s) for s in sources.values()) + 1
    return Alignment(n_frames=n, sources=sources, times_s=times_s, period_s=period, method="timestamps",
                     unassigned={c: v for c, v in unassigned.items() if v}, residual_max_s=resid)


def _nearest_slots(js: np.ndarray, t: np.ndarray, anchor: float, period: float
                   ) -> tuple[dict[int, tuple[int, float]], list[int]]:
    """{grid slot: (source frame, residual s)} keeping the nearest frame of each slot, and the frames left out."""
    g = np.round((t - anchor) / period).astype(np.int64)
    r = t - anchor - g * period
    slots: dict[int, tuple[int, float]] = {}
    left: list[int] = []
    for gi, j, ri in zip(g.tolist(), js.tolist(), r.tolist(), strict=True):
        if gi in slots and abs(slots[gi][1]) <= abs(ri):
            left.append(j)
            continue
        if gi in slots:
            left.append(slots[gi][0])
        slots[gi] = (j, ri)
    return slots, sorted(left)


def align_by_offsets(indices: Mapping[str, list[int]], offsets: Mapping[str, int], period_s: float) -> Alignment:
    """Grid frame ``i + K`` for each source frame of a camera with offset ``K`` (0 when not given).

    Parameters
    ----------
    indices : {camera: per source frame, its index i (a video's position, or an image's number)}
    offsets : {camera: K}, frames
    period_s : grid period, seconds

    Returns
    -------
    Alignment; grid frame 0 is the earliest frame of any camera.
    """
    raw = {c: {i + int(offsets.get(c, 0)): j for j, i in enumerate(idx)} for c, idx in indices.items()}
    g0 = min(min(s) for s in raw.values())
    sources = {c: {g - g0: j for g, j in sorted(s.items())} for c, s in raw.items()}
    n = max(max(s) for s in sources.values()) + 1
    return Alignment(n_frames=n, sources=sources, times_s={}, period_s=period_s,
                     method="offsets" if offsets else "index")


def apply_offsets(al: Alignment, offsets: Mapping[str, int]) -> Alignment:
    """Shift each camera's grid frames by its offset (after a timestamp alignment), renumbered from 0."""
    if not offsets:
        return al
    src = {c: {g + int(offsets.get(c, 0)): j for g, j in s.items()} for c, s in al.sources.items()}
    ts = {c: {g + int(offsets.get(c, 0)): t + int(offsets.get(c, 0)) * al.period_s for g, t in s.items()}
          for c, s in al.times_s.items()}
    g0 = min(min(s) for s in src.values())
    src = {c: {g - g0: j for g, j in s.items()} for c, s in src.items()}
    ts = {c: {g - g0: t - g0 * al.period_s for g, t in s.items()} for c, s in ts.items()}
    return Alignment(n_frames=max(max(s) for s in src.values()) + 1, sources=src, times_s=ts,
                     period_s=al.period_s, method="timestamps+offsets", unassigned=al.unassigned,
                     residual_max_s=al.residual_max_s)


def select_frames(al: Alignment, frames: FrameRange | None) -> Alignment:
    """The grid frames of ``frames`` (renumbered from 0); a camera left with none raises ValueError."""
    if frames is None:
        return al
    keep = set(frames.select(range(al.n_frames)))
    a = min(keep)
    src = {c: {g - a: j for g, j in s.items() if g in keep} for c, s in al.sources.items()}
    empty = [c for c, s in src.items() if not s]
    if empty:
        raise ValueError(f"--frames: {frames} leaves camera {empty[0]} without a frame")
    ts = {c: {g - a: t - a * al.period_s for g, t in s.items() if g in keep} for c, s in al.times_s.items()}
    return Alignment(n_frames=len(keep), sources=src, times_s=ts, period_s=al.period_s, method=al.method,
                     unassigned=al.unassigned, residual_max_s=al.residual_max_s)
