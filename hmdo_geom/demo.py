"""``hmdo demo``: the whole HMDO workflow on the built-in synthetic world, as a chain of ``hmdo`` commands.

What a lab does, in order, with the synthetic world standing in for the studio (named as such at each
step; the reconstruction never reads the world's ground truth, CONVENTIONS.md rule 15):

1. the rig: the paper's 10 cameras (``hmdo synth rig``) — the physical cameras of the synthetic studio;
2. the doll and what happens in front of the cameras (``hmdo synth doll``, ``hmdo synth sequence``): a hand
   squeezing the doll, rendered into every camera with ground truth in ``OUT/world/truth/`` (the synthetic
   world; its simulated 2D keypoint detector writes ``OUT/world/kp2d.json``);
3. the template from an RGB-D scan of the doll (``hmdo synth scan`` → ``template fuse`` → ``template repair``
   → ``template graph`` → ``template check``): watertight, genus 0, ~9,000 vertices, a deformation graph;
4. the rig calibration from a ChArUco board shown to the cameras, its first frame lying flat on the table to
   fix the world (``hmdo synth board --ground-frame`` → ``calib charuco --world-frame 0`` → ``calib check``
   against the true rig);
5. the capture through the emulated serial trigger generator with the simulated cameras (``hmdo capture
   record --trigger emulate --cameras sim --replay``): first the empty studio (background plates), then the
   take; ``capture audit`` checks frames, skew and jitter;
6. the reconstruction (``hmdo reconstruct``: hand tracking, masks, object pose, deformation, report with
   overlays and contact maps) with the calibrated rig and the scanned template;
7. the evaluation against the world's truth (``hmdo evaluate``) and the dataset export (``hmdo export``).

Every step is one ``hmdo`` command through explicit files; ``hmdo demo --print`` writes them as a shell
script. A step whose output is complete is skipped, and every command resumes its own complete frames, so
an interrupted demo continues where it stopped. The summary (``OUT/demo.md``) collects the accuracy of
every stage against the synthetic truth.
"""

from __future__ import annotations

import logging
import shlex
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import SequenceLayout, SessionLayout

log = logging.getLogger(__name__)

__all__ = ["DemoOptions", "Step", "demo_steps", "run_demo", "shell_script", "summarise"]


#: the demo's 2D keypoint sources: the real detector on the images, or the synthetic world's simulated one
DETECTORS = ("mediapipe", "simulated")


def keypoint_arguments(o: DemoOptions) -> list[str]:
    """``hmdo reconstruct``'s keypoint flags for the demo's detector."""
    if o.detector == "simulated":
        return ["--keypoints", str(SessionLayout(Path(o.out) / "world").keypoints)]
    return ["--detector", "mediapipe"]


@dataclass(frozen=True, kw_only=True)
class DemoOptions:
    """Attributes
    ----------
    out : the demo folder
    doll : doll kind (``hmdo synth doll --kind``)
    form : interaction form (poke, pinch, squeeze, rotate)
    frames : frames of the take
    scale : image scale of every camera image (0.25: 2048×1536 → 512×384)
    board_frames : frames of the calibration take (frame 0 is the ground board)
    scan_frames : RGB-D frames of the template scan
    template_vertices : vertices of the remeshed template
    graph_nodes : deformation-graph nodes
    cameras : cameras of the synthetic studio (the paper's 10)
    rate_hz : trigger rate of the capture (the paper's 110 Hz)
    workers : processes rendering the board session
    detector : ``mediapipe`` (default: MediaPipe run by ``hmdo reconstruct`` on the captured images — tracked crops,
        multi-view bootstrapping) or ``simulated`` (the synthetic world's SIMULATED detector, its
        ``world/kp2d.json``, honest model: MediaPipe-like errors, misses and swaps, one score per hand)
    seed : int
    """

    out: Path = Path("demo_out")
    doll: str = "tiger"
    form: str = "squeeze"
    frames: int = 12
    scale: float = 0.25
    board_frames: int = 30
    scan_frames: int = 32
    template_vertices: int = 9000
    graph_nodes: int = 600
    cameras: int = 10
    rate_hz: float = 110.0
    workers: int = 2
    detector: str = "mediapipe"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.detector not in DETECTORS:
            raise ValueError(f"detector: expected one of {', '.join(DETECTORS)}, got {self.detector!r}")
        if self.frames < 2:
            raise ValueError(f"frames: expected at least 2, got {self.frames}")
        if not 0 < self.scale <= 1:
            raise ValueError(f"scale: expected in (0, 1], got {self.scale}")
        if self.board_frames < 6:
            raise ValueError(f"board_frames: expected at least 6 (one ground frame and views), got "
                             f"{self.board_frames}")
        if self.form not in ("poke", "pinch", "squeeze", "rotate"):
            raise ValueError(f"form: expected poke, pinch, squeeze or rotate, got {self.form!r}")


