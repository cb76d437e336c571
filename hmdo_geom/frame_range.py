"""The one frame-selection syntax of the command line: ``--frames a:b`` (half-open, either end optional).

:class:`FrameRange` is the selection, :func:`parse_frames` reads the flag's text. A core module (stages take a
``FrameRange`` or a list of frames; only the CLI parses text); ``hmdo_geom.cli`` adds the flag to a command.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

log = logging.getLogger("hmdo")

__all__ = ["FrameRange", "parse_frames"]


@dataclass(frozen=True)
class FrameRange:
    """The frames ``start <= f < stop`` of a ``--frames a:b`` flag (either end open: None).

    The one frame-selection syntax of every command that processes a range of a session's frames; a count of
    frames to make is ``--n-frames N`` instead.
    """

    start: int | None = None
    stop: int | None = None

    def __post_init__(self) -> None:
        if self.start is not None and self.start < 0:
            raise ValueError(f"--frames: expected a start >= 0, got {self}")
        if self.start is not None and self.stop is not None and self.stop <= self.start:
            raise ValueError(f"--frames: {self} selects no frame (b must exceed a)")

    def __contains__(self, frame: int) -> bool:
        return (self.start is None or frame >= self.start) and (self.stop is None or frame < self.stop)

    def __str__(self) -> str:
        return f"{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}"

    def select(self, frames) -> list[int]:
        """The frames of ``frames`` (any iterable of int) within the range, sorted; ValueError when none is."""
        frames = sorted(int(f) for f in frames)
        out = [f for f in frames if f in self]
        if not out:
            have = f"{frames[0]}..{frames[-1]}" if frames else "none"
            raise ValueError(f"--frames: {self} selects none of the available frames ({have})")
        return out


def parse_frames(text: str | None) -> FrameRange | None:
    """``--frames``: ``"a:b"`` (b excluded), ``"a:"``, ``":b"`` or ``"k"`` (one frame) → FrameRange; None → None.

    The inclusive ``"a-b"`` of earlier releases is read as ``a:b+1`` with a deprecation warning.
    """
    if text is None or not str(text).strip():
        return None
    spec = str(text).strip()
    try:
        if ":" in spec:
            a, b = spec.split(":", 1)
            return FrameRange(int(a) if a.strip() else None, int(b) if b.strip() else None)
        if "-" in spec.lstrip("-") and "," not in spec:
            a, b = spec.split("-", 1)
            log.warning("--frames %s: the inclusive a-b form is deprecated; write %d:%d", spec, int(a), int(b) + 1)
            return FrameRange(int(a), int(b) + 1)
        k = int(spec)
        return FrameRange(k, k + 1)
    except ValueError as exc:
        if str(exc).startswith("--frames"):
            raise
        raise ValueError(f"--frames: expected a:b (b excluded; either end may be omitted) or one index, "
                         f"got {spec!r}") from None
