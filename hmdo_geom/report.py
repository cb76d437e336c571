"""Quality control of a reconstructed sequence: per-frame flags, ``SEQ/report.json`` and a static ``SEQ/report.html``.

:func:`quality_flags` gathers per-frame metrics from the stage reports (``reports/hand.json``,
``reports/object_pose.json``, ``reports/deform.json``) and the outputs (``hand/track.json``,
``poses.json``, meshes), and flags the frames a person should inspect:

- ``hand_<flag>``: a flag of the hand tracker (hidden, missing_keypoints, fit_failed, high_reprojection, …);
- ``high_reprojection``: mean hand reprojection error above ``max_reprojection_px``;
- ``low_mask_iou``: object-pose mIoU against the masks below ``min_miou``, or no pose (``no_pose``);
- ``residual_penetration``: hand–object penetration depth after the deformation above ``max_penetration_mm``
  (from the deform report, or measured on the meshes when the report has no metrics);
- ``deform_overshoot``: the deformation moved the object farther than the tracked hand reaches into it plus
  its uncertainty, and was scaled back (``reports/deform.json`` ``evidence``);
- ``deform_mask_disagreement``: the deformation ended with its silhouette term (the contours' distance to the
  masks, Eq. 13) above where it started by more than ``max_silhouette_rise``: the contact evidence pulled the
  mesh away from what the masks show;
- ``hand_jitter`` / ``object_jitter``: acceleration (second difference, mm per frame²) of the hand keypoints
  or of the object's centre above both an absolute floor and ``jitter_factor`` × the sequence's median.

:func:`write_report` writes ``report.json`` (flags, metrics, stage timings from ``reports/pipeline.json``),
PNG plots of the per-frame metrics with their thresholds (drawn with OpenCV), overlays of the
reconstructed object (yellow) and hand (cyan) silhouettes on camera images of the flagged frames (or of
frames spread over the sequence), and ``report.html`` tying them together.
"""

from __future__ import annotations

import html
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.fileio import atomic_write_text, read_json, write_json, write_png

log = logging.getLogger(__name__)

__all__ = ["QualityOptions", "quality_flags", "write_report", "plot_series"]


@dataclass(frozen=True, kw_only=True)
class QualityOptions:
    """Thresholds of the per-frame flags and the report's extent.

    Attributes
    ----------
    max_reprojection_px : float, mean hand reprojection error, pixels
    min_miou : float, object-pose mIoU against the masks
    max_penetration_mm : float, residual hand–object penetration after the deformation
    jitter_factor : float, acceleration above this multiple of the sequence's median is jitter
    min_hand_jitter_mm, min_object_jitter_mm : float, absolute floors of the jitter flags, mm per frame²
    max_silhouette_rise : float, fraction: a deformation whose silhouette energy ends this much above its start
        disagrees with the masks
    overlay_frames : int, frames with silhouette overlays; overlay_cameras : int, cameras per frame
    """

    max_reprojection_px: float = 8.0
    min_miou: float = 0.85
    max_penetration_mm: float = 2.0
    jitter_factor: float = 4.0
    min_hand_jitter_mm: float = 5.0
    min_object_jitter_mm: float = 3.0
    max_silhouette_rise: float = 0.05
    overlay_frames: int = 3
    overlay_cameras: int = 2


def _rows(path: Path) -> dict[int, dict]:
    if not path.is_file():
        return {}
    doc = read_json(path)
    return {int(r["frame"]): r for r in doc.get("frames", []) if isinstance(r, dict) and "frame" in r}


def _accel_mm(series: dict[int, np.ndarray]) -> dict[int, float]:
    """{frame: mean |x[k+1] − 2x[k] + x[k−1]|, mm} over frames whose two neighbours are present."""
    out = {}
    for k, x in series.items():
        if k - 1 in series and k + 1 in series:
            a = series[k + 1] - 2.0 * x + series[k - 1]
            out[k] = float(np.linalg.norm(a.reshape(-1, 3), axis=1).mean() * 1e3)
    return out


def _jitter_flags(acc: dict[int, float], factor: float, floor: float) -> set[int]:
    if not acc:
        return set()
    med = float(np.median(list(acc.values())))
    return {k for k, v in acc.items() if v > floor and v > factor * med}


