"""What the suite needs of one reconstructed sequence: its session, rig, template, masks, keypoints and options.

A sequence folder ``SEQ`` made by ``hmdo reconstruct`` records in ``SEQ/manifest.json`` the configuration it ran
with (``provenance.config``: the :class:`~hmdo_geom.pipeline.ReconstructOptions` of the run, the session and the
template folder), the inputs it hashed (the rig first) and, once complete, the masks and keypoint files its
stages used. :func:`sequence_context` reads them back, so that a re-run of one stage under other settings
(fewer views, other pose-search budgets, deformation terms switched off) starts from exactly what the pipeline
had. :func:`find_pairs` lists the sequences of an ``--out-root`` folder with their truth sessions.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from hmdo_geom.dataset import SequenceLayout
from hmdo_geom.fileio import read_json

log = logging.getLogger(__name__)

__all__ = ["SuitePair", "SequenceContext", "find_pairs", "sequence_context", "spread_views", "options_from_dict"]


@dataclass(frozen=True, kw_only=True)
class SuitePair:
    """One reconstructed sequence and the synthetic session it was made from.

    Attributes
    ----------
    seq : Path, the sequence folder SEQ (``hmdo reconstruct`` output)
    truth : Path, the synthetic session folder holding ``truth/``
    name : str, the row label (default: the sequence folder's name)
    """

    seq: Path
    truth: Path
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "seq", Path(self.seq))
        object.__setattr__(self, "truth", Path(self.truth))
        if not self.name:
            object.__setattr__(self, "name", self.seq.name)


def spread_views(rig, n: int, centre=(0.0, 0.0, 0.15)) -> list[int]:
    """Indices of ``n`` cameras spread around the workspace: farthest-point sampling of view directions.

    Parameters
    ----------
    rig : Rig
    n : int, cameras to pick (at most ``len(rig)``)
    centre : (3,) metres, the workspace centre the directions are seen from

    Returns
    -------
    sorted list of ``n`` camera indices, always including camera 0
    """
    if not 1 <= n <= len(rig):
        raise ValueError(f"spread_views: n: expected 1..{len(rig)} (the rig's cameras), got {n}")
    d = rig.centers - np.asarray(centre)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pick = [0]
    while len(pick) < n:
        cos = d @ d[pick].T
        pick.append(int(np.argmin(cos.max(axis=1))))
    return sorted(pick)


def options_from_dict(cls, d: dict | None, what: str = ""):
    """A dataclass of options rebuilt from its recorded JSON form (``asdict`` with enums as strings).

    Nested option dataclasses are rebuilt from their dicts, enum fields from their values, lists become
    tuples; keys the class does not know are left out with a warning (a record of an older version).
    """
    proto = cls()
    if d is None:
        return proto
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        log.warning("%s: recorded options %s unknown to %s; left out", what or cls.__name__, unknown[:4],
                    cls.__name__)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        v, cur = d[f.name], getattr(proto, f.name)
        if dataclasses.is_dataclass(cur) and isinstance(v, dict):
            v = options_from_dict(type(cur), v, f"{what}.{f.name}")
        elif isinstance(cur, Enum) and v is not None:
            v = type(cur)(v)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kw[f.name] = v
    return cls(**kw)


@dataclass(kw_only=True, eq=False)
class SequenceContext:
    """One sequence's inputs, as the pipeline had them.

    Attributes
    ----------
    pair : SuitePair
    manifest : dict, ``SEQ/manifest.json``
    config : dict, its ``provenance.config``
    session : Path, the capture session the pipeline read (the truth session when that one has moved)
    rig : Rig, the rig it used; rig_path : Path
    template_dir : Path; template : TriMesh (object frame)
    masks_dir : Path, the masks its pose and deformation stages read
    keypoints : Path, the ``kp2d.json`` its hand stage read
    frames : list of int, the frames it reconstructed
    fps : float, Hz
    doll, form : str or None, from the truth session's manifest
    """

    pair: SuitePair
    manifest: dict
    config: dict
    session: Path
    rig: object
    rig_path: Path
    template_dir: Path
    template: object
    masks_dir: Path
    keypoints: Path
    frames: list
    fps: float
    doll: str | None
    form: str | None

    def pose_options(self):
        """The pipeline's PoseSearchOptions (from the manifest)."""
        from hmdo_geom.objpose.estimate import PoseSearchOptions

        return options_from_dict(PoseSearchOptions, self.config.get("pose"), f"{self.pair.seq}: pose")

    def deform_options(self):
        """The pipeline's (DeformOptions, ContactOptions or None, voxel_mm) (from the manifest)."""
        from hmdo_geom.deform.contact import ContactOptions
        from hmdo_geom.deform.solver import DeformOptions

        d = self.config.get("deform") or {}
        deform = options_from_dict(DeformOptions, d.get("deform"), f"{self.pair.seq}: deform")
        contact = None if d.get("contact") is None else options_from_dict(ContactOptions, d["contact"],
                                                                           f"{self.pair.seq}: contact")
        return deform, contact, float(d.get("voxel_mm", 1.0))

    def seed(self) -> int:
        return int(self.config.get("seed", 0))


def _rig_path(manifest: dict, seq: Path, truth: Path) -> Path:
    """The rig the pipeline hashed (its first input that loads as a rig), else the truth's, with a warning."""
    from hmdo_geom.rig import load_rig

    for p in (manifest.get("provenance", {}).get("inputs") or {}):
        if str(p).endswith(".json") and Path(p).is_file() and Path(p).name not in ("manifest.json", "kp2d.json"):
            try:
                load_rig(p)
            except (ValueError, KeyError):
                continue
            return Path(p)
    fallback = truth / "truth" / "rig.json"
    log.warning("%s: the manifest names no readable rig; using %s", seq / "manifest.json", fallback)
    return fallback


def _session_labels(truth: Path) -> tuple[str | None, str | None]:
    man = truth / "manifest.json"
    if not man.is_file():
        return None, None
    m = read_json(man)
    cfg = (m.get("provenance") or {}).get("config") or {}
    return cfg.get("doll"), m.get("interaction") or cfg.get("form")


def sequence_context(pair: SuitePair) -> SequenceContext:
    """Read what the pipeline used for ``pair.seq`` (see the module docstring).

    Raises
    ------
    FileNotFoundError / ValueError naming the file: no manifest, an incomplete run, a truth session without
    ``truth/``, a masks or keypoint file that is gone.
    """
    from hmdo_geom.mesh.io import load_mesh
    from hmdo_geom.rig import load_rig

    seq, truth = pair.seq, pair.truth
    man_path = seq / "manifest.json"
    if not man_path.is_file():
        raise FileNotFoundError(f"{man_path}: no sequence manifest (expected a folder made by `hmdo reconstruct`)")
    man = read_json(man_path)
    if not man.get("complete"):
        raise ValueError(f"{man_path}: complete: the reconstruction did not finish (rerun `hmdo reconstruct`)")
    if not (truth / "truth").is_dir():
        raise FileNotFoundError(f"{truth / 'truth'}: no ground truth (the suite needs synthetic sessions)")
    cfg = (man.get("provenance") or {}).get("config") or {}
    session = Path(cfg["session"]) if cfg.get("session") and Path(cfg["session"]).is_dir() else truth
    template_dir = Path(cfg["template_dir"]) if cfg.get("template_dir") else None
    if template_dir is None or not (template_dir / "template.ply").is_file():
        raise FileNotFoundError(f"{man_path}: provenance.config.template_dir: {template_dir}/template.ply not found")
    masks = Path(man.get("masks") or SequenceLayout(seq).masks)
    if not masks.is_dir():
        raise FileNotFoundError(f"{masks}: the masks of {seq} are gone (manifest 'masks')")
    kp = Path(man.get("keypoints") or cfg.get("keypoints") or SequenceLayout(seq).keypoints)
    if not kp.is_file():
        raise FileNotFoundError(f"{kp}: the keypoints of {seq} are gone (manifest 'keypoints')")
    rig_path = _rig_path(man, seq, truth)
    a, b = man.get("frames") or [0, 0]
    fps = cfg.get("fps")
    if fps is None:
        sm = session / "manifest.json"
        fps = read_json(sm).get("fps", 110.0) if sm.is_file() else 110.0
    doll, form = _session_labels(truth)
    return SequenceContext(pair=pair, manifest=man, config=cfg, session=session, rig=load_rig(rig_path),
                           rig_path=rig_path, template_dir=template_dir,
                           template=load_mesh(template_dir / "template.ply"), masks_dir=masks, keypoints=kp,
                           frames=list(range(int(a), int(b))), fps=float(fps), doll=doll, form=form)


def find_pairs(root: str | os.PathLike, truth_root: str | os.PathLike | None = None) -> list[SuitePair]:
    """The sequences of a folder made by ``hmdo reconstruct S1 S2 … --out-root ROOT``, with their sessions.

    Each ``ROOT/<name>/manifest.json`` is a sequence; its session is ``truth_root/<name>`` when
    ``truth_root`` is given, else the session its manifest records (``provenance.config.session``).

    Raises
    ------
    FileNotFoundError / ValueError: ROOT is not a folder, holds no sequence, or a session is not found.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder (--suite expects the --out-root of `hmdo reconstruct`)")
    pairs = []
    for d in sorted(p for p in root.iterdir() if (p / "manifest.json").is_file()):
        if read_json(d / "manifest.json").get("stage") != "reconstruct":
            log.info("%s: not a reconstructed sequence (its manifest is not hmdo reconstruct's); skipped", d)
            continue
        if truth_root is not None:
            truth = Path(truth_root) / d.name
        else:
            session = ((read_json(d / "manifest.json").get("provenance") or {}).get("config") or {}).get("session")
            if not session:
                raise ValueError(f"{d / 'manifest.json'}: provenance.config.session: not recorded (pass --truth-root)")
            truth = Path(session)
        if not (truth / "truth").is_dir():
            raise FileNotFoundError(f"{truth / 'truth'}: no ground truth for sequence {d} (pass --truth-root)")
        pairs.append(SuitePair(seq=d, truth=truth))
    if not pairs:
        raise ValueError(f"{root}: no sequence folder (expected ROOT/<name>/manifest.json from "
                         "`hmdo reconstruct S1 S2 … --out-root ROOT`)")
    return pairs