@dataclass(frozen=True, kw_only=True)
class Step:
    """One ``hmdo`` command of the demo.

    Attributes
    ----------
    name : short name (``--steps``)
    what : one line for the log and the script
    argv : the ``hmdo`` arguments
    done : files whose existence means the step is complete (empty: always run; the command resumes itself)
    ok_codes : exit codes that count as success
    """

    name: str
    what: str
    argv: list[str]
    done: tuple[Path, ...] = ()
    ok_codes: tuple[int, ...] = (0,)

    def complete(self) -> bool:
        return bool(self.done) and all(p.exists() for p in self.done)


def demo_steps(o: DemoOptions) -> list[Step]:
    """The demo's commands, in order (see the module docstring)."""
    out = Path(o.out)
    world, tpl, board, calib = out / "world", out / "template", out / "board", out / "calib"
    s = str
    return [
        Step(name="rig", what=f"the synthetic studio's {o.cameras} cameras (the paper's rig)",
             argv=["synth", "rig", "--cameras", s(o.cameras), "--seed", s(o.seed), "--out", s(out / "rig_true.json")],
             done=(out / "rig_true.json",)),
        Step(name="doll", what=f"the plush doll ({o.doll})",
             argv=["synth", "doll", "--kind", o.doll, "--seed", s(o.seed), "--out", s(out / "doll.ply")],
             done=(out / "doll.ply",)),
        Step(name="world", what=f"the synthetic world: a hand {o.form}s the doll in front of the cameras "
                                "(images, plates, truth/, simulated 2D detector)",
             argv=["synth", "sequence", "--doll", s(out / "doll.ply"), "--form", o.form, "--n-frames", s(o.frames),
                   "--rig", s(out / "rig_true.json"), "--scale", s(o.scale), "--seed", s(o.seed), "--out", s(world)],
             done=(world / "manifest.json",)),
        Step(name="scan", what="an RGB-D scan of the doll (synthetic depth camera orbiting it)",
             argv=["synth", "scan", "--mesh", s(out / "doll.ply"), "--n-frames", s(o.scan_frames), "--size-px", "320",
                   "240", "--seed", s(o.seed), "--out", s(out / "scan")]),
        Step(name="fuse", what="TSDF fusion of the scan",
             argv=["template", "fuse", s(out / "scan"), "--out", s(out / "fused.ply"), "--voxel-m", "0.003"],
             done=(out / "fused.ply",)),
        Step(name="repair", what="repair: watertight, genus 0, isotropic remesh",
             argv=["template", "repair", s(out / "fused.ply"), "--out", s(tpl), "--vertices",
                   s(o.template_vertices), "--graph-nodes", "0"], done=(tpl / "template.ply",)),
        Step(name="graph", what="the embedded deformation graph",
             argv=["template", "graph", s(tpl), "--graph-nodes", s(o.graph_nodes)],
             done=(tpl / "graph.npz",)),
        Step(name="template-check", what="the template's topology check",
             argv=["template", "check", s(tpl), "--json", s(tpl / "check.json")],
             done=(tpl / "check.json",)),
        Step(name="board", what="a ChArUco board shown to the cameras, frame 0 flat on the table",
             argv=["synth", "board", "--rig", s(out / "rig_true.json"), "--n-frames", s(o.board_frames), "--scale",
                   s(o.scale), "--face-cameras", "--spread-m", "0.3", "--max-tilt-deg", "40", "--ground-frame",
                   "--workers", s(o.workers), "--seed", s(o.seed), "--out", s(board)]),
        Step(name="calibrate", what="rig calibration (detection, intrinsics, extrinsics, pycolmap rig BA), "
                                    "world from the ground board",
             argv=["calib", "charuco", s(board), "--board", s(board / "board.json"), "--out", s(calib / "rig.json"),
                   "--world-frame", "0"], done=(calib / "rig.json",)),
        Step(name="calib-check", what="the calibrated rig against the synthetic studio's true rig",
             argv=["calib", "check", s(calib / "rig.json"), s(board), "--truth-rig", s(board / "truth" / "rig.json"),
                   "--out", s(calib / "check.json"), "--max-rotation-deg", "0.2", "--max-center-mm", "2",
                   "--max-focal-pct", "0.5", "--max-rms-px", "0.3"], done=(calib / "check.json",),
             ok_codes=(0, 1)),  # 1: out of the demo's tolerances, reported in the summary, not fatal
        Step(name="plates", what="capture: the empty studio (background plates) through the emulated trigger",
             argv=["capture", "record", "--rig", s(calib / "rig.json"), "--trigger", "emulate", "--cameras", "sim",
                   "--replay", s(world / "background"), "--n-frames", "1", "--rate-hz", "10",
                   "--out", s(out / "plates")],
             done=(out / "plates" / "manifest.json",)),
        Step(name="capture", what=f"capture: the take, {o.frames} frames at {o.rate_hz:g} Hz through the emulated "
                                  "trigger (simulated cameras replay the world)",
             argv=["capture", "record", "--rig", s(calib / "rig.json"), "--trigger", "emulate", "--cameras", "sim",
                   "--replay", s(world), "--n-frames", s(o.frames), "--rate-hz", f"{o.rate_hz:g}", "--out",
                   s(out / "session")], done=(out / "session" / "manifest.json",)),
        Step(name="audit", what="the capture audit (frames, gaps, skew, jitter against the trigger log)",
             # the emulated generator's pulses are timed by this machine's scheduler, not a crystal: the audit
             # notes their lateness (a fault only beyond its stall limit); a fault makes the summary say so
             argv=["capture", "audit", s(out / "session"), "--json", s(out / "session" / "audit.json")],
             ok_codes=(0, 1)),
        Step(name="reconstruct", what="reconstruction: hand tracking, masks, object pose, deformation, report",
             argv=["reconstruct", s(out / "session"), "--rig", s(calib / "rig.json"), "--template", s(tpl),
                   "--background", s(out / "plates"), *keypoint_arguments(o), "--out", s(out / "seq"),
                   "--seed", s(o.seed)]),
        Step(name="evaluate", what="every accuracy metric against the synthetic world's truth",
             argv=["evaluate", s(out / "seq"), "--truth", s(world), "--json",
                   s(SequenceLayout(out / "seq").evaluation)]),
        Step(name="export", what="the dataset archive and one PLY per frame (Blender, MeshLab)",
             argv=["export", s(out / "seq"), "--session", s(out / "session"), "--template", s(tpl), "--archive",
                   s(out / "seq" / "archive.npz"), "--ply", s(out / "seq" / "export")],
             done=(out / "seq" / "archive.npz",)),
    ]


