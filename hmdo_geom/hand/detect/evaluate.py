"""Scoring an image backend against labelled hands: detection rate, pixel error, PCK, handedness.

The reference size of a hand is ``max(w, h)`` of the tight box of its labelled keypoints (not the
dataset's ``bbox`` field, which some datasets pad); PCK@α counts keypoints within ``α · size``.
A label is *detected* when the backend returns a hand whose mean error over the labelled keypoints
is below ``match_factor · size`` (0.5 by default); of several, the closest is taken, whatever its
side, and its side is compared with the label's where the label has one.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from hmdo_geom.hand.detect.base import HandDetection, KeypointBackend
from hmdo_geom.hand.detect.file_backend import LabelledHand

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, eq=False)
class HandScore:
    """The backend against one labelled hand.

    Attributes
    ----------
    dataset : str
    image : str, file name
    label_hand : "right", "left" or None
    detected : bool
    detected_hand : side of the matched detection, or None
    error_px : (21,) float64, pixels, NaN for unlabelled keypoints or when not detected
    box_size : float, pixels, max(w, h) of the labelled keypoints' tight box
    n_detections : int, hands the backend returned for the image
    """

    dataset: str
    image: str
    label_hand: str | None
    detected: bool
    detected_hand: str | None
    error_px: np.ndarray
    box_size: float
    n_detections: int


def match_detection(label: LabelledHand, detections: Sequence[HandDetection], *, match_factor: float = 0.5
                    ) -> tuple[HandDetection | None, np.ndarray]:
    """(the closest detection or None, its (21,) pixel errors, NaN where unlabelled)."""
    best, best_err, best_mean = None, np.full(21, np.nan), np.inf
    vis = label.visible
    for det in detections:
        err = np.linalg.norm(det.points - label.points, axis=1)
        err[~vis] = np.nan
        ok = vis & np.isfinite(err)
        if not ok.any():
            continue
        m = float(err[ok].mean())
        if m < best_mean:
            best, best_err, best_mean = det, err, m
    if best is None or best_mean >= match_factor * label.box_size:
        return None, np.full(21, np.nan)
    return best, best_err


def score_labelled_hands(backend: KeypointBackend, labels: Iterable[LabelledHand], *, dataset: str,
                         match_factor: float = 0.5) -> list[HandScore]:
    """Run ``backend`` on each labelled image (each image once) and score every label."""
    from hmdo_geom.fileio import read_image

    cache: dict[str, list[HandDetection]] = {}
    out = []
    for lab in labels:
        key = str(lab.image)
        if key not in cache:
            cache[key] = backend.detect(read_image(lab.image))
        dets = cache[key]
        det, err = match_detection(lab, dets, match_factor=match_factor)
        out.append(HandScore(dataset=dataset, image=lab.image.name, label_hand=lab.hand, detected=det is not None,
                             detected_hand=None if det is None else det.hand, error_px=err, box_size=lab.box_size,
                             n_detections=len(dets)))
    return out


def summarise(scores: Sequence[HandScore], *, pck_alpha: float = 0.2) -> dict:
    """Detection rate, mean/median pixel error, mean error / box size, PCK@α and handedness accuracy.

    Errors and PCK are over the labelled keypoints of the detected hands; ``pck_all`` counts the
    keypoints of undetected hands as misses. ``sigma_rel_robust`` is the per-axis Gaussian std, relative
    to the box size, whose median radial error equals the measured one (median / 1.1774);
    ``rms_rel_per_axis`` the RMS-based one (outliers included); ``outlier_rate`` the fraction of
    keypoints farther than 3 ``sigma_rel_robust`` (a Gaussian alone puts 1.1% there).
    """
    n = len(scores)
    det = [s for s in scores if s.detected]
    errs = np.concatenate([s.error_px[np.isfinite(s.error_px)] for s in det]) if det else np.zeros(0)
    rel = np.concatenate([s.error_px[np.isfinite(s.error_px)] / s.box_size for s in det]) if det else np.zeros(0)
    n_all = int(sum(np.isfinite(s.error_px).sum() if s.detected else 21 for s in scores))
    sided = [s for s in det if s.label_hand is not None]
    # per-axis Gaussian std that would give the median radial error (Rayleigh: median = 1.1774 σ)
    sigma = float(np.median(rel)) / np.sqrt(2 * np.log(2)) if rel.size else float("nan")
    return {
        "n_hands": n,
        "n_detected": len(det),
        "detection_rate": len(det) / n if n else float("nan"),
        "n_keypoints": int(errs.size),
        "mean_error_px": float(errs.mean()) if errs.size else float("nan"),
        "median_error_px": float(np.median(errs)) if errs.size else float("nan"),
        "mean_box_px": float(np.mean([s.box_size for s in det])) if det else float("nan"),
        "mean_rel_error": float(rel.mean()) if rel.size else float("nan"),
        "median_rel_error": float(np.median(rel)) if rel.size else float("nan"),
        "sigma_rel_robust": sigma,
        "rms_rel_per_axis": float(np.sqrt(np.mean(rel ** 2) / 2)) if rel.size else float("nan"),
        "outlier_rate": float((rel > 3 * sigma).mean()) if rel.size else float("nan"),
        "pck_alpha": pck_alpha,
        "pck": float((rel < pck_alpha).mean()) if rel.size else float("nan"),
        "pck_all": float((rel < pck_alpha).sum() / n_all) if n_all else float("nan"),
        "n_sided": len(sided),
        "handedness_accuracy": (float(np.mean([s.detected_hand == s.label_hand for s in sided]))
                                if sided else float("nan")),
    }
