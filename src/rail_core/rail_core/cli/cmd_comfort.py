"""``rail comfort``: comfort weightings and ride indices (thesis Section 2.3).

- ``rail comfort weighting --filter NAME --freq F1,F2,... [--json]``: gain |H(j 2 pi f)|.
- ``rail comfort evaluate FILE.csv --fs HZ --direction z|y [--column NAME] [--json]``:
  Wz (eq. 2.1), crest factor, Sperling Wz, ISO 2631-1 a_w, EN 12299 N_MV of one record.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from rail_core import comfort
from rail_core.cli import CliError
from rail_core.report import format_table, print_json


def register(subparsers) -> None:
    p = subparsers.add_parser('comfort', help='comfort weightings and ride indices (Wz, '
                                              'crest factor, Sperling, ISO 2631, EN 12299)',
                              description=__doc__)
    sub = p.add_subparsers(dest='comfort_command', metavar='SUBCOMMAND')
    sub.required = True

    w = sub.add_parser('weighting', help='gain of a weighting filter at given frequencies')
    w.add_argument('--filter', required=True, metavar='NAME',
                   help='one of: ' + ', '.join(comfort.FILTER_NAMES))
    w.add_argument('--freq', required=True, metavar='F1,F2,...',
                   help='comma-separated frequencies in Hz')
    w.add_argument('--json', action='store_true', help='print JSON')
    w.set_defaults(func=_cmd_weighting)

    e = sub.add_parser('evaluate', help='all comfort indices of one acceleration record')
    e.add_argument('file', metavar='FILE.csv',
                   help='CSV with one column of accelerations (m/s^2), header optional; '
                        'or several named columns with --column')
    e.add_argument('--fs', required=True, type=float, metavar='HZ', help='sample rate (Hz)')
    e.add_argument('--direction', default='z', choices=comfort.DIRECTIONS,
                   help="'z' vertical (default), 'y' lateral, 'x' longitudinal")
    e.add_argument('--column', metavar='NAME', help='column to use (needs a header row)')
    e.add_argument('--json', action='store_true', help='print JSON')
    e.set_defaults(func=_cmd_evaluate)


def _parse_freqs(text: str) -> list[float]:
    out = []
    for item in text.split(','):
        item = item.strip()
        if not item:
            continue
        try:
            v = float(item)
        except ValueError:
            raise CliError(f'--freq: {item!r} is not a number (give e.g. --freq 1,4,8)') \
                from None
        if not math.isfinite(v) or v < 0:
            raise CliError(f'--freq: {item!r} must be a finite frequency >= 0 Hz')
        out.append(v)
    if not out:
        raise CliError('--freq: give at least one frequency, e.g. --freq 1,4,8')
    return out


def _cmd_weighting(args) -> int:
    try:
        filt = comfort.get_filter(args.filter)
    except ValueError as exc:
        raise CliError(f'--filter: {exc}') from None
    freqs = _parse_freqs(args.freq)
    g = filt.gain(np.array(freqs))
    if args.json:
        print_json({'filter': filt.name, 'description': filt.description,
                    'source': filt.source, 'freq_hz': freqs, 'gain': g.tolist(),
                    'gain_db': (20 * np.log10(np.maximum(g, 1e-300))).tolist()})
    else:
        rows = [(f, gi, 20 * math.log10(gi) if gi > 0 else None) for f, gi in zip(freqs, g)]
        print(format_table(['freq_hz', 'gain', 'gain_db'], rows,
                           title=f'{filt.name}: {filt.description} ({filt.source})'))
    return 0


def read_acc_csv(path: str | Path, column: str | None = None) -> np.ndarray:
    """Read one column of accelerations from a CSV file (header row optional).

    Raises :class:`CliError` with an actionable message for a missing file, an empty or
    non-numeric file, several columns without ``column``, or an unknown column.
    """
    path = Path(path)
    if not path.is_file():
        raise CliError(f'{path}: no such file')
    try:
        with path.open(newline='') as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise CliError(f'{path}: cannot read as CSV text ({exc})') from None
    if not rows:
        raise CliError(f'{path}: file is empty; expected one column of accelerations (m/s^2)')

    def is_num(cell: str) -> bool:
        try:
            float(cell)
            return True
        except ValueError:
            return False

    header = None
    if not all(is_num(c.strip()) for c in rows[0]):
        header = [c.strip() for c in rows[0]]
        rows = rows[1:]
    ncol = len(header) if header is not None else len(rows[0]) if rows else 0
    if column is not None:
        if header is None:
            raise CliError(f'{path}: --column {column!r} given but the file has no header '
                           f'row; add a header or omit --column')
        if column not in header:
            raise CliError(f'{path}: no column {column!r}; columns are: {", ".join(header)}')
        idx = header.index(column)
    else:
        if ncol != 1:
            names = ', '.join(header) if header else f'{ncol} unnamed columns'
            raise CliError(f'{path}: {ncol} columns ({names}); choose one with --column NAME')
        idx = 0
    if not rows:
        raise CliError(f'{path}: no data rows after the header')
    values = np.empty(len(rows))
    first_line = 2 if header is not None else 1
    for k, r in enumerate(rows):
        if len(r) != ncol:
            raise CliError(f'{path}: line {k + first_line}: {len(r)} cells, but the '
                           f'{"header has" if header is not None else "first line has"} '
                           f'{ncol} (a decimal comma? write decimals with a point)')
        cell = r[idx].strip()
        try:
            v = float(cell)
        except ValueError:
            raise CliError(f'{path}: line {k + first_line}: {cell!r} is not a number '
                           f'(expected acceleration in m/s^2)') from None
        if not math.isfinite(v):
            raise CliError(f'{path}: line {k + first_line}: non-finite value {cell!r}')
        values[k] = v
    return values


def _cmd_evaluate(args) -> int:
    acc = read_acc_csv(args.file, args.column)
    try:
        res = comfort.evaluate(acc, args.fs, args.direction)
    except ValueError as exc:
        raise CliError(f'{args.file}: {exc}') from None
    res['file'] = str(args.file)
    if args.column:
        res['column'] = args.column
    if args.json:
        print_json(res)
        return 0
    f = res['filters']
    rows = [
        ('wz', res['wz'], '-', f'ride index (100 rms)^0.3, thesis eq. 2.1, {f["wz"]}'),
        ('crest_factor', res['crest_factor'], '-', f'max/rms of {f["wz"]} output (< 9)'),
        ('wz_sperling', res['wz_sperling'], '-', f'Sperling (r.m.s. form, Welch spectrum), '
                                                 f'{f["wz_sperling"]}'),
        ('a_w_iso', res['a_w_iso'], 'm/s^2', f'ISO 2631-1 weighted rms, {f["a_w_iso"]}'),
        ('n_mv', res['n_mv'], '-', f'EN 12299 N_MV (this axis only), {f["n_mv"]}'),
        ('rms', res['rms'], 'm/s^2', 'unweighted rms'),
        ('rms_weighted', res['rms_weighted'], 'm/s^2', f'rms of {f["wz"]} output'),
        ('duration_s', res['duration_s'], 's', f'{res["n_samples"]} samples'),
        ('fs_hz', res['fs_hz'], 'Hz', 'sample rate'),
    ]
    print(format_table(['index', 'value', 'unit', 'definition'], rows,
                       title=f'{args.file}: direction {res["direction"]}'))
    for note in res['notes']:
        print(f'note: {note}')
    return 0
