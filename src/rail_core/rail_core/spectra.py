"""Spectral estimation: Welch's averaged periodogram as the thesis uses it (Section 4.2.2:
Hamming window, sections overlapping by half, the mean of each section removed).

One job, one function: :func:`welch` gives what ``scipy.signal.welch(x, fs,
window='hamming', nperseg, noverlap, detrend='constant', scaling='density')`` gives (to
rounding; ``tests/test_spectra.py`` compares them), in numpy alone. The core uses it for the
track's PSD check, the bag analysis' weighted spectra and ``rail simulate``'s figures;
importing ``scipy.signal`` for it cost a command about a second of start-up (it pulls
``scipy.stats`` and more), on every ``rail evaluate`` and ``rail bag`` call.
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

__all__ = ['welch', 'hamming']


def hamming(n: int) -> np.ndarray:
    """The periodic Hamming window of ``n`` points (the DFT-even form spectral analysis
    uses: ``scipy.signal.get_window('hamming', n)``)."""
    if n == 1:                      # one point: no taper
        return np.ones(1)
    return 0.54 - 0.46 * np.cos(2.0 * np.pi * np.arange(n) / n)


def welch(x, fs: float, nperseg: int, noverlap: Optional[int] = None
          ) -> Tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of ``x`` (unit of ``x`` squared per unit of
    ``fs``) by Welch's method: sections of ``nperseg`` samples (fewer when ``x`` is
    shorter), ``noverlap`` (default half a section) shared between neighbours, each
    section's mean removed, Hamming-windowed, periodograms averaged.

    Returns ``(f, psd)``, ``f`` from 0 to ``fs / 2`` in steps of ``fs / nperseg``.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f'welch takes one signal (1-D), got shape {x.shape}')
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f'fs must be a positive number, got {fs!r}')
    nperseg = min(int(nperseg), x.size)
    if nperseg < 1:
        raise ValueError('welch needs at least one sample')
    noverlap = nperseg // 2 if noverlap is None else int(noverlap)
    if not 0 <= noverlap < nperseg:
        raise ValueError(f'noverlap must be in [0, nperseg), got {noverlap} for {nperseg}')
    step = nperseg - noverlap
    n_sections = (x.size - noverlap) // step
    start = step * np.arange(n_sections)
    sections = x[start[:, None] + np.arange(nperseg)[None, :]]
    sections = sections - sections.mean(axis=1, keepdims=True)
    w = hamming(nperseg)
    spectrum = np.fft.rfft(sections * w, axis=1)
    psd = (spectrum.real ** 2 + spectrum.imag ** 2).mean(axis=0) / (fs * np.dot(w, w))
    # one-sided: every bin but 0 (and Nyquist, for an even section) holds both halves
    psd[1:psd.size - (1 if nperseg % 2 == 0 else 0)] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs), psd
