"""Audit a captured session: is every frame there, once, intact, on time and in sync?

Reads ``manifest.json``, ``timestamps.csv`` and the files themselves (not
:func:`hmdo_geom.dataset.read_session`, which refuses incomplete sessions: the audit must describe
them). Hardware-triggered cameras expose on the trigger's edge, so a frame's capture time is its
pulse's time; a camera timestamp is evidence of which pulse it was and, when the camera latched it
on a clock synchronised to the generator, a measurement of that instant. The manifest's
``capture.timestamp_source`` (:class:`hmdo_geom.capture.recorder.TimestampSource`) says which clock
each camera's timestamps come from, and the checks follow from it:

* **files**, per camera: frames found against ``n_frames``, missing and duplicate indices, listed
  files absent or empty;
* **trigger timing**, from the trigger log (device seconds since START; pulse ``k`` due at ``k / fps``,
  never early, lateness not accumulated: docs/trigger-protocol.md). What reconstruction needs of the
  trigger is that every camera exposes on the same edge and that the log says when; exact periodicity
  it does not need. So the log fails on what a broken generator does: pulses out of order, a pulse
  early (a clock running fast, a rate set too high), a pulse late behind its schedule beyond a quarter
  period for a hardware generator (``max_trigger_late_frac``: a crystal-timed one is microseconds late) or
  beyond ``max_emulated_trigger_late_s`` for the emulator (its firmware string ends in ``-emu``; a Python
  timer runs milliseconds late on a loaded host, and reports when it really fired). A late pulse within
  that is a note, not a fault, and so is an interval shorter than
  the exposure (a real camera would drop that trigger, which then shows as a missing frame). Without a
  trigger log, the schedule is judged on each camera's timestamps instead;
* **camera vs pulse**, per camera, against the trigger log: ``trigger``-stamped cameras (clock
  latched at the edge, synchronised to the generator at START) must agree with the pulse's device
  time within ``max_latch_error_s`` (a drifting or offset clock, a frame matched to another pulse);
  ``host``- and ``camera``-stamped ones (receive time, or a free-running camera clock) after their
  median latency within ``max_trigger_residual_frac`` of the period (host-side jitter, clock drift),
  and a median latency more than half a period from the other cameras' is a frame slip (frames
  matched to the wrong pulse);
* **skew** across cameras, on the capture times: the latched timestamps of the ``trigger``-stamped
  cameras (``host`` receive times are not capture times; those cameras share the pulse's edge). With
  no trigger log, on every camera's timestamps (the only evidence there is);
* pulses missing from the trigger log, an empty log, and the recorder's own faults.

A verdict ``ok`` plus the list of reasons it is not; ``notes`` say what is notable but within tolerance.
"""

from __future__ import annotations

import csv
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.capture.emulator import is_emulated
from hmdo_geom.capture.recorder import TimestampSource
from hmdo_geom.dataset import IMAGE_EXTS, SessionLayout, SessionManifest
from hmdo_geom.fileio import read_json

#: a crystal-timed generator's pulse error, seconds (the reference firmware's timer: microseconds); a log
#: beyond it, though within tolerance, gets a note (an emulated trigger on a loaded host)
CRYSTAL_ERROR_S = 1e-4
#: how early a pulse may be reported against ``k / fps``, seconds (the protocol: never early; the µs rounding
#: of ``PULSE`` reports and a device's START latency are far below it)
MAX_EARLY_S = 1e-3


@dataclass(frozen=True, kw_only=True)
class AuditOptions:
    """Tolerances.

    Attributes
    ----------
    max_trigger_late_frac : float, largest lateness of a hardware generator's pulse in the trigger log behind
        ``k / fps``, as a fraction of the period (a crystal-timed generator is microseconds late: beyond a
        quarter period its timer is broken or the rate is wrong)
    max_emulated_trigger_late_s : float, the same for the emulator (``capture.trigger.firmware`` ending in
        ``-emu``), seconds: a Python timer on a loaded host runs late (up to 70 ms measured on a 2-core host
        at load 12, benchmarks/capture.py) while every camera still exposes on its one edge; beyond this it
        stalled
    max_latch_error_s : float, largest |camera time − pulse time| of a ``trigger``-stamped camera, seconds
        (half the skew tolerance: two cameras each within it are within the skew)
    max_trigger_residual_frac : float, largest |camera time − pulse time − median latency| of a ``host``- or
        ``camera``-stamped camera, as a fraction of the period (below half a period every frame is
        matched to the right pulse)
    max_skew_s : float, largest spread of one frame's capture times across cameras, seconds
    max_jitter_frac : float, largest |t_k − t_0 − k/fps| of a camera's timestamps, as a fraction of the
        period; judged only when there is no trigger log
    check_decode : bool, decode every image (slow) instead of checking size > 0
    """

    max_trigger_late_frac: float = 0.25
    max_emulated_trigger_late_s: float = 0.25
    max_latch_error_s: float = 0.001
    max_trigger_residual_frac: float = 0.25
    max_skew_s: float = 0.002
    max_jitter_frac: float = 0.25
    check_decode: bool = False


