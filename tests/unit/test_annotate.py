"""services/monitor/annotate.py: a track's label stays readable inside the frame."""

from __future__ import annotations

import numpy as np

from services.monitor.annotate import OVERLAY_BAR_PX, annotate, color_for, label_origin
from tests import samples


def track(track_id, box):
    return samples.track(track_id, box, hits=1)


def test_label_goes_inside_a_box_that_starts_under_the_bar():
    assert label_origin((100, 200, 150, 300), 60, 10, 640, OVERLAY_BAR_PX) == (100, 184)  # above
    assert label_origin((100, 30, 150, 300), 60, 10, 640, OVERLAY_BAR_PX) == (100, 30)  # inside
    assert label_origin((100, 2, 150, 300), 60, 10, 640, OVERLAY_BAR_PX) == (100, OVERLAY_BAR_PX)
    assert label_origin((630, 50, 639, 90), 60, 10, 640, 0) == (576, 34)  # not past the right edge


def test_drawn_label_tab_is_below_the_overlay_bar():
    image = np.full((240, 320, 3), 128, np.uint8)
    out = annotate(image, tracks=[track(7, (40, 3, 140, 200))], overlay="fps 30")
    tab = np.all(out == color_for(7), axis=2)
    rows = np.nonzero(tab[:, 60:120].any(axis=1))[0]
    assert rows.min() >= OVERLAY_BAR_PX  # nothing of the tab hides under the bar
    assert tab[OVERLAY_BAR_PX + 2, 60:100].all()  # the tab starts right below it
