"""Track irregularity records, standard spectra, synthetic tracks and Welch PSD (thesis Ch. 4.2).

The thesis drives its vehicle model with measured irregularities (Bombardier, 0.5 m
sampling, Section 4.2) that are not public.  This module supplies the replacement: a
validated record type (:class:`TrackRecord`, CSV on disk), the published standard spectra
(ERRI B176 / ORE low and high level, US FRA classes 1-6), a reproducible generator
(:func:`generate_track`) and the Welch estimate of Section 4.2.2 (:func:`welch_psd`:
Hamming window, 8 sections, 50 % overlap) to check one against the other.

Conventions (SI, fixed for the whole project)
---------------------------------------------
* ``distance_m``: position along the track, strictly increasing, uniform step.
* ``vertical_m``: vertical level (mean of both rails), positive up (+z).
* ``lateral_m``: alignment (mean of both rails), positive to the left (+y).
* ``cross_level_m``: left rail height minus right rail height.  The wheelset roll input is
  ``cross_level_m / (2 b0)`` with ``2 b0 = 1.5 m``; positive = left side up, i.e. positive
  rotation about +x.
* ``gauge_m``: gauge *irregularity* (deviation from the nominal gauge), not the gauge.
* Spectra: **one-sided** PSD.  A :class:`TrackSpectrum` is called with the spatial
  frequency ``n`` in cycles/m and returns m^2/(cycle/m) (the unit ``scipy.signal.welch``
  gives for ``fs = 1/dx``); :meth:`TrackSpectrum.psd_omega` takes the angular spatial
  frequency ``Omega = 2 pi n`` in rad/m and returns m^2/(rad/m), the form the spectra are
  published in.  ``S_n(n) = 2 pi S_Omega(2 pi n)``; both integrate to the same variance.

CSV format
----------
::

    # rail_core track record
    # spectrum = "erri-high"
    # seed = 0
    distance_m,vertical_m,lateral_m,cross_level_m,gauge_m
    0,0.00123,...

Optional ``#`` lines at the top carry metadata as ``key = <JSON value>`` (other comment
lines are kept as free text under ``meta['comments']``), then exactly one header row with
the five columns above (any order, no others), then one row per sample, SI units.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from rail_core import spectra

__all__ = [
    'CHANNELS', 'CSV_COLUMNS', 'TWO_B0_M', 'TrackFileError', 'TrackRecord',
    'TrackSpectrum', 'spectrum', 'spectrum_names', 'spectrum_channels',
    'generate_track', 'generated_track_bytes', 'MAX_TRACK_BYTES', 'welch_psd',
    'spectrum_fit',
]

#: Irregularity channels, in CSV/record order.
CHANNELS = ('vertical_m', 'lateral_m', 'cross_level_m', 'gauge_m')
#: The largest working memory :func:`generate_track` may take (bytes).
MAX_TRACK_BYTES = 2 * 1024 ** 3
#: Arrays of the record's length that generation holds at once: distance and the four
#: channels, the spectrum (complex, half length) and the inverse FFT's work arrays.
_GENERATION_ARRAYS = 8
#: CSV columns (exactly these, in this order when written).
CSV_COLUMNS = ('distance_m',) + CHANNELS
#: Distance between the nominal wheel-rail contact points, 2 b0 (thesis eq. 5.1).
TWO_B0_M = 1.5

# Limits above which a file "looks like millimetres" (a real track has rms of a few mm).
_RMS_LIMIT_M = 0.05
_MAX_LIMIT_M = 0.2


class TrackFileError(ValueError):
    """A track file is missing, unreadable or does not hold a valid irregularity record."""


def _channel_key(channel: str) -> str:
    """Accept ``'vertical'`` or ``'vertical_m'``; return the record column name."""
    key = str(channel)
    if not key.endswith('_m'):
        key += '_m'
    if key not in CHANNELS:
        raise ValueError(f'channel must be one of {", ".join(CHANNELS)}, got {channel!r}')
    return key


# =============================================================================== record
@dataclasses.dataclass(frozen=True, eq=False)
class TrackRecord:
    """Track irregularities sampled at a uniform distance step (thesis Section 4.2).

    Parameters
    ----------
    distance_m : array_like
        Position along the track (m), strictly increasing with a uniform step.
    vertical_m, lateral_m, cross_level_m, gauge_m : array_like
        Irregularities (m), same length as ``distance_m`` (see the module conventions).
    meta : dict
        Provenance (spectrum, seed, band, source file ...), JSON-able.

    Raises
    ------
    ValueError
        If an array is not 1-D, lengths differ, a value is not finite, there are fewer
        than 2 samples, or the distance is not strictly increasing and uniform.
    """

    distance_m: np.ndarray
    vertical_m: np.ndarray
    lateral_m: np.ndarray
    cross_level_m: np.ndarray
    gauge_m: np.ndarray
    meta: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        n = None
        for name in CSV_COLUMNS:
            arr = np.array(getattr(self, name), dtype=float, copy=True)
            if arr.ndim != 1:
                raise ValueError(f'{name} must be a 1-D array, got {arr.ndim} dimensions')
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise ValueError(f'{name} has {arr.size} samples, distance_m has {n}')
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ValueError(f'{name} contains NaN or infinite values (first at sample '
                                 f'{bad[0]}, {bad.size} in all)')
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if n < 2:
            raise ValueError(f'a track record needs at least 2 samples, got {n}')
        d = np.diff(self.distance_m)
        if np.any(d <= 0):
            i = int(np.flatnonzero(d <= 0)[0])
            raise ValueError(f'distance_m must be strictly increasing: sample {i + 1} '
                             f'({self.distance_m[i + 1]!r}) does not exceed sample {i} '
                             f'({self.distance_m[i]!r})')
        step = (self.distance_m[-1] - self.distance_m[0]) / (n - 1)
        tol = 1e-6 * step + 1e-12 * max(abs(self.distance_m[0]), abs(self.distance_m[-1]))
        dev = np.abs(d - step)
        if np.any(dev > tol):
            i = int(np.argmax(dev))
            raise ValueError(f'distance_m is not uniform: step {d[i]!r} m at sample {i} '
                             f'differs from the mean step {step!r} m')
        object.__setattr__(self, 'meta', dict(self.meta or {}))

    # ----------------------------------------------------------------- properties
    @property
    def n_samples(self) -> int:
        return self.distance_m.size

    @property
    def dx_m(self) -> float:
        """Uniform distance step (m)."""
        return float((self.distance_m[-1] - self.distance_m[0]) / (self.n_samples - 1))

    @property
    def length_m(self) -> float:
        """Distance from the first to the last sample (m)."""
        return float(self.distance_m[-1] - self.distance_m[0])

    def channel(self, name: str) -> np.ndarray:
        """One irregularity channel by name (``'vertical'`` or ``'vertical_m'``)."""
        return getattr(self, _channel_key(name))

    def rms(self) -> dict[str, float]:
        """Root mean square of each channel about zero (m)."""
        return {c: float(np.sqrt(np.mean(getattr(self, c) ** 2))) for c in CHANNELS}

    # ------------------------------------------------------------------ transforms
    def scaled(self, factor: float) -> 'TrackRecord':
        """All irregularities multiplied by ``factor`` (thesis Section 5.3.1 uses 1.5 and 2).

        The distance is unchanged; ``meta['scale_factor']`` accumulates the product.
        """
        factor = float(factor)
        if not math.isfinite(factor):
            raise ValueError(f'factor must be finite, got {factor!r}')
        meta = dict(self.meta)
        meta['scale_factor'] = float(meta.get('scale_factor', 1.0)) * factor
        return TrackRecord(self.distance_m, *(getattr(self, c) * factor for c in CHANNELS),
                           meta=meta)

    # ------------------------------------------------------------------------- CSV
    def to_csv(self, path: str | Path) -> Path:
        """Write the record in the documented CSV format (values exact: 17 digits)."""
        path = Path(path)
        lines = ['# rail_core track record (SI units; see rail_core.track.irregularities for the format)']
        for key, value in self.meta.items():
            if key == 'comments':
                continue
            if not str(key).isidentifier():
                raise ValueError(f'meta key {key!r} must be an identifier to go in a CSV')
            lines.append(f'# {key} = {json.dumps(value, allow_nan=False)}')
        lines.append(','.join(CSV_COLUMNS))
        cols = [np.asarray(getattr(self, c), dtype=float) for c in CSV_COLUMNS]
        block = 65536                   # rows per write: the text never holds the whole file
        with path.open('w', encoding='utf-8') as fh:
            fh.write('\n'.join(lines) + '\n')
            for k0 in range(0, cols[0].size, block):
                rows = zip(*(c[k0:k0 + block].tolist() for c in cols))
                fh.write(''.join(','.join(map(repr, row)) + '\n' for row in rows))
        return path

    @classmethod
    def from_csv(cls, path: str | Path, *, check_units: bool = True) -> 'TrackRecord':
        """Read a record written by :meth:`to_csv` (or any file in the documented format).

        Parameters
        ----------
        path : str or Path
            The CSV file.
        check_units : bool
            Reject irregularities that look like millimetres (rms > 0.05 m or
            max > 0.2 m in any channel).

        Raises
        ------
        TrackFileError
            Missing file, no or wrong header (missing columns are named), bad number,
            NaN, non-monotonic or non-uniform distance, or values that look like mm.
        """
        path = Path(path)
        if not path.is_file():
            raise TrackFileError(f'{path}: track file not found')
        try:
            text = path.read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError) as exc:
            raise TrackFileError(f'{path}: cannot read track file: {exc}') from exc
        lines = text.splitlines()
        meta: dict[str, Any] = {}
        comments: list[str] = []
        i = 0
        while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith('#')):
            body = lines[i].lstrip()[1:].strip() if lines[i].strip() else ''
            if body:
                key, sep, value = body.partition('=')
                if sep and key.strip().isidentifier():
                    try:
                        meta[key.strip()] = json.loads(value)
                    except json.JSONDecodeError:
                        meta[key.strip()] = value.strip()
                elif not body.startswith('rail_core track record'):
                    comments.append(body)
            i += 1
        if i >= len(lines):
            raise TrackFileError(f'{path}: no header row; expected the columns '
                                 f'{", ".join(CSV_COLUMNS)}')
        header = [h.strip() for h in lines[i].split(',')]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise TrackFileError(f'{path}: missing column(s) {", ".join(missing)} in header '
                                 f'{",".join(header)!r}; expected exactly '
                                 f'{", ".join(CSV_COLUMNS)}')
        extra = [h for h in header if h not in CSV_COLUMNS]
        if extra or len(header) != len(CSV_COLUMNS):
            raise TrackFileError(f'{path}: unexpected or repeated column(s) '
                                 f'{", ".join(extra) or "(duplicates)"}; expected exactly '
                                 f'{", ".join(CSV_COLUMNS)}')
        rows = []
        for j, line in enumerate(lines[i + 1:], start=i + 2):
            if not line.strip() or line.lstrip().startswith('#'):
                continue
            cells = line.split(',')
            if len(cells) != len(header):
                raise TrackFileError(f'{path}:{j}: {len(cells)} values, expected '
                                     f'{len(header)}')
            try:
                rows.append([float(c) for c in cells])
            except ValueError as exc:
                raise TrackFileError(f'{path}:{j}: not a number ({exc})') from exc
        if not rows:
            raise TrackFileError(f'{path}: no data rows after the header')
        data = np.array(rows, dtype=float)
        cols = {h: data[:, k] for k, h in enumerate(header)}
        for c in CSV_COLUMNS:
            bad = np.flatnonzero(np.isnan(cols[c]))
            if bad.size:
                raise TrackFileError(f'{path}: column {c} contains NaN (first at data row '
                                     f'{bad[0] + 1}, {bad.size} in all)')
        if comments:
            meta['comments'] = comments
        meta.setdefault('source_file', str(path))
        try:
            rec = cls(*(cols[c] for c in CSV_COLUMNS), meta=meta)
        except ValueError as exc:
            raise TrackFileError(f'{path}: {exc}') from exc
        if check_units:
            problem = _units_problem(rec)
            if problem:
                raise TrackFileError(f'{path}: {problem}')
        return rec


def _units_problem(rec: TrackRecord) -> str | None:
    """A message if some channel has magnitudes no real track has in metres."""
    for c in CHANNELS:
        x = getattr(rec, c)
        rms = float(np.sqrt(np.mean(x ** 2)))
        peak = float(np.max(np.abs(x)))
        if c == 'gauge_m' and 1.0 < np.median(x) < 1.8:
            return (f'{c} looks like the absolute gauge (median {np.median(x):.4g} m): '
                    f'store the deviation from the nominal gauge')
        if rms > _RMS_LIMIT_M or peak > _MAX_LIMIT_M:
            return (f'{c} has rms {rms:.4g} and max |value| {peak:.4g}: values look like '
                    f'millimetres: convert to metres (limits rms {_RMS_LIMIT_M} m, '
                    f'max {_MAX_LIMIT_M} m)')
    return None


# ============================================================================== spectra
# ERRI B176 / ORE B176 spectra (the "German" track spectra), one-sided, Omega in rad/m:
#   vertical level, alignment:  S(Omega) = A Omega_c^2 / ((Omega^2 + Omega_r^2)(Omega^2 + Omega_c^2))
#   cross level (as an angle):  S(Omega) = (A_v / b^2) Omega_c^2 Omega^2 /
#                                          ((Omega^2 + Omega_r^2)(Omega^2 + Omega_c^2)(Omega^2 + Omega_s^2))
#   gauge:                      S(Omega) = A_g Omega_c^2 Omega^2 /
#                                          ((Omega^2 + Omega_r^2)(Omega^2 + Omega_c^2)(Omega^2 + Omega_s^2))
# Omega_c = 0.8246 rad/m, Omega_r = 0.0206 rad/m, Omega_s = 0.4380 rad/m, b = 0.75 m;
# A in m^2 rad/m (= m rad):
#                 A_v (vertical)  A_a (alignment)  A_g (gauge)
#   low level       4.032e-7        2.119e-7         0.532e-7
#   high level     10.80e-7         6.125e-7         1.032e-7
# Sources: ERRI B176/DT 290 (1993), as tabulated in Claus & Schiehlen, Veh. Syst. Dyn. 29
# suppl. (1998), and Haigermoser et al., Veh. Syst. Dyn. 53(7) (2015).  Values agree
# with public implementations: a ballast-track spectral script labelled "ERRI DSP
# formulation" (Fc 0.8246, Fr 0.0206, Ay 2.119e-7/6.125e-7, Az 4.032e-7/1.08e-6) and a
# "German spectrum" module with the cross-level and gauge forms above (Omega_s 0.438,
# b 0.75, A_g 5.32e-8/1.032e-7).  Only cross level carries 1/b^2 in those sources: it is
# the PSD of the cross-level *angle* Delta h / (2b); the record stores Delta h, so the
# cross_level_m PSD is (2b)^2 times it = 4 A_v ... (below).
# At short wavelengths this gives S_cross = 4 S_vertical, the same ratio as the FRA forms.
_ERRI = {
    'omega_c': 0.8246, 'omega_r': 0.0206, 'omega_s': 0.4380, 'b_m': 0.75,
    'low': {'A_v': 4.032e-7, 'A_a': 2.119e-7, 'A_g': 0.532e-7},
    'high': {'A_v': 10.80e-7, 'A_a': 6.125e-7, 'A_g': 1.032e-7},
}

# US FRA track geometry spectra (Hamid & Yang 1981; Garg & Dukkipati, "Dynamics of Railway
# Vehicle Systems", 1984), one-sided, Omega in rad/m, published in cm^2/(rad/m) with A in
# cm^2 rad/m, k = 0.25:
#   vertical profile:  S_v(Omega) = k A_v Omega_c^2 / (Omega^2 (Omega^2 + Omega_c^2))
#   alignment:         S_a(Omega) = k A_a Omega_c^2 / (Omega^2 (Omega^2 + Omega_c^2))
#   cross level/gauge: S_c(Omega) = 4 k A_v Omega_c^2 / ((Omega^2 + Omega_c^2)(Omega^2 + Omega_s^2))
#   class   A_v      A_a      Omega_s   Omega_c
#     1    1.2107   3.3634   0.6046    0.8245
#     2    1.0181   1.2107   0.9308    0.8245
#     3    0.6816   0.4128   0.8520    0.8245
#     4    0.5376   0.3027   1.1312    0.8245
#     5    0.2095   0.0762   0.8209    0.8245
#     6    0.0339   0.0339   0.4380    0.8245
# Class 6 is the best track.  A_v and Omega_c (0.8245 for every class) and k = 0.25 agree
# with a public implementation (A_v 1.2107e-4 ... 0.0339e-4 m^2 rad/m, wc 0.8245,
# S = 0.25 Av wc^2 / (w^2 (w^2 + wc^2))).  A_a and Omega_s are quoted from the literature
# tables above without a second source, and the gauge form is the cross-level form (as
# tabulated); so only the ``fra-*`` vertical spectrum is flagged ``verified=True`` in the
# spectrum parameters.
_FRA_K = 0.25
_FRA_OMEGA_C = 0.8245
_FRA = {  # class: (A_v, A_a, Omega_s), A in cm^2 rad/m
    1: (1.2107, 3.3634, 0.6046),
    2: (1.0181, 1.2107, 0.9308),
    3: (0.6816, 0.4128, 0.8520),
    4: (0.5376, 0.3027, 1.1312),
    5: (0.2095, 0.0762, 0.8209),
    6: (0.0339, 0.0339, 0.4380),
}
_CM2 = 1e-4  # cm^2 -> m^2


@dataclasses.dataclass(frozen=True)
class TrackSpectrum:
    """A one-sided irregularity PSD for one channel.

    Call it with the spatial frequency ``n`` (cycles/m) to get m^2/(cycle/m); use
    :meth:`psd_omega` for the published form in rad/m.
    """

    name: str
    channel: str
    params: dict
    _omega_fn: Callable[[np.ndarray], np.ndarray] = dataclasses.field(repr=False)

    def psd_omega(self, omega_rad_per_m) -> np.ndarray:
        """S(Omega) in m^2/(rad/m) for Omega in rad/m (infinite where it diverges)."""
        om = np.asarray(omega_rad_per_m, dtype=float)
        with np.errstate(divide='ignore', invalid='ignore'):
            return self._omega_fn(np.abs(om))

    def __call__(self, spatial_freq) -> np.ndarray:
        """S(n) = 2 pi S(Omega = 2 pi n) in m^2/(cycle/m) for n in cycles/m."""
        n = np.asarray(spatial_freq, dtype=float)
        return 2.0 * np.pi * self.psd_omega(2.0 * np.pi * n)

    def variance(self, wavelength_band_m=(1.0, 120.0)) -> float:
        """Variance (m^2) in the wavelength band, integrating the one-sided PSD."""
        lo, hi = _band_freqs(wavelength_band_m)
        n = np.geomspace(lo, hi, 4001)
        return float(np.trapezoid(self(n), n))

    def rms(self, wavelength_band_m=(1.0, 120.0)) -> float:
        """Root mean square (m) in the wavelength band."""
        return math.sqrt(self.variance(wavelength_band_m))


def _band_freqs(wavelength_band_m) -> tuple[float, float]:
    try:
        lam_min, lam_max = (float(v) for v in wavelength_band_m)
    except (TypeError, ValueError):
        raise ValueError(f'wavelength_band_m must be (min, max) wavelengths in m, got '
                         f'{wavelength_band_m!r}') from None
    if not (0 < lam_min < lam_max < math.inf):
        raise ValueError(f'wavelength_band_m must satisfy 0 < min < max, got '
                         f'{wavelength_band_m!r}')
    return 1.0 / lam_max, 1.0 / lam_min


def _erri(level: str, channel: str) -> TrackSpectrum:
    p = _ERRI
    wc, wr, ws, b = p['omega_c'], p['omega_r'], p['omega_s'], p['b_m']
    A = p[level]
    name = f'erri-{level}'
    src = 'ERRI B176 / ORE B176 (Claus & Schiehlen 1998; Haigermoser et al. 2015)'
    if channel in ('vertical_m', 'lateral_m'):
        a = A['A_v'] if channel == 'vertical_m' else A['A_a']
        fn = lambda om: a * wc ** 2 / ((om ** 2 + wr ** 2) * (om ** 2 + wc ** 2))
        par = {'A_m_rad': a, 'omega_c': wc, 'omega_r': wr}
    elif channel == 'cross_level_m':
        a = A['A_v']
        # angle PSD (A_v/b^2 ...) times (2b)^2 -> PSD of the height difference in m^2.
        fn = lambda om: ((2 * b) ** 2 * (a / b ** 2) * wc ** 2 * om ** 2
                         / ((om ** 2 + wr ** 2) * (om ** 2 + wc ** 2) * (om ** 2 + ws ** 2)))
        par = {'A_m_rad': a, 'omega_c': wc, 'omega_r': wr, 'omega_s': ws, 'b_m': b,
               'note': 'published form is the cross-level angle PSD; multiplied by (2b)^2'}
    else:
        a = A['A_g']
        fn = lambda om: (a * wc ** 2 * om ** 2
                         / ((om ** 2 + wr ** 2) * (om ** 2 + wc ** 2) * (om ** 2 + ws ** 2)))
        par = {'A_m_rad': a, 'omega_c': wc, 'omega_r': wr, 'omega_s': ws}
    par.update(source=src, verified=True, one_sided=True)
    return TrackSpectrum(name, channel, par, fn)


def _fra(cls: int, channel: str) -> TrackSpectrum:
    av, aa, ws = _FRA[cls]
    wc, k = _FRA_OMEGA_C, _FRA_K
    src = 'US FRA classes (Hamid & Yang 1981; Garg & Dukkipati 1984)'
    if channel in ('vertical_m', 'lateral_m'):
        a = (av if channel == 'vertical_m' else aa) * _CM2
        fn = lambda om: k * a * wc ** 2 / (om ** 2 * (om ** 2 + wc ** 2))
        par = {'A_m2_rad_per_m': a, 'omega_c': wc, 'k': k,
               'verified': channel == 'vertical_m'}
    else:
        a = av * _CM2
        fn = lambda om: 4 * k * a * wc ** 2 / ((om ** 2 + wc ** 2) * (om ** 2 + ws ** 2))
        par = {'A_m2_rad_per_m': a, 'omega_c': wc, 'omega_s': ws, 'k': k, 'verified': False}
    par.update(source=src, one_sided=True)
    return TrackSpectrum(f'fra-{cls}', channel, par, fn)


_SPECTRA: dict[str, Callable[[str], TrackSpectrum]] = {
    'erri-low': lambda c: _erri('low', c),
    'erri-high': lambda c: _erri('high', c),
    **{f'fra-{i}': (lambda c, i=i: _fra(i, c)) for i in range(1, 7)},
}
_SPECTRUM_CHANNELS = {name: CHANNELS for name in _SPECTRA}


def spectrum_names() -> tuple[str, ...]:
    """Names accepted by :func:`spectrum`."""
    return tuple(_SPECTRA)


def spectrum_channels(name: str) -> tuple[str, ...]:
    """Channels for which the named spectrum family defines a PSD."""
    if name not in _SPECTRA:
        raise ValueError(f'unknown spectrum {name!r}; known: {", ".join(_SPECTRA)}')
    return _SPECTRUM_CHANNELS[name]


def spectrum(name: str, channel: str = 'vertical_m') -> TrackSpectrum:
    """The one-sided PSD of a standard track spectrum for one channel.

    Parameters
    ----------
    name : str
        ``'erri-low'``, ``'erri-high'`` (ERRI B176 / ORE low and high level) or
        ``'fra-1'`` .. ``'fra-6'`` (US FRA classes; 6 is the best track).
    channel : str
        ``'vertical'``, ``'lateral'``, ``'cross_level'`` or ``'gauge'`` (``_m`` optional).

    Returns
    -------
    TrackSpectrum
        ``psd(n)`` with ``n`` in cycles/m, returning m^2/(cycle/m).

    Examples
    --------
    >>> psd = spectrum('erri-high', 'vertical')
    >>> round(psd.rms((1.0, 120.0)) * 1e3, 1)  # mm
    4.2
    """
    key = _channel_key(channel)
    if name not in _SPECTRA:
        raise ValueError(f'unknown spectrum {name!r}; known: {", ".join(_SPECTRA)}')
    if key not in _SPECTRUM_CHANNELS[name]:
        raise ValueError(f'spectrum {name!r} does not define channel {key}')
    return _SPECTRA[name](key)


# =========================================================================== generation
def generated_track_bytes(length_m: float, dx_m: float) -> float:
    """Working memory (bytes) :func:`generate_track` takes for ``length_m`` at ``dx_m``:
    ``(length_m / dx_m + 1)`` samples x 8 bytes x the arrays it holds at once."""
    return (float(length_m) / float(dx_m) + 1.0) * 8.0 * _GENERATION_ARRAYS


def generate_track(spectrum_spec, length_m: float, dx_m: float = 0.5, seed: int = 0,
                   wavelength_band_m=(1.0, 120.0), *, random_amplitude: bool = False,
                   start_m: float = 0.0, meta: Mapping | None = None) -> TrackRecord:
    """Synthetic irregularities with a target one-sided PSD (spectral representation).

    Method: every FFT bin ``n_k = k / (N dx)`` inside the wavelength band gets one
    harmonic of amplitude ``sqrt(2 S(n_k) df)`` and a uniformly random phase, and the
    record is the inverse real FFT (Shinozuka's summed harmonics, evaluated in
    O(N log N) so any length is cheap).  With deterministic amplitudes the periodogram of
    the whole record equals the target exactly at every bin, so the Welch estimate
    follows the target to within its own window smoothing and the rms over the band
    equals the target rms to within the frequency discretisation; the values are
    close to Gaussian (many independent phases).  ``random_amplitude=True`` draws
    Rayleigh amplitudes instead (an exactly Gaussian process, noisier spectrum).  The
    record is periodic with period ``N dx`` (``meta['period_m']``), so it can be looped
    seamlessly.

    Parameters
    ----------
    spectrum_spec : str, TrackSpectrum or mapping
        A spectrum family name (every channel it defines), one :class:`TrackSpectrum`
        (its channel only), or ``{channel: callable psd(n)}`` with ``n`` in cycles/m.
    length_m : float
        Record length (m); ``N = round(length_m / dx_m) + 1`` samples.
    dx_m : float
        Sample step (m); 0.5 m as the thesis's measured data.
    seed : int
        Seed of :func:`numpy.random.default_rng`; each channel has its own child stream,
        so a channel does not change when another is added.
    wavelength_band_m : (float, float)
        Shortest and longest wavelength (m) with power; outside the band is zero.
    random_amplitude : bool
        Rayleigh-distributed amplitudes (Gaussian process) instead of fixed ones.
    start_m : float
        Distance of the first sample.
    meta : mapping, optional
        Extra metadata merged into the record's ``meta``.

    Returns
    -------
    TrackRecord
        Channels without a spectrum are zero; ``meta['zero_channels']`` lists them.
    """
    length_m, dx_m, start_m = float(length_m), float(dx_m), float(start_m)
    if not (math.isfinite(dx_m) and dx_m > 0):
        raise ValueError(f'dx_m must be a positive step in m, got {dx_m!r}')
    if not (math.isfinite(length_m) and length_m >= dx_m):
        raise ValueError(f'length_m must be at least one step dx_m={dx_m} m, got {length_m!r}')
    if not math.isfinite(start_m):
        raise ValueError(f'start_m must be finite, got {start_m!r}')
    need = generated_track_bytes(length_m, dx_m)
    if need > MAX_TRACK_BYTES:
        raise ValueError(f'a track of {length_m:g} m at dx {dx_m:g} m would take '
                         f'{need / 1024 ** 3:.3g} GiB to generate, above the limit of '
                         f'{MAX_TRACK_BYTES / 1024 ** 3:g} GiB; generate at most '
                         f'{MAX_TRACK_BYTES / (8.0 * _GENERATION_ARRAYS) * dx_m / 1e3:.4g} km '
                         f'at this step')
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f'seed must be a non-negative integer, got {seed!r}')
    f_lo, f_hi = _band_freqs(wavelength_band_m)
    nyq = 0.5 / dx_m
    if f_lo >= nyq:
        raise ValueError(f'wavelength_band_m {wavelength_band_m!r}: the longest wavelength '
                         f'is shorter than the Nyquist wavelength 2*dx_m = {2 * dx_m} m')

    name, psds = _channel_spectra(spectrum_spec)

    n = int(round(length_m / dx_m)) + 1
    freqs = np.fft.rfftfreq(n, dx_m)
    df = 1.0 / (n * dx_m)
    in_band = (freqs >= f_lo) & (freqs <= f_hi) & (freqs > 0)
    children = np.random.SeedSequence(int(seed)).spawn(len(CHANNELS))
    out = {}
    for idx, c in enumerate(CHANNELS):
        if c not in psds:
            out[c] = np.zeros(n)
            continue
        rng = np.random.default_rng(children[idx])
        s = np.zeros_like(freqs)
        vals = np.asarray(psds[c](freqs[in_band]), dtype=float)
        if vals.shape != (int(in_band.sum()),) or np.any(~np.isfinite(vals)) or np.any(vals < 0):
            raise ValueError(f'psd for {c} must return finite non-negative values in the band')
        s[in_band] = vals
        out[c] = _harmonic_sum(s, df, n, rng, random_amplitude)
    zero = [c for c in CHANNELS if c not in psds]
    info = {
        'spectrum': name, 'seed': int(seed), 'dx_m': dx_m,
        'wavelength_band_m': [1.0 / f_hi, 1.0 / f_lo],
        'method': 'spectral representation, inverse real FFT, '
                  + ('Rayleigh' if random_amplitude else 'deterministic') + ' amplitudes',
        'periodic': True, 'period_m': n * dx_m, 'zero_channels': zero,
    }
    if zero:
        info['note'] = (f'{", ".join(zero)} set to zero: not defined by spectrum {name!r}')
    if f_lo < df:
        info['warning'] = (f'record shorter than the longest band wavelength; lowest '
                           f'resolved frequency {df:.4g} cycles/m')
    info.update(dict(meta or {}))
    distance = start_m + dx_m * np.arange(n)
    return TrackRecord(distance, *(out[c] for c in CHANNELS), meta=info)


def _channel_spectra(spectrum_spec) -> tuple[str, dict[str, Callable]]:
    """The spectrum name and ``{channel: psd}`` of a :func:`generate_track` spectrum spec."""
    if isinstance(spectrum_spec, str):
        name = spectrum_spec
        return name, {c: spectrum(name, c) for c in spectrum_channels(name)}
    if isinstance(spectrum_spec, TrackSpectrum):
        return spectrum_spec.name, {spectrum_spec.channel: spectrum_spec}
    if isinstance(spectrum_spec, Mapping):
        psds = {_channel_key(c): f for c, f in spectrum_spec.items()}
        for c, f in psds.items():
            if not callable(f):
                raise ValueError(f'spectrum for {c} must be callable psd(n), got {f!r}')
        names = {getattr(f, 'name', 'custom') for f in psds.values()}
        return (names.pop() if len(names) == 1 else 'custom'), psds
    raise ValueError('spectrum_spec must be a spectrum name, a TrackSpectrum or a '
                     f'{{channel: psd}} mapping, got {type(spectrum_spec).__name__}')


def _harmonic_sum(s: np.ndarray, df: float, n: int, rng: np.random.Generator,
                  random_amplitude: bool) -> np.ndarray:
    """``n`` samples of the harmonics of one-sided PSD ``s`` (on the rfft bins, spacing
    ``df``) with random phases, by the inverse real FFT."""
    phase = rng.uniform(0.0, 2.0 * np.pi, s.size)
    if random_amplitude:
        amp = np.sqrt(s * df) * np.abs(rng.standard_normal(s.size)
                                      + 1j * rng.standard_normal(s.size))
    else:
        amp = np.sqrt(2.0 * s * df)
    spec = 0.5 * n * amp * np.exp(1j * phase)
    if n % 2 == 0:  # Nyquist bin is real: a cos(phi) (-1)^j with variance S df
        spec[-1] = n * np.sqrt(s[-1] * df) * np.sign(np.cos(phase[-1]) or 1.0)
    spec[0] = 0.0
    return np.fft.irfft(spec, n=n)


# ================================================================================ Welch
def welch_psd(track: TrackRecord, channel: str, *, sections: int = 8,
              overlap: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD of one channel as in thesis Section 4.2.2.

    Hamming window, ``sections`` (8) segments with ``overlap`` (50 %) overlap, as
    MATLAB's ``pwelch`` defaults: segment length ``floor(N / (1 + (K-1)(1-overlap)))``.
    The mean of each segment is removed (``pwelch`` does not; it only matters near
    zero frequency).

    Returns
    -------
    spatial_freq : ndarray
        Spatial frequency (cycles/m).
    psd : ndarray
        One-sided PSD in m^2/(cycle/m).
    """
    if not isinstance(track, TrackRecord):
        raise ValueError(f'track must be a TrackRecord, got {type(track).__name__}')
    x = track.channel(channel)
    if int(sections) != sections or sections < 1:
        raise ValueError(f'sections must be a positive integer, got {sections!r}')
    if not 0 <= overlap < 1:
        raise ValueError(f'overlap must be in [0, 1), got {overlap!r}')
    nperseg = int(x.size // (1 + (sections - 1) * (1 - overlap)))
    if nperseg < 8:
        raise ValueError(f'track too short for a {sections}-section Welch estimate: '
                         f'{x.size} samples')
    noverlap = int(overlap * nperseg)
    f, p = spectra.welch(x, 1.0 / track.dx_m, nperseg, noverlap)
    return f, p


def spectrum_fit(track: TrackRecord, spectrum_spec, channel: str,
                 wavelength_band_m=(1.0, 120.0), *, edge_bins: int = 3) -> dict:
    """Compare the Welch estimate of a channel with a target spectrum, per octave.

    In each octave of spatial frequency inside the band the ratio is the mean over the
    Welch bins of ``welch / target``, reported in dB (``10 log10``).  Bins closer than
    ``edge_bins`` to the band edges (smeared by the window main lobe) are left out.

    Returns
    -------
    dict
        ``octaves``: list of ``{f_lo, f_hi, n_bins, ratio, ratio_db}``; ``mean_db``: the
        mean of the octave ratios in dB; ``max_abs_db``: the worst octave; ``band_ratio``:
        Welch variance over target variance across the band.
    """
    key = _channel_key(channel)
    psd = spectrum(spectrum_spec, key) if isinstance(spectrum_spec, str) else spectrum_spec
    f, p = welch_psd(track, key)
    f_lo, f_hi = _band_freqs(wavelength_band_m)
    df = f[1] - f[0]
    lo, hi = f_lo + edge_bins * df, f_hi - edge_bins * df
    sel = (f >= lo) & (f <= hi)
    if sel.sum() < 2:
        raise ValueError('too few Welch bins in the band; use a longer track')
    target = np.asarray(psd(f), dtype=float)
    edges = [lo]
    while edges[-1] * 2 < hi * 0.999:
        edges.append(edges[-1] * 2)
    edges.append(hi)
    octaves = []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (f >= a) & (f <= b) if b == hi else (f >= a) & (f < b)
        if not m.any():
            continue
        r = float(np.mean(p[m] / target[m]))
        octaves.append({'f_lo': float(a), 'f_hi': float(b), 'n_bins': int(m.sum()),
                        'ratio': r, 'ratio_db': 10 * math.log10(r) if r > 0 else -math.inf})
    dbs = np.array([o['ratio_db'] for o in octaves])
    band_ratio = float(np.trapezoid(p[sel], f[sel]) / np.trapezoid(target[sel], f[sel]))
    return {'channel': key, 'spectrum': getattr(psd, 'name', 'custom'),
            'wavelength_band_m': [1.0 / f_hi, 1.0 / f_lo], 'octaves': octaves,
            'mean_db': float(np.mean(dbs)), 'max_abs_db': float(np.max(np.abs(dbs))),
            'band_ratio': band_ratio}
