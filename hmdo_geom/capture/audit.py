"""Audit a captured session: is every frame there, once, intact, on time and in sync?

Reads ``manifest.json``, ``timestamps.csv`` and the files themselves (not
:func:`hmdo_geom.dataset.read_session`, which refuses incomplete sessions: the audit must describe
them). Checks, per camera: frames found against ``n_frames``, missing and duplicate indices, listed
files absent or empty, timestamp jitter (deviation from the nominal schedule ``t_0 + k / fps``, with
``t_0`` the median offset, so a clock running at the wrong rate shows too);
across cameras: the skew of one frame's timestamps; against the trigger log: pulses missing from
the log and the residual of each camera's timestamps from the device's pulse times (after removing
each camera's median latency). A verdict ``ok`` plus the list of reasons it is not.
"""

from __future__ import annotations

import csv
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import IMAGE_EXTS, SessionLayout, SessionManifest
from hmdo_geom.fileio import read_json


@dataclass(frozen=True, kw_only=True)
class AuditOptions:
    """Tolerances.

    Attributes
    ----------
    max_jitter_frac : float, largest |t_k − t_0 − k/fps| allowed, as a fraction of the period
    max_skew_s : float, largest spread of one frame's timestamps across cameras, seconds
    max_trigger_residual_frac : float, largest |camera time − pulse time − median latency|, as a fraction of
        the period (below half a period every frame is matched to the right pulse)
    check_decode : bool, decode every image (slow) instead of checking size > 0
    """

    max_jitter_frac: float = 0.25
    max_skew_s: float = 0.002
    max_trigger_residual_frac: float = 0.25
    check_decode: bool = False


@dataclass(kw_only=True)
class CameraAudit:
    name: str
    n_found: int
    missing: list[int]
    duplicates: list[int]
    bad_files: list[str]
    jitter_std_s: float
    jitter_max_s: float
    trigger_residual_max_s: float


@dataclass(kw_only=True)
class AuditReport:
    """The audit of one session; ``ok`` is the verdict, ``problems`` the reasons against it."""

    root: str
    fps: float
    n_frames: int
    cameras: list[CameraAudit]
    skew_max_s: float
    skew_mean_s: float
    trigger_pulses: int
    trigger_missing: list[int]
    recorded_faults: list[str]
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ok"] = self.ok
        return d


def _ranges(idx: list[int], limit: int = 6) -> str:
    """``[3, 4, 5, 9]`` → ``3-5, 9`` (at most ``limit`` runs)."""
    runs: list[str] = []
    idx = sorted(idx)
    i = 0
    while i < len(idx):
        j = i
        while j + 1 < len(idx) and idx[j + 1] == idx[j] + 1:
            j += 1
        runs.append(f"{idx[i]}" if i == j else f"{idx[i]}-{idx[j]}")
        i = j + 1
    more = f", … ({len(runs) - limit} more runs)" if len(runs) > limit else ""
    return ", ".join(runs[:limit]) + more


def _read_rows(path: Path) -> list[tuple[int, str, float]]:
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="") as f:
        for i, row in enumerate(csv.DictReader(f), start=2):
            try:
                rows.append((int(row["frame"]), row["camera"], float(row["timestamp_s"])))
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"{path}: line {i}: expected frame,camera,timestamp_s, got {row}") from None
    return rows


def _frame_files(folder: Path) -> dict[int, list[Path]]:
    out: dict[int, list[Path]] = defaultdict(list)
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.startswith(".") or p.suffix.lower() not in (*IMAGE_EXTS, ".npy", ".raw"):
                continue
            try:
                out[int(p.stem)].append(p)
            except ValueError:
                continue
    return out


def _file_ok(p: Path, decode: bool) -> bool:
    if not p.is_file() or p.stat().st_size == 0:
        return False
    if not decode:
        return True
    try:
        if p.suffix == ".npy":
            np.load(p, allow_pickle=False)
        else:
            from hmdo_geom.fileio import read_image

            read_image(p)
    except (ValueError, OSError):
        return False
    return True


