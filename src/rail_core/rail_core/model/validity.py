"""Frequency range of linear-model validity (thesis Chapter 6).

Two self-checks of a linear vehicle model, as in thesis Sections 6.1 and 6.2:

1. **Same transfer function, different outputs** (Section 6.1).  The car-body vertical
   motion at each sensor point is available as acceleration ``acc_<pos>``, velocity
   ``velz_<pos>`` and displacement ``disp_<pos>``; the suspension deflection as ``defl_<pos>``
   and its rate ``vel_act_<pos>``.  In theory ``G_acc = s G_vel = s^2 G_disp`` and
   ``G_defl = G_defl_rate / s``; :func:`derivative_consistency` measures the disagreement
   (dB and degrees) from every actuator and every wheelset's vertical track acceleration.
2. **Physical low-frequency limits** (Section 6.2), with all four vertical track
   accelerations in phase (Appendix-B form): a slow uniform rise of the track carries the
   whole vehicle with it, so car-body acceleration / track acceleration -> 1 (0 dB), and the
   secondary deflection / track acceleration -> the static deflection under gravity
   divided by g (the track accelerating up at ``a`` loads the suspension like extra gravity
   ``a``).  :func:`low_frequency_limits` checks both.

:func:`validity_report` combines them into the band where the model is self-consistent.

Unlike the thesis's Simpack export (inconsistent below about 1 Hz), our model is built
from physics with exact output equations (``acc`` rows are ``C_acc = T A``, not a separate
linearisation), so the checks hold down to the numerical floor of double precision; the
report says where that floor is, measured, not assumed.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from rail_core.model.forms import to_appendix_b
from rail_core.plotting import FREQUENCY_LABEL, Curve, Panel, figure
from rail_core.signals import POSITIONS
from rail_core.statespace import NamedStateSpace

__all__ = ['POSITIONS', 'DEFAULT_TOL', 'default_grid', 'derivative_consistency',
           'low_frequency_limits', 'validity_report', 'plot_validity']

#: agreement within 1 dB / 5 degrees, limits within 1 dB
DEFAULT_TOL = dict(db=1.0, deg=5.0, limit_db=1.0)
#: below this, the Section 6.2 limits must hold (lowest suspension mode of our vehicle
#: is about 0.6 Hz; the in-phase responses are within 0.1 dB of their limits at 0.1 Hz)
LIMIT_CHECK_BELOW_HZ = 0.1


def default_grid(fmin_hz: float = 1e-6, fmax_hz: float = 1e4, per_decade: int = 10) -> np.ndarray:
    """Logarithmic frequency grid (Hz) for the checks."""
    if not (0 < fmin_hz < fmax_hz and math.isfinite(fmax_hz)):
        raise ValueError(f'need 0 < fmin_hz < fmax_hz, got {fmin_hz!r}, {fmax_hz!r}')
    if int(per_decade) < 1:
        raise ValueError(f'per_decade must be >= 1, got {per_decade!r}')
    n = int(round(per_decade * math.log10(fmax_hz / fmin_hz))) + 1
    return np.logspace(math.log10(fmin_hz), math.log10(fmax_hz), max(n, 2))


def _appendix_b(model: NamedStateSpace) -> NamedStateSpace:
    if not isinstance(model, NamedStateSpace):
        raise TypeError(f'model must be a NamedStateSpace, got {type(model).__name__}')
    if model.is_discrete:
        raise ValueError('the validity checks need a continuous-time model')
    if model.meta.get('form') == 'appendix-b':
        return model
    return to_appendix_b(model)


def _check_grid(freqs_hz) -> np.ndarray:
    f = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
    if f.ndim != 1 or f.size < 2:
        raise ValueError('freqs_hz must be a 1-D grid of at least 2 frequencies')
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError('freqs_hz must be finite and > 0 (the checks divide by s)')
    if np.any(np.diff(f) <= 0):
        raise ValueError('freqs_hz must be strictly increasing')
    return f


def _check_tol(tol: dict | None) -> dict:
    t = dict(DEFAULT_TOL)
    if tol:
        unknown = set(tol) - set(t)
        if unknown:
            raise ValueError(f'unknown tolerance key(s) {sorted(unknown)}; known {sorted(t)}')
        t.update(tol)
    for k, v in t.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f'tolerance {k} must be positive, got {v!r}')
    return t


def _err(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dB and degree difference of two complex responses (inf where one is zero)."""
    with np.errstate(divide='ignore', invalid='ignore'):
        r = a / b
        db = np.abs(20.0 * np.log10(np.abs(r)))
        deg = np.abs(np.degrees(np.angle(r)))
    bad = ~np.isfinite(db)
    db[bad] = np.inf
    deg[~np.isfinite(deg)] = np.inf
    return db, deg


