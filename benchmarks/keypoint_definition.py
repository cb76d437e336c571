"""MediaPipe's keypoint definition against the hand model's: fit the map on training renders, measure it held-aside.

MediaPipe's "wrist", "MCP", ... are not the model's joint centres (``hmdo_geom/hand/keypoint_definition.py``).
This script

``--fit SESSION ...``
    runs MediaPipe (``hmdo_geom.hand.detect.multiview.detect_session_multiview``, tracked crops and
    bootstrapping as ``hmdo reconstruct --detector mediapipe``) on rendered synthetic sessions
    (``hmdo synth sequence``: forearm and skin on), triangulates its keypoints with the true rig
    (``truth/rig.json``; RANSAC over views) and expresses each triangulated keypoint in its carrier bone's
    frame of the true pose (``truth/hand_poses.json``), in palm lengths:
    ``o_k = Gr_b(k)ᵀ (D_k − X_k) / L``. The map is the median over every frame of every training session;
    its spread is the std across sessions of the per-session medians. ``--write`` stores it (default: the
    packaged ``hmdo_geom/hand/data/keypoint_definition_mediapipe.json``).
``--evaluate SESSION ...``
    tracks each session's MediaPipe detections (the hand stage's options of ``hmdo reconstruct``:
    ``hmdo_geom.pipeline.hand_track_options``, replicated here) with the map off (``model``) and on
    (``mediapipe``) and prints the hand joint error (16 joints, MPJPE, mm) against the truth, per session.
    ``--rig`` gives the rig to track with (default: each session's true rig; the demo's calibrated rig
    for the demo's captured session), ``--truth`` the world whose truth to compare with.

MediaPipe's detections are cached beside the work folder (``WORK/<session name>_mediapipe.json``,
``kp2d.json`` format). Every session is a synthetic render: the truth is the renderer's, read only here. Run::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/keypoint_definition.py --fit S1 S2 S3 S4 --work W --write
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/keypoint_definition.py --evaluate S5 S6 S7 --work W
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hmdo_geom.fileio import read_json  # noqa: E402
from hmdo_geom.hand.keypoint_definition import (  # noqa: E402
    KeypointDefinition,
    definition_path,
    offsets_from_pose,
    palm_length,
    write_keypoint_definition,
)
from hmdo_geom.hand.kp2d import Keypoints2D, read_kp2d, write_kp2d  # noqa: E402
from hmdo_geom.hand.model import HandModel  # noqa: E402
from hmdo_geom.hand.triangulate import TriangulationOptions, triangulate  # noqa: E402

NAMES = ("wrist", "thumb CMC", "thumb MCP", "thumb IP", "thumb tip", "index MCP", "index PIP", "index DIP",
         "index tip", "middle MCP", "middle PIP", "middle DIP", "middle tip", "ring MCP", "ring PIP", "ring DIP",
         "ring tip", "little MCP", "little PIP", "little DIP", "little tip")
JOINT_ROWS = [k for k in range(21) if k not in (4, 8, 12, 16, 20)]


def track_options(rig, definition: str, *, noise_px: float = 2.0, min_confidence: float = 0.6):
    """The hand stage's options of ``hmdo reconstruct`` (``hmdo_geom.pipeline.hand_track_options``) with a
    keypoint definition."""
    from hmdo_geom.hand.fit import FitOptions
    from hmdo_geom.hand.track import TrackOptions

    diag = min(float(np.hypot(*c.size_wh)) for c in rig)
    return TrackOptions(triangulation=TriangulationOptions(min_confidence=min_confidence, ransac=True,
                                                           inlier_threshold_px=max(4.0 * noise_px, 0.01 * diag)),
                        fit=FitOptions(min_confidence=min_confidence, sigma_px=noise_px), write_meshes=False,
                        keypoint_definition=definition)


def session_truth(world: Path) -> tuple[HandModel, dict[int, np.ndarray], str]:
    """The renderer's hand model, true θ per frame (right hand) and its side."""
    model = HandModel.load(world / "truth" / "hand_model.npz")
    doc = read_json(world / "truth" / "hand_poses.json")
    hand = doc["hands"][0]
    if hand.get("shape") is not None:
        raise ValueError(f"{world}: truth/hand_poses.json: a personalised shape is not handled here")
    side = hand["hand"]
    model = model if model.side == side else model.mirrored()
    return model, {int(f["frame"]): np.asarray(f["theta"], dtype=np.float64) for f in hand["frames"]}, side


