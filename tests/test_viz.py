"""Contact-sheet labels: drawn once, inside the box the text itself occupies."""

import cv2
import numpy as np

from hmdo_geom.viz import contact_sheet


def test_contact_sheet_label_stays_within_its_text_box():
    label = "cam_1 frame 3"
    grey = np.full((240, 320, 3), 120, np.uint8)
    sheet = contact_sheet([grey], [label], thumb_width=320, pad=4)
    changed = np.any(sheet[4:4 + 240, 4:4 + 320] != 120, axis=2)
    ys, xs = np.nonzero(changed)
    (w, h), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    # the label starts at (6, 18) inside the tile; a box of 3 px margin around the text is all it may touch
    assert xs.min() >= 6 - 3 and xs.max() <= 6 + w + 3
    assert ys.min() >= 18 - h - 3 and ys.max() <= 18 + base + 1
    # and it is legible: white glyph pixels on the dark box
    tile = sheet[4:4 + 240, 4:4 + 320]
    assert (tile[changed] > 200).all(axis=1).sum() > 20
