"""Track inputs: records and CSV, standard spectra, generation, Welch, layout, wheelset inputs."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from rail_core.track import irregularities as T
from rail_core.track import inputs as I
from rail_core.track import layout as L
from rail_core.cli import main as rail_main

AXLES = [8.75, 6.25, -6.25, -8.75]   # bogie centres +-7.5 m, wheelbase 2.5 m


@pytest.fixture(scope='module')
def erri5k():
    return T.generate_track('erri-high', 5000.0, 0.5, seed=0)


@pytest.fixture(scope='module')
def short_track():
    return T.generate_track('erri-high', 400.0, 0.5, seed=3)


# ------------------------------------------------------------------------------ spectra
def test_erri_vertical_matches_published_formula_in_both_units():
    s = T.spectrum('erri-high', 'vertical')
    A, wc, wr = 10.80e-7, 0.8246, 0.0206
    om = np.array([0.05, 0.8246, 3.0])
    expect = A * wc ** 2 / ((om ** 2 + wr ** 2) * (om ** 2 + wc ** 2))
    np.testing.assert_allclose(s.psd_omega(om), expect, rtol=1e-12)
    np.testing.assert_allclose(s(om / (2 * np.pi)), 2 * np.pi * expect, rtol=1e-12)


def test_erri_high_is_above_low_and_cross_level_is_scaled_angle_psd():
    for c in T.CHANNELS:
        assert np.all(T.spectrum('erri-high', c)(np.array([0.01, 0.1, 1.0]))
                      > T.spectrum('erri-low', c)(np.array([0.01, 0.1, 1.0])))
    om = 2.0
    wc, wr, ws, b, A = 0.8246, 0.0206, 0.4380, 0.75, 4.032e-7
    angle = (A / b ** 2) * wc ** 2 * om ** 2 / ((om ** 2 + wr ** 2) * (om ** 2 + wc ** 2)
                                               * (om ** 2 + ws ** 2))
    assert T.spectrum('erri-low', 'cross_level').psd_omega(om) == pytest.approx(
        (2 * b) ** 2 * angle, rel=1e-12)


def test_fra_vertical_formula_and_class_order():
    s = T.spectrum('fra-4', 'vertical_m')
    om, wc = 0.3, 0.8245
    assert s.psd_omega(om) == pytest.approx(0.25 * 0.5376e-4 * wc ** 2
                                            / (om ** 2 * (om ** 2 + wc ** 2)), rel=1e-12)
    rms = [T.spectrum(f'fra-{k}', 'vertical').rms() for k in range(1, 7)]
    assert all(a > b for a, b in zip(rms[:-1], rms[1:]))   # class 6 = best track


def test_spectrum_rejects_unknown_name_and_channel():
    with pytest.raises(ValueError, match='unknown spectrum'):
        T.spectrum('erri-medium', 'vertical')
    with pytest.raises(ValueError, match='channel must be one of'):
        T.spectrum('erri-low', 'twist')


# ------------------------------------------------------------------------- generation
@pytest.mark.parametrize('channel', T.CHANNELS)
def test_generated_welch_follows_target_within_1_db_per_octave(erri5k, channel):
    # Tolerance: every octave of 1-120 m within +-1 dB (measured worst 0.52 dB over
    # 5 seeds x 4 channels); the variance over the band within 5 %.
    fit = T.spectrum_fit(erri5k, 'erri-high', channel, (1.0, 120.0))
    assert len(fit['octaves']) >= 6
    assert fit['max_abs_db'] < 1.0, fit['octaves']
    assert abs(fit['band_ratio'] - 1) < 0.05
    assert erri5k.rms()[channel] == pytest.approx(
        T.spectrum('erri-high', channel).rms((1.0, 120.0)), rel=0.01)


def test_random_amplitude_and_fra_also_fit():
    rec = T.generate_track('fra-4', 5000.0, 0.5, seed=2, random_amplitude=True)
    for c in ('vertical_m', 'lateral_m'):
        assert T.spectrum_fit(rec, 'fra-4', c)['max_abs_db'] < 2.0   # measured <= 1.45
    rec = T.generate_track('fra-6', 3000.0, 0.25, seed=1, wavelength_band_m=(2.0, 50.0))
    assert T.spectrum_fit(rec, 'fra-6', 'vertical', (2.0, 50.0))['max_abs_db'] < 1.0


def test_band_limits_are_respected(erri5k):
    spec = np.abs(np.fft.rfft(erri5k.vertical_m)) ** 2
    f = np.fft.rfftfreq(erri5k.n_samples, erri5k.dx_m)
    out = f < 1 / 120
    assert spec[out].sum() < 1e-20 * spec.sum()


def test_same_seed_identical_different_seed_different():
    a = T.generate_track('erri-low', 1000.0, 0.5, seed=7)
    b = T.generate_track('erri-low', 1000.0, 0.5, seed=7)
    c = T.generate_track('erri-low', 1000.0, 0.5, seed=8)
    for ch in T.CHANNELS:
        assert np.array_equal(a.channel(ch), b.channel(ch))
        corr = np.corrcoef(a.channel(ch), c.channel(ch))[0, 1]
        assert abs(corr) < 0.5 and not np.allclose(a.channel(ch), c.channel(ch))


def test_single_channel_spectrum_zeroes_others_and_says_so():
    full = T.generate_track('erri-high', 1000.0, seed=4)
    only = T.generate_track(T.spectrum('erri-high', 'vertical'), 1000.0, seed=4)
    assert np.array_equal(only.vertical_m, full.vertical_m)   # per-channel streams
    for c in ('lateral_m', 'cross_level_m', 'gauge_m'):
        assert not only.channel(c).any()
    assert only.meta['zero_channels'] == ['lateral_m', 'cross_level_m', 'gauge_m']
    assert 'set to zero' in only.meta['note']


def test_generate_rejects_bad_arguments():
    with pytest.raises(ValueError, match='dx_m'):
        T.generate_track('erri-low', 100.0, dx_m=0.0)
    with pytest.raises(ValueError, match='wavelength_band_m'):
        T.generate_track('erri-low', 100.0, wavelength_band_m=(50.0, 10.0))
    with pytest.raises(ValueError, match='seed'):
        T.generate_track('erri-low', 100.0, seed=-1)
    with pytest.raises(ValueError, match='length_m'):
        T.generate_track('erri-low', float('nan'))


# ---------------------------------------------------------------------- record and CSV
def test_record_properties_and_scaled(short_track):
    assert short_track.dx_m == pytest.approx(0.5)
    assert short_track.length_m == pytest.approx(400.0)
    big = short_track.scaled(2.0)              # thesis Case 2: measured track x 2
    assert np.array_equal(big.vertical_m, 2 * short_track.vertical_m)
    assert np.array_equal(big.distance_m, short_track.distance_m)
    assert big.meta['scale_factor'] == 2.0
    with pytest.raises(ValueError, match='writable|read-only'):
        short_track.vertical_m[0] = 1.0


def test_record_validation_errors():
    d = np.arange(5) * 0.5
    z = np.zeros(5)
    with pytest.raises(ValueError, match='lateral_m has 4 samples'):
        T.TrackRecord(d, z, z[:4], z, z)
    with pytest.raises(ValueError, match='NaN'):
        T.TrackRecord(d, np.array([0, np.nan, 0, 0, 0.0]), z, z, z)
    with pytest.raises(ValueError, match='strictly increasing'):
        T.TrackRecord(d[::-1], z, z, z, z)


def test_csv_round_trip_is_exact(tmp_path, erri5k):
    path = erri5k.to_csv(tmp_path / 't.csv')
    back = T.TrackRecord.from_csv(path)
    for c in T.CSV_COLUMNS:
        assert np.array_equal(getattr(back, c), getattr(erri5k, c))
    for k, v in erri5k.meta.items():
        assert back.meta[k] == v
    assert back.dx_m == erri5k.dx_m


def _write(tmp_path, text, name='bad.csv'):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD_HEAD = 'distance_m,vertical_m,lateral_m,cross_level_m,gauge_m\n'


def _rows(d, z=0.001):
    return ''.join(f'{x},{z},{-z},{z},0.0\n' for x in d)


@pytest.mark.parametrize('text, message', [
    ('# comment only\n', 'no header row'),
    ('distance_m,vertical_m,lateral_m\n0,0,0\n', 'missing column.*cross_level_m, gauge_m'),
    (GOOD_HEAD.replace('gauge_m', 'gage') + '0,0,0,0,0\n', 'missing column.*gauge_m'),
    (GOOD_HEAD, 'no data rows'),
    (GOOD_HEAD + _rows([0, 0.5, 0.4, 1.5]), 'strictly increasing'),
    (GOOD_HEAD + _rows([0, 0.5, 1.0, 1.6, 2.0]), 'not uniform'),
    (GOOD_HEAD + '0,0,0,0,0\n0.5,nan,0,0,0\n1.0,0,0,0,0\n', 'vertical_m contains NaN'),
    (GOOD_HEAD + '0,0,0,0,0\n0.5,abc,0,0,0\n', 'not a number'),
    (GOOD_HEAD + '0,0,0,0\n', '4 values, expected 5'),
    (GOOD_HEAD + _rows(np.arange(10) * 0.5, z=3.0),
     'values look like millimetres: convert to metres'),
    (GOOD_HEAD + ''.join(f'{x},0,0,0,1.435\n' for x in np.arange(10) * 0.5),
     'absolute gauge'),
])
def test_bad_files_raise_track_file_error_naming_the_problem(tmp_path, text, message):
    p = _write(tmp_path, text)
    with pytest.raises(T.TrackFileError, match=message):
        T.TrackRecord.from_csv(p)


def test_missing_file_and_mm_check_can_be_disabled(tmp_path):
    with pytest.raises(T.TrackFileError, match='not found'):
        T.TrackRecord.from_csv(tmp_path / 'nope.csv')
    p = _write(tmp_path, '# source = "survey"\n# free text\n' + GOOD_HEAD
               + _rows(np.arange(10) * 0.5, z=3.0))
    rec = T.TrackRecord.from_csv(p, check_units=False)
    assert rec.meta['source'] == 'survey' and rec.meta['comments'] == ['free text']
    assert issubclass(T.TrackFileError, ValueError)


# ---------------------------------------------------------------------------- Welch
def test_welch_uses_8_hamming_sections_with_half_overlap(erri5k):
    f, p = T.welch_psd(erri5k, 'vertical')
    nperseg = int(erri5k.n_samples // 4.5)
    assert f[1] == pytest.approx(1.0 / (nperseg * erri5k.dx_m))
    assert f[-1] == pytest.approx(1.0 / (2 * erri5k.dx_m))
    # Parseval: the integral of the PSD is the variance.
    assert np.trapezoid(p, f) == pytest.approx(np.var(erri5k.vertical_m), rel=0.05)
    with pytest.raises(ValueError, match='too short'):
        T.welch_psd(T.TrackRecord(np.arange(20.0), *np.zeros((4, 20))), 'vertical')


# ----------------------------------------------------------------------------- layout
def test_eq_5_1_thesis_case_2_speed():
    v = L.speed_limit_mps(300.0, 0.150, a_y_max=0.98, two_b0=1.5)
    assert v == pytest.approx(math.sqrt(300 * (0.98 + 9.81 * 0.150 / 1.5)), rel=1e-12)
    assert v * 3.6 == pytest.approx(87.0, abs=0.5)           # thesis Case 2: 87 km/h
    assert L.lateral_acc_mps2(v, 300.0, 0.150) == pytest.approx(0.98, rel=1e-12)
    case = L.thesis_case(2)
    assert case['speed_kmh'] == pytest.approx(v * 3.6, abs=0.5)
    assert case['irregularity_factor'] == 2.0
    np.testing.assert_allclose(L.speed_limit_mps([300.0, 1000.0], [0.15, 0.0]),
                               [v, math.sqrt(980.0)])
    with pytest.raises(ValueError, match='radius_m'):
        L.speed_limit_mps(-300.0, 0.15)


def test_layout_curvature_cant_and_lateral_acc():
    lay = L.Layout.from_sections([
        {'type': 'straight', 'length_m': 100},
        {'type': 'clothoid', 'length_m': 100},
        L.Curve(300, radius_m=300, cant_m=0.15, direction='left'),
        {'type': 'clothoid', 'length_m': 100},
        {'type': 'curve', 'length_m': 200, 'radius_m': 600, 'cant_m': 0.1,
         'direction': 'right'}])
    assert lay.length_m == 800
    assert lay.curvature_1pm(50) == 0
    assert lay.curvature_1pm(150) == pytest.approx(0.5 / 300)   # clothoid midpoint
    assert lay.curvature_1pm(350) == pytest.approx(1 / 300)
    assert lay.cant_m(350) == pytest.approx(0.15)
    assert lay.cant_angle_rad(350) == pytest.approx(-math.asin(0.1))  # right rail up
    v = 87 / 3.6
    assert lay.lateral_acc_mps2(350, v) == pytest.approx(v ** 2 / 300 - 9.81 * 0.1)
    # Reverse curve: the transition interpolates the signed curvature; in the right-hand
    # curve cant deficiency gives a_y < 0 (a_y sign(kappa) = v^2/R - g h_t/(2 b0) > 0).
    assert lay.curvature_1pm(550) == pytest.approx((1 / 300 - 1 / 600) / 2)
    assert lay.lateral_acc_mps2(700, 30.0) == pytest.approx(-(900 / 600 - 9.81 * 0.1 / 1.5))
    assert lay.curvature_1pm(1e6) == pytest.approx(-1 / 600)      # last section continues
    assert lay.speed_limit_mps() == pytest.approx(L.speed_limit_mps(300, 0.15))


def test_layout_rejects_bad_sections():
    with pytest.raises(ValueError, match='consecutive clothoids'):
        L.Layout.from_sections([L.Clothoid(10), L.Clothoid(10)])
    with pytest.raises(ValueError, match='Curve.cant_m must be in metres'):
        L.Curve(100, 300, cant_m=150)
    with pytest.raises(ValueError, match='section type'):
        L.Layout.from_sections([{'type': 'spiral', 'length_m': 1}])


# --------------------------------------------------------------------- wheelset inputs
def test_names_and_shapes(short_track):
    t, W, names = I.wheelset_inputs(short_track, 20.0, AXLES, 100.0)
    assert W.shape == (t.size, 37) and len(names) == 37
    assert names[:9] == ('ws1_lat_pos', 'ws1_lat_vel', 'ws1_lat_acc', 'ws1_vert_pos',
                         'ws1_vert_vel', 'ws1_vert_acc', 'ws1_roll_pos', 'ws1_roll_vel',
                         'ws1_roll_acc')
    assert names[-1] == 'qs_lateral_acc' and not W[:, -1].any()
    t2, W2, names2 = I.wheelset_inputs(short_track, 20.0, AXLES, 100.0, form='appendix-b')
    assert W2.shape == (t.size, 13) and names2[-1] == 'qs_lateral_acc'
    for k, n in enumerate(names2[:-1]):
        assert np.array_equal(W2[:, k], W[:, names.index(n)])
    assert I.disturbance_units('eq43')[:3] == ('m', 'm/s', 'm/s^2')
    assert I.disturbance_units('eq43')[6:9] == ('rad', 'rad/s', 'rad/s^2')
    # Default run: rear wheelset starts on the first sample, front ends on the last.
    assert t[-1] == pytest.approx((400.0 - 17.5) / 20.0, abs=0.011)


def test_position_velocity_acceleration_are_consistent(short_track):
    fs, v = 4000.0, 20.0
    t, W, names = I.wheelset_inputs(short_track, v, AXLES, fs, duration_s=4.0)
    dt = 1 / fs
    for d in ('lat', 'vert', 'roll'):
        pos, vel, acc = (W[:, names.index(f'ws2_{d}_{q}')] for q in ('pos', 'vel', 'acc'))
        assert np.max(np.abs(np.gradient(pos, dt) - vel)[1:-1]) < 0.01 * np.std(vel)
        assert np.max(np.abs(np.gradient(vel, dt) - acc)[1:-1]) < 0.01 * np.std(acc)
        # Integrate the acceleration twice from the initial position and velocity.
        vel_i = vel[0] + cumulative_trapezoid(acc, dx=dt, initial=0)
        pos_i = pos[0] + cumulative_trapezoid(vel_i, dx=dt, initial=0)
        assert np.max(np.abs(pos_i - pos)) < 0.01 * np.std(pos)
    # The spline interpolates: where the front wheelset is on a sample (every 0.5 m =
    # 100 samples here, starting 17.5 m in) roll is exactly cross_level / (2 b0).
    roll = W[::100, names.index('ws1_roll_pos')]
    vert = W[::100, names.index('ws1_vert_pos')]
    k = 35 + np.arange(roll.size)
    np.testing.assert_allclose(roll, short_track.cross_level_m[k] / 1.5, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(vert, short_track.vertical_m[k], rtol=1e-9, atol=1e-15)


def test_rear_wheelset_is_front_wheelset_delayed(short_track):
    v, fs = 25.0, 200.0
    t, W, names = I.wheelset_inputs(short_track, v, AXLES, fs)
    lag = int(round((AXLES[0] - AXLES[3]) / v * fs))          # 0.7 s = 140 samples
    for q in ('lat_pos', 'vert_vel', 'roll_acc'):
        w1, w4 = W[:, names.index(f'ws1_{q}')], W[:, names.index(f'ws4_{q}')]
        np.testing.assert_allclose(w4[lag:], w1[:-lag], rtol=0, atol=1e-12 * np.max(abs(w1)))
    w1, w2 = W[:, names.index('ws1_vert_pos')], W[:, names.index('ws2_vert_pos')]
    assert not np.allclose(w1, w2)          # the wheelsets do see different inputs


def test_qs_lateral_acc_from_layout(short_track):
    lay = L.thesis_case(2)['layout']
    v = L.speed_limit_mps(300, 0.15)
    t, W, names = I.wheelset_inputs(short_track, v, AXLES, 50.0, layout=lay)
    np.testing.assert_allclose(W[:, -1], 0.98, rtol=1e-12)


def test_stream_blocks_equal_one_shot_and_loop_past_end(short_track):
    t, W, names = I.wheelset_inputs(short_track, 30.0, AXLES, 100.0)
    st = I.WheelsetInputStream(short_track, 30.0, AXLES, 100.0)
    blocks = [st.next_block(n) for n in (7, 300, 1, W.shape[0] - 308)]
    assert np.array_equal(np.vstack(blocks), W)
    assert st.remaining_samples == 0
    assert not st.next_block(5)[:, :9].any()            # front wheelset past the end -> 0
    lp = I.WheelsetInputStream(short_track, 30.0, AXLES, 100.0, loop=True)
    period_samples = int(round(short_track.meta['period_m'] / 30.0 * 100.0))
    Wl = lp.next_block(3 * period_samples)
    assert lp.remaining_samples is None
    # Away from the record ends the periodic and the plain spline agree.
    np.testing.assert_allclose(Wl[100:1000, :36], W[100:1000, :36], rtol=0,
                               atol=1e-6 * np.abs(W).max())
    # One period later (400.5 m / 30 m/s * 100 Hz = 1335 samples) the inputs repeat.
    np.testing.assert_allclose(Wl[period_samples:2 * period_samples], Wl[:period_samples],
                               rtol=0, atol=1e-9 * np.abs(Wl).max())
    # Smooth across the seam: no sample-to-sample jump larger than anywhere on the record.
    jumps = np.abs(np.diff(Wl[:, 3]))
    assert jumps.max() < 1.5 * np.abs(np.diff(W[:, 3])).max()


def test_wheelset_inputs_reject_bad_arguments(short_track):
    with pytest.raises(ValueError, match='strictly decreasing'):
        I.wheelset_inputs(short_track, 20.0, AXLES[::-1], 100.0)
    with pytest.raises(ValueError, match='4 wheelset positions'):
        I.wheelset_inputs(short_track, 20.0, AXLES[:3], 100.0)
    with pytest.raises(ValueError, match='speed_mps'):
        I.wheelset_inputs(short_track, float('nan'), AXLES, 100.0)
    with pytest.raises(ValueError, match='at most'):
        I.wheelset_inputs(short_track, 20.0, AXLES, 100.0, duration_s=60.0)
    with pytest.raises(ValueError, match='form'):
        I.wheelset_inputs(short_track, 20.0, AXLES, 100.0, form='eq4.3')
    rec = short_track
    plain = T.TrackRecord(rec.distance_m, rec.vertical_m, rec.lateral_m,
                          rec.cross_level_m, rec.gauge_m)        # no meta['periodic']
    with pytest.raises(ValueError, match='periodic'):
        I.WheelsetInputStream(plain, 20.0, AXLES, 100.0, loop=True)


# ------------------------------------------------------------------------------- CLI
def test_cli_generate_and_psd(tmp_path, capsys):
    out = tmp_path / 'g.csv'
    assert rail_main(['track', 'generate', '--spectrum', 'erri-high', '--length', '3000',
                      '--dx', '0.5', '--seed', '5', '--out', str(out), '--json']) == 0
    gen = json.loads(capsys.readouterr().out)
    assert gen['n_samples'] == 6001 and out.is_file()
    v = next(r for r in gen['channels'] if r['channel'] == 'vertical_m')
    assert v['rms_m'] == pytest.approx(v['target_rms_m'], rel=0.03)
    assert rail_main(['track', 'psd', str(out), '--out', str(tmp_path / 'png'),
                      '--json']) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep['spectrum'] == 'erri-high'                 # taken from the file's meta
    assert (tmp_path / 'png' / 'g_psd.png').stat().st_size > 10_000
    for row in rep['channels']:
        assert abs(row['mean_db']) < 0.5 and row['max_abs_db'] < 1.5
    assert rail_main(['track', 'psd', str(out)]) == 0
    assert 'worst octave' in capsys.readouterr().out


def test_cli_errors_exit_2(tmp_path, capsys):
    assert rail_main(['track', 'psd', str(tmp_path / 'none.csv')]) == 2
    assert 'not found' in capsys.readouterr().err
    bad = _write(tmp_path, 'distance_m,vertical_m\n0,0\n')
    assert rail_main(['track', 'psd', str(bad)]) == 2
    assert 'missing column' in capsys.readouterr().err
    assert rail_main(['track', 'generate', '--spectrum', 'fra-9', '--length', '100',
                      '--out', str(tmp_path / 'x.csv')]) == 2
    assert 'unknown spectrum' in capsys.readouterr().err
