"""Calibration boards (``board.json``, CONVENTIONS.md): ChArUco and chessboard definitions, their
corner coordinates, OpenCV board objects, and the pose of a board lying on the table.

Defined in the library itself (not in :mod:`calibration`) because the synthetic studio renders board
sessions from them; :mod:`calibration.boards` re-exports every name and adds the printable PNG.

Board frame: origin at the board's top-left outer corner as printed, x along the columns (right),
y along the rows (down), z into the board (the printed face looks along −z), metres. Corner ids are
OpenCV's: inner chessboard corners row by row, x fastest, ``(cols − 1) × (rows − 1)`` of them.

Two-sided boards (``two_sided``, ChArUco only): the back of the board carries the front's mirror image,
laid so that every back point lies straight behind the same front point, as if the board were
transparent — the front texture at (x, y) is seen at (x, y, thickness) from behind. Its corners get ids
``n_corners + k``: back corner ``n_corners + k`` is front corner k pushed through the board,

    front corner k :  (x_k, y_k, 0)           printed face looks along −z
    back corner k  :  (x_k, y_k, thickness)   printed face looks along +z

A camera behind the board sees the pattern mirrored (its image x runs along the board's −x), so OpenCV
decodes it only in the horizontally flipped image (:func:`calibration.detect.detect_board`). In the back
page as printed and read from its own side, corner k sits at the mirrored x, ``width − x_k``
(:meth:`Board.texture` with ``face="back"`` is ``np.fliplr`` of the front).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from hmdo_geom.fileio import read_json, write_json

Pose = tuple[np.ndarray, np.ndarray]

__all__ = ["Board", "BoardFace", "BoardType", "DEFAULT_THICKNESS_M", "board_from_dict", "load_board", "save_board",
           "world_from_ground_board"]

_DICTS = ("DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000", "DICT_5X5_50", "DICT_5X5_100",
          "DICT_5X5_250", "DICT_5X5_1000", "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
          "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL")


#: thickness of a two-sided board when board.json does not give one (two prints on 3 mm foam board), metres
DEFAULT_THICKNESS_M = 0.003


class BoardFace(StrEnum):
    """The printed side of a board a view shows."""

    FRONT = "front"
    BACK = "back"


class BoardType(StrEnum):
    """The kind of calibration target."""

    CHARUCO = "charuco"
    CHESSBOARD = "chessboard"


@dataclass(frozen=True, kw_only=True)
class Board:
    """A planar calibration target.

    Attributes
    ----------
    type : BoardType
    squares_xy : (cols, rows) number of squares
    square_size : float, metres
    marker_size : float, metres (ChArUco only; 0 for a chessboard)
    dictionary : str, ArUco dictionary name (ChArUco only)
    legacy_pattern : bool, OpenCV < 4.6 ChArUco layout (boards with an even number of rows)
    inverted : bool, white-on-black print
    two_sided : bool, the back carries the front's mirror image (ChArUco only; module docstring)
    thickness : float, metres between the front and back prints (two-sided boards only)
    """

    type: BoardType = BoardType.CHARUCO
    squares_xy: tuple[int, int] = (7, 5)
    square_size: float = 0.04
    marker_size: float = 0.03
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False
    inverted: bool = False
    two_sided: bool = False
    thickness: float = DEFAULT_THICKNESS_M

    def __post_init__(self) -> None:
        object.__setattr__(self, "type", BoardType(self.type))
        object.__setattr__(self, "squares_xy", tuple(int(v) for v in self.squares_xy))
        cols, rows = self.squares_xy
        if cols < 3 or rows < 3:
            raise ValueError(f"board squares_xy: expected at least 3×3 squares, got {self.squares_xy}")
        if not self.square_size > 0:
            raise ValueError(f"board square_size: expected a positive length in metres, got {self.square_size}")
        self._check_two_sided()
        if self.type is BoardType.CHARUCO:
            if not 0 < self.marker_size < self.square_size:
                raise ValueError(f"board marker_size: expected 0 < marker_size < square_size ({self.square_size}),"
                                 f" got {self.marker_size}")
            if self.dictionary not in _DICTS:
                raise ValueError(f"board dictionary: expected one of {', '.join(_DICTS)}, got {self.dictionary!r}")
            import cv2

            n_markers = (cols * rows) // 2
            dict_size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
            if n_markers > dict_size:
                raise ValueError(f"board dictionary: {self.dictionary} has {dict_size} markers, a {cols}×{rows} "
                                 f"ChArUco board needs {n_markers}")

    def _check_two_sided(self) -> None:
        if not isinstance(self.two_sided, bool):
            raise ValueError(f"board two_sided: expected true or false, got {self.two_sided!r}")
        if isinstance(self.thickness, bool) or not isinstance(self.thickness, int | float) \
                or not 0 <= self.thickness < 0.1:
            raise ValueError(f"board thickness: expected a length in metres, 0 <= thickness < 0.1, "
                             f"got {self.thickness!r}")
        if self.two_sided and self.type is not BoardType.CHARUCO:
            raise ValueError(f"board two_sided: expected a ChArUco board (a chessboard's faces cannot be told "
                             f"apart), got type {self.type}")

    # -- geometry ---------------------------------------------------------------------------------
    @property
    def inner_xy(self) -> tuple[int, int]:
        """(cols − 1, rows − 1) inner corners (OpenCV's ``patternSize``)."""
        return self.squares_xy[0] - 1, self.squares_xy[1] - 1

    @property
    def n_corners(self) -> int:
        """Inner corners of one face."""
        return self.inner_xy[0] * self.inner_xy[1]

    @property
    def n_corner_ids(self) -> int:
        """Corner ids of the board: ``n_corners``, twice that for a two-sided board (back ids follow)."""
        return self.n_corners * (2 if self.two_sided else 1)

    @property
    def faces(self) -> tuple[BoardFace, ...]:
        return (BoardFace.FRONT, BoardFace.BACK) if self.two_sided else (BoardFace.FRONT,)

    def face_ids(self, ids: np.ndarray, face: BoardFace | str) -> np.ndarray:
        """Corner ids of one face: front ids (0 … n_corners − 1) to ``face``'s, (N,) int64."""
        if BoardFace(face) is BoardFace.BACK and not self.two_sided:
            raise ValueError("face 'back': the board is not two-sided (board.json two_sided: false)")
        return np.asarray(ids, np.int64) % self.n_corners + (self.n_corners if BoardFace(face) is BoardFace.BACK
                                                            else 0)

    def front_ids(self, ids: np.ndarray) -> np.ndarray:
        """(N,) int64: the front corner each id (of either face) stands behind (its position in the pattern)."""
        return np.asarray(ids, np.int64) % self.n_corners

    def face_of(self, ids: np.ndarray) -> np.ndarray:
        """(N,) bool: True for back-face ids."""
        return np.asarray(ids, np.int64) >= self.n_corners

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the squared area, metres."""
        return self.squares_xy[0] * self.square_size, self.squares_xy[1] * self.square_size

    def corner_points(self) -> np.ndarray:
        """(n_corner_ids, 3) float64 corner positions in the board frame, metres, indexed by corner id.

        Front corner k at ``((k mod nx + 1) s, (k div nx + 1) s, 0)``; on a two-sided board back corner
        ``n_corners + k`` straight behind it at z = ``thickness`` (module docstring).
        """
        nx, ny = self.inner_xy
        i = np.arange(nx * ny)
        s = self.square_size
        front = np.stack([(i % nx + 1) * s, (i // nx + 1) * s, np.zeros(len(i))], axis=1)
        if not self.two_sided:
            return front
        return np.vstack([front, front + np.array([0.0, 0.0, self.thickness])])

    def known_lengths(self) -> list[tuple[int, int, float]]:
        """Pairs of corner ids with their true distance (metres): each face's two edges and diagonal."""
        nx, ny = self.inner_xy
        p = self.corner_points()
        pairs = [(0, nx - 1), (0, (ny - 1) * nx), (0, nx * ny - 1)]
        pairs += [(a + self.n_corners, b + self.n_corners) for a, b in pairs] if self.two_sided else []
        return [(a, b, float(np.linalg.norm(p[a] - p[b]))) for a, b in pairs]

    def cv_board(self):
        """The OpenCV ``CharucoBoard`` (ChArUco only)."""
        import cv2

        if self.type is not BoardType.CHARUCO:
            raise ValueError(f"board type {self.type}: no ArUco board object for a chessboard")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard(self.squares_xy, self.square_size, self.marker_size, d)
        b.setLegacyPattern(bool(self.legacy_pattern))
        return b

    # -- images -----------------------------------------------------------------------------------
    def texture(self, px_per_square: int = 100, margin_squares: float = 0.5,
                face: BoardFace | str = BoardFace.FRONT) -> tuple[np.ndarray, float]:
        """Board image for rendering or printing: (H, W) uint8 and the metres-per-pixel scale.

        The front image's pixel (0, 0) centre is at board coordinates ``(-margin + m/2, -margin + m/2)``
        with ``m`` metres per pixel and margin ``margin_squares`` squares of white border. ``face="back"``
        gives the back page as printed: the front mirrored left–right (``np.fliplr``).
        """
        img, mpx = self._front_texture(px_per_square, margin_squares)
        if BoardFace(face) is BoardFace.BACK:
            if not self.two_sided:
                raise ValueError("face 'back': the board is not two-sided (board.json two_sided: false)")
            img = np.ascontiguousarray(img[:, ::-1])
        return img, mpx

    def _front_texture(self, px_per_square: int, margin_squares: float) -> tuple[np.ndarray, float]:
        cols, rows = self.squares_xy
        mpx = self.square_size / px_per_square
        margin = int(round(margin_squares * px_per_square))
        w, h = cols * px_per_square, rows * px_per_square
        if self.type is BoardType.CHARUCO:
            img = self.cv_board().generateImage((w, h), marginSize=0, borderBits=1)
        else:
            yy, xx = np.mgrid[0:h, 0:w]
            img = np.where(((xx // px_per_square) + (yy // px_per_square)) % 2 == 0, 0, 255).astype(np.uint8)
        img = np.pad(img, margin, constant_values=255)
        if self.inverted:
            img = 255 - img
        return np.ascontiguousarray(img), mpx

    def to_dict(self) -> dict:
        d = asdict(self)
        d["type"] = str(self.type)
        d["squares_xy"] = list(self.squares_xy)
        if self.type is BoardType.CHESSBOARD:
            for k in ("marker_size", "dictionary", "legacy_pattern"):
                d.pop(k)
        if not self.two_sided:  # one-sided boards keep the board.json they always had
            d.pop("two_sided")
            d.pop("thickness")
        return d


def board_from_dict(d: dict, source: str = "board.json") -> Board:
    """Validate a ``board.json`` object; errors name ``source`` and the field."""
    if not isinstance(d, dict):
        raise ValueError(f"{source}: expected a JSON object, got {type(d).__name__}")
    kind = d.get("type")
    if kind not in tuple(BoardType):
        raise ValueError(f"{source}: type: expected 'charuco' or 'chessboard', got {kind!r}")
    for key in ("squares_xy", "square_size") + (("marker_size", "dictionary") if kind == "charuco" else ()):
        if key not in d:
            raise ValueError(f"{source}: {key}: missing field")
    sq = d["squares_xy"]
    if not (isinstance(sq, list) and len(sq) == 2 and all(isinstance(v, int) for v in sq)):
        raise ValueError(f"{source}: squares_xy: expected [cols, rows] integers, got {sq!r}")
    known = {"type", "squares_xy", "square_size", "marker_size", "dictionary", "legacy_pattern", "inverted",
             "two_sided", "thickness"}
    extra = sorted(set(d) - known)
    if extra:
        raise ValueError(f"{source}: unknown fields {extra}; expected {sorted(known)}")
    if "two_sided" in d and not isinstance(d["two_sided"], bool):
        raise ValueError(f"{source}: two_sided: expected true or false, got {d['two_sided']!r}")
    if "thickness" in d and not d.get("two_sided", False):
        raise ValueError(f"{source}: thickness: only for a two-sided board; expected \"two_sided\": true beside it")
    try:
        return Board(**{k: v for k, v in d.items() if k in known})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: {exc}") from None


def load_board(path: str | os.PathLike) -> Board:
    """Read and validate a ``board.json`` (errors name the file and the field)."""
    return board_from_dict(read_json(path), source=str(path))


def save_board(path: str | os.PathLike, board: Board) -> Path:
    """Write ``board`` as ``board.json`` (atomically); returns the path."""
    return write_json(path, board.to_dict())


def world_from_ground_board(board) -> Pose:
    """world_from_board of a board lying face up on the table, centred on the world origin.

    The "ground board" shot of a calibration take fixes the world of CONVENTIONS.md
    (:mod:`calibration.world`): origin at the centre of the board's squared area on the table top, x along
    the board's columns, z up out of the printed face (the board's −z), y = z × x (the board's −y).

    Parameters
    ----------
    board : Board (or anything with ``size_m`` = (width, height) of the squares, metres)

    Returns
    -------
    (R (3, 3), t (3,)) float64, metres
    """
    w, h = board.size_m
    R = np.diag([1.0, -1.0, -1.0])  # board x → world x, board z (into the print) → world −z
    t = -R @ np.array([w / 2.0, h / 2.0, 0.0])
    return R, t
