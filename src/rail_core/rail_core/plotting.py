"""The figures of rail_core, drawn one way.

A figure is a list of :class:`Panel` (one axes each: curves, histograms, horizontal
reference lines, a shaded band, title and labels with units); :func:`figure` lays them out
on a grid, applies the common style (size per panel, grid, font sizes, legend) and writes
a PNG with the Agg backend at :data:`DPI`, closing the figure.  :func:`bode_panels` gives
the magnitude and phase panels of a Bode plot.

The modules that draw figures describe them here: the Bode overlays of the reductions
(:func:`rail_core.reduction.plot_bode_overlays`, thesis Figures 8.5-8.15), the gain plots
of the coupling analysis (:func:`rail_core.coupling.plot_gains`, Figures 7.1-7.6), the
validity figures (:func:`rail_core.model.validity.plot_validity`, Figures 6.1-6.11) and the
run-report figures of :mod:`rail_core.bag.analysis`.

matplotlib is imported inside :func:`figure` only, so importing this module (and every
module that plots) does not load it.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ['DPI', 'Curve', 'Hist', 'Panel', 'figure', 'bode_panels', 'FREQUENCY_LABEL']

#: Resolution of every PNG (dots per inch).
DPI = 110
#: Width of a one-column figure, and of one panel in a figure with several columns (in).
WIDTH_IN = 7.5
PANEL_WIDTH_IN = 4.6
#: Height of one row of panels (in).
ROW_HEIGHT_IN = 3.0
TITLE_SIZE = 9
LABEL_SIZE = 9
LEGEND_SIZE = 7
NOTE_SIZE = 7
#: Shaded frequency band (evaluation band, self-consistent band).
BAND_STYLE = dict(color='0.93', zorder=0)
FREQUENCY_LABEL = 'frequency (Hz)'


@dataclasses.dataclass
class Curve:
    """A line ``y(x)``; ``style`` holds matplotlib line options (``lw``, ``ls``, ``color``)."""

    x: np.ndarray
    y: np.ndarray
    label: str | None = None
    style: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Hist:
    """A normalised histogram (probability density) of ``data``."""

    data: np.ndarray
    label: str | None = None
    bins: int = 50
    alpha: float = 0.6


@dataclasses.dataclass
class Panel:
    """One axes: curves and histograms, reference lines, a shaded band, labels.

    ``hlines`` are ``(y, label, style)``; ``band`` is an x range ``(lo, hi)`` shaded in
    :data:`BAND_STYLE`; ``legend`` holds extra legend options (``None``: no legend).
    """

    curves: Sequence = ()
    title: str = ''
    xlabel: str = ''
    ylabel: str = ''
    xscale: str = 'log'
    yscale: str = 'log'
    hlines: Sequence = ()
    band: tuple | None = None
    band_label: str | None = None
    xlim: tuple | None = None
    ylim: tuple | None = None
    legend: dict | None = dataclasses.field(default_factory=dict)


def _draw(ax, panel: Panel) -> None:
    for c in panel.curves:
        if isinstance(c, Hist):
            ax.hist(c.data, bins=c.bins, alpha=c.alpha, density=True, label=c.label)
        else:
            ax.plot(c.x, c.y, label=c.label, **c.style)
    for y, label, style in panel.hlines:
        ax.axhline(y, label=label, **style)
    if panel.band is not None:
        ax.axvspan(panel.band[0], panel.band[1], label=panel.band_label, **BAND_STYLE)
    ax.set_xscale(panel.xscale)
    ax.set_yscale(panel.yscale)
    if panel.xlim is not None:
        ax.set_xlim(*panel.xlim)
    if panel.ylim is not None:
        ax.set_ylim(*panel.ylim)
    ax.grid(True, which='both', alpha=0.3)
    if panel.title:
        ax.set_title(panel.title, fontsize=TITLE_SIZE)
    if panel.xlabel:
        ax.set_xlabel(panel.xlabel, fontsize=LABEL_SIZE)
    if panel.ylabel:
        ax.set_ylabel(panel.ylabel, fontsize=LABEL_SIZE)
    if panel.legend is not None and ax.get_legend_handles_labels()[0]:
        ax.legend(**dict(dict(fontsize=LEGEND_SIZE), **panel.legend))


def figure(path, panels: Sequence[Panel | None], *, ncols: int = 1, sharex: bool = False,
           width: float | None = None, row_height: float = ROW_HEIGHT_IN,
           title: str | None = None, supxlabel: str | None = None,
           supylabel: str | None = None, footnote: str | None = None) -> Path:
    """Draw ``panels`` row by row on an ``ncols``-column grid and write the PNG ``path``.

    ``None`` entries leave their grid cell empty.  The width is :data:`WIDTH_IN` for one
    column and :data:`PANEL_WIDTH_IN` per column otherwise (``width`` overrides), the
    height ``row_height`` per row.  Returns ``path`` (its directory is created).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    panels = list(panels)
    nrows = max(1, -(-len(panels) // ncols))
    if width is None:
        width = WIDTH_IN if ncols == 1 else PANEL_WIDTH_IN * ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, row_height * nrows),
                             sharex=sharex, squeeze=False)
    cells = list(axes.flat)
    for ax, panel in zip(cells, panels):
        if panel is None:
            ax.set_visible(False)
        else:
            _draw(ax, panel)
    for ax in cells[len(panels):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=TITLE_SIZE + 1)
    if supxlabel:
        fig.supxlabel(supxlabel, fontsize=LABEL_SIZE)
    if supylabel:
        fig.supylabel(supylabel, fontsize=LABEL_SIZE)
    if footnote:
        fig.text(0.01, 0.005, footnote, fontsize=NOTE_SIZE)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def bode_panels(f: np.ndarray, curves: Sequence[tuple[str, np.ndarray, dict]], *,
                title: str = '', magnitude_label: str = '|G|',
                band: tuple | None = None) -> list[Panel]:
    """Magnitude (log-log) and unwrapped phase (deg) panels of the responses ``curves``
    ``(label, h, style)`` on the frequency grid ``f`` (Hz); the legend is on the
    magnitude panel, the frequency label on the phase panel."""
    mag = [Curve(f, np.maximum(np.abs(h), 1e-300), label, style) for label, h, style in curves]
    phase = [Curve(f, np.degrees(np.unwrap(np.angle(h))), None, style)
             for _, h, style in curves]
    return [Panel(mag, title=title, ylabel=magnitude_label, band=band),
            Panel(phase, xlabel=FREQUENCY_LABEL, ylabel='phase (deg)', yscale='linear',
                  band=band, legend=None)]