def shell_script(steps: list[Step]) -> str:
    """The steps as a bash script (what ``hmdo demo`` runs, one command per step)."""
    lines = ["#!/usr/bin/env bash", "# hmdo demo, step by step (generated by `hmdo demo --print`)", "set -euo pipefail"]
    for st in steps:
        lines += [f"# {st.name}: {st.what}", "hmdo " + " ".join(shlex.quote(a) for a in st.argv)]
    return "\n".join(lines) + "\n"


def run_demo(options: DemoOptions, *, run: Callable[[list[str]], int], only: set[str] | None = None,
             progress: Callable[[int, int, Step, float], None] | None = None) -> dict:
    """Run the demo's steps (skipping complete ones), then write the summary.

    Parameters
    ----------
    options : DemoOptions
    run : callable(argv) -> exit code, runs one ``hmdo`` command (``hmdo_geom.cli.main``)
    only : step names to run (None: all)
    progress : callable(i, n, step, seconds) after each step

    Returns
    -------
    dict: ``steps`` (name -> {"seconds", "skipped", "rc"}), ``summary`` (:func:`summarise`), ``seconds``

    Raises
    ------
    RuntimeError naming the step, its command and exit code when a step fails
    """
    steps = demo_steps(options)
    unknown = sorted((only or set()) - {s.name for s in steps})
    if unknown:
        raise ValueError(f"steps: unknown {unknown}; the demo's steps are {[s.name for s in steps]}")
    from hmdo_geom.fileio import read_json, write_json

    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    # what the outputs depend on (the output folder and the rendering processes do not)
    config = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(options).items()
              if k not in ("out", "workers")}
    cfg_path = out / "demo_options.json"
    if cfg_path.is_file() and read_json(cfg_path) != config:
        old = read_json(cfg_path)
        diff = sorted(k for k in config if old.get(k) != config[k])
        raise ValueError(f"{cfg_path}: {out} was made with other demo options ({', '.join(diff)}); pass another "
                         "--out or remove the folder")
    write_json(cfg_path, config)
    before = (read_json(out / "demo.json").get("steps", {}) if (out / "demo.json").is_file() else {})
    t_all = time.perf_counter()
    record: dict = {}
    for i, st in enumerate(steps):
        if only is not None and st.name not in only:
            continue
        t0 = time.perf_counter()
        if st.complete():
            log.info("[%d/%d] %s: complete, kept", i + 1, len(steps), st.name)
            prev = before.get(st.name, {})
            record[st.name] = {"seconds": prev.get("seconds", 0.0), "skipped": True, "rc": prev.get("rc", 0)}
            continue
        log.info("[%d/%d] %s: %s\n    hmdo %s", i + 1, len(steps), st.name, st.what,
                 " ".join(shlex.quote(a) for a in st.argv))
        rc = run(list(st.argv))
        dt = time.perf_counter() - t0
        record[st.name] = {"seconds": round(dt, 2), "skipped": False, "rc": rc}
        if rc != 0 and rc in st.ok_codes:
            log.warning("%s: exit %d (see its report); the demo goes on", st.name, rc)
        if rc not in st.ok_codes:
            raise RuntimeError(f"demo step {st.name!r} failed (exit {rc}): hmdo "
                               + " ".join(shlex.quote(a) for a in st.argv))
        if progress is not None:
            progress(i + 1, len(steps), st, dt)
    summary = summarise(options)
    total = time.perf_counter() - t_all
    from hmdo_geom.fileio import atomic_write_text

    record = {**{k: v for k, v in before.items() if k not in record}, **record}  # --steps: keep the others
    record = {st.name: record[st.name] for st in steps if st.name in record}
    write_json(Path(options.out) / "demo.json", {"steps": record, "summary": summary, "seconds": round(total, 1)})
    atomic_write_text(Path(options.out) / "demo.md", summary_markdown(summary, record, total))
    return {"steps": record, "summary": summary, "seconds": total}