def audit_session(root: str | Path, options: AuditOptions | None = None) -> AuditReport:
    """Audit the session folder ``root`` (FileNotFoundError/ValueError when it is not a session)."""
    o = options or AuditOptions()
    layout = SessionLayout(Path(root))
    if not layout.root.is_dir():
        raise FileNotFoundError(f"{layout.root}: no such session folder")
    manifest = SessionManifest.from_dict(read_json(layout.manifest), str(layout.manifest))
    fps, n = manifest.fps, manifest.n_frames
    period = 1.0 / fps
    names = [c["name"] for c in manifest.cameras]
    capture = manifest.extra.get("capture", {})
    listed = capture.get("files", {})
    rows = _read_rows(layout.timestamps)
    ts: dict[str, dict[int, float]] = {c: {} for c in names}
    row_counts = Counter((f, c) for f, c, _ in rows)
    for f, c, t in rows:
        if c in ts:
            ts[c].setdefault(f, t)  # a duplicate row never replaces the first timestamp
    pulses = {int(p["index"]): float(p["device_time_s"]) for p in manifest.trigger_log if "index" in p}
    problems: list[str] = []
    cams: list[CameraAudit] = []
    for c in names:
        found = _frame_files(layout.cams / c)
        dup = sorted({f for f, ps in found.items() if len(ps) > 1} | {f for (f, cc), k in row_counts.items()
                                                                          if cc == c and k > 1})
        bad = [str(p.relative_to(layout.root)) for ps in found.values() for p in ps if not _file_ok(p, o.check_decode)]
        for rel in listed.get(c, []):
            if not (layout.root / rel).is_file():
                bad.append(f"{rel} (listed, absent)")
        present = {f for f, ps in found.items() if 0 <= f < n and ps}
        missing = sorted(set(range(n)) - present)
        extra = sorted(f for f in found if not 0 <= f < n)
        if extra:
            problems.append(f"{c}: frames outside 0..{n - 1}: {_ranges(extra)}")
        times = ts[c]
        ks = sorted(times)
        jit_std = jit_max = 0.0
        if len(ks) >= 2:  # deviation from the nominal schedule t_k = t_0 + k / fps (one late frame counts once)
            r = np.array([times[k] - k * period for k in ks])
            r -= np.median(r)
            jit_std, jit_max = float(np.std(r)), float(np.max(np.abs(r)))
        common = [k for k in ks if k in pulses]
        resid = 0.0
        if len(common) >= 2:
            lat = np.array([times[k] - pulses[k] for k in common])
            resid = float(np.max(np.abs(lat - np.median(lat))))
        cams.append(CameraAudit(name=c, n_found=len(present), missing=missing, duplicates=dup, bad_files=bad,
                                jitter_std_s=jit_std, jitter_max_s=jit_max, trigger_residual_max_s=resid))
        if missing:
            problems.append(f"{c}: {len(missing)} of {n} frames missing: {_ranges(missing)}")
        if dup:
            problems.append(f"{c}: duplicate frame indices {_ranges(dup)}")
        if bad:
            problems.append(f"{c}: {len(bad)} bad files, e.g. {bad[0]}")
        if present and len(ks) < len(present):
            problems.append(f"{c}: {len(present) - len(ks)} frames have no timestamp")
        if jit_max > o.max_jitter_frac * period:
            problems.append(f"{c}: timestamp jitter {jit_max * 1e3:.2f} ms exceeds "
                            f"{o.max_jitter_frac * period * 1e3:.2f} ms ({o.max_jitter_frac:g} of the period)")
        if resid > o.max_trigger_residual_frac * period:
            problems.append(f"{c}: timestamps drift {resid * 1e3:.2f} ms from the trigger log "
                            f"(tolerance {o.max_trigger_residual_frac * period * 1e3:.2f} ms)")
    skews = []
    for k in range(n):
        vals = [ts[c][k] for c in names if k in ts[c]]
        if len(vals) >= 2:
            skews.append(max(vals) - min(vals))
    skew_max = float(max(skews)) if skews else 0.0
    skew_mean = float(np.mean(skews)) if skews else 0.0
    if skew_max > o.max_skew_s:
        problems.append(f"inter-camera skew {skew_max * 1e3:.3f} ms exceeds {o.max_skew_s * 1e3:.3f} ms")
    trig_missing = sorted(set(range(n)) - set(pulses)) if manifest.trigger_log else []
    if trig_missing:
        problems.append(f"trigger log: {len(trig_missing)} of {n} pulses unreported: {_ranges(trig_missing)}")
    if not manifest.trigger_log:
        problems.append("trigger log: empty (no pulse reports to check synchronisation against)")
    faults = list(capture.get("faults", []))
    for f in faults:
        problems.append(f"recorder fault: {f}")
    return AuditReport(root=str(layout.root), fps=fps, n_frames=n, cameras=cams, skew_max_s=skew_max,
                       skew_mean_s=skew_mean, trigger_pulses=len(pulses), trigger_missing=trig_missing,
                       recorded_faults=faults, problems=problems)


def format_report(report: AuditReport) -> str:
    """A human-readable table and verdict."""
    lines = [f"session {report.root}: {report.n_frames} frames at {report.fps:g} Hz, "
             f"{len(report.cameras)} cameras, {report.trigger_pulses} pulses in the trigger log",
             f"{'camera':<12}{'found':>7}{'missing':>9}{'dup':>5}{'bad':>5}{'jitter max ms':>15}"
             f"{'vs trigger ms':>15}"]
    for c in report.cameras:
        lines.append(f"{c.name:<12}{c.n_found:>7}{len(c.missing):>9}{len(c.duplicates):>5}{len(c.bad_files):>5}"
                     f"{c.jitter_max_s * 1e3:>15.3f}{c.trigger_residual_max_s * 1e3:>15.3f}")
    lines.append(f"inter-camera skew: max {report.skew_max_s * 1e3:.3f} ms, mean {report.skew_mean_s * 1e3:.3f} ms")
    if report.ok:
        lines.append("verdict: OK (complete and synchronous within tolerance)")
    else:
        lines.append(f"verdict: FAIL ({len(report.problems)} problems)")
        lines.extend(f"  - {p}" for p in report.problems)
    return "\n".join(lines)
