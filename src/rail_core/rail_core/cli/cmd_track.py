"""``rail track``: generate synthetic track irregularities and check their spectra.

::

    rail track generate --spectrum erri-high --length 5000 --dx 0.5 --seed 0 --out t.csv
    rail track psd t.csv [--spectrum erri-high] [--out DIR] [--json]
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from rail_core.cli import CliError, checks
from rail_core.report import format_table, print_json
from rail_core.track import irregularities as T

__all__ = ['register']


def register(subparsers) -> None:
    p = subparsers.add_parser('track', help='track irregularities: generate, PSD check',
                              description='Generate synthetic track irregularities from a '
                                          'standard spectrum and check a record against it '
                                          '(Welch PSD, thesis Section 4.2.2).')
    sub = p.add_subparsers(dest='track_command', metavar='SUBCOMMAND')
    sub.required = True

    g = sub.add_parser('generate', help='synthetic irregularities from a standard spectrum')
    g.add_argument('--spectrum', required=True,
                   help='erri-low, erri-high, fra-1 .. fra-6')
    g.add_argument('--length', type=float, required=True, metavar='M', help='length (m)')
    g.add_argument('--dx', type=float, default=0.5, metavar='M', help='step (m), default 0.5')
    g.add_argument('--seed', type=int, default=0, help='random seed, default 0')
    g.add_argument('--out', required=True, metavar='FILE.csv', help='output CSV')
    g.add_argument('--band-min', type=float, default=1.0, metavar='M',
                   help='shortest wavelength (m), default 1')
    g.add_argument('--band-max', type=float, default=120.0, metavar='M',
                   help='longest wavelength (m), default 120')
    g.add_argument('--random-amplitude', action='store_true',
                   help='Rayleigh amplitudes (Gaussian process) instead of fixed ones')
    g.add_argument('--json', action='store_true', help='JSON report')
    g.set_defaults(func=_generate)

    q = sub.add_parser('psd', help='Welch PSD (thesis 4.2.2) against the target spectrum')
    q.add_argument('file', metavar='FILE.csv')
    q.add_argument('--spectrum', default=None,
                   help="target spectrum (default: the file's meta 'spectrum', if any)")
    q.add_argument('--out', default=None, metavar='DIR',
                   help='directory for the PNG (default: next to FILE)')
    q.add_argument('--band-min', type=float, default=None, metavar='M',
                   help="shortest wavelength for the ratio (default: file's band or 1)")
    q.add_argument('--band-max', type=float, default=None, metavar='M',
                   help="longest wavelength for the ratio (default: file's band or 120)")
    q.add_argument('--no-unit-check', action='store_true',
                   help='accept irregularities larger than a real track has (rms > 5 cm)')
    q.add_argument('--json', action='store_true', help='JSON report')
    q.set_defaults(func=_psd)


def _generate(args) -> int:
    checks.output_file(args.out, '--out')
    checks.positive(args.length, '--length', 'm')
    checks.positive(args.dx, '--dx', 'm')
    checks.size_limit(T.generated_track_bytes(args.length, args.dx),
                      f'--length {args.length:g} at --dx {args.dx:g}',
                      'give a shorter --length or a coarser --dx', T.MAX_TRACK_BYTES)
    if args.spectrum not in T.spectrum_names():
        raise CliError(f'--spectrum: unknown spectrum {args.spectrum!r}; known: '
                       f'{", ".join(T.spectrum_names())}')
    try:
        rec = T.generate_track(args.spectrum, args.length, args.dx, args.seed,
                               (args.band_min, args.band_max),
                               random_amplitude=args.random_amplitude)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        out = rec.to_csv(args.out)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f'cannot write {args.out}: {exc}') from None
    band = (args.band_min, args.band_max)
    rms = rec.rms()
    rows = []
    for c in T.CHANNELS:
        target = (T.spectrum(args.spectrum, c).rms(band)
                  if c in T.spectrum_channels(args.spectrum) else 0.0)
        rows.append({'channel': c, 'rms_m': rms[c], 'target_rms_m': target,
                     'max_abs_m': float(abs(rec.channel(c)).max())})
    report = {'file': str(out), 'spectrum': args.spectrum, 'length_m': rec.length_m,
              'dx_m': rec.dx_m, 'n_samples': rec.n_samples, 'seed': args.seed,
              'wavelength_band_m': list(band), 'channels': rows, 'meta': rec.meta}
    if args.json:
        print_json(report)
    else:
        print(format_table(['channel', 'rms (mm)', 'target rms (mm)', 'max |x| (mm)'],
                           [[r['channel'], r['rms_m'] * 1e3, r['target_rms_m'] * 1e3,
                             r['max_abs_m'] * 1e3] for r in rows],
                           title=f'{out}: {args.spectrum}, {rec.length_m:g} m at '
                                 f'{rec.dx_m:g} m, seed {args.seed}, band '
                                 f'{band[0]:g}-{band[1]:g} m'))
        if rec.meta.get('note'):
            print(f"\nnote: {rec.meta['note']}")
    return 0


def _psd(args) -> int:
    if args.out:
        checks.output_dir(args.out, '--out')
    try:
        rec = T.TrackRecord.from_csv(args.file, check_units=not args.no_unit_check)
    except T.TrackFileError as exc:
        raise CliError(str(exc)) from None
    name = args.spectrum or rec.meta.get('spectrum')
    if name is not None and name not in T.spectrum_names():
        if args.spectrum:
            raise CliError(f'unknown spectrum {name!r}; known: {", ".join(T.spectrum_names())}')
        name = None
    for flag, v in (('--band-min', args.band_min), ('--band-max', args.band_max)):
        if v is not None:
            checks.positive(v, flag, 'm')
    file_band = rec.meta.get('wavelength_band_m') or [1.0, 120.0]
    band = (args.band_min if args.band_min is not None else float(file_band[0]),
            args.band_max if args.band_max is not None else float(file_band[1]))
    out_dir = checks.output_dir(Path(args.out) if args.out else Path(args.file).resolve().parent,
                                '--out')
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f'{Path(args.file).stem}_psd.png'

    rows, curves = [], {}
    try:
        for c in T.CHANNELS:
            f, p = T.welch_psd(rec, c)
            row = {'channel': c, 'rms_m': rec.rms()[c], 'mean_db': None,
                   'max_abs_db': None, 'band_ratio': None, 'octaves': None}
            target = None
            if name is not None and c in T.spectrum_channels(name) and rec.rms()[c] > 0:
                fit = T.spectrum_fit(rec, name, c, band)
                row.update(mean_db=fit['mean_db'], max_abs_db=fit['max_abs_db'],
                           band_ratio=fit['band_ratio'], octaves=fit['octaves'])
                target = T.spectrum(name, c)
            rows.append(row)
            curves[c] = (f, p, target)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    _plot(png, curves, band, name, Path(args.file).name)

    report = {'file': str(args.file), 'spectrum': name, 'wavelength_band_m': list(band),
              'welch': {'window': 'hamming', 'sections': 8, 'overlap': 0.5},
              'png': str(png), 'channels': rows}
    if args.json:
        print_json(report)
    else:
        print(format_table(['channel', 'rms (mm)', 'band ratio', 'mean octave (dB)',
                            'worst octave (dB)'],
                           [[r['channel'], r['rms_m'] * 1e3, r['band_ratio'], r['mean_db'],
                             r['max_abs_db']] for r in rows],
                           title=f'{args.file}: Welch PSD (Hamming, 8 sections, 50 %) vs '
                                 f'{name or "no target"}, band {band[0]:g}-{band[1]:g} m'))
        print(f'\nplot: {png}')
    return 0


def _plot(png: Path, curves: dict, band, name, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
    for ax, (c, (f, p, target)) in zip(axes.flat, curves.items()):
        m = f > 0
        if np.any(p[m] > 0):
            ax.loglog(f[m], p[m], lw=0.8, label='Welch estimate')
        if target is not None:
            ax.loglog(f[m], target(f[m]), 'k--', lw=1.0, label=f'target {name}')
        for lam in band:
            ax.axvline(1.0 / lam, color='0.7', lw=0.6)
        ax.set_title(c)
        ax.set_xlabel('spatial frequency (cycles/m)')
        ax.set_ylabel('PSD (m$^2$/(cycle/m))')
        ax.grid(True, which='both', alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8)
    fig.suptitle(f'{title}: Welch PSD (Hamming, 8 sections, 50 % overlap)')
    fig.savefig(png, dpi=110)
    plt.close(fig)