# ----------------------------------------------------------------------------------------- summary
def _read(path: Path) -> dict | None:
    from hmdo_geom.fileio import read_json

    return read_json(path) if path.is_file() else None


def template_accuracy(template_ply: Path, doll_ply: Path) -> dict | None:
    """Distances between the scanned template and the true doll (both in the doll's frame), mm."""
    if not (template_ply.is_file() and doll_ply.is_file()):
        return None
    from hmdo_geom.mesh.closest import closest_surface_points
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.mesh.topology import topology_report

    tpl, doll = load_mesh(template_ply), load_mesh(doll_ply)
    d_td = closest_surface_points(doll, tpl.vertices).distance * 1e3
    d_dt = closest_surface_points(tpl, doll.vertices).distance * 1e3
    topo = topology_report(tpl)
    return {"n_vertices": tpl.n_vertices, "watertight": bool(topo.is_watertight), "genus": topo.genus,
            "to_truth_mean_mm": float(d_td.mean()), "to_truth_max_mm": float(d_td.max()),
            "from_truth_mean_mm": float(d_dt.mean()), "hausdorff_mm": float(max(d_td.max(), d_dt.max()))}


def summarise(o: DemoOptions) -> dict:
    """Each stage's accuracy against the synthetic truth, from the files the steps wrote."""
    out = Path(o.out)
    s: dict = {"template": template_accuracy(out / "template" / "template.ply", out / "doll.ply")}
    check = _read(out / "calib" / "check.json")
    if check is not None:
        s["calibration"] = {"rms_px": check.get("rms_px"), **(check.get("against_truth") or {}),
                            "board_length_rms_mm": (check.get("metric_check") or {}).get("rms_error_mm")}
    audit = _read(out / "session" / "audit.json")
    if audit is not None:
        s["capture"] = {"ok": audit.get("ok"), "frames": audit.get("n_frames"),
                        "cameras": len(audit.get("cameras") or []), "trigger pulses": audit.get("trigger_pulses"),
                        "max skew ms": (audit.get("skew_max_s") or 0.0) * 1e3,
                        "problems": _problems(audit.get("problems") or [])}
    s["keypoints"] = keypoint_source(o)
    ev = _read(SequenceLayout(out / "seq").evaluation)
    if ev is not None:
        s["reconstruction"] = {k: ev.get(k) for k in ("seq", "truth", "n_frames", "summary")}
    run = _read(SequenceLayout(out / "seq").stage_report("pipeline"))
    if run is not None:
        s["timings"] = {st: {k: v for k, v in rec.items() if k in ("seconds", "frames", "seconds_per_frame")}
                        for st, rec in (run.get("latest") or {}).items()}
    return s


