"""Write a synthetic capture session: rendered camera images, background plates, timestamps, and the
ground truth (object poses, masks, instance ids, depth, the true rig) under ``truth/``.

A synthetic session reads exactly like a real capture to every reconstruction stage; only tests,
benchmarks, ``hmdo evaluate`` and the simulated detector open ``truth/``. Interrupted runs resume:
frames whose files all exist are skipped, and the result equals an uninterrupted run (everything is
a function of the seed).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import SessionLayout, SessionManifest, provenance, write_session_manifest, write_timestamps
from hmdo_geom.fileio import write_json, write_png
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.rig import Rig, save_rig
from hmdo_geom.synth.render import RenderedView, RenderOptions, RigRenderer, SceneBody
from hmdo_geom.transforms import rotvec_to_matrix

log = logging.getLogger(__name__)

#: Truth depth maps are uint16 PNGs in units of 1 / DEPTH_SCALE metres (0.1 mm; 6.5 m maximum).
DEPTH_SCALE = 10000.0


@dataclass(frozen=True, kw_only=True)
class SynthSessionOptions:
    """Options of :func:`write_synth_session`.

    Attributes
    ----------
    n_frames : int
    fps : float, Hz
    render : RenderOptions
    yaw_amplitude_deg, slide_amplitude : the synthetic rigid motion of the object on the table
        (yaw about +z and a slide in x, y, metres); frame 0 is the rest pose
    trigger_jitter_s : std of each camera's exposure-start offset from the trigger (hardware trigger:
        microseconds)
    """

    n_frames: int = 1
    fps: float = 30.0
    render: RenderOptions = field(default_factory=RenderOptions)
    yaw_amplitude_deg: float = 25.0
    slide_amplitude: float = 0.03
    trigger_jitter_s: float = 20e-6

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"n_frames: expected at least 1, got {self.n_frames}")
        if self.fps <= 0:
            raise ValueError(f"fps: expected a positive rate, got {self.fps}")


def object_trajectory(n_frames: int, *, fps: float, yaw_amplitude_deg: float = 25.0,
                      slide_amplitude: float = 0.03, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """A smooth synthetic rigid motion of an object standing on the table (world ``z = 0``).

    Returns
    -------
    list of ``world_from_object`` (R (3, 3), t (3,)) per frame, metres; the object frame's origin is
    its base centre (as the dolls are built), so it stays on the table.
    """
    rng = np.random.default_rng(seed)
    yaw0 = rng.uniform(-np.pi, np.pi)
    f_yaw, f_x, f_y = rng.uniform(0.15, 0.35, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    out = []
    for k in range(n_frames):
        s = k / fps
        yaw = yaw0 + np.deg2rad(yaw_amplitude_deg) * np.sin(2 * np.pi * f_yaw * s + ph[0]) \
            - np.deg2rad(yaw_amplitude_deg) * np.sin(ph[0])
        x = slide_amplitude * (np.sin(2 * np.pi * f_x * s + ph[1]) - np.sin(ph[1]))
        y = slide_amplitude * (np.sin(2 * np.pi * f_y * s + ph[2]) - np.sin(ph[2]))
        out.append((rotvec_to_matrix(np.array([0.0, 0.0, yaw])), np.array([x, y, 0.0])))
    return out


def _frame_paths(layout: SessionLayout, cam: str, frame: int) -> list[Path]:
    return [layout.image(cam, frame)] + [layout.truth_image(k, cam, frame) for k in ("masks", "instance", "depth")]


def write_view(layout: SessionLayout, view: RenderedView, frame: int) -> None:
    """Write one camera's image and truth maps for a frame (each file atomic)."""
    write_png(layout.image(view.camera, frame), view.color)
    write_png(layout.truth_image("masks", view.camera, frame), view.object_mask.astype(np.uint8) * 255)
    write_png(layout.truth_image("instance", view.camera, frame), view.instance)
    depth = np.clip(np.round(view.depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)
    write_png(layout.truth_image("depth", view.camera, frame), depth)


@dataclass(kw_only=True)
class SynthSessionResult:
    """What :func:`write_synth_session` did: the layout, frames rendered now and skipped, seconds."""

    layout: SessionLayout
    rendered: list[int]
    skipped: list[int]
    render_seconds: float
    write_seconds: float
    last_views: list[RenderedView] | None = None


def write_synth_session(out: str | Path, rig: Rig, obj: TriMesh, *, options: SynthSessionOptions | None = None,
                        seed: int = 0, progress: Callable[[int, int], None] | None = None,
                        object_name: str = "doll") -> SynthSessionResult:
    """Render a synthetic session of ``obj`` (a mesh in its own frame, base at the origin) into ``out``.

    Parameters
    ----------
    out : folder (created); existing complete frames are kept (resume)
    rig : Rig at full resolution; images are written at ``options.render.scale``
    obj : TriMesh, the object template in its own frame
    seed : int, the motion seed (noise uses ``options.render.seed``)
    progress : callable(done, total), optional, called after each frame

    Returns
    -------
    SynthSessionResult
    """
    o = options or SynthSessionOptions()
    layout = SessionLayout(Path(out))
    layout.root.mkdir(parents=True, exist_ok=True)
    renderer = RigRenderer(rig, o.render)
    poses = object_trajectory(o.n_frames, fps=o.fps, yaw_amplitude_deg=o.yaw_amplitude_deg,
                              slide_amplitude=o.slide_amplitude, seed=seed)
    from hmdo_geom.mesh.io import save_mesh

    truth = layout.truth
    save_rig(truth / "rig.json", renderer.rig)
    save_mesh(truth / "object.ply", obj)
    for cam, plate in zip(renderer.cameras, renderer.background_plates(), strict=True):
        if not layout.background(cam.name).is_file():
            write_png(layout.background(cam.name), plate)
    rendered, skipped, t_render, t_write = [], [], 0.0, 0.0
    last = None
    for k, (R, t) in enumerate(poses):
        if all(p.is_file() for cam in renderer.cameras for p in _frame_paths(layout, cam.name, k)):
            skipped.append(k)
        else:
            t0 = time.perf_counter()
            views = renderer.render([SceneBody(mesh=obj, instance_id=1, world_from_body=(R, t))], frame=k)
            t1 = time.perf_counter()
            for v in views:
                write_view(layout, v, k)
            t_render += t1 - t0
            t_write += time.perf_counter() - t1
            rendered.append(k)
            last = views
        if progress is not None:
            progress(k + 1, o.n_frames)
    write_json(truth / "object_poses.json", {
        "frame_of": "world_from_object", "units": "metres",
        "frames": [{"frame": k, "R": R, "t": t} for k, (R, t) in enumerate(poses)]})
    rng = np.random.default_rng([seed, 7])
    offsets = rng.normal(0.0, o.trigger_jitter_s, len(rig))
    write_timestamps(layout.root, [(k, cam.name, k / o.fps + offsets[i])
                                   for k in range(o.n_frames) for i, cam in enumerate(renderer.cameras)])
    cfg = {"n_frames": o.n_frames, "fps": o.fps, "render": asdict(o.render), "object": object_name,
           "yaw_amplitude_deg": o.yaw_amplitude_deg, "slide_amplitude": o.slide_amplitude}
    manifest = SessionManifest(
        rig_name=rig.name, fps=o.fps, n_frames=o.n_frames,
        cameras=[{"name": c.name, "serial": c.serial} for c in renderer.cameras],
        synthetic=True, provenance=provenance("hmdo synth render", config=cfg, seed=seed),
        extra={"image_size_wh": list(renderer.cameras[0].size_wh), "truth_depth_scale": DEPTH_SCALE})
    write_session_manifest(layout.root, manifest)
    return SynthSessionResult(layout=layout, rendered=rendered, skipped=skipped, render_seconds=t_render,
                              write_seconds=t_write, last_views=last)
