"""Pooling the per-sequence tables over sequences (overall, per doll, per form) and printing them as markdown
beside the paper's numbers (Tables 1–4 of the paper)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PAPER_T1", "PAPER_T2", "PAPER_T3", "PAPER_T4", "pool_tables", "markdown_tables"]

#: Table 1: views -> (mean, std) hand joint error, mm
PAPER_T1 = {4: (14.75, 6.81), 6: (10.66, 4.53), 8: (7.31, 3.64), 10: (5.58, 2.29)}
#: Table 2: (population, iterations, init) -> (mIoU %, seconds), the paper's GA on an RTX 3090
PAPER_T2 = {(100, 20, "uniform"): (83.33, 17.72), (300, 20, "uniform"): (84.72, 49.76),
            (500, 20, "uniform"): (86.91, 82.70), (700, 20, "uniform"): (86.90, 123.59),
            (500, 5, "uniform"): (58.36, 20.72), (500, 10, "uniform"): (82.98, 43.27),
            (500, 30, "uniform"): (86.79, 120.18), (500, 20, "normal"): (84.74, 84.47)}
#: Table 3: row -> (mIoU %, intersection volume cm³)
PAPER_T3 = {"Initialization": (78.54, 15.10), "E_cont": (83.26, 6.13), "+E_reg": (84.92, 4.05),
            "+E_rigid": (85.44, 3.52), "+E_temp": (85.61, 3.64), "+E_silh": (87.53, 3.27)}
#: Table 4: (population, iterations) -> (mIoU %, seconds)
PAPER_T4 = {(500, 1): (84.63, 4.17), (500, 3): (84.82, 12.53)}

RMS_KEYS = ("joint_rms_mm", "keypoint_rms_mm")
SKIP = ("frames", "cameras", "source", "reason", "pipeline", "raw", "population", "iterations", "init", "method")


def _pool(records: list[dict]) -> dict:
    """Weighted (by ``n``) mean of every numeric field; RMS fields pooled as RMS; ``n`` summed."""
    recs = [r for r in records if r.get("n")]
    out: dict = {"n": sum(int(r["n"]) for r in recs), "sequences": len(recs)}
    if recs:
        for k in ("population", "iterations", "init", "method", "pipeline", "raw", "source"):
            if k in recs[0]:
                out[k] = recs[0][k]
    keys = {k for r in recs for k, v in r.items() if k not in SKIP and k != "n" and isinstance(v, (int, float))
            and not isinstance(v, bool)}
    for k in sorted(keys):
        pairs = [(float(r["n"]), float(r[k])) for r in recs if isinstance(r.get(k), (int, float))]
        w = sum(p[0] for p in pairs)
        if k in RMS_KEYS:
            out[k] = math.sqrt(sum(n * v * v for n, v in pairs) / w) if w else None
        else:
            out[k] = sum(n * v for n, v in pairs) / w if w else None
    out["failed"] = sum(int(r.get("failed", 0)) for r in recs)
    for mean_key, rms_key in (("joint_error_mm", "joint_rms_mm"), ("keypoint_error_mm", "keypoint_rms_mm")):
        if out.get(mean_key) is not None and out.get(rms_key) is not None:
            out[mean_key.replace("error", "std")] = math.sqrt(max(out[rms_key] ** 2 - out[mean_key] ** 2, 0.0))
    return out


def _groups(sessions: list[dict]) -> dict[str, list[dict]]:
    g: dict[str, list[dict]] = {"all": sessions}
    for key in ("doll", "form"):
        for s in sorted(sessions, key=lambda s: str(s.get(key))):
            g.setdefault(f"{key}={s.get(key) or '?'}", []).append(s)
    return g


def pool_tables(sessions: list[dict], tables) -> dict:
    """``{table: {row label: {group: pooled record}}}`` over the sessions that have the table (groups: ``all``,
    ``doll=…``, ``form=…``)."""
    ok = [s for s in sessions if not s.get("error")]
    out: dict = {}
    for t in tables:
        have = [s for s in ok if t in s.get("tables", {})]
        labels: list[str] = []
        for s in have:
            labels += [lab for lab in s["tables"][t] if lab not in labels]
        out[t] = {lab: {g: _pool([s["tables"][t][lab] for s in members if lab in s["tables"][t]])
                        for g, members in _groups(have).items()} for lab in labels}
    return out


# ----------------------------------------------------------------------------------------- markdown
def _f(v, fmt="{:.2f}", scale=1.0) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(scale * v)


def _pm(mean, std) -> str:
    return "–" if mean is None else f"{mean:.2f} ± {_f(std)}"


def _table1(rows: dict) -> list[str]:
    views = sorted(int(v) for v in rows)
    head = ["| | " + " | ".join(f"{n} views" for n in views) + " |", "|---|" + "---:|" * len(views)]
    lines = ["### Table 1 — hand joint error (mm) vs number of views", "",
             "Re-tracked from each sequence's own 2D keypoints with a spread subset of its rig's cameras "
             "(the pipeline's hand stage); mean ± std over frames × joints.", ""] + head
    lines.append("| paper (mean ± std) | " + " | ".join(_pm(*PAPER_T1[n]) if n in PAPER_T1 else "–"
                                                     for n in views) + " |")
    groups = list(next(iter(rows.values())).keys()) if rows else []
    for g in groups:
        for key, what in (("keypoint", "21 keypoints"), ("joint", "16 joints")):
            if g != "all" and key == "joint":
                continue
            cells = [_pm(rows[str(n)][g].get(f"{key}_error_mm"), rows[str(n)][g].get(f"{key}_std_mm"))
                     for n in views]
            lines.append(f"| ours, {what}, {g} ({rows[str(views[0])][g]['sequences']} seq) | " + " | ".join(cells)
                         + " |")
    return lines


def _pose_table(title: str, note: str, rows: dict, paper: dict, key_of) -> list[str]:
    lines = [title, "", note, "",
             "| setting | paper mIoU % | paper s | ours | mIoU % | rot. err ° | transl. err mm | s/frame | frames "
             "| failed |", "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    ours = {lab: r["all"] for lab, r in rows.items()}
    keys = list(paper) + [key_of(r) for r in ours.values() if key_of(r) not in paper]
    for key in dict.fromkeys(keys):
        p = paper.get(key)
        mine = [(lab, r) for lab, r in ours.items() if key_of(r) == key]
        setting = f"size={key[0]}, iter={key[1]}" + (f", {'U' if key[2] == 'uniform' else 'O'}" if len(key) > 2 else
                                                      ", U")
        pc = f"{_f(p[0]) if p else '–'} | {_f(p[1]) if p else '–'}"
        if not mine:
            lines.append(f"| {setting} | {pc} | – | – | – | – | – | – | – |")
        for _lab, r in mine:
            src = ("pipeline" if r.get("pipeline") else "rerun") + f" {r.get('method', '')}" + \
                (" raw" if r.get("raw") else "")
            lines.append(f"| {setting} | {pc} | {src} | {_f(r.get('miou'), scale=100)} "
                         f"| {_f(r.get('rotation_error_deg'))} | {_f(r.get('translation_error_mm'))} "
                         f"| {_f(r.get('seconds'))} | {r['n']} | {r.get('failed', 0)} |")
    own = next((lab for lab, r in ours.items() if r.get("pipeline") and not r.get("raw")), None)
    if own is not None:
        lines += ["", f"Pipeline row ({own}) by doll and form:", "",
                  "| group | seq | frames | mIoU % | rot. err ° | transl. err mm | s/frame |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for g, r in rows[own].items():
            lines.append(f"| {g} | {r['sequences']} | {r['n']} | {_f(r.get('miou'), scale=100)} "
                         f"| {_f(r.get('rotation_error_deg'))} | {_f(r.get('translation_error_mm'))} "
                         f"| {_f(r.get('seconds'))} |")
    return lines


def _table3(rows: dict) -> list[str]:
    lines = ["### Table 3 — deformation terms (cumulative), on the pipeline's own poses, hands and masks", "",
             "mIoU of the hand-occluded object vs the true masks; intersection volume with the pipeline's hand "
             "(1 mm voxels); true vertex error in the contact region (true displacement > 1 mm) and overall.", "",
             "| terms | paper mIoU % | paper Inter. cm³ | mIoU % | Inter. cm³ | penetration mm "
             "| vertex err contact mm | vertex err all mm | s/frame | frames | source |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for lab, r in rows.items():
        a, p = r["all"], PAPER_T3.get(lab)
        lines.append(f"| {lab} | {_f(p[0]) if p else '–'} | {_f(p[1]) if p else '–'} | {_f(a.get('miou'), scale=100)} "
                     f"| {_f(a.get('intersection_cm3'))} | {_f(a.get('penetration_mm'))} "
                     f"| {_f(a.get('contact_vertex_error_mm'))} | {_f(a.get('vertex_error_mm'))} "
                     f"| {_f(a.get('seconds'))} | {a['n']} | {a.get('source', '')} |")
    labels = list(rows)
    if labels:
        lines += ["", "By doll and form (mIoU % / Inter. cm³):", "",
                  "| group | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
        for g in rows[labels[0]]:
            lines.append(f"| {g} | " + " | ".join(
                f"{_f(rows[lab][g].get('miou'), scale=100)} / {_f(rows[lab][g].get('intersection_cm3'))}"
                for lab in labels) + " |")
    return lines


def _ratio(a, b) -> str:
    return f"{a / b:.2f}" if isinstance(a, (int, float)) and isinstance(b, (int, float)) and b > 0 else "–"


def _per_sequence(sessions: list[dict]) -> list[str]:
    """One row per sequence: the issue's end-to-end goals on the pipeline's own hands, poses and masks."""
    lines = ["### Per sequence, end to end (Table 3's full row against its Initialization row)", "",
             "Contact region: vertices the true deformation moved by more than 1 mm. *pose bound*: the TRUE deformed "
             "shape placed by the pipeline's estimated pose (what a perfect deformation would reach without "
             "correcting the pose); a ratio deformed / rigid above the bound's ratio is the deformation's own "
             "shortfall, the rest is the pose's. Goals: ratio ≤ 0.5, no frame worse than rigid by > 0.5 mm, "
             "contact error ≤ 2 mm, intersection cut ≥ 90 %.", "",
             "| sequence | truth invalid | contact frames | deformed mm | rigid mm | ratio | pose bound mm "
             "| bound ratio | worse frames | Inter. rigid → deformed cm³ | cut % | mIoU % | pipeline s/frame |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|"]
    met = {"ratio ≤ 0.5": [], "no frame worse by > 0.5 mm": [], "contact error ≤ 2 mm": [], "cut ≥ 90 %": []}
    ratios, bounds = [], []
    for s in sessions:
        t3 = s.get("tables", {}).get("3") or {}
        full, init = t3.get("+E_silh"), t3.get("Initialization")
        if not full or not init:
            lines.append(f"| {s['name']} | " + " | ".join(["–"] * 12) + " |")
            continue
        d, r, b = (full.get(k) for k in ("contact_vertex_error_mm", "rigid_contact_vertex_error_mm",
                                         "posed_truth_contact_vertex_error_mm"))
        i0, i1 = init.get("intersection_cm3"), full.get("intersection_cm3")
        cut = f"{100 * (1 - i1 / i0):.0f}" if isinstance(i0, (int, float)) and i0 > 0 and i1 is not None else "–"
        sec = (s.get("pipeline_seconds_per_frame") or {}).get("total")
        lines.append(f"| {s['name']} | {full.get('truth_invalid_frames', '–')} | {full.get('contact_frames', '–')} "
                     f"| {_f(d)} | {_f(r)} | {_ratio(d, r)} | {_f(b)} | {_ratio(b, r)} "
                     f"| {full.get('contact_frames_worse_than_rigid', '–')} | {_f(i0)} → {_f(i1)} | {cut} "
                     f"| {_f(full.get('miou'), scale=100)} | {_f(sec)} |")
        if isinstance(d, (int, float)) and isinstance(r, (int, float)) and r > 0:
            ratios.append(d / r)
            met["ratio ≤ 0.5"].append(d / r <= 0.5)
            met["contact error ≤ 2 mm"].append(d <= 2.0)
            if isinstance(b, (int, float)):
                bounds.append(b / r)
        if full.get("contact_frames_worse_than_rigid") is not None:
            met["no frame worse by > 0.5 mm"].append(full["contact_frames_worse_than_rigid"] == 0)
        if cut != "–":
            met["cut ≥ 90 %"].append(float(cut) >= 90)
    if ratios:
        q = np.percentile(ratios, [0, 50, 100])
        lines += ["", f"Deformed / rigid over {len(ratios)} sequences: median {q[1]:.2f} (range {q[0]:.2f}–{q[2]:.2f})"
                  + (f"; the pose bound's median {np.median(bounds):.2f}" if bounds else "") + ". Goals met: "
                  + "; ".join(f"{k}: {sum(v)} of {len(v)}" for k, v in met.items()) + "."]
    return lines


def markdown_tables(result: dict) -> str:
    """The suite's tables (``SuiteResult.to_dict()``) as markdown, beside the paper's numbers."""
    t = result["tables"]
    sessions = result["sessions"]
    lines = [f"## Benchmark suite: {len(sessions)} sequences "
             f"({sum(1 for s in sessions if not s.get('error'))} evaluated)", "",
             "| sequence | doll | form | frames | seconds | status |", "|---|---|---|---:|---:|---|"]
    for s in sessions:
        lines.append(f"| {s['name']} | {s.get('doll') or '?'} | {s.get('form') or '?'} | {s.get('n_frames', '–')} "
                     f"| {_f(s.get('seconds'), '{:.1f}')} | {('FAILED: ' + s['error']) if s.get('error') else 'ok'} |")
    if not any(t.values()):
        return "\n".join(lines + ["", "(no sequence was evaluated)"]) + "\n"
    if t.get("1"):
        lines += [""] + _table1(t["1"])
    if t.get("2"):
        lines += [""] + _pose_table(
            "### Table 2 — object pose, initial frames",
            "mIoU of the hand-occluded rigid template at the pose vs the TRUE masks; time: the search's wall "
            "seconds on this machine (paper: RTX 3090).", t["2"], PAPER_T2,
            lambda r: (r.get("population"), r.get("iterations"), r.get("init")))
    if t.get("3"):
        lines += [""] + _table3(t["3"]) + [""] + _per_sequence(sessions)
    if t.get("4"):
        lines += [""] + _pose_table(
            "### Table 4 — object pose, non-initial frames",
            "The pipeline's written (smoothed) and raw poses; reruns are raw, chained from the pipeline's "
            "initial frames.", t["4"], PAPER_T4, lambda r: (r.get("population"), r.get("iterations")))
    return "\n".join(lines) + "\n"