@dataclass(kw_only=True)
class CameraAudit:
    """One camera's audit; times in seconds.

    Attributes
    ----------
    timestamp_source : str, the clock of its timestamps (:class:`TimestampSource`)
    jitter_std_s, jitter_max_s : deviation of its timestamps from the nominal schedule
    latency_median_s : median of camera time − pulse time
    trigger_residual_max_s : ``trigger``: max |camera − pulse|; otherwise max |camera − pulse − median latency|
    slip_frames : int, how many pulses its frames are matched off the other cameras' (0: none)
    """

    name: str
    timestamp_source: str
    n_found: int
    missing: list[int]
    duplicates: list[int]
    bad_files: list[str]
    jitter_std_s: float
    jitter_max_s: float
    latency_median_s: float
    trigger_residual_max_s: float
    slip_frames: int = 0


@dataclass(kw_only=True)
class AuditReport:
    """The audit of one session; ``ok`` is the verdict, ``problems`` the reasons against it.

    Attributes
    ----------
    trigger_late_max_s, trigger_late_p99_s : pulse device time − ``k / fps`` (lateness; negative: early),
        largest and 99th percentile, seconds; 0 without a trigger log
    trigger_early_max_s : how early the earliest pulse is, seconds (0: none early)
    trigger_interval_min_s, trigger_interval_median_s : consecutive pulse intervals in the log, seconds
    trigger_out_of_order : list of int, pulses whose device time is not after their predecessor's
    schedule_from : "trigger log" or "camera timestamps", what the schedule was judged on
    skew_cameras : int, cameras whose timestamps entered the skew
    notes : list of str, notable but within tolerance
    """

    root: str
    fps: float
    n_frames: int
    cameras: list[CameraAudit]
    skew_max_s: float
    skew_mean_s: float
    trigger_pulses: int
    trigger_missing: list[int]
    recorded_faults: list[str]
    trigger_late_max_s: float = 0.0
    trigger_late_p99_s: float = 0.0
    trigger_early_max_s: float = 0.0
    trigger_interval_min_s: float = 0.0
    trigger_interval_median_s: float = 0.0
    trigger_out_of_order: list[int] = field(default_factory=list)
    schedule_from: str = "trigger log"
    skew_cameras: int = 0
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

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


@dataclass(frozen=True, kw_only=True)
class _Files:
    """What is on disk for one camera: frame indices present, missing, duplicated, outside, bad files."""

    present: set[int]
    missing: list[int]
    duplicates: list[int]
    extra: list[int]
    bad: list[str]


def _camera_files(layout: SessionLayout, cam: str, n: int, listed: list[str], rows_per_frame: Counter,
                  decode: bool) -> _Files:
    found = _frame_files(layout.cams / cam)
    dup = sorted({f for f, ps in found.items() if len(ps) > 1} | {f for f, k in rows_per_frame.items() if k > 1})
    bad = [str(p.relative_to(layout.root)) for ps in found.values() for p in ps if not _file_ok(p, decode)]
    bad += [f"{rel} (listed, absent)" for rel in listed if not (layout.root / rel).is_file()]
    present = {f for f, ps in found.items() if 0 <= f < n and ps}
    return _Files(present=present, missing=sorted(set(range(n)) - present), duplicates=dup,
                  extra=sorted(f for f in found if not 0 <= f < n), bad=bad)


def schedule_deviation(times: dict[int, float], period: float) -> np.ndarray:
    """``t_k − k · period`` minus its median, seconds, in index order (empty below 2 times).

    Parameters
    ----------
    times : {frame or pulse index: time, seconds}
    period : 1 / fps, seconds
    """
    ks = sorted(times)
    if len(ks) < 2:
        return np.zeros(0)
    r = np.array([times[k] - k * period for k in ks])
    return r - np.median(r)