def _band(f: np.ndarray, ok: np.ndarray, prefer: tuple[float, float] = (1.0, 40.0)):
    """Largest contiguous run of ``ok`` grid points (the one covering ``prefer`` if any)."""
    runs, start = [], None
    for i, good in enumerate(list(ok) + [False]):
        if good and start is None:
            start = i
        elif not good and start is not None:
            runs.append((start, i - 1))
            start = None
    if not runs:
        return None
    cover = [r for r in runs if f[r[0]] <= prefer[0] and f[r[1]] >= prefer[1]]
    lo, hi = (cover or sorted(runs, key=lambda r: r[1] - r[0]))[-1]
    return [float(f[lo]), float(f[hi])]


def _sensor_names(model: NamedStateSpace) -> list[str]:
    pos = [p for p in POSITIONS
           if all(n in model.output_names for n in (f'acc_{p}', f'disp_{p}', f'velz_{p}'))]
    if not pos:
        raise ValueError('model lacks the acc_/disp_/velz_<pos> outputs needed for Section '
                         '6.1 (build it with rail_core.model.vehicle.build_vehicle_model)')
    return pos


def _vertical_track_inputs(model: NamedStateSpace) -> list[str]:
    names = [n for n in model.disturbance_names if n.endswith('_vert_acc')]
    if not names:
        raise ValueError('model has no *_vert_acc disturbance inputs')
    return names


def _responses(mb: NamedStateSpace, f: np.ndarray) -> dict:
    """One frequency sweep from ``u`` and every ``*_vert_acc`` to all outputs the checks use."""
    pos = _sensor_names(mb)
    wv = _vertical_track_inputs(mb)
    outs = []
    for p in pos:
        outs += [f'acc_{p}', f'disp_{p}', f'velz_{p}']
        if f'defl_{p}' in mb.output_names and f'vel_act_{p}' in mb.output_names:
            outs += [f'defl_{p}', f'vel_act_{p}']
    sub = mb.select(outputs=outs, disturbances=wv)
    both = NamedStateSpace.build(sub.A, np.hstack([sub.B, sub.N]), None, sub.C,
                                 np.hstack([sub.D, sub.M]))
    return dict(G=both.freqresp(f, inputs='u'), freqs_hz=f, positions=pos,
                idx={n: i for i, n in enumerate(sub.output_names)},
                in_names=list(sub.input_names) + list(sub.disturbance_names))


def derivative_consistency(model: NamedStateSpace, freqs_hz=None,
                           tol: dict | None = None, _resp: dict | None = None) -> dict:
    """Thesis Section 6.1: the same transfer function from position, velocity, acceleration.

    For every sensor position and every input (the actuators and each wheelset's vertical
    track acceleration, Appendix-B form) compares

    - ``acc`` with ``s^2 disp`` and with ``s velz`` (car body, vertical),
    - ``defl`` with ``vel_act / s`` (suspension deflection and its rate),

    and reports the largest disagreement in dB and degrees per frequency and the band
    where all agree within ``tol`` (default 1 dB / 5 deg).

    Returns
    -------
    dict
        ``freqs_hz``, ``max_db[f]``, ``max_deg[f]`` (worst over all checks),
        ``checks`` (one per (family, output, input, version) with its worst errors and own
        band), ``band_hz`` ``[lo, hi]`` or ``None``, ``tol``.
    """
    t = _check_tol(tol)
    mb = _appendix_b(model)
    f = _check_grid(default_grid() if freqs_hz is None else freqs_hz)
    resp = _resp if _resp is not None else _responses(mb, f)
    G, idx, in_names, pos = resp['G'], resp['idx'], resp['in_names'], resp['positions']
    s = 2j * np.pi * f
    checks = []
    worst_db = np.zeros(f.size)
    worst_deg = np.zeros(f.size)
    for p in pos:
        pairs = [('car body', f'acc_{p}', f'disp_{p}', 's^2 * disp', s ** 2),
                 ('car body', f'acc_{p}', f'velz_{p}', 's * velz', s)]
        if f'defl_{p}' in idx:
            pairs.append(('deflection', f'defl_{p}', f'vel_act_{p}', 'vel_act / s', 1.0 / s))
        for family, ref, other, label, factor in pairs:
            for j, inp in enumerate(in_names):
                a = G[:, idx[ref], j]
                b = factor * G[:, idx[other], j]
                db, deg = _err(a, b)
                ok = (db <= t['db']) & (deg <= t['deg'])
                worst_db = np.maximum(worst_db, db)
                worst_deg = np.maximum(worst_deg, deg)
                checks.append(dict(family=family, output=ref, version=label, input=inp,
                                   max_db=float(db.max()), max_deg=float(deg.max()),
                                   band_hz=_band(f, ok)))
    ok = (worst_db <= t['db']) & (worst_deg <= t['deg'])
    return dict(freqs_hz=f, max_db=worst_db, max_deg=worst_deg, ok=ok, checks=checks,
                band_hz=_band(f, ok), tol=t, positions=pos, responses=resp)