def quality_flags(seq: str | os.PathLike, options: QualityOptions | None = None) -> list[dict]:
    """Per-frame metrics and flags of a sequence folder (see the module docstring), frame order."""
    from hmdo_geom.mesh.io import load_mesh

    o = options or QualityOptions()
    layout = SequenceLayout(Path(seq))
    root = layout.root
    hand = {}
    for r in (read_json(layout.stage_report("hand")).get("frames", [])
              if layout.stage_report("hand").is_file() else []):
        hand.setdefault(int(r["frame"]), []).append(r)
    pose = _rows(layout.poses)
    deform = _rows(layout.stage_report("deform"))
    kp = {}
    if layout.hand_track.is_file():
        from hmdo_geom.hand.track import read_track

        for tr in read_track(root).values():  # the first hand's keypoints (several hands: one flag per frame)
            kp = {int(f): k for f, k in zip(tr["frames"], tr["keypoints"], strict=True) if np.isfinite(k).all()}
            break
    centre = {k: np.asarray(r["t"], float) for k, r in pose.items() if r.get("t") is not None}
    hand_acc, obj_acc = _accel_mm(kp), _accel_mm(centre)
    hand_jit = _jitter_flags(hand_acc, o.jitter_factor, o.min_hand_jitter_mm)
    obj_jit = _jitter_flags(obj_acc, o.jitter_factor, o.min_object_jitter_mm)
    frames = sorted(set(hand) | set(pose) | set(deform))
    out = []
    for k in frames:
        flags: list[str] = []
        m: dict = {}
        reps = [h["mean_reprojection_px"] for h in hand.get(k, []) if h.get("mean_reprojection_px") is not None]
        if reps:
            m["reprojection_px"] = float(max(reps))
            if m["reprojection_px"] > o.max_reprojection_px:
                flags.append("high_reprojection")
        for h in hand.get(k, []):
            flags += [f"hand_{f}" for f in h.get("flags", []) if f"hand_{f}" not in flags]
        p = pose.get(k)
        if p is not None:
            if not p.get("ok", False):
                flags.append("no_pose")
            elif p.get("miou") is not None:
                m["miou"] = float(p["miou"])
                if m["miou"] < o.min_miou:
                    flags.append("low_mask_iou")
        d = deform.get(k)
        if d is not None:
            m["max_displacement_mm"] = (d.get("contact_map") or {}).get("max_mm")
            pen = (d.get("metrics") or {}).get("penetration_mm")
            if pen is None and layout.object(k).is_file() and layout.hand(k).is_file():
                from hmdo_geom.metrics import penetration_depth_mm

                pen = penetration_depth_mm(load_mesh(layout.object(k)), load_mesh(layout.hand(k)))
            if pen is not None:
                m["penetration_mm"] = float(pen)
                if pen > o.max_penetration_mm:
                    flags.append("residual_penetration")
            e1, e0 = ((d.get(key) or {}).get("silhouette") for key in ("energies", "energies_initial"))
            if isinstance(e1, (int, float)) and isinstance(e0, (int, float)) and e0 > 0:
                m["silhouette_change"] = float(e1 / e0 - 1.0)
                if m["silhouette_change"] > o.max_silhouette_rise:
                    flags.append("deform_mask_disagreement")
            ev = d.get("evidence")
            if ev is not None and ev.get("clamped"):
                m["deform_overshoot_mm"] = float(ev["max_displacement_mm"] - ev["allowed_mm"])
                flags.append("deform_overshoot")
        if k in hand_acc:
            m["hand_accel_mm"] = hand_acc[k]
        if k in obj_acc:
            m["object_accel_mm"] = obj_acc[k]
        if k in hand_jit:
            flags.append("hand_jitter")
        if k in obj_jit:
            flags.append("object_jitter")
        out.append({"frame": k, "flags": flags, "metrics": m})
    return out