def _pulse_match(times: dict[int, float], pulses: dict[int, float], source: str) -> tuple[float, float]:
    """(median latency, largest residual) of camera times against pulse times, seconds.

    The residual of a ``trigger``-stamped camera is |camera − pulse| (one clock: no latency to remove);
    of the others |camera − pulse − median latency|.
    """
    common = [k for k in sorted(times) if k in pulses]
    if not common:
        return 0.0, 0.0
    lat = np.array([times[k] - pulses[k] for k in common])
    med = float(np.median(lat))
    ref = 0.0 if source == TimestampSource.TRIGGER else med
    return med, float(np.max(np.abs(lat - ref)))


def _slips(cams: list[CameraAudit], period: float) -> None:
    """Set each camera's ``slip_frames``: its median latency off the rig's, in whole periods.

    ``trigger``-stamped cameras are compared with zero (their clock is the generator's); the others with
    the median latency of the other cameras of their source (a slip shows against the majority).
    """
    for src in TimestampSource:
        group = [c for c in cams if c.timestamp_source == src]
        if not group:
            continue
        ref = 0.0 if src == TimestampSource.TRIGGER else float(np.median([c.latency_median_s for c in group]))
        for c in group:
            c.slip_frames = int(round((c.latency_median_s - ref) / period))