def _static_per_unit_acc(model: NamedStateSpace, outputs: Sequence[str]) -> np.ndarray | None:
    """Static response per unit upward track acceleration = gravity response / g."""
    Bg = model.meta.get('gravity_state_input')
    g = model.meta.get('gravity')
    if Bg is None or not g:
        return None
    Bg = np.asarray(Bg, float) * g
    n0 = Bg.size
    A0 = model.A[:n0, :n0]
    x = -np.linalg.solve(A0, Bg)
    C = model.C[model.output_index(list(outputs)), :n0]
    return C @ x / g


def low_frequency_limits(model: NamedStateSpace, freqs_hz=None, tol: dict | None = None,
                         check_below_hz: float = LIMIT_CHECK_BELOW_HZ,
                         _resp: dict | None = None) -> dict:
    """Thesis Section 6.2: low-frequency asymptotes with all vertical track inputs in phase.

    The four ``ws<k>_vert_acc`` inputs (Appendix-B form) are driven together (no delay).
    Physical limits as ``f -> 0``:

    - car-body vertical acceleration / track acceleration -> 1 (0 dB), computed directly
      (``acc``) and from ``s^2 disp`` (the thesis's Figure 6.10 comparison);
    - deflection / track acceleration -> ``defl_static(gravity) / g`` (constant, negative =
      compressed), Figure 6.11.

    Each limit is checked at the grid frequencies ``<= check_below_hz``; the result says
    up to which frequency the response stays within ``tol['limit_db']`` of the limit
    (``within_tol_up_to_hz``, physics: until the suspension modes) and the lowest
    frequency above every failing point (``valid_from_hz``; the grid minimum if none fails).
    """
    t = _check_tol(tol)
    if not (math.isfinite(check_below_hz) and check_below_hz > 0):
        raise ValueError(f'check_below_hz must be positive, got {check_below_hz!r}')
    mb = _appendix_b(model)
    f = _check_grid(default_grid() if freqs_hz is None else freqs_hz)
    wv = [f'ws{k}_vert_acc' for k in range(1, 5)]
    missing = [w for w in wv if w not in mb.disturbance_names]
    if missing:
        raise ValueError(f'model lacks the vertical track inputs {missing}')
    resp = _resp if _resp is not None else _responses(mb, f)
    pos, idx = resp['positions'], resp['idx']
    cols = [resp['in_names'].index(w) for w in wv]
    G = resp['G'][:, :, cols].sum(axis=2)                # all inputs in phase
    defl = [f'defl_{p}' for p in pos if f'defl_{p}' in idx]
    s = 2j * np.pi * f
    static = _static_per_unit_acc(mb, defl) if defl else None
    region = f <= check_below_hz
    if not np.any(region):
        raise ValueError(f'no grid frequency at or below check_below_hz = {check_below_hz:g} Hz')
    res = []

    def one(name, version, H, limit):
        with np.errstate(divide='ignore', invalid='ignore'):
            err = np.abs(20.0 * np.log10(np.abs(H / limit)))
        err[~np.isfinite(err)] = np.inf
        ok = err <= t['limit_db']
        fail = f[region & ~ok]
        # lowest frequency above every failing point in the check region
        valid_from = float(f[0]) if fail.size == 0 else (
            float(f[f > fail.max()][0]) if np.any(f > fail.max()) else None)
        # from valid_from (above every failing point), walk up while within tolerance
        up_to = None
        if valid_from is not None:
            i = int(np.searchsorted(f, valid_from))
            if ok[i]:
                while i + 1 < f.size and ok[i + 1]:
                    i += 1
                up_to = float(f[i])
        res.append(dict(output=name, version=version, limit=complex(limit),
                        limit_db=float(20 * np.log10(abs(limit))),
                        err_db=err, ok_in_region=bool(np.all(ok[region])),
                        worst_err_db_in_region=float(err[region].max()),
                        valid_from_hz=valid_from, within_tol_up_to_hz=up_to,
                        response=H))

    for p in pos:
        one(f'acc_{p}', 'acc', G[:, idx[f'acc_{p}']], 1.0)
        one(f'acc_{p}', 's^2 * disp', s ** 2 * G[:, idx[f'disp_{p}']], 1.0)
    if static is not None:
        for name, lim in zip(defl, static):
            one(name, 'defl', G[:, idx[name]], float(lim))
    froms = [r['valid_from_hz'] for r in res]
    valid_from = None if any(v is None for v in froms) else max(froms)
    return dict(freqs_hz=f, check_below_hz=check_below_hz, tol=t, limits=res,
                valid_from_hz=valid_from,
                all_hold=bool(all(r['ok_in_region'] for r in res)))


