"""The browser test's eyes (bench/perf/web_viewer.py) on a synthetic screenshot: it finds the
viewport between Rerun's separator lines, places every panel of the dashboard by the layout's
shares, and calls a panel empty when its own colours are missing, whatever else is there
(a legend's coloured dots, another panel's colours, grey text)."""
import numpy as np
import pytest

from bench.loop.view import dashboard as db
from bench.perf import web_viewer as wv

H, W = 1000, 1600
SEP = (53, 52, 52)
BG = (13, 13, 13)


def _screen():
    img = np.zeros((H, W, 3), np.int16)
    img[:] = BG
    img[35, :] = SEP     # under the top bar
    img[971, :] = SEP    # above the time panel
    return img


def _draw_line(img, rect, color, width=2):
    y = (rect.y0 + rect.y1) // 2
    img[y:y + width, rect.x0:rect.x1] = color


def test_viewport_rows_are_the_separator_lines():
    assert wv.viewport_rows(_screen()) == (36, 971)
    with pytest.raises(ValueError, match="separators"):
        wv.viewport_rows(np.zeros((H, W, 3), np.int16))


def test_each_panel_needs_its_own_colours():
    lay = db.layout()
    panels = {p.key: p for p in db.all_panels()}
    colors = {k: db.colors(p) for k, p in panels.items()}
    img = _screen()
    rects = wv.panel_rects(img, lay, db.UPPER_SHARE, db.panel_share)
    assert set(rects) == set(panels)
    for k, r in rects.items():
        assert 36 <= r.y0 < r.y1 <= 971 and 0 <= r.x0 < r.x1 <= W, (k, r)
    empty = {"current", "lost", "run_alt"}
    for k, r in rects.items():
        if k in empty:
            continue
        _draw_line(img, r, (colors[k] or [(240, 60, 80)])[0])
    # decoys in the panels left empty: a legend dot (left of the data area) and grey text in
    # "current", another series' colour (truth blue) in the altitude panel
    cur = rects["current"]
    img[cur.y0 + 5:cur.y0 + 12, cur.x0 - 60:cur.x0 - 53] = colors["current"][0]
    _draw_line(img, cur, (128, 128, 128))
    _draw_line(img, rects["run_alt"], (80, 200, 255), width=1)  # truth blue, not altitude green
    counts = wv.panel_data(img, rects, colors)
    got_empty = {k for k, v in counts.items() if v < wv.MIN_DATA_PX}
    assert got_empty == empty, counts


def test_colour_match_tolerates_antialiasing_only():
    region = np.array([[[250, 220, 60], [230, 200, 50], [200, 120, 255]]], np.int16)
    assert wv.color_pixels(region, [(250, 220, 60)]) == 2
    assert wv.saturated_pixels(np.array([[[128, 128, 128], [134, 207, 177]]])) == 1
