"""rail_core.spectra.welch against scipy.signal.welch (the reference it replaces) and
against Parseval: a white sequence's PSD integrates to its variance."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from rail_core.spectra import hamming, welch


@pytest.mark.parametrize('n, nperseg, noverlap', [(8000, 1024, None), (8000, 1777, 500),
                                                  (999, 256, 0), (1000, 1000, None),
                                                  (300, 4096, None), (5, 4, 3)])
def test_welch_is_scipys_to_rounding(n, nperseg, noverlap):
    x = np.random.default_rng(n).normal(size=n) + 3.0          # a mean to remove
    f, p = welch(x, 250.0, nperseg, noverlap)
    fr, pr = signal.welch(x, fs=250.0, window='hamming', nperseg=min(nperseg, n),
                          noverlap=noverlap, detrend='constant', scaling='density')
    np.testing.assert_array_equal(f, fr)
    # the same sums in another order: a few ulps of the largest value
    np.testing.assert_allclose(p, pr, rtol=0, atol=64 * np.finfo(float).eps * pr.max())


def test_the_window_is_scipys_periodic_hamming():
    for n in (1, 2, 7, 64):
        np.testing.assert_allclose(hamming(n), signal.get_window('hamming', n),
                                   rtol=0, atol=4 * np.finfo(float).eps)


def test_a_white_sequence_integrates_to_its_variance():
    """Parseval: the one-sided density summed over the bins times the bin width is the
    variance; averaged over many sections the estimate's relative error is about
    1/sqrt(sections), so 5 standard errors bound it."""
    fs, n, nper = 1000.0, 2 ** 18, 1024
    x = np.random.default_rng(1).normal(scale=0.3, size=n)
    f, p = welch(x, fs, nper)
    var = p.sum() * (f[1] - f[0])
    sections = 2 * n // nper
    assert abs(var / x.var() - 1) < 5 / np.sqrt(sections)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match='1-D'):
        welch(np.zeros((3, 3)), 1.0, 2)
    with pytest.raises(ValueError, match='fs must be'):
        welch(np.zeros(10), 0.0, 4)
    with pytest.raises(ValueError, match='noverlap'):
        welch(np.zeros(10), 1.0, 4, 4)
