"""Plots in a terminal: line charts drawn with Braille dots (2 x 4 per character cell), as a
rich renderable that fills the region it is given (so it follows the terminal's size)."""

from __future__ import annotations

import math

import numpy as np
from rich.text import Text

# dot (column, row) inside a cell -> bit of U+2800..U+28FF
_BITS = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))
GUTTER = 9  # y-axis labels


def fmt_tick(v: float, log: bool) -> str:
    if log:
        v = 10.0 ** v
    if v == 0 or not math.isfinite(v):
        return "0"
    a = abs(v)
    if a >= 1000 or a < 0.01:
        return f"{v:.1e}"
    return f"{v:.3g}"


def _line(x0, y0, x1, y1):
    """Integer points from (x0, y0) to (x1, y1) (Bresenham)."""
    dx, dy = abs(x1 - x0), -abs(y1 - y0)
    sx, sy = (1 if x0 < x1 else -1), (1 if y0 < y1 else -1)
    err = dx + dy
    while True:
        yield x0, y0
        if x0 == x1 and y0 == y1:
            return
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x0 += sx
        if e2 <= dx:
            err += dx
            y0 += sy


def render_lines(series, width: int, height: int, log: bool = False, x_label: str = "s") -> list:
    """``series``: [(label, x, y, style)]. Returns ``height`` rich Text lines of ``width`` cells:
    ``height - 1`` rows of plot with y labels, then the x axis and the legend."""
    plot_w, plot_h = max(width - GUTTER, 4), max(height - 1, 2)
    prepared = []
    for label, x, y, style in series:
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        ok = np.isfinite(x) & np.isfinite(y)
        if log:
            ok &= y > 0
        x, y = x[ok], y[ok]
        prepared.append((label, x, np.log10(y) if log else y, style))
    xs = [p[1] for p in prepared if p[1].size]
    ys = [p[2] for p in prepared if p[2].size]
    lines = []
    if not xs:
        lines = [Text(" " * GUTTER + "(no data yet)".ljust(plot_w)[:plot_w])] + [Text("")] * (plot_h - 1)
        lines.append(_legend(prepared, width))
        return lines
    x_lo, x_hi = min(float(a.min()) for a in xs), max(float(a.max()) for a in xs)
    y_lo, y_hi = min(float(a.min()) for a in ys), max(float(a.max()) for a in ys)
    if x_hi <= x_lo:
        x_hi = x_lo + 1.0
    if y_hi - y_lo < 1e-12 * max(1.0, abs(y_hi)):
        pad = 0.5 if log else max(abs(y_hi) * 0.05, 1e-9)
        y_lo, y_hi = y_lo - pad, y_hi + pad
    dots_w, dots_h = plot_w * 2, plot_h * 4
    bits = np.zeros((plot_h, plot_w), dtype=np.int32)
    owner = np.full((plot_h, plot_w), -1, dtype=np.int32)
    for k, (_, x, y, _) in enumerate(prepared):
        if not x.size:
            continue
        px = np.clip(np.round((x - x_lo) / (x_hi - x_lo) * (dots_w - 1)).astype(int), 0, dots_w - 1)
        py = np.clip(np.round((y_hi - y) / (y_hi - y_lo) * (dots_h - 1)).astype(int), 0, dots_h - 1)
        pts = list(zip(px.tolist(), py.tolist()))
        path = pts[:1]
        for (a, b), (c, d) in zip(pts, pts[1:]):
            path.extend(list(_line(a, b, c, d))[1:])
        for dx, dy in path:
            r, cidx = dy // 4, dx // 2
            bits[r, cidx] |= _BITS[dx % 2][dy % 4]
            owner[r, cidx] = k
    for r in range(plot_h):
        if r == 0:
            lab = fmt_tick(y_hi, log)
        elif r == plot_h - 1:
            lab = fmt_tick(y_lo, log)
        elif r == plot_h // 2 and plot_h >= 5:
            lab = fmt_tick(0.5 * (y_lo + y_hi), log)
        else:
            lab = ""
        t = Text(lab.rjust(GUTTER - 1)[: GUTTER - 1] + "┤", style="dim")
        for c in range(plot_w):
            b = int(bits[r, c])
            k = int(owner[r, c])
            t.append(chr(0x2800 + b) if b else " ", style=prepared[k][3] if k >= 0 else None)
        lines.append(t)
    axis = f"{fmt_tick(x_lo, False)} … {fmt_tick(x_hi, False)} {x_label}"
    leg = _legend(prepared, width - len(axis) - GUTTER - 2)
    lines.append(Text(" " * GUTTER + axis + "  ", style="dim") + leg)
    return lines


def _legend(prepared, width: int) -> Text:
    t = Text()
    for label, _, _, style in prepared:
        t.append("━ ", style=style)
        t.append(label + "  ")
    t.truncate(max(width, 0))
    return t


class TextPlot:
    """A titled plot that takes the whole region rich gives it."""

    def __init__(self, title: str, series, log: bool = False, x_label: str = "s"):
        self.title, self.series, self.log, self.x_label = title, series, log, x_label

    def __rich_console__(self, console, options):
        width = options.max_width
        height = options.height or 8
        yield Text(self.title, style="bold")
        yield from render_lines(self.series, width, max(height - 1, 3), self.log, self.x_label)
