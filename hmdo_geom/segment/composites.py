"""Training composites for the segmentation network (paper §5.1): the template over backgrounds, cut by hands.

The paper trained its network on masks of each object combined at random with images from hand datasets,
with geometric and colour augmentation. Here every sample is made from real inputs of the pipeline only:

* the **template** mesh (with its vertex colours) at a random pose, seen by a random pinhole
  :class:`~hmdo_geom.camera.Camera` (focal length, distance, roll) and ray cast with
  :class:`~hmdo_geom.mesh.rays.RayCaster`, shaded by a random key light with self-shadows, ambient and
  a headlight;
* a random crop of a **background** image (the rig's empty-studio plates, or any photographs), flipped at
  random, darkened by a soft drop shadow of the bodies;
* a **hand** occluder: a hand mesh (e.g. the hand model posed at random) placed touching the object,
  rendered in a jittered skin colour, and/or an RGBA hand crop pasted over the object; either cuts the
  object's mask, which is what the network must learn (``S_n`` is the object only);
* colour augmentation (gain, contrast, white balance, gamma, sensor noise, blur) and horizontal flips.

It never imports :mod:`hmdo_geom.synth`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmdo_geom.camera import Camera
from hmdo_geom.mesh.trimesh import TriMesh
from hmdo_geom.transforms import look_at, rotvec_to_matrix

log = logging.getLogger(__name__)

#: Skin albedo the hand occluder is rendered in before jitter (the hand model's ``SKIN_RGB``).
SKIN_ALBEDO = (224, 172, 150)


@dataclass(frozen=True, kw_only=True)
class Composite:
    """One training sample.

    Attributes
    ----------
    image : (H, W, 3) uint8 RGB
    mask : (H, W) bool, visible object pixels (hand-occluded ones excluded)
    hand : (H, W) bool, visible hand pixels
    """

    image: np.ndarray
    mask: np.ndarray
    hand: np.ndarray


@dataclass(frozen=True, kw_only=True)
class CompositeOptions:
    """How composites are drawn.

    Attributes
    ----------
    size_wh : (width, height) pixels of a sample
    object_height_frac : (lo, hi), projected object diameter as a fraction of the image height
    focal_frac : (lo, hi), focal length as a fraction of the image width
    elevation_deg : (lo, hi), camera elevation above the object's horizontal plane
    roll_deg : float, camera roll amplitude
    hand_prob : float, probability of a rendered hand mesh occluder
    crop_prob : float, probability of a pasted RGBA hand crop (when crops are given)
    shadow_prob : float, probability of a drop shadow on the background
    noise_sigma : (lo, hi), DN, Gaussian sensor noise
    blur_prob : float, probability of a slight Gaussian blur
    color_jitter : float, amplitude of gain / contrast / white-balance jitter
    flip_prob : float, probability of a horizontal flip
    """

    size_wh: tuple[int, int] = (128, 96)
    object_height_frac: tuple[float, float] = (0.25, 0.9)
    focal_frac: tuple[float, float] = (0.9, 1.6)
    elevation_deg: tuple[float, float] = (-10.0, 75.0)
    roll_deg: float = 15.0
    hand_prob: float = 0.75
    crop_prob: float = 0.5
    shadow_prob: float = 0.7
    noise_sigma: tuple[float, float] = (0.5, 4.0)
    blur_prob: float = 0.3
    color_jitter: float = 0.15
    flip_prob: float = 0.5

    def __post_init__(self) -> None:
        w, h = self.size_wh
        if w < 8 or h < 8:
            raise ValueError(f"CompositeOptions.size_wh: expected at least 8×8 pixels, got {self.size_wh}")


def load_backgrounds(folder: str | os.PathLike, *, limit: int = 500) -> list[np.ndarray]:
    """RGB images (H, W, 3) uint8 from a folder (recursively; .png/.jpg/.jpeg), at most ``limit``, sorted by path."""
    from hmdo_geom.fileio import read_image

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such backgrounds folder")
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg")
                   and not p.name.startswith("."))[:limit]
    if not paths:
        raise ValueError(f"{folder}: no .png/.jpg background images found")
    return [read_image(p) for p in paths]


def load_hand_crops(folder: str | os.PathLike, *, limit: int = 500) -> list[np.ndarray]:
    """RGBA hand crops (H, W, 4) uint8 (alpha = hand) from the PNGs of a folder."""
    from hmdo_geom.fileio import read_image

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such hand-crops folder")
    crops = []
    for p in sorted(folder.glob("*.png"))[:limit]:
        img = read_image(p, unchanged=True)
        if img.ndim != 3 or img.shape[2] != 4:
            raise ValueError(f"{p}: hand crops must be RGBA PNGs (alpha = hand), got shape {img.shape}")
        crops.append(np.ascontiguousarray(img[..., [2, 1, 0, 3]]))  # BGRA -> RGBA
    if not crops:
        raise ValueError(f"{folder}: no RGBA .png hand crops found")
    return crops


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class CompositeGenerator:
    """Draws :class:`Composite` samples; caches the ray-casting BVHs of the template and the hands.

    Parameters
    ----------
    template : TriMesh of the object (vertex colours used as albedo; grey when absent)
    backgrounds : sequence of (H, W, 3) uint8 RGB images, at least one
    hand_meshes : sequence of TriMesh hand occluders in their own frames (may be empty)
    hand_crops : sequence of (H, W, 4) uint8 RGBA hand images (may be empty)
    options : CompositeOptions
    """

    def __init__(self, template: TriMesh, backgrounds: Sequence[np.ndarray], *,
                 hand_meshes: Sequence[TriMesh] = (), hand_crops: Sequence[np.ndarray] = (),
                 options: CompositeOptions | None = None) -> None:
        from hmdo_geom.mesh.rays import RayCaster

        if not backgrounds:
            raise ValueError("backgrounds: expected at least one background image")
        for i, b in enumerate(backgrounds):
            if b.ndim != 3 or b.shape[2] != 3 or b.dtype != np.uint8:
                raise ValueError(f"backgrounds[{i}]: expected (H, W, 3) uint8 RGB, got {b.shape} {b.dtype}")
        self.options = options or CompositeOptions()
        self.template = template
        self.backgrounds = list(backgrounds)
        self.hand_meshes = list(hand_meshes)
        self.hand_crops = list(hand_crops)
        self._caster = RayCaster([template, *self.hand_meshes])
        lo, hi = template.bounds()
        self._center = (lo + hi) / 2
        self._radius = float(np.linalg.norm(hi - lo) / 2)
        self._normals = [m.vertex_normals if m.vertex_normals is not None else m.compute_vertex_normals()
                         for m in [template, *self.hand_meshes]]
        col = template.vertex_colors
        self._albedo = (np.full((len(template.vertices), 3), 0.6, np.float32) if col is None
                        else np.asarray(col, np.float32) / 255)

    # ------------------------------------------------------------------ geometry
    def _camera(self, rng: np.random.Generator) -> Camera:
        o = self.options
        w, h = o.size_wh
        f = w * rng.uniform(*o.focal_frac)
        frac = rng.uniform(*o.object_height_frac)
        dist = max(f * self._radius / (frac * h / 2), 2.5 * self._radius)
        az = rng.uniform(-np.pi, np.pi)
        el = np.radians(rng.uniform(*o.elevation_deg))
        eye = self._center + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        shift = rng.uniform(-0.35, 0.35, 3) * self._radius
        R, t = look_at(eye, self._center + shift)
        roll = rotvec_to_matrix(np.array([0.0, 0.0, np.radians(rng.uniform(-o.roll_deg, o.roll_deg))]))
        R = roll @ R
        K = np.array([[f, 0, (w - 1) / 2 + rng.uniform(-2, 2)], [0, f, (h - 1) / 2 + rng.uniform(-2, 2)], [0, 0, 1]])
        return Camera(name="composite", size_wh=(w, h), K=K, R=R, t=roll @ t)

    def _hand_pose(self, rng: np.random.Generator, cam: Camera, j: int) -> tuple[np.ndarray, np.ndarray]:
        """world_from_hand placing a random vertex of hand ``j`` at the object surface, nearer the camera."""
        V = self.template.vertices
        p = V[rng.integers(len(V))]
        toward = cam.center - p
        toward /= np.linalg.norm(toward)
        p = p + toward * rng.uniform(0.0, 0.6) * self._radius
        R = _random_rotation(rng)
        hv = self.hand_meshes[j].vertices
        anchor = hv[rng.integers(len(hv))]
        return R, p - R @ anchor

    # ------------------------------------------------------------------ sample
    def sample(self, rng: np.random.Generator) -> Composite:
        """One composite drawn with ``rng`` (deterministic for a given generator state)."""
        import cv2

        o = self.options
        w, h = o.size_wh
        cam = self._camera(rng)
        origins, dirs = cam.pixel_rays(normalize=True)
        poses = {0: (np.eye(3), np.zeros(3))}
        ids = [0]
        hand_color = np.asarray(SKIN_ALBEDO, np.float32) / 255 * rng.uniform(0.85, 1.1, 3).astype(np.float32)
        if self.hand_meshes and rng.random() < o.hand_prob:
            j = int(rng.integers(len(self.hand_meshes)))
            poses[1 + j] = self._hand_pose(rng, cam, j)
            ids.append(1 + j)
        hits = self._caster.cast(origins, dirs, world_from_body=poses, geometry_ids=ids)
        hit = hits.hit
        gid = np.where(hit, hits.geometry_id, -1)
        # Albedo and normals at the hits.
        albedo = np.zeros((len(dirs), 3), np.float32)
        normal = np.zeros((len(dirs), 3), np.float64)
        wts = np.concatenate([1 - hits.barycentric_uv.sum(axis=1, keepdims=True), hits.barycentric_uv], axis=1)
        obj_gain = rng.uniform(1 - o.color_jitter / 2, 1 + o.color_jitter / 2, 3).astype(np.float32)
        for g in ids:
            sel = np.flatnonzero(gid == g)
            if not len(sel):
                continue
            mesh = self.template if g == 0 else self.hand_meshes[g - 1]
            f = mesh.faces[hits.triangle_id[sel]]
            n = np.einsum("mk,mkj->mj", wts[sel], self._normals[g][f]) @ poses[g][0].T
            normal[sel] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            albedo[sel] = (np.einsum("mk,mkj->mj", wts[sel].astype(np.float32), self._albedo[f]) * obj_gain
                           if g == 0 else hand_color)
        view = dirs
        flip_n = np.einsum("ij,ij->i", normal, view) > 0
        normal[flip_n] *= -1
        light = cam.R.T @ np.array([rng.uniform(-0.8, 0.8), rng.uniform(-1.0, 0.2), -1.0])  # towards the light
        light /= np.linalg.norm(light)
        ambient, key, head = rng.uniform(0.2, 0.45), rng.uniform(0.4, 0.8), rng.uniform(0.0, 0.3)
        lit = np.clip(normal @ light, 0, None)
        idx = np.flatnonzero(hit)
        if len(idx):
            pts = origins[idx] + dirs[idx] * hits.t_hit[idx, None] + normal[idx] * 1e-4
            shadow = self._caster.cast(pts, np.broadcast_to(light, pts.shape), world_from_body=poses,
                                       geometry_ids=ids).hit
            lit[idx[shadow]] = 0
        shade = ambient + key * lit + head * np.clip(-np.einsum("ij,ij->i", normal, view), 0, None)
        body = (albedo * shade[:, None].astype(np.float32)).reshape(h, w, 3) * 255
        obj = (gid == 0).reshape(h, w)
        hand = (gid > 0).reshape(h, w)
        bodies = obj | hand
        bg = self._background(rng).astype(np.float32)
        if rng.random() < o.shadow_prob and bodies.any():
            dx, dy = rng.uniform(-0.25, 0.25) * w, rng.uniform(0.0, 0.3) * h
            M = np.float32([[1, 0, dx], [0, 1, dy]])
            sh = cv2.warpAffine(bodies.astype(np.float32), M, (w, h))
            sh = cv2.GaussianBlur(sh, (0, 0), rng.uniform(0.5, 3.0))
            bg *= (1 - (1 - rng.uniform(0.3, 0.8)) * sh)[..., None]
        img = np.where(bodies[..., None], body, bg)
        if self.hand_crops and rng.random() < o.crop_prob and obj.any():
            img, crop_alpha = self._paste_hand(rng, img, obj)
            cut = crop_alpha > 0.5
            obj &= ~cut
            hand |= cut
        img = self._color_augment(rng, img)
        if rng.random() < o.flip_prob:
            img, obj, hand = img[:, ::-1], obj[:, ::-1], hand[:, ::-1]
        return Composite(image=np.ascontiguousarray(img), mask=np.ascontiguousarray(obj),
                         hand=np.ascontiguousarray(hand))

    def batch(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` samples stacked: images (n, H, W, 3) uint8 and masks (n, H, W) bool."""
        s = [self.sample(rng) for _ in range(n)]
        return np.stack([c.image for c in s]), np.stack([c.mask for c in s])

    # ------------------------------------------------------------------ pieces
    def _background(self, rng: np.random.Generator) -> np.ndarray:
        import cv2

        w, h = self.options.size_wh
        src = self.backgrounds[int(rng.integers(len(self.backgrounds)))]
        H, W = src.shape[:2]
        aspect = w / h
        scale = rng.uniform(0.3, 1.0)
        ch = max(8, int(min(H, W / aspect) * scale))
        cw = max(8, int(ch * aspect))
        y0 = int(rng.integers(0, max(H - ch, 0) + 1))
        x0 = int(rng.integers(0, max(W - cw, 0) + 1))
        crop = src[y0:y0 + ch, x0:x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        return cv2.resize(np.ascontiguousarray(crop), (w, h), interpolation=cv2.INTER_AREA)

    def _paste_hand(self, rng: np.random.Generator, img: np.ndarray, obj: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        h, w = obj.shape
        crop = self.hand_crops[int(rng.integers(len(self.hand_crops)))]
        ys, xs = np.nonzero(obj)
        size = max(4, int(rng.uniform(0.4, 1.0) * max(np.ptp(ys) + 1, np.ptp(xs) + 1)))
        ch, cw = crop.shape[:2]
        s = size / max(ch, cw)
        crop = cv2.resize(crop, (max(1, int(cw * s)), max(1, int(ch * s))), interpolation=cv2.INTER_AREA)
        ch, cw = crop.shape[:2]
        k = int(rng.integers(len(ys)))
        y0, x0 = int(ys[k] - rng.integers(ch)), int(xs[k] - rng.integers(cw))
        alpha = np.zeros((h, w), np.float32)
        rgb = np.zeros((h, w, 3), np.float32)
        ya, yb, xa, xb = max(y0, 0), min(y0 + ch, h), max(x0, 0), min(x0 + cw, w)
        if ya >= yb or xa >= xb:
            return img, alpha
        part = crop[ya - y0:yb - y0, xa - x0:xb - x0]
        alpha[ya:yb, xa:xb] = part[..., 3] / 255.0
        rgb[ya:yb, xa:xb] = part[..., :3]
        return img * (1 - alpha[..., None]) + rgb * alpha[..., None], alpha

    def _color_augment(self, rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
        import cv2

        o = self.options
        j = o.color_jitter
        img = img * rng.uniform(1 - j, 1 + j) * rng.uniform(1 - j / 2, 1 + j / 2, 3)[None, None]
        mean = img.mean()
        img = (img - mean) * rng.uniform(1 - j, 1 + j) + mean
        img = 255.0 * (np.clip(img, 0, 255) / 255.0) ** rng.uniform(0.85, 1.15)
        if rng.random() < o.blur_prob:
            img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), rng.uniform(0.3, 0.9))
        img = img + rng.standard_normal(img.shape) * rng.uniform(*o.noise_sigma)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def hand_occluders(n_poses: int, seed: int, *, side: str = "right") -> list[TriMesh]:
    """``n_poses`` hand meshes of the hand model (``HandModel.build``) at random anatomical poses (wrist frame).

    Building the model takes ~10 s (bone-heat skinning weights); the poses are drawn with ``seed``.
    """
    from hmdo_geom.hand.model import HandModel

    model = HandModel.build(side)
    rng = np.random.default_rng(seed)
    meshes = []
    for _ in range(max(0, n_poses)):
        theta = model.sample_pose(rng)
        theta[:6] = 0.0  # the global pose is drawn per composite
        meshes.append(model.posed_mesh(theta))
    return meshes