def mediapipe_keypoints(session_root: Path, rig, work: Path) -> Keypoints2D:
    """MediaPipe's multi-view detections of a session (cached in ``work``)."""
    from hmdo_geom.dataset import read_session
    from hmdo_geom.hand.detect.multiview import detect_session_multiview

    cache = work / f"{session_root.parent.name}_{session_root.name}_mediapipe.json"
    if cache.is_file():
        return read_kp2d(cache, camera_names=list(rig.names))
    session = read_session(session_root)
    kp = detect_session_multiview(session, rig).for_cameras(list(rig.names))
    write_kp2d(cache, kp, provenance={"tool": "benchmarks/keypoint_definition.py", "session": str(session_root)})
    return kp


def session_offsets(world: Path, work: Path) -> tuple[np.ndarray, dict]:
    """Per-frame offsets (F, 21, 3) (palm lengths, NaN where not triangulated) of MediaPipe's keypoints."""
    from hmdo_geom.rig import load_rig

    rig = load_rig(world / "truth" / "rig.json")
    model, thetas, side = session_truth(world)
    kp = mediapipe_keypoints(world, rig, work)
    if side not in kp.hands:
        raise ValueError(f"{world}: MediaPipe found no {side} hand")
    h = kp.hand_index(side)
    cams = list(rig)
    tri = triangulate(cams, kp.points[:, :, h], kp.confidence[:, :, h], track_options(rig, "model").triangulation)
    L = palm_length(model.shaped_rest(None)[0])
    out = np.full((kp.n_frames, 21, 3), np.nan)
    for i, f in enumerate(kp.frames):
        if int(f) not in thetas:
            continue
        fk = model.forward(thetas[int(f)])
        X = np.where(tri.ok[i][:, None], tri.points[i], np.nan)
        out[i] = offsets_from_pose(X, fk.keypoints, fk.rotations, model.parents, L, side)
    return out, {"palm_length_m": L, "frames": int(kp.n_frames), "triangulated": float(np.mean(tri.ok))}


#: keypoint subsets a map may keep (the others get no offset): the rigid palm's (wrist, thumb CMC, four MCPs),
#: every joint's (no tips), all 21
SUBSETS = {"palm": (0, 1, 5, 9, 13, 17), "joints": tuple(JOINT_ROWS), "all": tuple(range(21))}


def use_map(path: Path | None) -> None:
    """Make the fit's ``"mediapipe"`` definition the map in ``path`` (this process only; for comparing maps)."""
    if path is None:
        return
    import hmdo_geom.hand.fit as fit_module
    from hmdo_geom.hand.keypoint_definition import read_keypoint_definition

    d = read_keypoint_definition(path)
    fit_module.load_definition = lambda name: d if name == "mediapipe" else None


def fit_map(sessions: list[Path], work: Path, subset: str = "all") -> tuple[KeypointDefinition, list[np.ndarray],
                                                                             float]:
    """The map from training sessions: pooled median over frames; spread: std of the per-session medians.
    Keypoints outside ``SUBSETS[subset]`` get no offset."""
    per, all_frames, lengths = [], [], []
    for s in sessions:
        o, info = session_offsets(s, work)
        logging.getLogger(__name__).info("%s: %s", s, info)
        per.append(np.nanmedian(o, axis=0))
        all_frames.append(o)
        lengths.append(info["palm_length_m"])
    pooled = np.nanmedian(np.concatenate(all_frames), axis=0)
    drop = [k for k in range(21) if k not in SUBSETS[subset]]
    pooled[drop] = 0.0
    spread = np.std(np.stack(per), axis=0) if len(per) > 1 else None
    prov = {"detector": "MediaPipe 0.10.14 (hmdo_geom.hand.detect.multiview, tracked crops + bootstrapping)",
            "renders": [str(s) for s in sessions],
            "method": "triangulated (true rig, RANSAC) MediaPipe keypoints in the carrier bone's frame of the true "
                      "pose, palm lengths; median over all frames of all sessions; spread = std across sessions "
                      "of the per-session medians",
            "keypoints": f"{subset}: offsets kept for {list(SUBSETS[subset])}, the others 0",
            "tool": "benchmarks/keypoint_definition.py --fit"}
    return KeypointDefinition(name="mediapipe", offsets=pooled, spread=spread, provenance=prov), per, \
        float(np.mean(lengths))


