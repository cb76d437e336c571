"""Calibration boards (``board.json``, CONVENTIONS.md) and a printable PNG of one.

The board itself (:class:`Board`, :class:`BoardType`, ``board.json`` I/O) lives in :mod:`hmdo_geom.board`,
which the synthetic studio uses too; its names are re-exported here, so ``from calibration.boards import
Board`` keeps working.

Board frame: origin at the board's top-left outer corner as printed, x along the columns (right),
y along the rows (down), z into the board (the printed face looks along −z), metres. Corner ids are
OpenCV's: inner chessboard corners row by row, x fastest, ``(cols − 1) × (rows − 1)`` of them; a
two-sided board's back corners follow (:mod:`hmdo_geom.board` has the geometry).
"""

from __future__ import annotations

import numpy as np

from hmdo_geom.board import Board, BoardFace, BoardType, board_from_dict, load_board, save_board

__all__ = ["Board", "BoardFace", "BoardType", "board_from_dict", "load_board", "printable_board", "save_board"]


def printable_board(board: Board, dpi: float = 300.0, face: BoardFace | str = BoardFace.FRONT) -> np.ndarray:
    """A print-ready (H, W) uint8 image at ``dpi`` with the board definition and true size written under it.

    Print at 100 % scale; measure a square and compare with the caption. ``face="back"`` (two-sided
    boards) is the back page: the front mirrored left–right, to be glued on the back with its top edge
    along the front's top edge and its squares straight behind the front's (turn the board about its
    vertical axis to glue it).
    """
    import cv2

    if dpi < 50:
        raise ValueError(f"dpi: expected at least 50, got {dpi}")
    px_per_square = int(round(board.square_size / 0.0254 * dpi))
    img, _ = board.texture(px_per_square=px_per_square, margin_squares=0.5, face=face)
    w_mm, h_mm = (1000 * v for v in board.size_m)
    lines = [f"{board.type} {board.squares_xy[0]}x{board.squares_xy[1]} squares, square {1000 * board.square_size:g} mm"
             + (f", marker {1000 * board.marker_size:g} mm, {board.dictionary}"
                + (", legacy" if board.legacy_pattern else "") if board.type is BoardType.CHARUCO else ""),
             f"board {w_mm:g} x {h_mm:g} mm at {dpi:g} dpi: print at 100% scale"]
    back = BoardFace(face) is BoardFace.BACK
    if board.two_sided:
        lines.append(f"two-sided, {1000 * board.thickness:g} mm thick: " + (
            "BACK page (mirrored): glue behind the front, top edges together, squares aligned" if back
            else "FRONT page"))
    scale = max(0.4, img.shape[1] / 1800)
    line_h = int(40 * scale)
    caption = np.full((line_h * (len(lines) + 1), img.shape[1]), 255, np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(caption, text, (int(20 * scale), line_h * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale, 0,
                    max(1, int(2 * scale)), cv2.LINE_AA)
    return np.vstack([img, caption])