def _skew(ts: dict[str, dict[int, float]], names: list[str], n: int) -> tuple[float, float]:
    """(max, mean) over frames of the spread of one frame's times across ``names``, seconds."""
    skews = []
    for k in range(n):
        vals = [ts[c][k] for c in names if k in ts[c]]
        if len(vals) >= 2:
            skews.append(max(vals) - min(vals))
    return (float(max(skews)), float(np.mean(skews))) if skews else (0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class TriggerTiming:
    """The trigger log's timing, seconds (see :class:`AuditReport` for each field)."""

    late_max_s: float = 0.0
    late_p99_s: float = 0.0
    early_max_s: float = 0.0
    interval_min_s: float = 0.0
    interval_median_s: float = 0.0
    out_of_order: tuple[int, ...] = ()


def trigger_timing(pulses: dict[int, float], fps: float) -> TriggerTiming:
    """The timing of a trigger log against its schedule: pulse ``k`` due ``k / fps`` seconds after START.

    Parameters
    ----------
    pulses : {pulse index: device time, seconds since START}
    fps : pulse rate, Hz
    """
    if not pulses:
        return TriggerTiming()
    ks = sorted(pulses)
    t = np.array([pulses[k] for k in ks])
    late = t - np.array(ks) / fps
    if len(ks) < 2:
        return TriggerTiming(late_max_s=float(late.max()), late_p99_s=float(late.max()),
                             early_max_s=float(max(0.0, -late.min())))
    gaps = np.diff(t) / np.diff(ks)  # per period, where a report is missing
    return TriggerTiming(late_max_s=float(late.max()), late_p99_s=float(np.percentile(late, 99)),
                         early_max_s=float(max(0.0, -late.min())), interval_min_s=float(gaps.min()),
                         interval_median_s=float(np.median(gaps)),
                         out_of_order=tuple(int(k) for k, g in zip(ks[1:], np.diff(t), strict=True) if g <= 0))


def _ms(s: float) -> str:
    return f"{s * 1e3:.2f} ms"


def _camera_problems(c: CameraAudit, f: _Files, n: int, n_times: int, have_log: bool, period: float,
                     o: AuditOptions) -> list[str]:
    """The reasons camera ``c`` fails (file checks, timestamps, the match to the trigger log)."""
    out = []
    if f.extra:
        out.append(f"{c.name}: frames outside 0..{n - 1}: {_ranges(f.extra)}")
    if f.missing:
        out.append(f"{c.name}: {len(f.missing)} of {n} frames missing: {_ranges(f.missing)}")
    if f.duplicates:
        out.append(f"{c.name}: duplicate frame indices {_ranges(f.duplicates)}")
    if f.bad:
        out.append(f"{c.name}: {len(f.bad)} bad files, e.g. {f.bad[0]}")
    if f.present and n_times < len(f.present):
        out.append(f"{c.name}: {len(f.present) - n_times} frames have no timestamp")
    if not have_log:
        if c.jitter_max_s > o.max_jitter_frac * period:
            out.append(f"{c.name}: timestamp jitter {_ms(c.jitter_max_s)} exceeds "
                       f"{_ms(o.max_jitter_frac * period)} ({o.max_jitter_frac:g} of the period; no trigger log)")
        return out
    if c.slip_frames:
        out.append(f"{c.name}: frames matched {abs(c.slip_frames)} pulse(s) "
                   f"{'late' if c.slip_frames > 0 else 'early'} (median latency {_ms(c.latency_median_s)})")
    if c.timestamp_source == TimestampSource.TRIGGER:
        if c.trigger_residual_max_s > o.max_latch_error_s:
            out.append(f"{c.name}: latched timestamps {_ms(c.trigger_residual_max_s)} off the trigger log's pulse "
                       f"times (tolerance {_ms(o.max_latch_error_s)})")
    elif c.trigger_residual_max_s > o.max_trigger_residual_frac * period:
        out.append(f"{c.name}: {c.timestamp_source} timestamps drift {_ms(c.trigger_residual_max_s)} from the "
                   f"trigger log (tolerance {_ms(o.max_trigger_residual_frac * period)})")
    return out


def _trigger_problems(rep: AuditReport, have_log: bool, exposure_s: float | None, o: AuditOptions, *,
                      emulated: bool, imported: bool) -> tuple[list[str], list[str]]:
    """(problems, notes) of the trigger log: missing pulses, order, early pulses, stalls; lateness noted.

    ``emulated``: the pulses came from the emulator (lateness judged by ``max_emulated_trigger_late_s``);
    ``imported``: the session came from another tool's recording (``hmdo capture import``), which has no
    trigger log: its synchronisation is judged on its timestamps alone, and the missing log is a note.
    """
    if not have_log:
        if imported:
            return [], ["trigger log: none (an imported recording): synchronisation judged on its timestamps"]
        return ["trigger log: empty (no pulse reports to check synchronisation against)"], []
    problems, notes = [], []
    late_tol = o.max_emulated_trigger_late_s if emulated else o.max_trigger_late_frac / rep.fps
    if rep.trigger_missing:
        problems.append(f"trigger log: {len(rep.trigger_missing)} of {rep.n_frames} pulses unreported: "
                        f"{_ranges(rep.trigger_missing)}")
    if rep.trigger_out_of_order:
        problems.append(f"trigger timing: pulses {_ranges(rep.trigger_out_of_order)} not after their predecessor")
    if rep.trigger_early_max_s > MAX_EARLY_S:
        problems.append(f"trigger timing: a pulse {_ms(rep.trigger_early_max_s)} before its schedule k/fps "
                        f"(the generator's clock runs fast?)")
    if rep.trigger_late_max_s > late_tol:
        why = "the emulator stalled" if emulated else "a quarter period: the generator stalled or runs slow"
        problems.append(f"trigger timing: a pulse {_ms(rep.trigger_late_max_s)} behind its schedule exceeds "
                        f"{_ms(late_tol)} ({why})")
    elif rep.trigger_late_max_s > CRYSTAL_ERROR_S:
        notes.append(f"trigger timing: pulses up to {_ms(rep.trigger_late_max_s)} late (p99 "
                     f"{_ms(rep.trigger_late_p99_s)}), beyond a crystal-timed generator's "
                     f"{CRYSTAL_ERROR_S * 1e6:.0f} µs: an emulated trigger on a loaded host; every camera still "
                     f"exposed on the one edge, at the time the log records")
    if exposure_s and rep.trigger_pulses >= 2 and rep.trigger_interval_min_s < exposure_s:
        notes.append(f"trigger timing: pulses {_ms(rep.trigger_interval_min_s)} apart, shorter than the "
                     f"{_ms(exposure_s)} exposure (a real camera would drop that trigger: a missing frame)")
    return problems, notes


def audit_session(root: str | Path, options: AuditOptions | None = None) -> AuditReport:
    """Audit the session folder ``root`` (FileNotFoundError/ValueError when it is not a session)."""
    o = options or AuditOptions()
    layout = SessionLayout(Path(root))
    if not layout.root.is_dir():
        raise FileNotFoundError(f"{layout.root}: no such session folder")
    manifest = SessionManifest.from_dict(read_json(layout.manifest), str(layout.manifest))
    n, period = manifest.n_frames, 1.0 / manifest.fps
    names = [c["name"] for c in manifest.cameras]
    capture = manifest.extra.get("capture", {})
    sources = capture.get("timestamp_source", {})
    rows = _read_rows(layout.timestamps)
    ts: dict[str, dict[int, float]] = {c: {} for c in names}
    for f, c, t in rows:
        if c in ts:
            ts[c].setdefault(f, t)  # a duplicate row never replaces the first timestamp
    row_counts = Counter((f, c) for f, c, _ in rows)
    pulses = {int(p["index"]): float(p["device_time_s"]) for p in manifest.trigger_log if "index" in p}
    have_log = bool(pulses)
    cams, files = [], []
    for c in names:
        fl = _camera_files(layout, c, n, capture.get("files", {}).get(c, []),
                           Counter({f: k for (f, cc), k in row_counts.items() if cc == c}), o.check_decode)
        src = str(sources.get(c, TimestampSource.HOST))
        dev = schedule_deviation(ts[c], period)
        lat, resid = _pulse_match(ts[c], pulses, src)
        cams.append(CameraAudit(name=c, timestamp_source=src, n_found=len(fl.present), missing=fl.missing,
                                duplicates=fl.duplicates, bad_files=fl.bad,
                                jitter_std_s=float(np.std(dev)) if dev.size else 0.0,
                                jitter_max_s=float(np.max(np.abs(dev))) if dev.size else 0.0,
                                latency_median_s=lat, trigger_residual_max_s=resid))
        files.append(fl)
    if have_log:
        _slips(cams, period)
    skew_names = [c.name for c in cams if c.timestamp_source == TimestampSource.TRIGGER] if have_log else names
    skew_max, skew_mean = _skew(ts, skew_names, n)
    tt = trigger_timing(pulses, manifest.fps)
    rep = AuditReport(root=str(layout.root), fps=manifest.fps, n_frames=n, cameras=cams, skew_max_s=skew_max,
                      skew_mean_s=skew_mean, trigger_pulses=len(pulses),
                      trigger_missing=sorted(set(range(n)) - set(pulses)) if have_log else [],
                      recorded_faults=list(capture.get("faults", [])), trigger_late_max_s=tt.late_max_s,
                      trigger_late_p99_s=tt.late_p99_s, trigger_early_max_s=tt.early_max_s,
                      trigger_interval_min_s=tt.interval_min_s, trigger_interval_median_s=tt.interval_median_s,
                      trigger_out_of_order=list(tt.out_of_order),
                      schedule_from="trigger log" if have_log else "camera timestamps",
                      skew_cameras=len(skew_names))
    for c, fl in zip(cams, files, strict=True):
        rep.problems += _camera_problems(c, fl, n, len(ts[c.name]), have_log, period, o)
    if skew_max > o.max_skew_s:
        rep.problems.append(f"inter-camera skew {skew_max * 1e3:.3f} ms exceeds {o.max_skew_s * 1e3:.3f} ms")
    exposure = (manifest.provenance.get("config") or {}).get("exposure_s") if manifest.provenance else None
    emulated = is_emulated((capture.get("trigger") or {}).get("firmware", ""))
    trig_problems, rep.notes = _trigger_problems(rep, have_log, exposure, o, emulated=emulated,
                                                 imported="import" in manifest.extra)
    rep.problems += trig_problems
    rep.problems += [f"recorder fault: {f}" for f in rep.recorded_faults]
    return rep


def format_report(report: AuditReport) -> str:
    """A human-readable table and verdict."""
    lines = [f"session {report.root}: {report.n_frames} frames at {report.fps:g} Hz, "
             f"{len(report.cameras)} cameras, {report.trigger_pulses} pulses in the trigger log",
             f"{'camera':<12}{'clock':>8}{'found':>7}{'missing':>9}{'dup':>5}{'bad':>5}{'sched. max ms':>15}"
             f"{'latency ms':>12}{'vs pulse ms':>13}"]
    for c in report.cameras:
        lines.append(f"{c.name:<12}{c.timestamp_source:>8}{c.n_found:>7}{len(c.missing):>9}{len(c.duplicates):>5}"
                     f"{len(c.bad_files):>5}{c.jitter_max_s * 1e3:>15.3f}{c.latency_median_s * 1e3:>12.3f}"
                     f"{c.trigger_residual_max_s * 1e3:>13.3f}")
    if report.trigger_pulses:
        lines.append(f"trigger timing (log vs k/fps): late max {report.trigger_late_max_s * 1e3:.3f} ms, "
                     f"p99 {report.trigger_late_p99_s * 1e3:.3f} ms; interval median "
                     f"{report.trigger_interval_median_s * 1e3:.3f} ms, shortest "
                     f"{report.trigger_interval_min_s * 1e3:.3f} ms (period {1e3 / report.fps:.3f} ms)")
    lines.append(f"inter-camera skew ({report.skew_cameras} cameras, {'latched' if report.trigger_pulses else 'all'} "
                 f"timestamps): max {report.skew_max_s * 1e3:.3f} ms, mean {report.skew_mean_s * 1e3:.3f} ms")
    lines.extend(f"note: {t}" for t in report.notes)
    if report.ok:
        lines.append("verdict: OK (complete and synchronous within tolerance)")
    else:
        lines.append(f"verdict: FAIL ({len(report.problems)} problems)")
        lines.extend(f"  - {p}" for p in report.problems)
    return "\n".join(lines)