# ----------------------------------------------------------------------------------------- pictures
def plot_series(frames: list[int], values: list[float | None], *, title: str, unit: str,
                threshold: float | None = None, flagged: set[int] = frozenset(), size_wh=(640, 200)) -> np.ndarray:
    """A line plot of one per-frame metric as a (H, W, 3) uint8 RGB image (threshold dashed, flags red)."""
    import cv2

    W, H = size_wh
    img = np.full((H, W, 3), 255, np.uint8)
    l, r, t, b = 60, 12, 26, 28
    cv2.putText(img, f"{title} ({unit})", (l, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.rectangle(img, (l, t), (W - r, H - b), (120, 120, 120), 1)
    pts = [(f, v) for f, v in zip(frames, values, strict=True) if v is not None and np.isfinite(v)]
    if not pts:
        cv2.putText(img, "no data", (l + 10, H // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (120, 120, 120), 1)
        return img
    ys = [v for _, v in pts] + ([threshold] if threshold is not None else [])
    lo, hi = min(0.0, min(ys)), max(ys)
    hi = hi if hi > lo else lo + 1.0
    f0, f1 = min(frames), max(max(frames), min(frames) + 1)

    def xy(f, v):
        return (int(round(l + (f - f0) / (f1 - f0) * (W - l - r))),
                int(round(H - b - (v - lo) / (hi - lo) * (H - b - t))))

    for v in (lo, hi):
        cv2.putText(img, f"{v:.3g}", (4, xy(f0, v)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1)
    for f in (f0, f1):
        cv2.putText(img, str(f), (xy(f, lo)[0] - 6, H - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1)
    if threshold is not None:
        y = xy(f0, threshold)[1]
        for x in range(l, W - r, 10):
            cv2.line(img, (x, y), (min(x + 5, W - r), y), (200, 120, 0), 1)
    poly = np.array([xy(f, v) for f, v in pts], np.int32)
    cv2.polylines(img, [poly], False, (30, 90, 200), 1, cv2.LINE_AA)
    for (f, _), p in zip(pts, poly, strict=True):
        cv2.circle(img, tuple(int(c) for c in p), 3, (220, 30, 30) if f in flagged else (30, 90, 200), -1)
    return img


def _overlay(image: np.ndarray, obj_mask: np.ndarray, hand_mask: np.ndarray | None, label: str) -> np.ndarray:
    from hmdo_geom.viz import draw_label, overlay_masks

    masks, colors = [obj_mask], [(255, 220, 0)]
    if hand_mask is not None:
        masks.append(hand_mask)
        colors.append((0, 220, 255))
    return draw_label(overlay_masks(image, masks, colors, alpha=0.35), label, (6, 16), scale=0.45)


def _write_overlays(layout: SequenceLayout, session_root: Path, rig, frames: list[int], n_cams: int) -> list[str]:
    from hmdo_geom.dataset import read_session
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.metrics import render_silhouette

    session = read_session(session_root)
    written = []
    cams = list(rig)[:: max(1, len(rig) // max(n_cams, 1))][:n_cams]
    for k in frames:
        if not layout.object(k).is_file() or k >= session.n_frames:
            continue
        obj = load_mesh(layout.object(k))
        hand = load_mesh(layout.hand(k)) if layout.hand(k).is_file() else None
        for cam in cams:
            img = session.image(cam.name, k)
            sil = render_silhouette(obj, cam, occluder=hand, size_wh=(img.shape[1], img.shape[0]))
            hs = render_silhouette(hand, cam, size_wh=(img.shape[1], img.shape[0])) if hand is not None else None
            write_png(layout.overlay(k, cam.name), _overlay(img, sil, hs, f"frame {k} {cam.name}"))
            written.append(str(layout.overlay(k, cam.name).relative_to(layout.root)))
    return written


# ----------------------------------------------------------------------------------------- the report
PLOTS = [  # (metric key, title, unit, threshold attribute)
    ("reprojection_px", "hand reprojection error", "px", "max_reprojection_px"),
    ("miou", "object mask mIoU", "fraction", "min_miou"),
    ("penetration_mm", "residual penetration", "mm", "max_penetration_mm"),
    ("max_displacement_mm", "max contact displacement", "mm", None),
    ("hand_accel_mm", "hand keypoint acceleration", "mm/frame^2", None),
    ("object_accel_mm", "object centre acceleration", "mm/frame^2", None),
]


def write_report(seq: str | os.PathLike, session_root: str | os.PathLike | None = None, rig=None,
                 options: QualityOptions | None = None) -> dict:
    """Write ``SEQ/report.json``, ``SEQ/report.html``, ``SEQ/report/*.png`` and overlays.

    Parameters
    ----------
    seq : the sequence folder
    session_root : the session (camera images for the overlays); None: no overlays
    rig : Rig or rig.json path (at the images' scale); None: no overlays
    options : QualityOptions

    Returns
    -------
    dict with ``json``, ``html`` (paths), ``n_flagged`` and ``flag_counts``.
    """
    from hmdo_geom.rig import Rig, load_rig

    o = options or QualityOptions()
    layout = SequenceLayout(Path(seq))
    if not layout.root.is_dir():
        raise FileNotFoundError(f"{layout.root}: no such sequence folder")
    rows = quality_flags(layout.root, o)
    frames = [r["frame"] for r in rows]
    images = []
    for key, title, unit, attr in PLOTS:
        vals = [r["metrics"].get(key) for r in rows]
        if all(v is None for v in vals):
            continue
        flagged = {r["frame"] for r in rows if r["flags"]}
        img = plot_series(frames, vals, title=title, unit=unit, flagged=flagged,
                          threshold=getattr(o, attr) if attr else None)
        rel = f"report/{key}.png"
        write_png(layout.root / rel, img)
        images.append(rel)
    overlays = []
    if session_root is not None and rig is not None and frames:
        rig = rig if isinstance(rig, Rig) else load_rig(rig)
        pick = [r["frame"] for r in rows if r["flags"]][: o.overlay_frames]
        if len(pick) < o.overlay_frames:
            spread = [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, o.overlay_frames).round()
                                                   .astype(int))]
            pick = sorted(set(pick) | set(spread[: o.overlay_frames - len(pick)]))
        overlays = _write_overlays(layout, Path(session_root), rig, pick, o.overlay_cameras)
    counts: dict[str, int] = {}
    for r in rows:
        for f in r["flags"]:
            counts[f] = counts.get(f, 0) + 1
    pipeline = read_json(layout.stage_report("pipeline")) if layout.stage_report("pipeline").is_file() else {}
    doc = {"frames": rows, "n_frames": len(rows), "n_flagged": sum(bool(r["flags"]) for r in rows),
           "flag_counts": counts, "thresholds": asdict(o), "stage_timings": pipeline.get("latest", {}),
           "images": images + overlays, "plots": images, "overlays": overlays}
    write_json(layout.report, doc)
    html_path = layout.root / "report.html"
    atomic_write_text(html_path, _html(layout.root, doc))
    return {"json": layout.report, "html": html_path, "n_flagged": doc["n_flagged"], "flag_counts": counts}


def _fmt(v) -> str:
    return "–" if v is None else (f"{v:.3g}" if isinstance(v, float) else html.escape(str(v)))


def _html(root: Path, doc: dict) -> str:
    keys = [k for k, *_ in PLOTS if any(k in r["metrics"] for r in doc["frames"])]
    head = "".join(f"<th>{html.escape(k)}</th>" for k in keys)
    body = []
    for r in doc["frames"]:
        cls = ' class="flag"' if r["flags"] else ""
        cells = "".join(f"<td>{_fmt(r['metrics'].get(k))}</td>" for k in keys)
        body.append(f"<tr{cls}><td>{r['frame']}</td>{cells}<td>{html.escape(', '.join(r['flags']))}</td></tr>")
    timings = "".join(f"<tr><td>{html.escape(s)}</td><td>{_fmt(t.get('seconds_per_frame'))}</td>"
                      f"<td>{t.get('computed')}</td></tr>" for s, t in doc["stage_timings"].items())
    plots = "".join(f'<div><img src="{html.escape(p)}" alt="{html.escape(p)}"></div>' for p in doc["plots"])
    overlays = "".join(f'<figure><img src="{html.escape(p)}"><figcaption>{html.escape(p)}</figcaption></figure>'
                       for p in doc["overlays"])
    counts = ", ".join(f"{html.escape(k)}: {v}" for k, v in sorted(doc["flag_counts"].items())) or "none"
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>HMDO reconstruction report: {html.escape(root.name)}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 8px;text-align:right}} tr.flag td{{background:#fdd}}
figure{{display:inline-block;margin:4px}} img{{max-width:100%}}</style></head><body>
<h1>Reconstruction report: {html.escape(str(root))}</h1>
<p>{doc['n_frames']} frames, {doc['n_flagged']} flagged ({counts}).
Thresholds: {html.escape(str(doc['thresholds']))}</p>
<h2>Stage timings</h2><table><tr><th>stage</th><th>s/frame</th><th>frames computed</th></tr>{timings}</table>
<h2>Per-frame metrics</h2>{plots}
<table><tr><th>frame</th>{head}<th>flags</th></tr>{''.join(body)}</table>
<h2>Overlays</h2><p>Reconstructed object (yellow) and hand (cyan) silhouettes over the camera images.</p>{overlays}
</body></html>
"""