def keypoint_source(o: DemoOptions) -> dict:
    """Which detector produced the keypoints the reconstruction used: ``{"detector", "file", "model"}``."""
    path = (SessionLayout(Path(o.out) / "world").keypoints if o.detector == "simulated"
            else SequenceLayout(Path(o.out) / "seq").keypoints)
    doc = _read(path) or {}
    model = doc.get("model") or ((doc.get("provenance") or {}).get("config") or {}).get("detector")
    return {"detector": o.detector, "file": str(path), "model": model}


def _problems(problems: list[str]) -> str:
    """The audit's problems, one entry per kind (``cam_03: …`` for every camera becomes ``10 cameras: …``)."""
    if not problems:
        return "none"
    kinds: dict[str, list[str]] = {}
    for p in problems:
        cam, sep, what = p.partition(": ")
        kinds.setdefault(what if sep else p, []).append(cam if sep else "")
    return "; ".join(f"{len(c)} cameras: {w}" if len(c) > 1 else (f"{c[0]}: {w}" if c[0] else w)
                     for w, c in kinds.items())


def _fmt(v, nd: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.{nd}f}" if np.isfinite(v) else "–"
    return str(v)


def summary_markdown(summary: dict, steps: dict, seconds: float) -> str:
    """The demo's report: every stage's accuracy against the synthetic truth, the timings, where to look."""
    from hmdo_geom.evaluate import markdown_table

    lines = ["# HMDO-geom demo", "", f"This run {seconds:.0f} s. Every number is measured against the synthetic "
             "world's ground truth, which no reconstruction stage reads.", ""]
    t = summary.get("template")
    if t:
        lines += ["## Template (scan → TSDF → repair → remesh)", "", "| vertices | watertight | genus | "
                  "template→truth mean mm | max mm | Hausdorff mm |", "|---|---|---|---|---|---|",
                  f"| {t['n_vertices']} | {_fmt(t['watertight'])} | {t['genus']} | {_fmt(t['to_truth_mean_mm'])} | "
                  f"{_fmt(t['to_truth_max_mm'])} | {_fmt(t['hausdorff_mm'])} |", ""]
    c = summary.get("calibration")
    if c:
        lines += ["## Calibration (world from the ground board)", "", "| RMS px | max rotation ° | max centre mm | "
                  "max focal % | board lengths RMS mm |", "|---|---|---|---|---|",
                  f"| {_fmt(c.get('rms_px'))} | {_fmt(c.get('max_rotation_deg'), 4)} | "
                  f"{_fmt(c.get('max_center_mm'))} | {_fmt(c.get('max_abs_focal_pct'))} | "
                  f"{_fmt(c.get('board_length_rms_mm'))} |", ""]
    cap = summary.get("capture")
    if cap:
        lines += ["## Capture audit", "", "| " + " | ".join(cap) + " |", "|" + "---|" * len(cap),
                  "| " + " | ".join(_fmt(v) for v in cap.values()) + " |", ""]
    kp = summary.get("keypoints")
    if kp:
        what = ("MediaPipe Hands on the captured images (tracked crops, multi-view bootstrapping, sides and "
                "confidences from the rig)" if kp["detector"] == "mediapipe" else
                f"the synthetic world's SIMULATED detector ({kp.get('model') or 'simulated'}), not a real detector")
        lines += ["## 2D hand keypoints", "", f"Produced by **{kp['detector']}**: {what}; `{kp['file']}`.", ""]
    if summary.get("reconstruction"):
        lines += ["## Reconstruction against the truth", "", markdown_table(summary["reconstruction"]), ""]
    tim = summary.get("timings")
    if tim:
        lines += ["## Pipeline timings", "", "| stage | frames | seconds | s/frame |", "|---|---|---|---|"]
        lines += [f"| {st} | {_fmt(r.get('frames'))} | {_fmt(r.get('seconds'), 2)} | "
                  f"{_fmt(r.get('seconds_per_frame'), 2)} |" for st, r in tim.items()]
        lines.append("")
    lines += ["## Steps", "", "| step | seconds | exit |", "|---|---|---|"]
    lines += [f"| {n} | {_fmt(r['seconds'], 1)}{' (an earlier run)' if r['skipped'] else ''} | {r['rc']} |"
              for n, r in steps.items()]
    lines += ["", "Look at: `seq/report.html` (per-frame flags, plots, overlays), `seq/overlays/`, "
              "`seq/contact/<frame>.png` (contact-deformation maps), `seq/export/<frame>.ply` (MeshLab, Blender), "
              "`calib/coverage/`, `template/template.ply`.", ""]
    return "\n".join(lines)