def validity_report(model: NamedStateSpace, freqs_hz=None, tol: dict | None = None,
                    check_below_hz: float = LIMIT_CHECK_BELOW_HZ) -> dict:
    """Chapter 6 summary: where is the linear model self-consistent?

    ``self_consistent_band_hz = [max(consistency lower end, limits valid_from),
    consistency upper end]``.  Returns a dict (JSON-able via ``rail_core.report``) with the
    band, the tolerances, per-check worst errors and the thesis's own conclusion for
    comparison (1-10 Hz trusted, inconsistent below ~1 Hz).
    """
    _check_tol(tol)
    f = _check_grid(default_grid() if freqs_hz is None else freqs_hz)
    mb = _appendix_b(model)
    resp = _responses(mb, f)
    cons = derivative_consistency(mb, f, tol, _resp=resp)
    lim = low_frequency_limits(mb, f, tol, check_below_hz, _resp=resp)
    band = cons['band_hz']
    if band is not None and lim['valid_from_hz'] is not None:
        band = [max(band[0], lim['valid_from_hz']), band[1]]
        if band[0] > band[1]:
            band = None
    elif lim['valid_from_hz'] is None:
        band = None
    f = cons['freqs_hz']
    summary = dict(
        note=("Our physical vehicle model (not the thesis's Simpack export of the Bombardier "
              "coach). Outputs are exact by construction, so disagreement only appears "
              "where double-precision round-off dominates."),
        tol=cons['tol'], grid_hz=[float(f[0]), float(f[-1]), int(f.size)],
        consistency_band_hz=cons['band_hz'],
        consistency_worst_db_1_40hz=float(cons['max_db'][(f >= 1) & (f <= 40)].max())
        if np.any((f >= 1) & (f <= 40)) else None,
        consistency_worst_deg_1_40hz=float(cons['max_deg'][(f >= 1) & (f <= 40)].max())
        if np.any((f >= 1) & (f <= 40)) else None,
        limits=[{k: v for k, v in r.items() if k not in ('err_db', 'response')}
                for r in lim['limits']],
        limits_check_below_hz=lim['check_below_hz'], limits_valid_from_hz=lim['valid_from_hz'],
        limits_all_hold=lim['all_hold'],
        self_consistent_band_hz=band,
        thesis=dict(band_hz=[1.0, 10.0], remark='thesis Section 6.4: inconsistent below about '
                    '1 Hz and above ~1e5 Hz; 1-10 Hz reasonable; comfort band 2-40 Hz'),
        checks=[{k: v for k, v in c.items()} for c in cons['checks']])
    return dict(summary=summary, consistency=cons, limits=lim)


