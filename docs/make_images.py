"""Regenerate the pictures of the user guide (docs/images/*.png) from outputs of the guide's commands.

usage: .venv/bin/python docs/make_images.py --template T --session S --calib C --seq SEQ --contact-seq SEQ2 \
         --out docs/images

T: a template folder (tools/capture_sequence.sh OUT/template); S: a session (OUT/session); C: the calibration
output of tools/calibrate_rig.sh (OUT/calib, with coverage/); SEQ: a reconstructed sequence with report/
(`hmdo reconstruct`); SEQ2: one whose contact/ maps show a press (e.g. frames 5:9 of a 12-frame squeeze),
with export/ from `hmdo export SEQ2 --ply SEQ2/export`.
Each picture is a downscaled PNG (< 150 KB).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np


def _save_small(src_img: np.ndarray, out: Path, width: int) -> None:
    import cv2

    from hmdo_geom.fileio import write_png

    h, w = src_img.shape[:2]
    if w > width:
        src_img = cv2.resize(src_img, (width, round(h * width / w)), interpolation=cv2.INTER_AREA)
    # the renderer's read noise defeats PNG compression: 32 levels per channel
    src_img = (np.asarray(src_img) // 8 * 8 + 4).astype(np.uint8)
    write_png(out, src_img)
    out.chmod(0o644)
    print(f"{out}: {src_img.shape[1]}×{src_img.shape[0]}, {out.stat().st_size // 1024} KB")


def _denoise(img: np.ndarray) -> np.ndarray:
    """A 3×3 median against the renderer's read noise (before labels are drawn)."""
    import cv2

    return cv2.medianBlur(np.ascontiguousarray(img), 3)


def template_views(template: Path, out: Path) -> None:
    """The template rendered into four cameras of the synthetic rig (vertex colours, no hand)."""
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.viz import contact_sheet

    mesh = load_mesh(template / "template.ply")
    rig = make_rig(SynthRigOptions(n_cameras=4), seed=0)
    views = RigRenderer(rig, RenderOptions(scale=0.2)).render([SceneBody(mesh=mesh, instance_id=1)], frame=0)
    ims = [_denoise(v.color) for v in views]
    _save_small(contact_sheet(ims, [f"template, {c}" for c in rig.names], cols=2, thumb_width=320), out, 640)


def export_views(export_ply: Path, out: Path) -> None:
    """A merged hand + object PLY of ``hmdo export --ply`` rendered into two cameras of the synthetic rig."""
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.synth.render import RenderOptions, RigRenderer, SceneBody
    from hmdo_geom.synth.rig import SynthRigOptions, make_rig
    from hmdo_geom.viz import contact_sheet

    mesh = load_mesh(export_ply)
    rig = make_rig(SynthRigOptions(), seed=0)
    views = RigRenderer(rig, RenderOptions(scale=0.2, table_radius=0.0)).render(
        [SceneBody(mesh=mesh, instance_id=1)], frame=0)
    picks = [0, 5]
    ims = [_denoise(views[i].color) for i in picks]
    labels = [f"{export_ply.name}, {rig.names[i]}" for i in picks]
    _save_small(contact_sheet(ims, labels, cols=2, thumb_width=320), out, 640)


def session_sheet(session: Path, frame: int, out: Path) -> None:
    from hmdo_geom.dataset import read_session
    from hmdo_geom.viz import contact_sheet

    ses = read_session(session)
    cams = ses.camera_names[:4]
    ims = [_denoise(ses.image(c, frame)) for c in cams]
    _save_small(contact_sheet(ims, [f"{c} frame {frame}" for c in cams], cols=2, thumb_width=320), out, 640)


def copy_small(src: Path, out: Path, width: int) -> None:
    from hmdo_geom.fileio import read_image

    _save_small(read_image(src), out, width)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in ("template", "session", "calib", "seq", "contact_seq"):
        ap.add_argument("--" + name.replace("_", "-"), type=Path, required=True)
    ap.add_argument("--frame", type=int, default=1)
    ap.add_argument("--contact-frame", type=int, default=8)
    ap.add_argument("--out", type=Path, default=Path("docs/images"))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    template_views(a.template, a.out / "template_views.png")
    session_sheet(a.session, a.frame, a.out / "capture_session.png")
    cov = sorted((a.calib / "coverage").glob("*.png"))
    if cov:
        copy_small(cov[0], a.out / "calibration_coverage.png", 480)
    cam = sorted(p.name for p in (a.seq / "overlays").iterdir() if p.is_dir() and p.name != "pose")[0]
    copy_small(a.seq / "overlays" / cam / f"{a.frame:06d}.png", a.out / "reconstruction_overlay.png", 512)
    pose_cam = sorted((a.seq / "overlays" / "pose").iterdir())[0]
    copy_small(pose_cam / f"{a.frame:06d}.png", a.out / "pose_overlay.png", 512)
    copy_small(a.contact_seq / "contact" / f"{a.contact_frame:06d}.png", a.out / "contact_map.png", 900)
    plys = sorted((a.contact_seq / "export").glob("*.ply"))
    if plys:
        export_views(plys[-1], a.out / "export_ply.png")
    for plot in ("miou", "penetration_mm"):
        shutil.copyfile(a.seq / "report" / f"{plot}.png", a.out / f"report_{plot}.png")
        (a.out / f"report_{plot}.png").chmod(0o644)


if __name__ == "__main__":
    main()
