"""Capture throughput and trigger timing, measured side by side in one run.

1. The disk's raw sequential write speed (8 MiB blocks, one fsync per file; 1 and 2 streams at once):
   the ceiling is the faster of the two.
2. The recorder's writer pool (``FrameWriter`` threads, atomic files) on 10 cameras × 2048×1536
   8-bit raw frames (``.npy``), with and without a per-file fsync, as a fraction of (1).
3. Frames per second of PNG and JPEG encoding+writing with the writer pool on 2 threads.
4. The emulator's trigger timing at 110 Hz: pulse lateness against the absolute schedule (what
   the cameras see in-process) and the jitter of the PULSE reports as the client receives them.
5. The audit on recorded sessions (10 sim cameras, 128×96, 20 frames at 30 Hz and 12 at 110 Hz, the
   emulator in-process and on a pty) under no extra load and beside two busy loops: the trigger
   log's lateness behind ``k / fps``, the host-side jitter of host-stamped cameras against their
   pulses, the skew of trigger-stamped ones, and the verdict; then the verdicts of the fault cases.

The paper's rig needs 10 × 2048 × 1536 × 110 fps = 3.46 GB/s; the table says what that takes.
Run: ``.venv/bin/python benchmarks/capture.py [--dir /fast/disk] [--quick] [--audit-only]``. Writes at most ~1 GB
at a time under ``--dir`` (default: the system temp folder) and deletes it; about a minute.
"""

from __future__ import annotations

import argparse
import os
import queue
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from hmdo_geom.capture.audit import AuditReport, audit_session
from hmdo_geom.capture.client import TriggerClient
from hmdo_geom.capture.emulator import EmulatorOptions, TriggerEmulator
from hmdo_geom.capture.host_load import cpu_load
from hmdo_geom.capture.recorder import FrameWriter, ImageFormat, RecordOptions, record_session
from hmdo_geom.fileio import read_json, write_json

W, H, CAMS, PAPER_FPS = 2048, 1536, 10, 110
FRAME_BYTES = W * H


