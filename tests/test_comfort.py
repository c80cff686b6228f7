"""Tests for rail_core.comfort (thesis Section 2.3) and ``rail comfort``.

Analytic references: the thesis polynomials eq. 2.2-2.5 written out again here, the
design-goal weighting factors of ISO 8041-1:2017 Annex B (4 significant figures, true
one-third-octave band centres 10^(n/10) Hz; transcription in jmrplens/phonometry
tests/reference_data/vibration.py), Sperling's closed-form B(f), and sinusoids whose
weighted r.m.s., crest factor and ride indices are known in closed form.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.linalg as sla

from rail_core import comfort
from rail_core.cli import main

FS = 1000.0
W = 2 * math.pi


def _tone(freq, amp=1.0, duration=20.0, fs=FS, phase=0.3):
    t = np.arange(int(round(duration * fs))) / fs
    return amp * np.sin(W * freq * t + phase)


def _crest_to_crest(freq, amp=1.0, duration=20.0, fs=FS):
    """Cosine sampled from crest to crest: the mirror is its exact continuation."""
    t = np.arange(int(round(duration * fs)) + 1) / fs
    return amp * np.cos(W * freq * t)


def _complex_amplitude(y, freq, fs, t0, t1):
    """Least-squares complex amplitude c of y = Im(c exp(j w t + 0.3j)) on [t0, t1)."""
    t = np.arange(y.size) / fs
    m = (t >= t0) & (t < t1)
    M = np.column_stack([np.sin(W * freq * t[m] + 0.3), np.cos(W * freq * t[m] + 0.3)])
    a, b = np.linalg.lstsq(M, y[m], rcond=None)[0]
    return a + 1j * b          # y = |c| sin(wt + 0.3 + arg c)


# ------------------------------------------------------------------ registry / transcription

def test_registry_has_every_required_filter():
    for name in ('thesis-z', 'thesis-xy', 'iso-wk', 'iso-wd', 'en-wb', 'en-wd',
                 'sperling-z', 'sperling-y'):
        f = comfort.get_filter(name)
        assert f.name == name and f.description and f.source
    assert isinstance(comfort.FILTER_NAMES, tuple)


def test_unknown_filter_is_a_value_error():
    with pytest.raises(ValueError, match='unknown filter'):
        comfort.get_filter('iso-wz')


def _thesis_eq_22_to_25(s):
    """Eq. 2.2, 2.4, 2.5 typed in again from the thesis, factor by factor."""
    hwz = ((s + W * 16) * (s ** 2 + W * 2.5 / 0.8 * s + (W * 2.5) ** 2) * 32.768 * math.pi
           / ((s ** 2 + W * 16 / 0.63 * s + (W * 16) ** 2)
              * (s ** 2 + W * 4 / 0.8 * s + (W * 4) ** 2)))
    ho = (W * 100) ** 2 / (s ** 2 + W * 100 / 0.71 * s + (W * 100) ** 2)
    hu = s ** 2 / (s ** 2 + W * 0.4 / 0.71 * s + (W * 0.4) ** 2)
    return hwz, hu, ho


def test_thesis_z_is_eq_2_2_times_2_4_times_2_5():
    f = np.logspace(-2, 3, 300)
    hwz, hu, ho = _thesis_eq_22_to_25(1j * W * f)
    np.testing.assert_allclose(comfort.get_filter('thesis-z').response(f), hwz * hu * ho,
                               rtol=1e-12)
    # the overall polynomials describe the same function
    filt = comfort.get_filter('thesis-z')
    s = 1j * W * np.array([0.7, 3.0, 11.0])
    np.testing.assert_allclose(np.polyval(filt.num, s) / np.polyval(filt.den, s),
                               filt.response([0.7, 3.0, 11.0]), rtol=1e-9)
    assert filt.den[0] == 1.0 and filt.order == 8


def test_thesis_h_wz_dc_gain_is_en12299_k():
    # 32.768 pi = 2 pi K f4^2 f6^2 / (f3 f5^2) with K = 0.4: H_W,z(0) = 0.4
    hwz, _, _ = _thesis_eq_22_to_25(np.array([0.0 + 0j]))
    assert abs(hwz[0] - 0.4) < 1e-12


def test_thesis_z_equals_en_wb_from_its_parameter_table():
    f = np.logspace(-2, 3, 300)
    np.testing.assert_allclose(comfort.get_filter('thesis-z').response(f),
                               comfort.get_filter('en-wb').response(f), rtol=1e-12)


def test_thesis_z_gain_plausible_against_iso_and_sperling():
    g = comfort.get_filter('thesis-z').gain([1.0, 4.0, 5.7, 10.0, 20.0])
    np.testing.assert_allclose(g, [0.3916, 0.8219, 1.0066, 1.0485, 0.7982], atol=1e-4)
    # ISO Wk at 5 Hz: 1.04; Sperling (peak-amplitude) factor sqrt(2) B_z(5) = 1.15
    assert 0.9 < g[2] / comfort.get_filter('iso-wk').gain(5.7) < 1.05
    assert 0.75 < comfort.get_filter('thesis-z').gain(5.0) / (
        math.sqrt(2) * comfort.sperling_b(5.0)) < 0.95


def test_thesis_xy_as_printed_and_corrected():
    f = np.logspace(-1, 3, 200)
    s = 1j * W * f
    _, hu, ho = _thesis_eq_22_to_25(s)
    printed = (s + W * 4) * 4 * math.pi / (s ** 2 + W * 2 / 0.63 * s + (W * 2) ** 2)
    np.testing.assert_allclose(comfort.get_filter('thesis-xy').response(f),
                               printed * hu * ho, rtol=1e-12)
    # the printed zero (2 pi 4) doubles the DC gain of H_W,xy; the f3 = 2 Hz reading is Wd
    np.testing.assert_allclose(comfort.get_filter('thesis-xy-corrected').response(f),
                               comfort.get_filter('en-wd').response(f), rtol=1e-12)
    assert comfort.get_filter('thesis-xy').gain(1.0) / comfort.get_filter('en-wd').gain(
        1.0) == pytest.approx(1.844, abs=0.01)


# ISO 8041-1:2017 Annex B design-goal factors (band n -> 10^(n/10) Hz)
_ISO8041_WK = {-6: 0.1832, 0: 0.4825, 3: 0.5308, 6: 0.9648, 8: 1.054, 9: 1.037,
               12: 0.7743, 16: 0.316, 20: 0.08873}
_ISO8041_WD = {-6: 0.3682, 0: 1.011, 3: 0.8913, 6: 0.5143, 9: 0.255, 12: 0.1266,
               16: 0.04965, 20: 0.01414}
_ISO8041_WB = {0: 0.3853, 6: 0.885, 8: 1.054, 12: 0.8144, 20: 0.1154}


@pytest.mark.parametrize('name, table', [('iso-wk', _ISO8041_WK), ('iso-wd', _ISO8041_WD)])
def test_iso_weightings_match_published_table(name, table):
    n = np.array(sorted(table))
    g = comfort.get_filter(name).gain(10.0 ** (n / 10))
    ref = np.array([table[k] for k in n])
    # 4 significant figures in the table: 0.1 %, i.e. far inside 0.5 dB
    np.testing.assert_allclose(g, ref, rtol=1.5e-3)


def test_en_wb_close_to_iso8041_wb_with_documented_q_difference():
    n = np.array(sorted(_ISO8041_WB))
    g = comfort.get_filter('en-wb').gain(10.0 ** (n / 10))
    ref = np.array([_ISO8041_WB[k] for k in n])
    db = 20 * np.log10(g / ref)
    # EN Q's 0.63/0.8/0.8 vs ISO 2631-4/8041-1 0.55/0.9/0.95: same shape, up to 1.1 dB apart
    assert np.all(np.abs(db) < 1.2)
    assert abs(db[0]) < 0.15 and abs(db[-1]) < 0.15       # same K, same band limits
    assert np.max(np.abs(db)) > 0.5                       # ... and genuinely different


def test_sperling_filter_is_the_published_closed_form():
    f = np.linspace(0.1, 40, 400)
    bz = 0.588 * np.sqrt((1.911 * f ** 2 + (0.25 * f ** 2) ** 2)
                         / ((1 - 0.277 * f ** 2) ** 2 + (1.563 * f - 0.0368 * f ** 3) ** 2))
    np.testing.assert_allclose(comfort.get_filter('sperling-z').gain(f), bz, rtol=1e-12)
    np.testing.assert_allclose(comfort.get_filter('sperling-y').gain(f), 1.25 * bz,
                               rtol=1e-12)
    np.testing.assert_allclose(comfort.sperling_b(f, 'y'), 1.25 * bz, rtol=1e-12)


def test_response_rejects_bad_frequencies():
    f = comfort.get_filter('iso-wk')
    with pytest.raises(ValueError, match='finite'):
        f.response([1.0, np.nan])
    with pytest.raises(ValueError, match='>= 0'):
        f.gain([-1.0])


# ------------------------------------------------------------------ state space

@pytest.mark.parametrize('name', comfort.FILTER_NAMES)
def test_statespace_is_balanced_and_matches_response(name):
    filt = comfort.get_filter(name)
    ss = filt.statespace()
    assert ss.dt is None and ss.n_inputs == 1 and ss.n_outputs == 1
    assert ss.input_names == ('acc',) and ss.output_names == ('acc_weighted',)
    assert ss.input_units == ('m/s^2',) and ss.output_units == ('m/s^2',)
    assert ss.n_states == filt.order and ss.is_stable()
    f = np.logspace(-2, 3, 120)
    np.testing.assert_allclose(ss.freqresp(f)[:, 0, 0], filt.response(f), rtol=1e-9)
    assert np.linalg.cond(ss.A) < 1e4
    P = sla.solve_continuous_lyapunov(ss.A, -ss.B @ ss.B.T)
    Q = sla.solve_continuous_lyapunov(ss.A.T, -ss.C.T @ ss.C)
    hsv = np.array(ss.meta['hankel_singular_values'])
    np.testing.assert_allclose(P, np.diag(hsv), atol=1e-9 * hsv[0])
    np.testing.assert_allclose(Q, np.diag(hsv), atol=1e-9 * hsv[0])


# ------------------------------------------------------------------ time domain

@pytest.mark.parametrize('name', comfort.FILTER_NAMES)
def test_apply_sinusoid_gives_gain_and_phase(name):
    """Steady-state amplitude and phase of a tone within 0.2 % of H(j 2 pi f), fs = 1 kHz."""
    filt = comfort.get_filter(name)
    for freq in (0.5, 2.0, 8.0, 20.0, 50.0, 80.0):
        y = filt.apply(_tone(freq), FS)
        c = _complex_amplitude(y, freq, FS, 6.0, 14.0)      # after the end transients
        h = complex(filt.response(freq))
        assert abs(c - h) / abs(h) < 2e-3, (name, freq, abs(c), abs(h))


def test_apply_accurate_up_to_fs_over_10_at_low_fs():
    filt = comfort.get_filter('thesis-z')
    # at fs = 100 Hz the 100 Hz band limit is above Nyquist, so the images of the
    # interpolated input (fs - f = 90 Hz) pass the filter and alias back: 0.4 %
    for fs, freq, tol in ((200.0, 20.0, 2e-3), (100.0, 10.0, 6e-3)):
        y = filt.apply(_tone(freq, fs=fs, duration=20.0), fs)
        c = _complex_amplitude(y, freq, fs, 6.0, 14.0)
        h = complex(filt.response(freq))
        assert abs(c - h) / abs(h) < tol


def test_apply_keeps_length_and_is_linear():
    filt = comfort.get_filter('thesis-xy')
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal(3000), rng.standard_normal(3000)
    ya, yb, yab = filt.apply(a, FS), filt.apply(b, FS), filt.apply(2 * a - b, FS)
    assert ya.shape == a.shape
    np.testing.assert_allclose(yab, 2 * ya - yb, atol=1e-12 * np.max(np.abs(ya)))
    assert filt.apply(a, FS, mirror=False).shape == a.shape


def test_mirror_removes_the_start_transient_of_an_offset():
    """A constant offset is removed by H_u; without mirroring it rings for seconds."""
    x = 1.0 + 0.1 * _tone(5.0, duration=10.0)
    filt = comfort.get_filter('thesis-z')
    y_m, y_0 = filt.apply(x, FS, mirror=True), filt.apply(x, FS, mirror=False)
    steady = 0.1 * filt.gain(5.0)
    assert np.max(np.abs(y_m[:2000])) < 1.3 * steady
    assert np.max(np.abs(y_0[:2000])) > 3 * steady


# ------------------------------------------------------------------ indices

@pytest.mark.parametrize('direction', ['z', 'y'])
@pytest.mark.parametrize('freq', [1.0, 5.0, 10.0])
def test_wz_of_sinusoid_is_closed_form(direction, freq):
    amp = 0.5
    name = 'thesis-z' if direction == 'z' else 'thesis-xy'
    ref = (100 * amp / math.sqrt(2) * comfort.get_filter(name).gain(freq)) ** 0.3
    # arbitrary end phase: end transients of the mirror, < 0.5 % in Wz for 60 s
    wz = comfort.ride_index_wz(_tone(freq, amp, duration=60.0), FS, direction)
    assert wz == pytest.approx(ref, rel=5e-3)
    # crest-to-crest record: the mirror is the exact continuation
    wz = comfort.ride_index_wz(_crest_to_crest(freq, amp, duration=20.0), FS, direction)
    assert wz == pytest.approx(ref, rel=5e-4)


@pytest.mark.parametrize('direction', ['z', 'y'])
@pytest.mark.parametrize('freq', [0.5, 2.0, 6.3, 20.0])
def test_crest_factor_of_sinusoid_is_sqrt2(direction, freq):
    cf = comfort.crest_factor(_crest_to_crest(freq, 0.2, duration=20.0), FS, direction)
    assert cf == pytest.approx(math.sqrt(2), rel=3e-3)
    # arbitrary phase, weighted signal after the transients
    filt = comfort.get_filter('thesis-z' if direction == 'z' else 'thesis-xy')
    y = filt.apply(_tone(freq, 0.2), FS)[6000:14000]
    assert np.max(np.abs(y)) / np.sqrt(np.mean(y ** 2)) == pytest.approx(math.sqrt(2),
                                                                          rel=3e-3)


def test_crest_factor_of_gaussian_noise_is_moderate():
    x = np.random.default_rng(7).standard_normal(60_000)
    assert 3.0 < comfort.crest_factor(x, FS, 'z') < 6.0


def test_a_w_iso_of_sinusoid():
    for direction, name in (('z', 'iso-wk'), ('y', 'iso-wd')):
        aw = comfort.a_w_iso(_crest_to_crest(4.0, 0.3), FS, direction)
        assert aw == pytest.approx(0.3 / math.sqrt(2) * comfort.get_filter(name).gain(4.0),
                                   rel=1e-3)


def test_n_mv_of_stationary_sinusoids():
    f_z, f_y = 6.0, 1.2                       # whole periods in each 5 s block
    az, ay = _tone(f_z, 0.4, duration=30.0), _tone(f_y, 0.3, duration=30.0)
    rz = 0.4 / math.sqrt(2) * comfort.get_filter('en-wb').gain(f_z)
    ry = 0.3 / math.sqrt(2) * comfort.get_filter('en-wd').gain(f_y)
    assert comfort.n_mv(FS, az=az) == pytest.approx(6 * rz, rel=5e-3)
    both = comfort.n_mv(FS, az=az, ay=ay)
    assert both == pytest.approx(6 * math.hypot(rz, ry), rel=5e-3)
    assert comfort.n_mv(FS, ay=ay, ax=ay) == pytest.approx(6 * math.sqrt(2) * ry, rel=5e-3)


def test_n_mv_errors():
    with pytest.raises(ValueError, match='shorter than one 5 s block'):
        comfort.n_mv(FS, az=np.ones(4000))
    with pytest.raises(ValueError, match='equal lengths'):
        comfort.n_mv(FS, az=np.ones(6000), ay=np.ones(7000))
    with pytest.raises(ValueError, match='at least one'):
        comfort.n_mv(FS)


def _sperling_lobe_bracket(f0, direction='z', segment_s=5.0):
    """Bounds of Wz / (100 a B(f0))^0.3 for a tone: the Welch estimate (Hann) weighs B^2
    over the window's main lobe, f0 +- 2 lines; the 1.5e-4 slack covers the energy the
    Hann window leaks past its main lobe (below 1e-3 of the tone's power)."""
    lobe = np.linspace(f0 - 2.0 / segment_s, f0 + 2.0 / segment_s, 201)
    b2 = comfort.sperling_b(lobe, direction) ** 2 / comfort.sperling_b(f0, direction) ** 2
    return float(b2.min()) ** 0.15 * (1 - 1.5e-4), float(b2.max()) ** 0.15 * (1 + 1.5e-4)


def test_wz_sperling_of_a_tone_is_the_closed_form_wherever_its_frequency_falls():
    # 1.3 Hz falls between the 0.2 Hz lines of 5 s sections: a rectangular-window cube sum
    # gave 2.523 instead of (100 * 0.5 * B_z(1.3))^0.3 = 2.683
    for f0 in (1.3, 4.0, 4.1, 7.33, 11.0, 23.9):
        for direction in ('z', 'y'):
            x = _tone(f0, 0.5, duration=60.0, phase=0.3)
            ref = float((100 * 0.5 * comfort.sperling_b(f0, direction)) ** 0.3)
            lo, hi = _sperling_lobe_bracket(f0, direction)
            assert lo <= comfort.wz_sperling(x, FS, direction) / ref <= hi, (f0, direction)
    ref13 = float((100 * 0.5 * comfort.sperling_b(1.3, 'z')) ** 0.3)
    assert ref13 == pytest.approx(2.683, abs=5e-4)
    assert comfort.wz_sperling(_tone(1.3, 0.5, duration=60.0), FS) == pytest.approx(
        ref13, rel=1e-3)


def test_wz_sperling_adds_components_in_power():
    f1, a1, f2, a2 = 4.0, 0.5, 11.0, 0.2
    x = _tone(f1, a1, duration=20.0) + _tone(f2, a2, duration=20.0, phase=1.1)
    s2 = sum((100 * a * comfort.sperling_b(f, 'z')) ** 2 for f, a in ((f1, a1), (f2, a2)))
    lo = min(_sperling_lobe_bracket(f1)[0], _sperling_lobe_bracket(f2)[0])
    hi = max(_sperling_lobe_bracket(f1)[1], _sperling_lobe_bracket(f2)[1])
    assert lo <= comfort.wz_sperling(x, FS, 'z') / float(s2) ** 0.15 <= hi
    # outside 0.5-30 Hz it does not count
    assert comfort.wz_sperling(_tone(45.0, 1.0), FS, 'z') < 0.1
    with pytest.raises(ValueError, match='at least 2 s'):
        comfort.wz_sperling(_tone(4.0, duration=1.5), FS)


def test_evaluate_returns_every_index_consistently():
    x = _tone(5.0, 0.3, duration=12.0)
    r = comfort.evaluate(x, FS, 'z')
    for key in ('wz', 'crest_factor', 'wz_sperling', 'a_w_iso', 'n_mv', 'rms',
                'duration_s', 'fs_hz'):
        assert key in r
    assert r['wz'] == pytest.approx(comfort.ride_index_wz(x, FS, 'z'), rel=1e-12)
    assert r['crest_factor'] == pytest.approx(comfort.crest_factor(x, FS, 'z'), rel=1e-12)
    assert r['n_mv'] == pytest.approx(comfort.n_mv(FS, az=x), rel=1e-12)
    assert r['rms'] == pytest.approx(0.3 / math.sqrt(2), rel=1e-3)
    assert r['duration_s'] == 12.0 and r['fs_hz'] == FS
    short = comfort.evaluate(x[:3000], FS, 'y')
    assert short['n_mv'] is None and 'block' in short['notes'][0]


@pytest.mark.parametrize('func', [
    lambda x, fs: comfort.ride_index_wz(x, fs, 'z'),
    lambda x, fs: comfort.crest_factor(x, fs, 'y'),
    lambda x, fs: comfort.wz_sperling(x, fs, 'z'),
    lambda x, fs: comfort.a_w_iso(x, fs, 'z'),
    lambda x, fs: comfort.evaluate(x, fs, 'z'),
    lambda x, fs: comfort.n_mv(fs, az=x),
])
def test_bad_input_is_rejected(func):
    good = _tone(5.0, duration=6.0)
    for bad, msg in ((np.r_[good[:100], np.nan, good[101:]], 'non-finite'),
                     (np.r_[good[:100], np.inf, good[101:]], 'non-finite'),
                     (good[:3], 'too short'),
                     (np.ones((2, 3000)), '1-D')):
        with pytest.raises(ValueError, match=msg):
            func(bad, FS)
    for fs in (0.0, -10.0, np.nan, 'abc'):
        with pytest.raises(ValueError, match='fs must'):
            func(good, fs)


def test_unknown_direction_is_rejected():
    with pytest.raises(ValueError, match='direction'):
        comfort.ride_index_wz(_tone(5.0), FS, 'up')
    with pytest.raises(ValueError, match='direction'):
        comfort.evaluate(_tone(5.0), FS, 'vertical')


# ------------------------------------------------------------------ CLI

def test_cli_weighting_json_round_trip(capsys):
    assert main(['comfort', 'weighting', '--filter', 'iso-wd', '--freq', '1,4,16',
                 '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['filter'] == 'iso-wd' and out['freq_hz'] == [1.0, 4.0, 16.0]
    np.testing.assert_allclose(out['gain'], comfort.get_filter('iso-wd').gain([1, 4, 16]))
    assert main(['comfort', 'weighting', '--filter', 'thesis-z', '--freq', '5.7']) == 0
    assert '1.007' in capsys.readouterr().out


@pytest.mark.parametrize('header', [False, True])
def test_cli_evaluate_json(tmp_path, capsys, header):
    x = _tone(5.0, 0.3, duration=12.0, fs=200.0)
    p = tmp_path / 'acc.csv'
    p.write_text(('az\n' if header else '') + '\n'.join(f'{v:.10g}' for v in x) + '\n')
    assert main(['comfort', 'evaluate', str(p), '--fs', '200', '--direction', 'z',
                 '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    ref = comfort.evaluate(x, 200.0, 'z')
    for key in ('wz', 'crest_factor', 'wz_sperling', 'a_w_iso', 'n_mv'):
        assert out[key] == pytest.approx(ref[key], rel=1e-8)


def test_cli_evaluate_named_column_and_table(tmp_path, capsys):
    x = _tone(2.0, 0.2, duration=10.0, fs=100.0)
    p = tmp_path / 'two.csv'
    p.write_text('time_s,ay\n' + '\n'.join(f'{i / 100},{v}' for i, v in enumerate(x)))
    assert main(['comfort', 'evaluate', str(p), '--fs', '100', '--direction', 'y',
                 '--column', 'ay']) == 0
    out = capsys.readouterr().out
    for key in ('wz', 'crest_factor', 'wz_sperling', 'a_w_iso', 'n_mv'):
        assert key in out


@pytest.mark.parametrize('content, extra, msg', [
    (None, [], 'no such file'),
    ('', [], 'empty'),
    ('az\n0.1\nabc\n0.3\n', [], "line 3: 'abc' is not a number"),
    ('t,az\n0,1\n1,2\n', [], 'choose one with --column'),
    ('t,az\n0,1\n1,2\n', ['--column', 'ax'], "no column 'ax'"),
    ('0.1\n0.2\n', ['--column', 'az'], 'no header'),
    ('az\n' + '0.1\n' * 5, [], 'too short'),
])
def test_cli_evaluate_bad_files(tmp_path, capsys, content, extra, msg):
    p = tmp_path / 'bad.csv'
    if content is not None:
        p.write_text(content)
    rc = main(['comfort', 'evaluate', str(p), '--fs', '100'] + extra)
    assert rc == 2
    assert msg in capsys.readouterr().err


def test_cli_weighting_bad_args(capsys):
    assert main(['comfort', 'weighting', '--filter', 'nope', '--freq', '1']) == 2
    assert 'unknown filter' in capsys.readouterr().err
    assert main(['comfort', 'weighting', '--filter', 'iso-wk', '--freq', '1,x']) == 2
    assert 'not a number' in capsys.readouterr().err
