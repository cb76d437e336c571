"""Synthetic calibration-board sessions: a board moved through the rig's volume, ray-cast into every camera.

Each pixel is supersampled: its rays (through the camera's distortion, :meth:`Camera.pixel_rays`)
meet the board plane, and the printed board texture is sampled bilinearly at the hits; the rest is a
smooth grey background. Then uneven light (a per-view gain gradient and vignetting), Gaussian blur and
sensor noise. The true board pose per frame goes to ``truth/board_poses.json`` and the true rig (at the
image scale) to ``truth/rig.json``; the board definition to ``board.json`` beside the manifest.

Board frame (:mod:`hmdo_geom.board`): x along columns, y along rows, z into the board; the print
faces −z. A board at rest lies face up, so its z points down (world −z).

A two-sided board shows its back print on the plane z = ``thickness``, facing +z: rays arriving from the
+z side meet that plane and sample the front texture at the same (x, y) — the back print is the front's
mirror image laid straight behind it, so a camera behind the board sees the pattern mirrored. The board's
edge (its thickness seen side-on) is not drawn. An upright board (``upright``: held on its edge, turned
about the vertical) is what a ring of cameras around a table sees from both sides.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.board import save_board, world_from_ground_board
from hmdo_geom.camera import Camera
from hmdo_geom.rig import Rig, save_rig
from hmdo_geom.transforms import rotvec_to_matrix

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class BoardSessionOptions:
    """Attributes
    ----------
    n_frames : int
    scale : float, image scale relative to the rig (0.25: 2048×1536 → 512×384)
    supersample : int, rays per pixel along each axis
    px_per_square : int, board texture resolution (0: automatic, max(64, 256 × scale), so that a square
        keeps more texture pixels than image pixels at any scale)
    center_spread : float, board centres uniform in a ball of this radius around the workspace centre, metres
    max_tilt_deg : float, board normal within this angle of world +z
    blur_sigma_px : (min, max) Gaussian blur per view, pixels
    noise_dn : float, sensor noise std, 8-bit DN
    gain_range : (min, max) light gain across a view (uneven light)
    fps : float
    blind_cameras : names of cameras whose images never show the board (to exercise a cut-off rig)
    face_cameras : each frame the board faces a randomly chosen camera (± max_tilt_deg), else it lies face up
    min_height : float or None, every point of the board (print margin included) stays above this world
        height, metres (0: the table top; None: no limit). Poses that dip below are drawn again
    upright : the board stands on its edge, rows vertical (board y along world −z), its front facing world −y
        turned about the vertical by up to ± ``max_yaw_deg`` and tilted up to ``max_tilt_deg`` from upright
        (a two-sided board held up between the cameras of a ring: those behind it see its back)
    max_yaw_deg : upright boards: the turn about the vertical, uniform in ± this, degrees
    ground_frame : frame 0 shows the board lying flat on the table, face up, centred on the world origin,
        columns along world x (the shot that fixes the world frame: ``hmdo calib charuco --world-frame 0``,
        :func:`hmdo_geom.board.world_from_ground_board`); the other frames as usual
    """

    n_frames: int = 20
    scale: float = 0.25
    supersample: int = 2
    px_per_square: int = 0
    center_spread: float = 0.20
    max_tilt_deg: float = 50.0
    blur_sigma_px: tuple[float, float] = (0.3, 0.8)
    noise_dn: float = 2.0
    gain_range: tuple[float, float] = (0.55, 1.0)
    fps: float = 2.0
    blind_cameras: tuple[str, ...] = ()
    face_cameras: bool = False
    min_height: float | None = 0.0
    ground_frame: bool = False
    upright: bool = False
    max_yaw_deg: float = 180.0

    @property
    def texture_px_per_square(self) -> int:
        return self.px_per_square or max(64, int(round(256 * self.scale)))

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"n_frames: expected at least 1, got {self.n_frames}")
        if not 0 < self.scale <= 1:
            raise ValueError(f"scale: expected in (0, 1], got {self.scale}")
        if self.supersample < 1:
            raise ValueError(f"supersample: expected at least 1, got {self.supersample}")
        if self.upright and self.face_cameras:
            raise ValueError("upright, face_cameras: expected at most one of them (an upright board turns about the "
                             "vertical instead of facing a camera)")


def board_trajectory(board, n_frames: int, *, center, spread: float, max_tilt_deg: float, seed: int,
                     face_towards: np.ndarray | None = None, min_height: float | None = None,
                     max_draws: int = 100, upright: bool = False,
                     max_yaw_deg: float = 180.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """world_from_board (R, t) per frame: face up (or, with ``face_towards``, facing one of those points
    chosen at random per frame — the way a board is shown to the cameras of a rig), tilted up to
    ``max_tilt_deg`` from that direction, any roll, centred in a ball; or ``upright`` (standing on its
    edge, turned about the vertical by up to ± ``max_yaw_deg``: :func:`upright_pose`).

    Parameters
    ----------
    face_towards : (P, 3) float64 points (camera centres), metres, optional
    min_height : float, optional: a pose with any point of the board's outline (margin included) below
        this world z is drawn again (up to ``max_draws`` times, then the last draw is lifted to it)

    Returns
    -------
    list of (R (3, 3), t (3,)), metres
    """
    rng = np.random.default_rng(seed)
    w, h = board.size_m
    m = 0.5 * getattr(board, "square_size", 0.0)  # the printed margin around the squares
    outline = np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], np.float64)
    out = []
    for _ in range(n_frames):
        for _ in range(max_draws):
            if upright:
                R, t = _draw_upright_pose(rng, w, h, center, spread, max_tilt_deg, max_yaw_deg)
            else:
                R, t = _draw_pose(rng, w, h, center, spread, max_tilt_deg, face_towards)
            low = float((outline @ R.T + t)[:, 2].min())
            if min_height is None or low >= min_height:
                break
        else:
            t = t + np.array([0.0, 0.0, min_height - low])
        out.append((R, t))
    return out


def upright_pose(yaw: float, tilt_axis: np.ndarray | None = None, tilt: float = 0.0) -> np.ndarray:
    """world_from_board rotation (3, 3) of a board standing on its edge.

    At ``yaw`` = 0 and no tilt the board's columns run along world +x, its rows down (board y = world −z) and
    its front print faces world −y (board z = world +y). ``yaw`` (radians) turns it about world +z;
    ``tilt`` (radians) about ``tilt_axis`` (a unit vector in the board plane, board coordinates) first.
    """
    R0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    T = np.eye(3) if tilt_axis is None else rotvec_to_matrix(np.asarray(tilt_axis, np.float64) * tilt)
    return rotvec_to_matrix(np.array([0.0, 0.0, yaw])) @ R0 @ T


def _ball_point(rng: np.random.Generator, center, spread: float) -> np.ndarray:
    d = rng.normal(size=3)
    return np.asarray(center, np.float64) + d / np.linalg.norm(d) * spread * rng.uniform() ** (1 / 3)


def _draw_upright_pose(rng: np.random.Generator, w: float, h: float, center, spread: float, max_tilt_deg: float,
                       max_yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """One upright world_from_board draw of :func:`board_trajectory`."""
    yaw = np.deg2rad(max_yaw_deg) * rng.uniform(-1, 1)
    a = rng.uniform(-np.pi, np.pi)
    R = upright_pose(yaw, np.array([np.cos(a), np.sin(a), 0.0]), np.deg2rad(max_tilt_deg) * np.sqrt(rng.uniform()))
    c = _ball_point(rng, center, spread)
    return R, c - R @ np.array([w / 2, h / 2, 0.0])


def _draw_pose(rng: np.random.Generator, w: float, h: float, center, spread: float, max_tilt_deg: float,
               face_towards: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """One world_from_board draw of :func:`board_trajectory`."""
    face_up = np.diag([1.0, -1.0, -1.0])  # board z → world −z
    yaw = rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
    axis = rng.normal(size=3)
    axis[2] = 0
    axis /= np.linalg.norm(axis)
    tilt = rotvec_to_matrix(axis * np.deg2rad(max_tilt_deg) * np.sqrt(rng.uniform()))
    R = tilt @ yaw @ face_up
    c = _ball_point(rng, center, spread)
    if face_towards is not None:  # turn world +z onto the direction of a chosen camera
        v = np.asarray(face_towards, np.float64)[rng.integers(len(face_towards))] - c
        v /= np.linalg.norm(v)
        axis = np.cross([0.0, 0.0, 1.0], v)
        s = np.linalg.norm(axis)
        turn = rotvec_to_matrix(axis / s * np.arctan2(s, v[2])) if s > 1e-12 else np.eye(3)
        R = turn @ R
    t = c - R @ np.array([w / 2, h / 2, 0.0])
    return R, t


class BoardRenderer:
    """Renders one board into one camera for many poses (the camera's rays are cast once)."""

    def __init__(self, camera: Camera, board, options: BoardSessionOptions, seed: int = 0):
        self.camera, self.board, self.o = camera, board, options
        ss = options.supersample
        w, h = camera.size_wh
        off = (np.arange(ss) + 0.5) / ss - 0.5
        u = (np.arange(w)[None, :, None, None] + off[None, None, None, :]) + 0 * off[None, None, :, None]
        v = (np.arange(h)[:, None, None, None] + off[None, None, :, None]) + 0 * off[None, None, None, :]
        uv = np.stack(np.broadcast_arrays(u, v), axis=-1).reshape(-1, 2)  # (H, W, ss, ss) order
        self.origin, dirs = camera.pixel_rays(uv, normalize=False)
        self.origin = self.origin[0]
        self.dirs = dirs.reshape(h, w, ss * ss, 3)
        tex, self.mpx = board.texture(px_per_square=options.texture_px_per_square)
        self.tex = tex.astype(np.float32)
        self.margin_px = int(round(0.5 * options.texture_px_per_square))
        self.back_z = float(board.thickness) if getattr(board, "two_sided", False) else None
        rng = np.random.default_rng(seed)
        import cv2

        bg = rng.uniform(60, 150, size=(max(2, h // 24), max(2, w // 24))).astype(np.float32)
        self.background = cv2.resize(bg, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float64)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        self._xr, self._yr = xx / w - 0.5, yy / h - 0.5
        self._vignette = 1 - (self._xr ** 2 + self._yr ** 2)

    def _bbox(self, R: np.ndarray, t: np.ndarray) -> tuple[int, int, int, int]:
        """Pixel box (x0, x1, y0, y1) holding the board's projection (the whole image if it is behind)."""
        w, h = self.camera.size_wh
        th, tw = self.tex.shape
        m = self.margin_px * self.mpx
        e = np.linspace(0, 1, 12)
        X0, X1, Y0, Y1 = -m, tw * self.mpx - m, -m, th * self.mpx - m
        xs = np.concatenate([X0 + e * (X1 - X0), np.full(12, X1), X1 - e * (X1 - X0), np.full(12, X0)])
        ys = np.concatenate([np.full(12, Y0), Y0 + e * (Y1 - Y0), np.full(12, Y1), Y1 - e * (Y1 - Y0)])
        zs = [0.0] if self.back_z is None else [0.0, self.back_z]
        pts = np.vstack([np.stack([xs, ys, np.full_like(xs, z)], axis=1) for z in zs]) @ R.T + t
        uv, z = self.camera.project(pts)
        if np.any(z <= 0):
            return 0, w, 0, h
        x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 3
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 4
        return max(0, x0), min(w, x1), max(0, y0), min(h, y1)

    def _hits(self, d: np.ndarray, denom: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which rays (N, 3) meet a printed face, and their ray parameters (N,) to it.

        The front print faces −z: rays travelling along +z_board meet it on z = 0. A two-sided board's back
        print faces +z: rays travelling along −z_board meet it on z = ``thickness``.
        """
        n = R[:, 2]
        z = np.zeros(len(d)) if self.back_z is None else np.where(denom < 0, self.back_z, 0.0)
        s = (((t - self.origin) @ n) + z) / np.where(np.abs(denom) < 1e-12, 1e-12, denom)
        facing = (denom > 0) if self.back_z is None else (np.abs(denom) >= 1e-12)
        return facing & (s > 0), s

    def render(self, world_from_board: tuple[np.ndarray, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """(H, W) uint8 grey image of the board at ``world_from_board``."""
        import cv2

        R, t = world_from_board
        n = R[:, 2]
        ss = self.o.supersample
        img = self.background.copy()
        x0, x1, y0, y1 = self._bbox(R, t)
        if x1 > x0 and y1 > y0:
            d = self.dirs[y0:y1, x0:x1].reshape(-1, 3)
            bh, bw = y1 - y0, x1 - x0
            denom = d @ n
            hit, s = self._hits(d, denom, R, t)
            p = (self.origin + s[:, None] * d - t) @ R  # board coordinates, metres
            col = p[:, 0] / self.mpx + self.margin_px - 0.5
            row = p[:, 1] / self.mpx + self.margin_px - 0.5
            th, tw = self.tex.shape
            inside = hit & (col >= 0) & (row >= 0) & (col <= tw - 1) & (row <= th - 1)
            col = np.where(inside, col, 0).astype(np.float32).reshape(bh, -1)
            row = np.where(inside, row, 0).astype(np.float32).reshape(bh, -1)
            vals = cv2.remap(self.tex, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1)
            albedo = (20.0 + vals * (210.0 / 255.0)).reshape(bh, bw, ss * ss)
            ins = inside.reshape(bh, bw, ss * ss)
            frac = ins.mean(axis=2)
            board_mean = np.where(ins, albedo, 0).sum(axis=2) / np.maximum(ins.sum(axis=2), 1)
            img[y0:y1, x0:x1] = frac * board_mean + (1 - frac) * img[y0:y1, x0:x1]
        lo, hi = self.o.gain_range
        a = rng.uniform(-np.pi, np.pi)
        ramp = np.clip(self._xr * np.cos(a) + self._yr * np.sin(a) + 0.5, 0, 1)
        img = img * (lo + (hi - lo) * ramp) * self._vignette
        sigma = rng.uniform(*self.o.blur_sigma_px)
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma)
        img = img + rng.normal(0, self.o.noise_dn, img.shape)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _render_camera(job: tuple, progress: Callable[[int], None] | None = None) -> tuple[int, int]:
    """Render one camera's images of a board session (missing ones only); (rendered, kept) counts."""
    from hmdo_geom.dataset import SessionLayout
    from hmdo_geom.fileio import write_png

    root, cam, ci, board, o, poses, seed = job
    layout = SessionLayout(Path(root))
    renderer, n_done, n_skip = None, 0, 0
    for k, (R, t) in enumerate(poses):
        path = layout.image(cam.name, k)
        if path.is_file():
            n_skip += 1
        else:
            if renderer is None:
                renderer = BoardRenderer(cam, board, o, seed=seed * 1000 + ci)
            rng = np.random.default_rng([seed, ci, k])
            pose = (R, t) if cam.name not in o.blind_cameras else (R, t + np.array([0.0, 0.0, -100.0]))
            g = renderer.render(pose, rng)
            write_png(path, np.repeat(g[:, :, None], 3, axis=2))
            n_done += 1
        if progress is not None:
            progress(k + 1)
    return n_done, n_skip


def write_board_session(out: str | Path, rig: Rig, board, *, options: BoardSessionOptions | None = None,
                        seed: int = 0, center=(0.0, 0.0, 0.15),
                        progress: Callable[[int, int], None] | None = None, workers: int = 1) -> dict:
    """Render a board session into ``out`` (images that exist are kept: rerun resumes).

    Parameters
    ----------
    workers : int, processes rendering cameras in parallel (progress is then reported per camera)
    rig : Rig at full resolution (images are written at ``options.scale``)
    board : hmdo_geom.board.Board
    center : (3,) workspace centre the board moves around, metres

    Returns
    -------
    dict with ``n_frames``, ``n_rendered``, ``n_skipped``, ``visible`` (camera -> frames whose board
    lies fully inside the image) and ``visible_back`` (those of them in which the camera faces the board's
    back: behind it, the print unseen unless the board is two-sided)
    """
    from hmdo_geom.dataset import SessionLayout, SessionManifest, provenance, write_session_manifest, write_timestamps
    from hmdo_geom.fileio import write_json

    o = options or BoardSessionOptions()
    layout = SessionLayout(Path(out))
    layout.root.mkdir(parents=True, exist_ok=True)
    small = rig.scaled(o.scale) if o.scale != 1 else rig
    poses = board_trajectory(board, o.n_frames, center=center, spread=o.center_spread,
                             max_tilt_deg=o.max_tilt_deg, seed=seed, min_height=o.min_height,
                             face_towards=rig.centers if o.face_cameras else None, upright=o.upright,
                             max_yaw_deg=o.max_yaw_deg)
    if o.ground_frame:
        poses[0] = world_from_ground_board(board)
    save_rig(layout.truth / "rig.json", small)
    save_board(layout.root / "board.json", board)
    write_json(layout.truth / "board_poses.json", {"frame_convention": "world_from_board, metres", "frames": [
        {"frame": k, "R": R.tolist(), "t": t.tolist()} for k, (R, t) in enumerate(poses)]})
    corners = board.corner_points()
    visible: dict[str, list[int]] = {}
    behind: dict[str, list[int]] = {}
    for cam in small:
        for k, (R, t) in enumerate(poses):
            uv, z = cam.project(corners @ R.T + t)
            if cam.name not in o.blind_cameras and np.all(z > 0) and np.all(cam.in_image(uv, margin=2)):
                visible.setdefault(cam.name, []).append(k)
                if (cam.center - t) @ R[:, 2] > 0:  # on the board's +z side: the back
                    behind.setdefault(cam.name, []).append(k)
    jobs = [(layout.root, cam, ci, board, o, poses, seed) for ci, cam in enumerate(small)]
    n_done, n_skip, total = 0, 0, len(small) * o.n_frames
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = pool.map(_render_camera, jobs)
            for d, sk in results:
                n_done, n_skip = n_done + d, n_skip + sk
                if progress is not None:
                    progress(n_done + n_skip, total)
    else:
        for job in jobs:
            base = n_done + n_skip
            report = None if progress is None else (lambda i, base=base: progress(base + i, total))
            d, sk = _render_camera(job, report)
            n_done, n_skip = n_done + d, n_skip + sk
    write_timestamps(layout.root, [(k, c.name, k / o.fps) for k in range(o.n_frames) for c in small])
    cfg = {**asdict(o), "center": list(center)}
    write_session_manifest(layout.root, SessionManifest(
        rig_name=rig.name, fps=o.fps, n_frames=o.n_frames, cameras=[{"name": c.name, "serial": ""} for c in small],
        synthetic=True, provenance=provenance("hmdo synth board", config=cfg, seed=seed),
        extra={"board": board.to_dict()}))
    log.info("board session %s: %d images rendered, %d kept", layout.root, n_done, n_skip)
    return {"n_frames": o.n_frames, "n_rendered": n_done, "n_skipped": n_skip, "visible": visible,
            "visible_back": behind}


def read_board_truth(session_root: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """world_from_board per frame from ``truth/board_poses.json``."""
    from hmdo_geom.fileio import read_json

    d = read_json(Path(session_root) / "truth" / "board_poses.json")
    return [(np.asarray(f["R"], np.float64), np.asarray(f["t"], np.float64)) for f in d["frames"]]


@dataclass(frozen=True, kw_only=True)
class TexturedPanel:
    """A flat panel printed with random multi-scale texture: a feature-rich target for the SfM path.

    Duck-types the parts of a board the renderer uses (``size_m``, ``texture``); ``square_size`` only
    sets the texture resolution (``px_per_square`` pixels per ``square_size`` metres).
    """

    size: tuple[float, float] = (0.45, 0.35)
    square_size: float = 0.05
    seed: int = 0

    @property
    def size_m(self) -> tuple[float, float]:
        return self.size

    def texture(self, px_per_square: int = 64, margin_squares: float = 0.5) -> tuple[np.ndarray, float]:
        import cv2

        mpx = self.square_size / px_per_square
        w, h = (int(round(s / mpx)) for s in self.size)
        rng = np.random.default_rng(self.seed)
        img = np.zeros((h, w), np.float64)
        for cell in (4, 10, 24, 60):
            small = rng.uniform(-1, 1, (max(2, h // cell), max(2, w // cell)))
            img += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * cell ** 0.5
        img = (img - img.min()) / (img.max() - img.min())
        img = np.clip(255 * (0.5 + 1.6 * (img - 0.5)), 0, 255).astype(np.uint8)
        margin = int(round(margin_squares * px_per_square))
        return np.pad(img, margin, constant_values=255), mpx


def write_texture_session(out: str | Path, rig: Rig, *, options: BoardSessionOptions | None = None, seed: int = 0,
                          center=(0.0, 0.0, 0.15), panel: TexturedPanel | None = None) -> dict:
    """A synchronised session of a moving textured panel (no board, uniform background) for ``hmdo calib sfm``.

    The panel moves like the board in :func:`write_board_session`; the true rig goes to ``truth/rig.json``
    and the panel poses to ``truth/board_poses.json``.
    """
    from hmdo_geom.dataset import SessionLayout, SessionManifest, provenance, write_session_manifest, write_timestamps
    from hmdo_geom.fileio import write_json, write_png

    o = options or BoardSessionOptions()
    p = panel or TexturedPanel(seed=seed)
    layout = SessionLayout(Path(out))
    small = rig.scaled(o.scale) if o.scale != 1 else rig
    poses = board_trajectory(p, o.n_frames, center=center, spread=o.center_spread, max_tilt_deg=o.max_tilt_deg,
                             seed=seed, min_height=o.min_height)
    save_rig(layout.truth / "rig.json", small)
    write_json(layout.truth / "board_poses.json", {"frame_convention": "world_from_panel, metres", "frames": [
        {"frame": k, "R": R.tolist(), "t": t.tolist()} for k, (R, t) in enumerate(poses)]})
    for ci, cam in enumerate(small):
        r = BoardRenderer(cam, p, o, seed=seed * 1000 + ci)
        r.background = np.full_like(r.background, 90.0)  # featureless: only the moving panel is matched
        for k, pose in enumerate(poses):
            if not layout.image(cam.name, k).is_file():
                g = r.render(pose, np.random.default_rng([seed, ci, k]))
                write_png(layout.image(cam.name, k), np.repeat(g[:, :, None], 3, axis=2))
    write_timestamps(layout.root, [(k, c.name, k / o.fps) for k in range(o.n_frames) for c in small])
    write_session_manifest(layout.root, SessionManifest(
        rig_name=rig.name, fps=o.fps, n_frames=o.n_frames, cameras=[{"name": c.name, "serial": ""} for c in small],
        synthetic=True, provenance=provenance("write_texture_session", config=asdict(o), seed=seed)))
    return {"n_frames": o.n_frames}
