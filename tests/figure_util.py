"""Checks on matplotlib figures shared by the figure tests: labels that overlap, or reach past the edge."""

from __future__ import annotations

from itertools import combinations

import matplotlib.pyplot as plt


def _texts(fig: plt.Figure) -> list[tuple[str, object]]:
    """The visible, non-empty labels of every axes (ticks, axis labels, titles, offset texts) and the figure titles.

    The offset texts (a ``1e-3`` or ``+0.5`` above or beside an axis) are in because the
    figures place their titles at a fixed height, without matplotlib's lift over them.
    """
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    found = []
    for ax in fig.axes:
        items = [ax.xaxis.label, ax.yaxis.label, ax.title, ax._left_title, ax._right_title,
                 ax.xaxis.get_offset_text(), ax.yaxis.get_offset_text(),
                 *ax.get_xticklabels(), *ax.get_yticklabels()]
        lo_x, hi_x = sorted(ax.get_xlim())
        lo_y, hi_y = sorted(ax.get_ylim())
        for t in items:
            if not t.get_visible() or not t.get_text().strip():
                continue
            x, y = t.get_position()
            if t in ax.get_xticklabels() and not lo_x - 1e-12 * abs(lo_x) <= x <= hi_x + 1e-12 * abs(hi_x):
                continue  # outside the axis: matplotlib does not draw it
            if t in ax.get_yticklabels() and not lo_y - 1e-12 * abs(lo_y) <= y <= hi_y + 1e-12 * abs(hi_y):
                continue
            found.append((f"{ax.get_title()!r}: {t.get_text()!r}", t.get_window_extent(renderer)))
    for t in (fig._suptitle,):
        if t is not None and t.get_text():
            found.append((f"suptitle {t.get_text()!r}", t.get_window_extent(renderer)))
    return found


def assert_no_overlapping_labels(fig: plt.Figure, shrink: float = 1.0) -> None:
    """No two labels' bounding boxes intersect (by more than ``shrink`` pixels on each side)."""
    boxes = _texts(fig)
    clashes = []
    for (na, a), (nb, b) in combinations(boxes, 2):
        if (min(a.x1, b.x1) - max(a.x0, b.x0) > 2 * shrink) and (min(a.y1, b.y1) - max(a.y0, b.y0) > 2 * shrink):
            clashes.append(f"{na} / {nb}")
    assert not clashes, "overlapping labels: " + "; ".join(clashes[:5])




def assert_labels_inside(fig: plt.Figure) -> None:
    """Every label and legend lies within the figure: fixed margins clip nothing."""
    boxes = _texts(fig)
    renderer = fig.canvas.get_renderer()
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes)]
    boxes += [(f"legend {k}", leg.get_window_extent(renderer)) for k, leg in enumerate(legends) if leg is not None]
    edge = fig.bbox
    outside = [name for name, b in boxes
               if b.x0 < edge.x0 - 0.5 or b.y0 < edge.y0 - 0.5 or b.x1 > edge.x1 + 0.5 or b.y1 > edge.y1 + 0.5]
    assert not outside, "past the figure's edge: " + "; ".join(outside[:5])
