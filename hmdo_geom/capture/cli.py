"""``hmdo capture …``: emulate-trigger, record, audit, import."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path

log = logging.getLogger("hmdo.capture")

EMULATE = "emulate"


def register(groups: argparse._SubParsersAction) -> None:
    from hmdo_geom.capture.audit import AuditOptions
    from hmdo_geom.capture.backends.base import CameraConfig
    from hmdo_geom.capture.client import ClientOptions
    from hmdo_geom.capture.emulator import EmulatorOptions
    from hmdo_geom.capture.recorder import ImageFormat, RecordOptions
    from hmdo_geom.cli import (
        add_command,
        add_deprecated_alias,
        add_group,
        add_n_frames_argument,
        option_default,
        require_option,
    )
    from hmdo_geom.plugins import CAMERA_BACKENDS, load_plugin, plugin_names

    sub = add_group(groups, "capture", help="trigger generator, cameras, recording, import and audit",
                    description="Serial-triggered multi-camera capture (paper §3.1), or recordings of other tools "
                                "imported as a session.",
                    examples=[
                        "hmdo synth rig --out rig.json",
                        "hmdo capture record --rig rig.json --trigger emulate --cameras sim --n-frames 10 --rate-hz 30 "
                        "--out session",
                        "hmdo capture audit session",
                        IMPORT_EXAMPLE,
                    ])

    p = add_command(sub, "emulate-trigger", cmd_emulate,
                    help="run the trigger-generator emulator on a pty (or TCP) and print its port",
                    example="hmdo capture emulate-trigger --port-file port.txt --duration-s 60 "
                            "--trigger-model HMDO-TRIG")
    emu = EmulatorOptions()
    p.add_argument("--port-file", type=Path, help="also write the pty path to this file")
    p.add_argument("--duration-s", type=float, default=0.0, help="seconds to run (0: until Ctrl-C)")
    add_deprecated_alias(p, "--duration", "--duration-s", dest="duration_s", type=float)
    p.add_argument("--serial", default=emu.serial, help="serial number ID? answers")
    p.add_argument("--trigger-model", default=emu.model, help="model ID? answers (others test clients)")
    add_deprecated_alias(p, "--model", "--trigger-model", dest="trigger_model")
    p.add_argument("--disconnect-after", type=int, help="fault injection: pull the cable after N pulses")
    p.add_argument("--no-pulse-reports", action="store_true", help="do not send PULSE lines")
    p.add_argument("--tcp", action="store_true", help="listen on socket://127.0.0.1:PORT instead of a pty")

    p = add_command(sub, "record", cmd_record,
                    help="arm the cameras, run the trigger, write every frame, timestamps and manifest",
                    example="hmdo capture record --rig rig.json --trigger /dev/rfcomm0 --cameras sim "
                            "--n-frames 100 --rate-hz 30 --timeout-s 0.5 --writer-threads 2 --out session")
    p.add_argument("--rig", required=True, type=Path, help="rig.json (camera names and order)")
    p.add_argument("--trigger", required=True,
                   help=f"port or URL of the generator (/dev/ttyUSB0, /dev/rfcomm0, socket://h:p) or "
                        f"'{EMULATE}' for an in-process emulator wired to the cameras")
    p.add_argument("--cameras", required=True, choices=("sim", "opencv", "genicam"), help="camera backend")
    add_n_frames_argument(p, default=None, required=True, help="frames (trigger pulses) to capture")
    p.add_argument("--rate-hz", type=float, help="trigger rate, Hz (1–200; required)")
    add_deprecated_alias(p, "--rate", "--rate-hz", dest="rate_hz", type=float)
    require_option(p, "rate_hz", "--rate-hz")
    p.add_argument("--out", required=True, type=Path, help="session folder to create")
    client = ClientOptions()
    p.add_argument("--format", default=str(option_default(RecordOptions, "image_format")),
                   choices=[str(f) for f in ImageFormat], help="frame file format")
    p.add_argument("--writer-threads", type=int, default=option_default(RecordOptions, "writers"),
                   help="threads writing the frames")
    add_deprecated_alias(p, "--writers", "--writer-threads", dest="writer_threads", type=int)
    p.add_argument("--queue", type=int, default=option_default(RecordOptions, "queue_size"),
                   help="frames buffered before the writers")
    p.add_argument("--no-fsync", action="store_true", help="rename without fsync (faster, less durable)")
    p.add_argument("--exposure-ms", type=float, default=1e3 * CameraConfig().exposure_s,
                   help="exposure time, milliseconds")
    p.add_argument("--timeout-s", type=float, default=client.timeout_s, help="serial reply timeout, seconds")
    add_deprecated_alias(p, "--timeout", "--timeout-s", dest="timeout_s", type=float)
    p.add_argument("--retries", type=int, default=client.retries, help="serial retries per command")
    g = p.add_argument_group("sim cameras")
    # the sim cameras' defaults are SimOptions' (hmdo_geom.synth.camera_backend), found as a plug-in: capture
    # may not import hmdo_geom.synth; without the plug-in (a stale install) `--cameras sim` says what to do
    have_sim = "sim" in plugin_names(CAMERA_BACKENDS)
    sim = load_plugin(CAMERA_BACKENDS, "sim").options_type() if have_sim else None
    g.add_argument("--scale", type=float, default=None if sim is None else sim.scale,
                   help="image size relative to the rig's")
    g.add_argument("--kind", default=None if sim is None else sim.kind, help="doll kind to render")
    g.add_argument("--replay", type=Path, help="replay this session/folder instead of rendering")
    g.add_argument("--seed", type=int, default=None if sim is None else sim.seed)
    g.add_argument("--stop-camera-after", action="append", default=[], metavar="NAME=K",
                   help="fault injection: camera NAME delivers only K frames")
    g.add_argument("--onboard", action="store_true",
                   help="cameras cache the take and are downloaded afterwards (as the paper's)")
    g.add_argument("--disconnect-after", type=int, help="fault injection (emulate): pull the cable after N pulses")
    g = p.add_argument_group("opencv / genicam cameras")
    g.add_argument("--source", nargs="+", help="opencv: one device index, /dev/videoN or file per rig camera")
    g.add_argument("--cti", type=Path, help="genicam: the vendor's GenTL producer")
    g.add_argument("--serials", nargs="+", help="genicam: camera serial numbers in rig order")

    p = add_command(sub, "audit", cmd_audit,
                    help="check a session: frames, gaps, duplicates, trigger timing, cameras vs the trigger log, skew",
                    example="hmdo capture audit session --json audit.json --max-skew-ms 2")
    p.add_argument("session", type=Path, help="session folder")
    p.add_argument("--json", type=Path, help="also write the report as JSON")
    audit = AuditOptions()
    p.add_argument("--max-trigger-late-frac", type=float, default=audit.max_trigger_late_frac,
                   help="a hardware generator's largest pulse lateness behind k/fps, fraction of the period")
    p.add_argument("--max-emulated-trigger-late-s", type=float, default=audit.max_emulated_trigger_late_s,
                   help="the emulator's (firmware *-emu) largest pulse lateness behind k/fps (a stall), seconds")
    p.add_argument("--max-latch-error-ms", type=float, default=1e3 * audit.max_latch_error_s,
                   help="trigger-stamped cameras: |camera time - pulse time| tolerance, ms")
    p.add_argument("--max-trigger-residual-frac", type=float, default=audit.max_trigger_residual_frac,
                   help="host/camera-stamped cameras: camera-vs-pulse residual after the median latency, "
                        "fraction of 1/fps")
    p.add_argument("--max-skew-ms", type=float, default=1e3 * audit.max_skew_s,
                   help="inter-camera skew of the capture times, ms")
    p.add_argument("--max-jitter-frac", type=float, default=audit.max_jitter_frac,
                   help="camera timestamps vs the schedule k/fps, fraction of 1/fps (judged only without a "
                        "trigger log)")
    p.add_argument("--decode", action="store_true", help="decode every image (slower, catches corrupt files)")
    register_import(sub)


def cmd_emulate(args: argparse.Namespace) -> int:
    from hmdo_geom.capture.emulator import EmulatorOptions, TriggerEmulator
    from hmdo_geom.fileio import atomic_write_text

    kw = {"serial": args.serial, "disconnect_after": args.disconnect_after,
          "report_pulses": not args.no_pulse_reports}
    if args.trigger_model:
        kw["model"] = args.trigger_model
    if args.duration_s < 0:
        raise ValueError(f"--duration-s: expected >= 0 seconds, got {args.duration_s}")
    with TriggerEmulator(EmulatorOptions(**kw), tcp=args.tcp) as emu:
        if args.port_file:
            atomic_write_text(args.port_file, emu.port + "\n")
        print(emu.port, flush=True)
        end = time.monotonic() + args.duration_s if args.duration_s else float("inf")
        try:
            while time.monotonic() < end:
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
    return 0


def _parse_stop_after(items: list[str]) -> dict[str, int]:
    out = {}
    for it in items:
        name, eq, k = it.partition("=")
        if not eq or not k.isdigit():
            raise ValueError(f"--stop-camera-after: expected NAME=K (K frames), got {it!r}")
        out[name] = int(k)
    return out


def _make_cameras(args: argparse.Namespace, rig, progress):
    names = rig.names
    if args.cameras == "sim":
        from hmdo_geom.plugins import CAMERA_BACKENDS, load_plugin

        backend = load_plugin(CAMERA_BACKENDS, "sim")  # the synthetic studio's cameras

        if args.replay is not None and not args.replay.is_dir():
            raise FileNotFoundError(f"--replay: {args.replay}: no such folder")
        opts = backend.options_type(scale=args.scale, kind=args.kind, seed=args.seed, fps=args.rate_hz,
                                    replay=args.replay)
        return backend.make_cameras(rig, opts, stop_after=_parse_stop_after(args.stop_camera_after),
                                    onboard_buffer=args.onboard, progress=progress)
    if args.cameras == "opencv":
        from hmdo_geom.capture.backends.opencv import OpenCVCamera

        if not args.source or len(args.source) != len(names):
            raise ValueError(f"--source: expected {len(names)} sources (one per rig camera {names}), "
                             f"got {len(args.source or [])}")
        return [OpenCVCamera(n, s) for n, s in zip(names, args.source, strict=True)]
    from hmdo_geom.capture.backends.genicam import GenICamCamera

    if args.cti is None or not args.serials or len(args.serials) != len(names):
        raise ValueError(f"--cti and --serials: expected a .cti file and {len(names)} serials (rig order), "
                         f"got {args.cti}, {len(args.serials or [])} serials")
    return [GenICamCamera(n, args.cti, s) for n, s in zip(names, args.serials, strict=True)]


def cmd_record(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.capture.backends.base import CameraConfig, TriggerMode
    from hmdo_geom.capture.client import ClientOptions, NoDeviceError, TriggerClient, TriggerError, WrongDeviceError
    from hmdo_geom.capture.emulator import EmulatorOptions, TriggerEmulator
    from hmdo_geom.capture.protocol import check_count, check_rate
    from hmdo_geom.capture.recorder import ImageFormat, RecordOptions, record_session
    from hmdo_geom.rig import load_rig

    check_rate(args.rate_hz)
    check_count(args.n_frames)
    rig = load_rig(args.rig)
    if args.disconnect_after is not None and args.trigger != EMULATE:
        raise ValueError(f"--disconnect-after: only with --trigger {EMULATE}")
    mode = TriggerMode.SOFTWARE if args.cameras == "opencv" else TriggerMode.HARDWARE
    options = RecordOptions(n_frames=args.n_frames, rate_hz=args.rate_hz, image_format=ImageFormat(args.format),
                            writers=args.writer_threads, queue_size=args.queue, fsync=not args.no_fsync,
                            camera=CameraConfig(trigger_mode=mode, exposure_s=args.exposure_ms * 1e-3))
    bar_render = tqdm(total=args.n_frames, desc="preparing cameras", unit="frame", disable=None, leave=False)
    cameras = _make_cameras(args, rig, lambda k, n: bar_render.update(k - bar_render.n))
    emu = None
    if args.trigger == EMULATE:
        emu = TriggerEmulator(EmulatorOptions(disconnect_after=args.disconnect_after)).start()
        port = emu.port
    else:
        port = args.trigger
    bar = tqdm(total=args.n_frames * len(cameras), desc="capture", unit="frame", disable=None)
    stop = threading.Event()
    try:
        with TriggerClient(port, ClientOptions(timeout_s=args.timeout_s, retries=args.retries)) as trig:
            result = record_session(args.out, cameras, trig, options, rig_name=args.rig.stem,
                                    pulse_source=emu.subscribe if emu is not None else None,
                                    progress=lambda k, n: bar.update(k - bar.n), stop_event=stop)
    except (NoDeviceError, WrongDeviceError) as exc:
        raise ValueError(str(exc)) from None
    except TriggerError as exc:
        print(f"hmdo: error: {exc}", file=sys.stderr)
        return 1
    finally:
        bar.close()
        bar_render.close()
        if emu is not None:
            emu.close()
    n = sum(len(v) for v in result.written.values())
    log.info("%s: %d frames written (%d cameras × %d), %d pulses, %.1f s", result.root, n, len(cameras),
             args.n_frames, result.pulses, result.duration_s)
    if result.interrupted:
        print(f"hmdo: interrupted: {n} frames kept and listed in {result.root}/manifest.json", file=sys.stderr)
        return 130
    if not result.complete:
        print(f"hmdo: error: capture incomplete ({n} of {args.n_frames * len(cameras)} frames): "
              f"{'; '.join(result.faults)}", file=sys.stderr)
        return 1
    return 0


def cmd_audit(args: argparse.Namespace) -> int:
    from hmdo_geom.capture.audit import AuditOptions, audit_session, format_report
    from hmdo_geom.fileio import write_json

    opts = AuditOptions(max_trigger_late_frac=args.max_trigger_late_frac,
                        max_emulated_trigger_late_s=args.max_emulated_trigger_late_s,
                        max_latch_error_s=args.max_latch_error_ms * 1e-3,
                        max_trigger_residual_frac=args.max_trigger_residual_frac, max_skew_s=args.max_skew_ms * 1e-3,
                        max_jitter_frac=args.max_jitter_frac, check_decode=args.decode)
    report = audit_session(args.session, opts)
    print(format_report(report))
    if args.json:
        write_json(args.json, report.to_dict())
    return 0 if report.ok else 1


IMPORT_EXAMPLE = ("hmdo capture import recordings/ --out session --timestamps recordings/frame_time_history.csv "
                  "--rotate-deg port_2=90 --frames 0:300")


def register_import(sub: argparse._SubParsersAction) -> None:
    """``hmdo capture import SRC --out SESSION``: a session from another tool's videos or image folders."""
    from hmdo_geom.capture.importer import ImportOptions, Transfer
    from hmdo_geom.cli import add_command, add_frames_argument, option_default

    p = add_command(sub, "import", cmd_import,
                    help="write a session from another tool's recordings: one video or image folder per camera, "
                         "synchronised by a timestamps CSV or frame offsets",
                    example=IMPORT_EXAMPLE)
    p.add_argument("source", type=Path, help="folder of videos (.mp4/.avi/.mkv), of image folders, or of "
                                              "<camera><number> images; a timestamps CSV beside them is used")
    p.add_argument("--out", required=True, type=Path, help="session folder to write (a partial import resumes)")
    p.add_argument("--fps", type=float, default=option_default(ImportOptions, "fps"),
                   help="frame rate of the grid, Hz (default: fitted to the timestamps, else the video's)")
    p.add_argument("--timestamps", type=Path, default=option_default(ImportOptions, "timestamps"),
                   help="CSV: caliscope's sync_index,port,frame_index,frame_time or frame,camera,timestamp_s "
                        "(default: the one *.csv in SOURCE)")
    p.add_argument("--frame-offsets", metavar="CAM=K,...", help="source frame j of CAM is grid frame j+K")
    p.add_argument("--rotate-deg", metavar="CAM=DEG,...",
                   help="rotate CAM's frames clockwise by 90, 180 or 270 degrees (default: the video's "
                        "orientation metadata)")
    p.add_argument("--names", metavar="A,B,...", help="camera names, in the order of the sources' names "
                                                      "(default: file / folder names)")
    p.add_argument("--reference", default=option_default(ImportOptions, "reference"),
                   help="camera whose timestamps set the grid's phase (default: the first)")
    add_frames_argument(p, help="grid frames a:b to import (b excluded; renumbered from 0; default all)")
    p.add_argument("--transfer", choices=[str(t) for t in Transfer],
                   default=str(option_default(ImportOptions, "transfer")),
                   help="decode: write PNG frames; copy / link: keep the source files where nothing is "
                        "re-timed or rotated")
    p.add_argument("--max-rate-mismatch-frac", type=float,
                   default=option_default(ImportOptions, "max_rate_mismatch_frac"),
                   help="a camera's frame interval may differ from the grid's by this fraction")
    p.add_argument("--rig-name", default=option_default(ImportOptions, "rig_name"), help="the manifest's rig name")