def residual_2d(sessions: list[Path], d: KeypointDefinition, work: Path) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe's 2D error left after the map, relative to the hand box, in the hand's 2D frame (as the honest
    simulated detector's ``definition_bias_rel`` / ``spread_rel``, ``hmdo_geom.synth.keypoints``): per joint the
    median (21, 2) and the robust per-axis std (21,) of (detection − projected detector keypoint) / box, over
    every confident (≥ 0.6) keypoint of every view and frame."""
    from hmdo_geom.hand.keypoint_definition import detector_keypoints, rest_offsets
    from hmdo_geom.rig import load_rig
    from hmdo_geom.synth.keypoints import hand_axes

    errs = []
    for s in sessions:
        rig = load_rig(s / "truth" / "rig.json")
        model, thetas, side = session_truth(s)
        kp = mediapipe_keypoints(s, rig, work)
        if side not in kp.hands:
            continue
        h = kp.hand_index(side)
        off = rest_offsets(d, side, model.shaped_rest(None)[0])
        for i, f in enumerate(kp.frames):
            if int(f) not in thetas:
                continue
            fk = model.forward(thetas[int(f)])
            D = detector_keypoints(fk.keypoints, fk.rotations, off, model.parents)
            for v, cam in enumerate(rig):
                conf = kp.confidence[i, v, h]
                if not np.any(conf >= 0.6):
                    continue
                uv, z = cam.project(fk.keypoints)
                seen = (z > 0) & cam.in_image(uv)
                if seen.sum() < 6:
                    continue
                box = float(np.max(np.ptp(uv[seen], axis=0)))
                e = (kp.points[i, v, h] - cam.project(D)[0]) @ hand_axes(uv, side).T / box
                e[conf < 0.6] = np.nan
                errs.append(e)
    E = np.stack(errs)  # (N, 21, 2)
    med = np.nanmedian(E, axis=0)
    mad = 1.4826 * np.nanmedian(np.abs(E - med), axis=0)
    return med, mad.mean(axis=1)


def print_map(d: KeypointDefinition, per: list[np.ndarray], L: float) -> None:
    print(f"MediaPipe keypoint definition: offsets from the model's keypoints, mm at the palm length {1e3 * L:.1f} mm "
          f"(carrier bone frame, right hand), {len(per)} training sessions")
    print("| keypoint | offset x | y | z | ‖offset‖ mm | spread across sessions (‖std‖) mm | per-session ‖offset‖ mm |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for k in range(21):
        o = 1e3 * L * d.offsets[k]
        sp = float(np.linalg.norm(d.spread[k])) * 1e3 * L if d.spread is not None else float("nan")
        ps = ", ".join(f"{1e3 * L * np.linalg.norm(p[k]):.1f}" for p in per)
        print(f"| {NAMES[k]} | {o[0]:.1f} | {o[1]:.1f} | {o[2]:.1f} | {np.linalg.norm(o):.1f} | {sp:.1f} | {ps} |")
    mags = np.linalg.norm(d.offsets, axis=1) * 1e3 * L
    sps = np.linalg.norm(d.spread, axis=1) * 1e3 * L if d.spread is not None else np.full(21, np.nan)
    print(f"mean ‖offset‖ {mags.mean():.1f} mm, mean spread {np.nanmean(sps):.1f} mm")


def track_error(world: Path, kp: Keypoints2D, rig, definition: str, out: Path) -> dict:
    """Track ``kp`` with ``rig`` and the definition; MPJPE (16 joints) and keypoint error (21) against the truth, mm.

    The rig's world frame must be the truth's (a synthetic world's true rig or the demo's calibrated rig, whose
    world frame is the same ground board)."""
    from hmdo_geom.hand.track import read_track, track_hands

    model, thetas, side = session_truth(world)
    track_hands(list(rig), kp.for_cameras(list(rig.names)), out, model=model, sides=[side],
                options=track_options(rig, definition))
    tr = read_track(out)[side]
    ej, ek = [], []
    for i, f in enumerate(tr["frames"]):
        if int(f) not in thetas or not np.all(np.isfinite(tr["joints"][i])):
            continue
        fk = model.forward(thetas[int(f)])
        ej.append(np.linalg.norm(tr["joints"][i] - fk.joints, axis=1).mean())
        ek.append(np.linalg.norm(tr["keypoints"][i] - fk.keypoints, axis=1).mean())
    return {"mpjpe_mm": 1e3 * float(np.mean(ej)) if ej else float("nan"),
            "kp_mm": 1e3 * float(np.mean(ek)) if ek else float("nan"), "frames": len(ej)}


def evaluate(sessions: list[Path], work: Path, rig_path: Path | None, truth: Path | None, tag: str = "") -> list[dict]:
    from hmdo_geom.rig import load_rig

    rows = []
    for s in sessions:
        world = truth or s
        rig = load_rig(rig_path or (s / "truth" / "rig.json"))
        kp = mediapipe_keypoints(s, rig, work)
        row = {"session": str(s)}
        for d in ("model", "mediapipe"):
            row[d] = track_error(world, kp, rig, d, work / f"track_{s.parent.name}_{s.name}_{d}{tag}")
        rows.append(row)
        print(f"| {s} | {row['model']['frames']} | {row['model']['mpjpe_mm']:.2f} | {row['mediapipe']['mpjpe_mm']:.2f} "
              f"| {row['model']['kp_mm']:.2f} | {row['mediapipe']['kp_mm']:.2f} |", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--fit", nargs="+", type=Path, metavar="SESSION", help="training sessions (hmdo synth sequence)")
    g.add_argument("--evaluate", nargs="+", type=Path, metavar="SESSION", help="held-aside sessions")
    ap.add_argument("--work", type=Path, required=True, help="folder for cached detections and tracks")
    ap.add_argument("--write", nargs="?", const=definition_path("mediapipe"), type=Path, default=None,
                    help="write the fitted map (default: the packaged file)")
    ap.add_argument("--subset", choices=sorted(SUBSETS), default="all", help="keypoints whose offsets the map keeps")
    ap.add_argument("--map", type=Path, default=None, help="--evaluate with this map file instead of the packaged one")
    ap.add_argument("--rig", type=Path, default=None, help="rig to track with (default: SESSION/truth/rig.json)")
    ap.add_argument("--truth", type=Path, default=None, help="world whose truth to compare with (default: SESSION)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    a.work.mkdir(parents=True, exist_ok=True)
    if a.fit:
        d, per, L = fit_map(a.fit, a.work, a.subset)
        print_map(d, per, L)
        med, sp = residual_2d(a.fit, d, a.work)
        print("\nMediaPipe's 2D residual after the map (per joint median / box in the hand frame; robust std / box):")
        print("definition_bias_rel = " + repr(tuple((round(float(x), 4), round(float(y), 4)) for x, y in med)))
        print("definition_spread_rel = " + repr(tuple(round(float(x), 4) for x in sp)))
        print(f"mean |residual bias| {np.linalg.norm(med, axis=1).mean():.4f} of the box")
        if a.write:
            print(f"wrote {write_keypoint_definition(a.write, d)}")
        return 0
    use_map(a.map)
    print("| session | frames | MPJPE map off mm | MPJPE map on mm | keypoints (21) off mm | on mm |")
    print("|---|---:|---:|---:|---:|---:|")
    rows = evaluate(a.evaluate, a.work, a.rig, a.truth, tag=f"_{a.map.stem}" if a.map else "")
    off = np.mean([r["model"]["mpjpe_mm"] for r in rows])
    on = np.mean([r["mediapipe"]["mpjpe_mm"] for r in rows])
    print(f"| mean | | {off:.2f} | {on:.2f} | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