def plot_validity(report: dict, out_dir, prefix: str = 'validity') -> list[Path]:
    """Figures 6.1-6.11 style (:mod:`rail_core.plotting`): the disagreement of the three
    versions over frequency (``<prefix>_error.png``), and the three versions of selected
    transfer functions with the low-frequency limits (``<prefix>_transfer_functions.png``).
    Returns the PNG paths."""
    out_dir = Path(out_dir)
    cons, lim = report['consistency'], report['limits']
    f = cons['freqs_hz']
    s = 2j * np.pi * f
    tol = cons['tol']
    band = report['summary']['self_consistent_band_hz']
    band = tuple(band) if band else None
    red = dict(color='r', ls='--')
    error = [
        Panel([Curve(f, np.maximum(cons['max_db'], 1e-16), 'worst over all checks')],
              hlines=[(tol['db'], f"tolerance {tol['db']:g} dB", red)], band=band,
              band_label='self-consistent band', ylabel='|gain difference| (dB)',
              title='Same transfer function from acc / vel / disp outputs (thesis Section 6.1)'),
        Panel([Curve(f, np.maximum(cons['max_deg'], 1e-16))],
              hlines=[(tol['deg'], f"tolerance {tol['deg']:g} deg", red)], band=band,
              band_label='self-consistent band', ylabel='|phase difference| (deg)',
              xlabel=FREQUENCY_LABEL)]
    paths = [figure(out_dir / f'{prefix}_error.png', error, sharex=True)]

    resp = cons['responses']
    pos = cons['positions'][0]
    rows = [resp['idx'][n] for n in (f'acc_{pos}', f'disp_{pos}', f'velz_{pos}', f'defl_{pos}',
                                      f'vel_act_{pos}')]
    Gw = resp['G'][:, rows, resp['in_names'].index('ws1_vert_acc')]
    Gu = resp['G'][:, rows, resp['in_names'].index(f'act_{pos}')]
    per_acc, per_n = '|G| ((m/s^2) / (m/s^2))', '|G| (m/s^2 / N)'
    defl_per_acc, defl_per_n = '|G| (m / (m/s^2))', '|G| (m / N)'

    def acc_versions(G):
        return [Curve(f, np.abs(G[:, 0]), 'acc', dict(lw=2.5)),
                Curve(f, np.abs(s ** 2 * G[:, 1]), 's^2 disp', dict(ls='--')),
                Curve(f, np.abs(s * G[:, 2]), 's velz', dict(ls=':'))]

    def defl_versions(G):
        return [Curve(f, np.abs(G[:, 3]), 'defl', dict(lw=2.5)),
                Curve(f, np.abs(G[:, 4] / s), 'vel_act / s', dict(ls='--'))]

    limits = {'acc': ([], []), 'defl': ([], [])}
    for r in lim['limits']:
        if r['output'].endswith(pos):
            curves, hlines = limits['acc' if r['output'].startswith('acc') else 'defl']
            curves.append(Curve(f, np.abs(r['response']), r['version'],
                                dict(ls='--' if '*' in r['version'] else '-', lw=2.0)))
            if '*' not in r['version']:
                hlines.append((abs(r['limit']), f"limit |{r['limit'].real:.3g}|",
                               dict(color='k', ls=':')))
    tf = [Panel(acc_versions(Gw), title=f'acc {pos} per ws1 vert acc (Fig. 6.1)',
                ylabel=per_acc),
          Panel(defl_versions(Gw), title=f'defl {pos} per ws1 vert acc (Fig. 6.3)',
                ylabel=defl_per_acc),
          Panel(limits['acc'][0], hlines=limits['acc'][1], ylabel=per_acc,
                title='car-body acc, all vertical track acc in phase (Fig. 6.10)'),
          Panel(acc_versions(Gu), title=f'acc {pos} per act {pos} (Fig. 6.6)', ylabel=per_n),
          Panel(defl_versions(Gu), title=f'defl {pos} per act {pos} (Fig. 6.7)',
                ylabel=defl_per_n),
          Panel(limits['defl'][0], hlines=limits['defl'][1], ylabel=defl_per_acc,
                title='deflection, all vertical track acc in phase (Fig. 6.11)')]
    for p in tf:
        p.xlabel, p.band = FREQUENCY_LABEL, band
    paths.append(figure(out_dir / f'{prefix}_transfer_functions.png', tf, ncols=3,
                        footnote="our vehicle model (not the thesis's Bombardier coach); "
                                 "shaded: self-consistent band"))
    return paths