def disk_raw_speed(folder: Path, total_bytes: int, streams: int = 1) -> float:
    """Bytes per second writing ``streams`` files at once sequentially in 8 MiB blocks, fsync included."""
    block = np.random.default_rng(0).integers(0, 256, 8 << 20, dtype=np.uint8).tobytes()
    n_blocks = max(1, total_bytes // len(block) // streams)

    def one(i: int) -> None:
        with open(folder / f"raw_speed_{i}.bin", "wb", buffering=0) as f:
            for _ in range(n_blocks):
                f.write(block)
            os.fsync(f.fileno())

    threads = [threading.Thread(target=one, args=(i,)) for i in range(streams)]
    t = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    dt = time.perf_counter() - t
    for i in range(streams):
        (folder / f"raw_speed_{i}.bin").unlink()
    return n_blocks * streams * len(block) / dt


def test_frames(n_distinct: int = 4) -> list[np.ndarray]:
    """2048×1536 8-bit frames: a synthetic render (1/4 scale) upsampled, with sensor noise."""
    import cv2

    from hmdo_geom.synth.dolls import make_doll
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.rig import make_rig

    rig = make_rig()
    doll = make_doll("tiger", seed=0, target_vertices=6000)
    views = RigRenderer(rig, RenderOptions(scale=0.25)).render([SceneBody(mesh=doll)])
    rng = np.random.default_rng(1)
    out = []
    for v in views[:n_distinct]:
        g = cv2.cvtColor(v.color, cv2.COLOR_RGB2GRAY)
        g = cv2.resize(g, (W, H), interpolation=cv2.INTER_CUBIC).astype(np.int16)
        out.append(np.clip(g + rng.normal(0, 2.0, g.shape), 0, 255).astype(np.uint8))
    return out


def writer_pool(folder: Path, frames: list[np.ndarray], n_per_cam: int, options: RecordOptions) -> tuple[float, int]:
    """(seconds, bytes on disk) to write ``n_per_cam`` frames for each of 10 cameras with the pool."""
    writer = FrameWriter(options)
    q: queue.Queue = queue.Queue(maxsize=options.queue_size)
    sizes = []

    def work():
        while (item := q.get()) is not None:
            path, img = item
            writer.write(path, img)
            sizes.append(path.stat().st_size)

    threads = [threading.Thread(target=work) for _ in range(options.writers)]
    ext = f".{ImageFormat(options.image_format).value}"
    t = time.perf_counter()
    for th in threads:
        th.start()
    for k in range(n_per_cam):
        for c in range(CAMS):
            q.put((folder / f"cam_{c:02d}" / f"{k:06d}{ext}", frames[(k + c) % len(frames)]))
    for _ in threads:
        q.put(None)
    for th in threads:
        th.join()
    os.sync()  # what is only in the page cache is not sustained
    dt = time.perf_counter() - t
    for c in range(CAMS):
        shutil.rmtree(folder / f"cam_{c:02d}", ignore_errors=True)
    return dt, int(sum(sizes))


def trigger_timing(rate: float, n: int) -> dict:
    """Lateness of in-process pulses vs the schedule, and jitter of the PULSE reports received."""
    seen: list[float] = []
    with TriggerEmulator() as emu:
        emu.subscribe(lambda k, t: seen.append(t))
        with TriggerClient(emu.port) as c:
            c.configure(rate_hz=rate, count=n)
            c.arm()
            c.start()
            c.wait_done(n / rate + 10)
            host = np.array([p.host_time_s for p in c.pulses])
            dev = np.array([p.device_time_s for p in c.pulses])
    late = np.array(seen) - np.arange(len(seen)) / rate
    report_lat = host - dev
    report_lat -= np.median(report_lat)
    return {"n": len(seen), "late_mean_us": late.mean() * 1e6, "late_p99_us": np.percentile(late, 99) * 1e6,
            "late_max_us": late.max() * 1e6, "report_p99_us": np.percentile(np.abs(report_lat), 99) * 1e6,
            "report_max_us": np.abs(report_lat).max() * 1e6}


def record_and_audit(root: Path, world, *, rate: float, n: int, serial: bool, source: str = "trigger",
                     stop_after: dict | None = None, emu: EmulatorOptions | None = None) -> AuditReport:
    """Record 10 sim cameras through the emulator (in-process or its PULSE reports), then audit."""
    from hmdo_geom.synth.camera_backend import SimCamera

    stop_after = stop_after or {}
    cams = [SimCamera(world, i, stop_after=stop_after.get(name), timestamp_source=source)
            for i, name in enumerate(world.rig.names)]
    with TriggerEmulator(emu) as e, TriggerClient(e.port) as trig:
        record_session(root, cams, trig, RecordOptions(n_frames=n, rate_hz=rate, settle_s=0.5, fsync=False),
                       pulse_source=None if serial else e.subscribe)
    return audit_session(root)


def _edit_session(root: Path, camera: str, dt: float) -> None:
    """Shift ``camera``'s timestamps by ``dt`` seconds (a skewed or a frame-late camera)."""
    path = root / "timestamps.csv"
    lines = path.read_text().splitlines()
    out = [lines[0]] + [f"{f},{c},{float(t) + (dt if c == camera else 0.0):.9f}"
                        for f, c, t in (ln.split(",") for ln in lines[1:])]
    path.write_text("\n".join(out) + "\n")


def audit_table(work: Path, quick: bool) -> tuple[list[tuple], list[tuple]]:
    """(timing rows, fault verdict rows) of :func:`record_and_audit` runs."""
    from hmdo_geom.synth.camera_backend import SimOptions, SimWorld
    from hmdo_geom.synth.rig import make_rig

    world = SimWorld(make_rig(), SimOptions(scale=0.0625, fps=30.0))
    world.prepare(20)
    timing, i = [], 0
    for load in (0, 2):
        with cpu_load(load):
            for rate, n in ((30.0, 20), (110.0, 12)):
                for serial in (False, True):
                    for source in ("trigger", "host"):
                        i += 1
                        r = record_and_audit(work / f"t{i}", world, rate=rate, n=n, serial=serial, source=source)
                        host = max(c.trigger_residual_max_s for c in r.cameras) if source == "host" else float("nan")
                        timing.append((load, rate, "pty" if serial else "in-process", source, r.trigger_late_max_s,
                                       r.trigger_late_p99_s, host, r.skew_max_s, r.ok, r.problems[:1]))
    faults = []
    with cpu_load(2):
        clean = record_and_audit(work / "clean", world, rate=30.0, n=20, serial=False)
        faults.append(("clean, 2 busy loops", clean))
        faults.append(("--stop-camera-after cam_04=5", record_and_audit(
            work / "stop", world, rate=30.0, n=20, serial=False, stop_after={"cam_04": 5})))
        faults.append(("--disconnect-after 8", record_and_audit(
            work / "cable", world, rate=30.0, n=20, serial=False, emu=EmulatorOptions(disconnect_after=8))))
    for label, edit in (("cam_02 latches 3 ms late (skew)", lambda r: _edit_session(r, "cam_02", 0.003)),
                        ("cam_08 a frame late", lambda r: _edit_session(r, "cam_08", 1 / 30.0)),
                        ("pulses 5-6 missing from the log", _drop_pulses),
                        ("a duplicate frame", _duplicate_row)):
        root = work / f"f{len(faults)}"
        shutil.copytree(work / "clean", root)
        edit(root)
        faults.append((label, audit_session(root)))
    return timing, [(label, r.ok, r.problems[0] if r.problems else "") for label, r in faults]


def _drop_pulses(root: Path) -> None:
    m = read_json(root / "manifest.json")
    m["trigger_log"] = [p for p in m["trigger_log"] if p["index"] not in (5, 6)]
    write_json(root / "manifest.json", m)


def _duplicate_row(root: Path) -> None:
    path = root / "timestamps.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines, lines[1]]) + "\n")


def print_audit_table(timing: list[tuple], faults: list[tuple]) -> None:
    print(f"\nAudit of recorded sessions (10 sim cameras 128×96, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} at the end; 'busy' = extra busy-loop processes):")
    print(f"{'busy':>5}{'Hz':>6}{'trigger':>12}{'clock':>9}{'late max ms':>13}{'late p99 ms':>13}"
          f"{'host jitter ms':>16}{'skew ms':>9}  verdict")
    for load, rate, path, src, lmax, lp99, host, skew, ok, probs in timing:
        print(f"{load:>5}{rate:>6.0f}{path:>12}{src:>9}{lmax * 1e3:>13.2f}{lp99 * 1e3:>13.2f}{host * 1e3:>16.2f}"
              f"{skew * 1e3:>9.3f}  {'OK' if ok else 'FAIL: ' + probs[0][:70]}")
    print("  (late: the trigger log's device time − k/fps, the emulator's own timing; host jitter: the host-stamped "
          "cameras' max |receive time − pulse time − median latency|, tolerance 0.25 period)")
    print(f"\n{'case (30 Hz, 20 frames, 2 busy loops)':<40}verdict")
    for label, ok, first in faults:
        print(f"{label:<40}{'OK' if ok else 'FAIL: ' + first[:80]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()), help="folder on the disk to test")
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--audit-only", action="store_true", help="only the audit table (5)")
    args = ap.parse_args()
    q = args.quick
    work = Path(tempfile.mkdtemp(prefix="hmdo_capture_bench_", dir=args.dir))
    if args.audit_only:
        try:
            print_audit_table(*audit_table(work, q))
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return
    try:
        frames = test_frames()
        raw_total = (256 if q else 1024) << 20
        disk1 = disk_raw_speed(work, raw_total, 1)
        disk2 = disk_raw_speed(work, raw_total, 2)  # the writer pool writes 2 files at once: compare like with like
        disk = max(disk1, disk2)
        rows = []
        n_raw = 6 if q else 30
        for fsync in (False, True):
            opts = RecordOptions(n_frames=1, rate_hz=1, image_format=ImageFormat.RAW, writers=2, fsync=fsync)
            n_per = n_raw if not fsync else max(3, n_raw // 2)
            dt, nbytes = writer_pool(work, frames, n_per, opts)
            n = n_per * CAMS
            rows.append((f"raw .npy, 2 writers, fsync={'each file' if fsync else 'end only'}", n / dt,
                         nbytes / dt, nbytes / dt / disk))
        for fmt, n_per in ((ImageFormat.PNG, 2 if q else 4), (ImageFormat.JPEG, 3 if q else 8)):
            opts = RecordOptions(n_frames=1, rate_hz=1, image_format=fmt, writers=2, fsync=False)
            dt, nbytes = writer_pool(work, frames, n_per, opts)
            n = n_per * CAMS
            rows.append((f"{fmt.value} (8-bit mono), 2 writers", n / dt, n * FRAME_BYTES / dt,
                         n * FRAME_BYTES / dt / disk))
        timing = trigger_timing(110.0, 110 if q else 330)
        audit_rows = audit_table(work, q)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    need = CAMS * FRAME_BYTES * PAPER_FPS
    print(f"\nCapture writer throughput: {CAMS} cameras × {W}×{H} 8-bit, disk under {args.dir}, "
          f"{os.cpu_count()} CPUs")
    print(f"{'path':<44}{'frames/s':>10}{'rig fps':>9}{'MB/s (in)':>11}{'of raw disk':>13}{'of paper':>10}")
    for label, d in (("disk raw sequential write, 1 stream", disk1), ("disk raw sequential write, 2 streams", disk2)):
        print(f"{label:<44}{d / FRAME_BYTES:>10.1f}{d / FRAME_BYTES / CAMS:>9.1f}{d / 1e6:>11.0f}{d / disk:>13.2f}"
              f"{d / need:>10.3f}")
    for name, fps, _bps, ratio in rows:
        in_bps = fps * FRAME_BYTES
        print(f"{name:<44}{fps:>10.1f}{fps / CAMS:>9.1f}{in_bps / 1e6:>11.0f}{ratio:>13.2f}{in_bps / need:>10.3f}")
    print(f"{'paper rig: 10 × 2048×1536 × 110 fps':<44}{CAMS * PAPER_FPS:>10.0f}{PAPER_FPS:>9.0f}"
          f"{need / 1e6:>11.0f}{need / disk:>13.2f}{1.0:>10.3f}")
    print("  (raw ratio goal: >= 0.90 of the raw disk; 'rig fps' = frames/s / 10 cameras; PNG/JPEG MB/s count "
          "input pixels)")
    print(f"\nTrigger emulator at 110 Hz, {timing['n']} pulses (Python on a pty, this machine's load):")
    print(f"  pulse lateness vs the absolute schedule: mean {timing['late_mean_us']:.0f} µs, "
          f"p99 {timing['late_p99_us']:.0f} µs, max {timing['late_max_us']:.0f} µs "
          f"(period {1e6 / 110:.0f} µs)")
    print(f"  PULSE report jitter at the client: p99 {timing['report_p99_us']:.0f} µs, "
          f"max {timing['report_max_us']:.0f} µs")
    per_cam = need / CAMS
    print(f"\nTo sustain the paper's {need / 1e9:.2f} GB/s ({per_cam / 1e6:.0f} MB/s per camera): each camera needs "
          f"more than GigE's 125 MB/s (10GigE, USB3 or CoaXPress, or onboard caching and download after the take, "
          f"as the paper did); the host needs ≥ {need / 1e9 * 1.2:.1f} GB/s sustained sequential writes (e.g. "
          f"2–4 PCIe 4.0 NVMe in RAID 0) and raw frames only (PNG/JPEG here run at "
          f"{rows[2][1] / CAMS:.1f}/{rows[3][1] / CAMS:.1f} rig fps on 2 threads, {CAMS * PAPER_FPS} frames/s would "
          f"need ~{CAMS * PAPER_FPS / max(rows[3][1] / 2, 1e-9):.0f} cores for JPEG); RAM buffering at "
          f"{need / 1e9:.2f} GB/s fills 64 GB in {64e9 / need:.0f} s.")
    print_audit_table(*audit_rows)


if __name__ == "__main__":
    main()