def parse_camera_values(flag: str, text: str | None, kind=int) -> dict:
    """``"cam_0=2,cam_1=-1"`` → ``{"cam_0": 2, "cam_1": -1}`` (ValueError naming the flag)."""
    out: dict = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        name, eq, value = item.strip().partition("=")
        try:
            out[name.strip()] = kind(value)
        except ValueError:
            raise ValueError(f"{flag}: expected CAM=VALUE,... with a number, got {item.strip()!r}") from None
        if not eq or not name.strip():
            raise ValueError(f"{flag}: expected CAM=VALUE,..., got {item.strip()!r}")
    return out


def cmd_import(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmdo_geom.capture.importer import ImportOptions, Transfer, import_session
    from hmdo_geom.frame_range import parse_frames

    names = tuple(n.strip() for n in args.names.split(",")) if args.names else None
    opts = ImportOptions(fps=args.fps, frame_offsets=parse_camera_values("--frame-offsets", args.frame_offsets),
                         timestamps=args.timestamps, rotations_deg=parse_camera_values("--rotate-deg", args.rotate_deg),
                         names=names, reference=args.reference, frames=parse_frames(args.frames),
                         transfer=Transfer(args.transfer), max_rate_mismatch_frac=args.max_rate_mismatch_frac,
                         rig_name=args.rig_name)
    with tqdm(desc="import", unit="frame", disable=None) as bar:
        def prog(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)
        res = import_session(args.source, args.out, opts, progress=prog)
    al = res.alignment
    log.info("%s: %d frames × %d cameras (%s, %.3f Hz): %d written, %d kept%s", res.root, al.n_frames,
             len(al.sources), al.method, 1.0 / al.period_s, res.written, res.skipped,
             " (already complete)" if res.already_complete else "")
    return 0
