"""Ride comfort: frequency weightings and ride indices (thesis Section 2.3, eq. 2.1-2.5).

Every weighting filter is defined ONCE, as a cascade of first/second-order sections
written down from its published parameters, and the same object gives

- the frequency response (:meth:`WeightingFilter.response`, :meth:`~WeightingFilter.gain`),
- the overall s-domain polynomials (:attr:`~WeightingFilter.num`, :attr:`~WeightingFilter.den`),
- a balanced continuous state-space realisation (:meth:`~WeightingFilter.statespace`) for
  use as a weight in LQ/H2 design and frequency-weighted balanced truncation,
- time-domain filtering of sampled signals (:meth:`~WeightingFilter.apply`).

Registered filters (:data:`FILTER_NAMES`, :func:`get_filter`):

========================  ==================================================================
``thesis-z``              H_C,z = H_W,z H_u H_o, thesis eq. 2.2, 2.4, 2.5 (vertical)
``thesis-xy``             H_C,xy = H_W,xy H_u H_o, thesis eq. 2.3-2.5 *as printed* (lateral)
``thesis-xy-corrected``   eq. 2.3 with the zero at 2 pi 2 (= EN 12299 Wd, see below)
``iso-wk``, ``iso-wd``    ISO 2631-1:1997 Annex A (realisable form, incl. band limiting)
``en-wb``, ``en-wd``      EN 12299:2009 weightings incl. band limiting
``sperling-z``            Sperling's vertical weighting B_z(f) as a rational filter
``sperling-y``            Sperling's horizontal weighting B_y(f) = 1.25 B_z(f)
========================  ==================================================================

Note on eq. 2.3 (thesis-xy).  As printed, H_W,xy has its zero at 2 pi 4 rad/s but the
gain constant 4 pi = 2 pi f4^2 / f3 of EN 12299 / ISO 2631-1 Wd with f3 = f4 = 2 Hz.  The
printed filter therefore has a DC gain of 2 and is 1.8-1.9 times (5.5 dB) above Wd
below 2 Hz (it agrees with Wd above ~10 Hz).  ``thesis-xy`` keeps the print (the thesis
is the reference); ``thesis-xy-corrected`` is the self-consistent reading, identical
to ``en-wd``.  H_W,z (eq. 2.2) has no such problem: it is exactly EN 12299 Wb
(K = 0.4: 32.768 pi = 2 pi K f4^2 f6^2 / (f3 f5^2)), which ``test_comfort`` checks.

Time-domain filtering (:meth:`WeightingFilter.apply`).  The continuous filter is
discretised *exactly* for a piecewise-linear (first-order-hold, "triangle") input: each
output sample is the response of the continuous filter, at the sample instant, to the
straight-line interpolation of the input samples.  Unlike the bilinear transform there
is no frequency warping, and unlike zero-order hold there is no half-sample delay; the
only error is the linear-interpolation attenuation sinc^2(f/fs) (-3.3 % at fs/10), which
is removed by a 3-tap zero-phase pre-emphasis FIR [-1/12, 7/6, -1/12] (the second-order
inverse of sinc^2): the residual magnitude error is below 0.1 % up to fs/10 (0.07 % at
fs/10, 0.02 % at fs/20).  The recursion runs in modal coordinates (one first-order
complex recursion per pole pair, the compiled kernel ``weighting_filter`` of
:mod:`rail_core.compiled`, with the padding and the pre-emphasis, every channel of a
record at once), so it is O(n_samples x
order); the modal coefficients are computed once per filter and sample rate.  ``mirror=True`` reflects both ends of the record before filtering
(thesis Appendix D.3: "the time functions are mirrored in both ends before the
filtering, in order to avoid transient errors"), long enough for the slowest pole to
decay to 1e-3, and cuts the result back to the original length.

Known limitation of mirroring (measured, fs = 1 kHz): the even reflection is continuous
but has a slope kink at each junction.  For a *pure tone* the time-reversed pre-history
leaves the filter out of phase, an end transient of up to 2-3 times the steady amplitude
(worst for the integrator-like xy filters above 5 Hz) that decays within ~1 s (0.4 Hz
band limit).  It changes Wz of a 60 s tone by < 0.3 % but can dominate its crest factor,
unless the record starts and ends at a crest (then the mirror is the exact continuation
and the crest factor is sqrt(2)).  For band-limited random signals the crest factor of a
20 s record stays within 2 % (thesis-z) / 5 % (thesis-xy) of a long-record reference.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import numpy as np

from rail_core import compiled
from rail_core.statespace import NamedStateSpace

__all__ = [
    'WeightingFilter', 'FILTER_NAMES', 'get_filter', 'DIRECTIONS',
    'ride_index_wz', 'ride_indices_wz', 'crest_factor', 'wz_sperling', 'a_w_iso', 'n_mv',
    'evaluate',
    'sperling_b', 'SPERLING_BAND_HZ', 'band_edges_hz', 'check_sample_rate',
]

TWO_PI = 2.0 * math.pi

#: Directions accepted by the ride-index functions ('x' longitudinal, 'y' lateral, 'z' vertical).
DIRECTIONS = ('z', 'y', 'x')

#: Spectral range over which Sperling's weighting is defined and summed (Hz).
SPERLING_BAND_HZ = (0.5, 30.0)

# ------------------------------------------------------------------------------------
# Filter object
# ------------------------------------------------------------------------------------


def _poly(c) -> np.ndarray:
    return np.atleast_1d(np.asarray(c, dtype=float))


@dataclasses.dataclass(frozen=True, eq=False)
class WeightingFilter:
    """A frequency weighting given as a cascade of proper sections.

    Parameters
    ----------
    name : str
        Registry name (``'thesis-z'`` ...).
    description : str
        One line: what it is, which direction.
    source : str
        Where the numbers come from (standard, table, equation).
    sections : tuple of (num, den)
        s-domain polynomials (highest power first) of each factor; ``den`` has degree 1
        or 2 and ``deg num <= deg den``.
    gain_const : float
        Constant multiplying the product of the sections.
    """

    name: str
    description: str
    source: str
    sections: tuple
    gain_const: float = 1.0

    def __post_init__(self):
        secs = []
        for k, (b, a) in enumerate(self.sections):
            b, a = np.trim_zeros(_poly(b), 'f'), np.trim_zeros(_poly(a), 'f')
            if a.size not in (2, 3):
                raise ValueError(f'{self.name}: section {k} denominator must have degree 1 '
                                 f'or 2, got {a.size - 1}')
            if b.size > a.size:
                raise ValueError(f'{self.name}: section {k} is improper')
            if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
                raise ValueError(f'{self.name}: section {k} has non-finite coefficients')
            if np.any(np.roots(a).real >= 0):
                raise ValueError(f'{self.name}: section {k} is not stable')
            secs.append((b / a[0], a / a[0]))
        object.__setattr__(self, 'sections', tuple(secs))

    # ---------------------------------------------------------------- polynomials
    @property
    def order(self) -> int:
        """Number of states (degree of the denominator)."""
        return sum(a.size - 1 for _, a in self.sections)

    @property
    def num(self) -> np.ndarray:
        """Numerator of H(s), highest power first (for display; evaluate with .response)."""
        p = np.array([self.gain_const])
        for b, _ in self.sections:
            p = np.polymul(p, b)
        return p

    @property
    def den(self) -> np.ndarray:
        """Monic denominator of H(s), highest power first."""
        p = np.array([1.0])
        for _, a in self.sections:
            p = np.polymul(p, a)
        return p

    def poles(self) -> np.ndarray:
        return np.concatenate([np.roots(a) for _, a in self.sections])

    # ---------------------------------------------------------------- frequency domain
    def response(self, freq_hz) -> np.ndarray:
        """Complex frequency response H(j 2 pi f) (evaluated section by section)."""
        f = np.asarray(freq_hz, dtype=float)
        if not np.all(np.isfinite(f)):
            raise ValueError('freq_hz must be finite')
        if np.any(f < 0):
            raise ValueError('freq_hz must be >= 0')
        s = 1j * TWO_PI * f
        h = np.full(s.shape, self.gain_const, dtype=complex)
        for b, a in self.sections:
            h *= np.polyval(b, s) / np.polyval(a, s)
        return h

    def gain(self, freq_hz) -> np.ndarray:
        """Magnitude |H(j 2 pi f)| (dimensionless: weighted m/s^2 per m/s^2)."""
        return np.abs(self.response(freq_hz))

    # ---------------------------------------------------------------- state space
    def _cascade(self):
        """Series connection of scaled second/first-order realisations (A, B, C, D)."""
        n = len(self.sections)
        gk = abs(self.gain_const) ** (1.0 / n)      # spread the constant over sections
        sign = 1.0 if self.gain_const >= 0 else -1.0
        A = np.zeros((0, 0))
        B = np.zeros((0, 1))
        C = np.zeros((1, 0))
        D = np.array([[1.0]])
        for k, (b, a) in enumerate(self.sections):
            Ak, Bk, Ck, Dk = _section_ss(b * gk * (sign if k == 0 else 1.0), a)
            na, nk = A.shape[0], Ak.shape[0]
            A = np.block([[A, np.zeros((na, nk))], [Bk @ C, Ak]])
            B = np.vstack([B, Bk @ D])
            C = np.hstack([Dk @ C, Ck])
            D = Dk @ D
        return A, B, C, D

    def statespace(self) -> NamedStateSpace:
        """Balanced continuous realisation with input ``acc`` and output ``acc_weighted``.

        The cascade of scaled sections is transformed to a balanced realisation (equal,
        diagonal controllability and observability Gramians, square-root method), the
        best-conditioned coordinates for a weight in LQ/H2 design and frequency-weighted
        balanced truncation.  All filters are stable, minimal and strictly proper or
        proper.  Hankel singular values are in ``meta['hankel_singular_values']``.
        """
        A, B, C, D = self._cascade()
        A, B, C, hsv = _balance(A, B, C)
        n = A.shape[0]
        key = self.name.replace('-', '_')
        return NamedStateSpace.build(
            A, B, None, C, D, None,
            state_names=[f'{key}_x{i + 1}' for i in range(n)],
            input_names=['acc'], input_units=['m/s^2'],
            output_names=['acc_weighted'], output_units=['m/s^2'],
            meta={'kind': 'comfort_weighting', 'filter': self.name,
                  'source': self.source, 'realisation': 'balanced',
                  'hankel_singular_values': [float(v) for v in hsv]})

    # ---------------------------------------------------------------- time domain
    def settling_time_s(self, decay: float = 1e-3) -> float:
        """Time for the slowest mode to decay by ``decay`` (used for the mirror length)."""
        return math.log(1.0 / decay) / _slowest_rate(self)

    def apply(self, signal, fs: float, mirror: bool = True) -> np.ndarray:
        """Weight a sampled acceleration in the time domain.

        Parameters
        ----------
        signal : array_like, shape (n,) or (n, channels)
            Acceleration samples (m/s^2), uniformly sampled; a 2-D array is filtered
            column by column (in one pass).
        fs : float
            Sample rate (Hz).
        mirror : bool
            Reflect both ends before filtering (thesis Appendix D.3) to avoid start-up
            transients, then cut back to ``n`` samples.

        Returns
        -------
        numpy.ndarray, shape (n,) or (n, channels)
            Weighted acceleration (m/s^2).  Exact continuous response to the linear
            interpolation of the samples, with sinc^2 compensation (module docstring):
            error < 0.1 % up to fs/10 at fs = 1 kHz.  If fs is below ~2.5 x 100 Hz
            (the upper band limit) the images of the interpolated input near fs - f
            pass the filter and alias back (0.4 % at f = 10 Hz, fs = 100 Hz).
        """
        return self._weight(_as_signals(signal, 'signal', min_len=2), _check_fs(fs), mirror)

    def _weight(self, x: np.ndarray, fs: float, mirror: bool) -> np.ndarray:
        """:meth:`apply` on a checked signal ``x`` and sample rate ``fs``."""
        one = x.ndim == 1
        x = np.ascontiguousarray(x[:, None] if one else x)
        # padding (reflected, or the end samples once: room for the 3-tap FIR), the
        # zero-phase inverse of the linear-interpolation attenuation sinc^2(f/fs) and the
        # modal recursion in one kernel
        pad = int(math.ceil(self.settling_time_s() * fs)) + 2 if mirror else 1
        ex, b0, b1, wt, d = _modal_coefficients(self, 1.0 / fs)
        y = np.empty_like(x)
        compiled.get('weighting_filter')(x, pad, bool(mirror), ex, b0, b1, wt, d, y)
        return y[:, 0] if one else y

    def __repr__(self) -> str:
        return f'WeightingFilter({self.name!r}, order={self.order})'


@functools.lru_cache(maxsize=64)
def _slowest_rate(filt: WeightingFilter) -> float:
    """Decay rate (1/s) of the filter's slowest mode (filters hash by identity)."""
    return float(np.min(-filt.poles().real))


def _section_ss(b: np.ndarray, a: np.ndarray):
    """Scaled realisation of one proper section b(s)/a(s) (a monic, degree 1 or 2)."""
    if a.size == 2:
        a0 = a[1]
        bb = np.concatenate([np.zeros(2 - b.size), b])
        d = bb[0]
        r0 = bb[1] - d * a0
        g = math.sqrt(abs(r0)) if r0 != 0 else 1.0
        return (np.array([[-a0]]), np.array([[g]]), np.array([[r0 / g]]), np.array([[d]]))
    a1, a0 = a[1], a[2]
    w0 = math.sqrt(a0)
    bb = np.concatenate([np.zeros(3 - b.size), b])
    d = bb[0]
    r1, r0 = bb[1] - d * a1, bb[2] - d * a0
    # states z1 = w0 xi, z2 = xi' with xi'' + a1 xi' + a0 xi = g u;  y = (r0 xi + r1 xi')/g
    g = math.sqrt(math.hypot(r0 / w0, r1)) or 1.0
    A = np.array([[0.0, w0], [-w0, -a1]])
    B = np.array([[0.0], [g]])
    C = np.array([[r0 / (w0 * g), r1 / g]])
    return A, B, C, np.array([[d]])


def _balance(A, B, C):
    """Square-root balanced realisation of a stable minimal (A, B, C)."""
    import scipy.linalg as sla
    P = sla.solve_continuous_lyapunov(A, -B @ B.T)
    Q = sla.solve_continuous_lyapunov(A.T, -C.T @ C)
    P, Q = 0.5 * (P + P.T), 0.5 * (Q + Q.T)
    try:
        Lc = sla.cholesky(P, lower=True)
        Lo = sla.cholesky(Q, lower=True)
    except np.linalg.LinAlgError:     # pragma: no cover - numerically non-minimal
        hsv = np.sqrt(np.abs(np.linalg.eigvals(P @ Q)))
        return A, B, C, np.sort(hsv)[::-1]
    U, s, Vt = sla.svd(Lo.T @ Lc)
    sih = 1.0 / np.sqrt(s)
    T = (sih[:, None] * U.T) @ Lo.T              # x_bal = T x
    Ti = Lc @ (Vt.T * sih[None, :])              # T^-1
    return T @ A @ Ti, T @ B, C @ Ti, s


def _phi12(x: np.ndarray):
    """phi1 = (e^x - 1)/x and phi2 = (e^x - 1 - x)/x^2 for complex x, accurate near 0."""
    x = np.asarray(x, dtype=complex)
    ex = np.exp(x)
    small = np.abs(x) < 1e-3
    xs = np.where(small, 1.0, x)
    phi1 = np.where(small, 1 + x / 2 + x ** 2 / 6 + x ** 3 / 24, (ex - 1) / xs)
    phi2 = np.where(small, 0.5 + x / 6 + x ** 2 / 24 + x ** 3 / 120, (ex - 1 - x) / xs ** 2)
    return ex, phi1, phi2


_MODAL_COEFFICIENTS: dict = {}


def _modal_coefficients(filt: WeightingFilter, dt: float):
    """``(ex, b0, b1, wt, d)``: the exact first-order-hold response of the continuous
    filter in modal coordinates, once per filter and ``dt``. For a mode ``xi' = lam xi + b
    u`` with ``u`` linear between samples, ``xi[k+1] = e^{lam dt} xi[k] + b dt ((phi1 -
    phi2) u[k] + phi2 u[k+1])``; one mode per real pole and per conjugate pair (weight 2:
    twice the real part)."""
    key = (id(filt), dt)
    hit = _MODAL_COEFFICIENTS.get(key)
    if hit is not None and hit[0] is filt:
        return hit[1]
    A, B, C, D = filt._cascade()
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) > 1e8:   # pragma: no cover - no registered filter has repeated poles
        raise ValueError(f'{filt.name}: poles too close for the modal filter')
    bt = np.linalg.solve(V, B[:, 0].astype(complex))
    ct = C[0] @ V
    ex, phi1, phi2 = _phi12(lam * dt)
    done = np.zeros(lam.size, dtype=bool)
    modes, weights = [], []
    for i in range(lam.size):
        if done[i]:
            continue
        done[i] = True
        factor = 1.0
        if abs(lam[i].imag) > 0:        # pair with its conjugate: 2 Re(...)
            j = np.argmin(np.abs(lam - np.conj(lam[i])) + done * 1e300)
            done[j] = True
            factor = 2.0
        modes.append(i)
        weights.append(factor)
    m = np.array(modes)
    g = ct[m] * bt[m] * dt
    coef = (np.ascontiguousarray(ex[m]), np.ascontiguousarray(g * phi2[m]),
            np.ascontiguousarray(g * (phi1[m] - phi2[m])), np.array(weights),
            float(D[0, 0]))
    if len(_MODAL_COEFFICIENTS) >= 64:
        _MODAL_COEFFICIENTS.pop(next(iter(_MODAL_COEFFICIENTS)))
    _MODAL_COEFFICIENTS[key] = (filt, coef)
    return coef


# ------------------------------------------------------------------------------------
# Published parameters (each set of numbers once, with its source)
# ------------------------------------------------------------------------------------

def _band_limit(f1: float, f2: float, q1: float, q2: float) -> list:
    """Band limiting H_h (high pass at f1) and H_l (low pass at f2), 2nd-order Butterworth-like."""
    w1, w2 = TWO_PI * f1, TWO_PI * f2
    return [([1.0, 0.0, 0.0], [1.0, w1 / q1, w1 ** 2]),
            ([w2 ** 2], [1.0, w2 / q2, w2 ** 2])]


def _transition(f3: float, f4: float, q4: float) -> tuple:
    """Acceleration-velocity transition H_t = (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2)."""
    w3, w4 = TWO_PI * f3, TWO_PI * f4
    return ([w4 ** 2 / w3, w4 ** 2], [1.0, w4 / q4, w4 ** 2])


def _upward_step(f5: float, q5: float, f6: float, q6: float, k_at_dc: float) -> tuple:
    """Upward step H_s = k_at_dc (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2)."""
    w5, w6 = TWO_PI * f5, TWO_PI * f6
    c = k_at_dc * (w6 / w5) ** 2
    return ([c, c * w5 / q5, c * w5 ** 2], [1.0, w6 / q6, w6 ** 2])


def _thesis_z() -> WeightingFilter:
    # Thesis eq. 2.2 (H_W,z), 2.4 (H_o), 2.5 (H_u), transcribed factor by factor:
    #   H_W,z = (s + 2pi 16)(s^2 + 2pi 2.5/0.8 s + (2pi 2.5)^2) 32.768 pi
    #           / ((s^2 + 2pi 16/0.63 s + (2pi 16)^2)(s^2 + 2pi 4/0.8 s + (2pi 4)^2))
    #   H_o   = (2pi 100)^2 / (s^2 + 2pi 100/0.71 s + (2pi 100)^2)
    #   H_u   = s^2 / (s^2 + 2pi 0.4/0.71 s + (2pi 0.4)^2)
    # (Intec GmbH 2005, Simpack comfort filters.)  DC gain of H_W,z:
    # 32pi (5pi)^2 32.768pi / ((32pi)^2 (8pi)^2) = 0.4 = K of EN 12299 Wb.
    w = TWO_PI
    secs = [([1.0, w * 16], [1.0, w * 16 / 0.63, (w * 16) ** 2]),
            ([1.0, w * 2.5 / 0.8, (w * 2.5) ** 2], [1.0, w * 4 / 0.8, (w * 4) ** 2]),
            ([1.0, 0.0, 0.0], [1.0, w * 0.4 / 0.71, (w * 0.4) ** 2]),
            ([(w * 100) ** 2], [1.0, w * 100 / 0.71, (w * 100) ** 2])]
    return WeightingFilter(
        'thesis-z', 'thesis comfort filter H_C,z = H_W,z H_u H_o, vertical',
        'thesis eq. 2.2, 2.4, 2.5 (Intec GmbH 2005); equals EN 12299 Wb', tuple(secs),
        32.768 * math.pi)


def _thesis_xy(zero_hz: float, name: str, note: str) -> WeightingFilter:
    # Thesis eq. 2.3:  H_W,xy = (s + 2pi 4) 4pi / (s^2 + 2pi 2/0.63 s + (2pi 2)^2)
    # (zero_hz = 4 as printed; 2 for the reading consistent with Wd, module docstring).
    w = TWO_PI
    secs = [([1.0, w * zero_hz], [1.0, w * 2 / 0.63, (w * 2) ** 2]),
            ([1.0, 0.0, 0.0], [1.0, w * 0.4 / 0.71, (w * 0.4) ** 2]),
            ([(w * 100) ** 2], [1.0, w * 100 / 0.71, (w * 100) ** 2])]
    return WeightingFilter(
        name, 'thesis comfort filter H_C,xy = H_W,xy H_u H_o, lateral/longitudinal' + note,
        'thesis eq. 2.3, 2.4, 2.5 (Intec GmbH 2005)', tuple(secs), 4.0 * math.pi)


# ISO 2631-1:1997 Annex A (normative), Table A.2 (realisable form; the asymptotic form
# of Table A.1 is the straight-line approximation of the same curves):
#   band limiting (A.1, A.2): f1 = 0.4 Hz, f2 = 100 Hz, Q1 = Q2 = 1/sqrt(2)
#   Wk: f3 = 12.5, f4 = 12.5, Q4 = 0.63, f5 = 2.37, Q5 = 0.91, f6 = 3.35, Q6 = 0.91
#   Wd: f3 = 2.0,  f4 = 2.0,  Q4 = 0.63, f5 = f6 = infinity (no upward step)
#   upward step (A.4) H_s = (1 + s/(Q5 w5) + s^2/w5^2)/(1 + s/(Q6 w6) + s^2/w6^2) (w5/w6)^2,
#   i.e. DC gain (f5/f6)^2 = 0.50 and unity at high frequency.
# Transcription cross-checked against janiex/SimulinkMatlab Matlab/ISO2631.m and against
# the design-goal factors of ISO 8041-1:2017 Annex B (tests/test_comfort.py).
_ISO_Q12 = 1.0 / math.sqrt(2.0)


def _iso_wk() -> WeightingFilter:
    secs = _band_limit(0.4, 100.0, _ISO_Q12, _ISO_Q12)
    secs += [_transition(12.5, 12.5, 0.63),
             _upward_step(2.37, 0.91, 3.35, 0.91, k_at_dc=(2.37 / 3.35) ** 2)]
    return WeightingFilter('iso-wk', 'ISO 2631-1 Wk, vertical (z), seated/standing/recumbent',
                           'ISO 2631-1:1997 Annex A, Table A.2', tuple(secs))


def _iso_wd() -> WeightingFilter:
    secs = _band_limit(0.4, 100.0, _ISO_Q12, _ISO_Q12) + [_transition(2.0, 2.0, 0.63)]
    return WeightingFilter('iso-wd', 'ISO 2631-1 Wd, horizontal (x, y)',
                           'ISO 2631-1:1997 Annex A, Table A.2', tuple(secs))


# EN 12299:2009 (Railway applications - Ride comfort for passengers - Measurement and
# evaluation), frequency weightings Wb (vertical) and Wd (horizontal):
#   band limiting: f1 = 0.4 Hz, f2 = 100 Hz, Q1 = Q2 = 0.71
#   Wb: f3 = 16, f4 = 16, Q4 = 0.63, f5 = 2.5, Q5 = 0.8, f6 = 4, Q6 = 0.8, K = 0.4
#   Wd: f3 = 2,  f4 = 2,  Q4 = 0.63, K = 1
#   upward step H_s = K (1 + s/(Q5 w5) + s^2/w5^2)/(1 + s/(Q6 w6) + s^2/w6^2) (DC gain K).
# Cross-checked against janiex/SimulinkMatlab Matlab/env12299.m, tobias-bettinger/comfpy
# comfpy/filters.py (Wb, Wd) and the thesis eq. 2.2 (identical to 1e-15).  NOTE: the Wb of
# ISO 2631-4 / ISO 8041-1 / BS 6841 has Q4 = 0.55, Q5 = 0.9, Q6 = 0.95 (same f's and K);
# EN Wb differs from it by -0.7 dB (4.3 Hz) to +1.1 dB (17 Hz) over 0.5-80 Hz (checked
# against ISO 8041-1:2017 Table B.1); EN Wb = thesis H_W,z is used here.
_EN_Q12 = 0.71


def _en_wb() -> WeightingFilter:
    secs = _band_limit(0.4, 100.0, _EN_Q12, _EN_Q12)
    secs += [_transition(16.0, 16.0, 0.63), _upward_step(2.5, 0.8, 4.0, 0.8, k_at_dc=0.4)]
    return WeightingFilter('en-wb', 'EN 12299 Wb, vertical (z)',
                           'EN 12299:2009 Wb, K = 0.4 (= thesis H_W,z)', tuple(secs))


def _en_wd() -> WeightingFilter:
    secs = _band_limit(0.4, 100.0, _EN_Q12, _EN_Q12) + [_transition(2.0, 2.0, 0.63)]
    return WeightingFilter('en-wd', 'EN 12299 Wd, horizontal (x, y)',
                           'EN 12299:2009 (= ISO 2631-1 Wd, Q1 = Q2 = 0.71)', tuple(secs))


# Sperling's weighting (Sperling & Betzhold 1956, as used with the frequency-domain ride
# index Wz, e.g. UIC 513 / GB/T 5599 practice; Jiang, Chen & Thompson, Int. J. Rail
# Transp. 2019, doi:10.1080/23248378.2019.1616329; Deng et al., Veh. Syst. Dyn. 59 (2021)
# 313-330, doi:10.1080/00423114.2019.1677923), f in Hz:
#   B_z(f) = 0.588 sqrt((1.911 f^2 + (0.25 f^2)^2)
#                        / ((1 - 0.277 f^2)^2 + (1.563 f - 0.0368 f^3)^2))   vertical
#   B_y(f) = 1.25 B_z(f)                                                     horizontal
# (coefficients cross-checked against tobias-bettinger/comfpy filters.py Bz/By and
# janiex/SimulinkMatlab sperling.m).  B_z(f) = 0.588 |N(jf)/D(jf)| exactly, with
#   N(p) = 0.25 p^2 + sqrt(1.911) p,  D(p) = 0.0368 p^3 + 0.277 p^2 + 1.563 p + 1,
# D Hurwitz, so it is realised as a proper stable filter in s = 2 pi p.
_SPERLING_N = (0.25, math.sqrt(1.911), 0.0)
_SPERLING_D = (0.0368, 0.277, 1.563, 1.0)
_SPERLING_K_Z = 0.588
_SPERLING_LATERAL = 1.25


def _sperling(direction: str) -> WeightingFilter:
    # convert polynomials in p = s / (2 pi) to s, then split D into real + complex-pair
    nz = np.array(_SPERLING_N) / TWO_PI ** np.arange(2, -1, -1)
    dz = np.array(_SPERLING_D) / TWO_PI ** np.arange(3, -1, -1)
    k = _SPERLING_K_Z * (1.0 if direction == 'z' else _SPERLING_LATERAL)
    lead = nz[0] / dz[0]
    roots = np.roots(dz / dz[0])
    real = roots[np.argmin(np.abs(roots.imag))].real
    pair = np.real(np.poly(roots[np.abs(roots - real) > 1e-9 * abs(real)]))
    secs = [([1.0, 0.0], [1.0, -real]),                          # s / (s - r)
            ([1.0, nz[1] / nz[0]], pair)]                        # (s + z) / (s^2 + ...)
    label = 'vertical (z)' if direction == 'z' else 'horizontal (y, x) = 1.25 B_z'
    return WeightingFilter(f'sperling-{direction}', f"Sperling's weighting B(f), {label}",
                           'Sperling & Betzhold 1956; B_z = 0.588 sqrt(...), B_y = 1.25 B_z',
                           tuple(secs), k * lead)


_REGISTRY: dict[str, Callable[[], WeightingFilter]] = {
    'thesis-z': _thesis_z,
    'thesis-xy': lambda: _thesis_xy(4.0, 'thesis-xy', ' (eq. 2.3 as printed)'),
    'thesis-xy-corrected': lambda: _thesis_xy(
        2.0, 'thesis-xy-corrected', ' (eq. 2.3 with zero at 2 pi 2, = EN 12299 Wd)'),
    'iso-wk': _iso_wk,
    'iso-wd': _iso_wd,
    'en-wb': _en_wb,
    'en-wd': _en_wd,
    'sperling-z': lambda: _sperling('z'),
    'sperling-y': lambda: _sperling('y'),
}

#: Names accepted by :func:`get_filter`.
FILTER_NAMES = tuple(_REGISTRY)
_CACHE: dict[str, WeightingFilter] = {}


def get_filter(name: str) -> WeightingFilter:
    """Weighting filter by registry name (see :data:`FILTER_NAMES`)."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(f'unknown filter {name!r}; known: {", ".join(FILTER_NAMES)}')
    if name not in _CACHE:
        _CACHE[name] = _REGISTRY[name]()
    return _CACHE[name]


def sperling_b(freq_hz, direction: str = 'z') -> np.ndarray:
    """Sperling's weighting factor B(f) (dimensionless), vertical or horizontal."""
    d = _check_direction(direction)
    return get_filter('sperling-z' if d == 'z' else 'sperling-y').gain(freq_hz)


# ------------------------------------------------------------------------------------
# Input validation
# ------------------------------------------------------------------------------------

def _check_fs(fs) -> float:
    try:
        fs = float(fs)
    except (TypeError, ValueError):
        raise ValueError(f'fs must be a number (Hz), got {fs!r}') from None
    if not math.isfinite(fs) or fs <= 0:
        raise ValueError(f'fs must be a positive finite sample rate (Hz), got {fs!r}')
    return fs


@functools.lru_cache(maxsize=None)
def band_edges_hz(name: str) -> tuple[float, float]:
    """Upper edges of a weighting's band: where its gain, above the peak, falls below
    half (-6 dB) and a tenth (-20 dB) of the peak gain (Hz, on a 1/200-decade grid)."""
    f = np.logspace(-2.0, 4.0, 1201)
    g = get_filter(name).gain(f)
    k = int(np.argmax(g))
    edges = []
    for ratio in (0.5, 0.1):
        below = np.nonzero(g[k:] < ratio * g[k])[0]
        edges.append(float(f[k + below[0]]) if below.size else float(f[-1]))
    return edges[0], edges[1]


def check_sample_rate(name: str, fs) -> list[str]:
    """Whether a record sampled at ``fs`` can carry the band the weighting ``name`` weights.

    Raises ``ValueError`` when the Nyquist frequency ``fs / 2`` is below the weighting's
    -6 dB upper edge: the record does not contain frequencies the index weights with more
    than half its peak gain, so any index computed from it is not that index.  Returns a
    note (a list with one line) when ``fs / 2`` is below the -20 dB edge: the index is
    computed, but misses the weighted content between ``fs / 2`` and that edge and is a
    lower bound; an empty list otherwise.
    """
    fs = _check_fs(fs)
    half, tenth = band_edges_hz(name)
    if fs / 2.0 < half:
        raise ValueError(f'fs {fs:g} Hz is too low for the {name} weighting: its Nyquist '
                         f'frequency {fs / 2:g} Hz is below the weighting band (gain above '
                         f'half the peak up to {half:.3g} Hz); sample at {2 * half:.3g} Hz '
                         f'or more')
    if fs / 2.0 < tenth:
        return [f'{name}: the weighting band reaches {tenth:.3g} Hz (gain above a tenth of '
                f'the peak) but the Nyquist frequency is {fs / 2:g} Hz: content between '
                f'them is not in the record, the index is a lower bound']
    return []


def _as_signal(x, name: str = 'acc', min_len: int = 8) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a 1-D array of numbers (m/s^2)') from None
    arr = np.squeeze(arr) if arr.ndim > 1 and 1 in arr.shape else arr
    if arr.ndim != 1:
        raise ValueError(f'{name} must be 1-D, got shape {arr.shape}')
    if arr.size < min_len:
        raise ValueError(f'{name} is too short: {arr.size} samples, need at least {min_len}')
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f'{name} contains {int(bad.sum())} non-finite value(s) (NaN/inf), '
                         f'first at index {i}')
    return arr


def _as_signals(x, name: str = 'acc', min_len: int = 8) -> np.ndarray:
    """A 1-D signal (as :func:`_as_signal`) or a 2-D (samples, channels) array of them."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be an array of numbers (m/s^2)') from None
    if arr.ndim != 2 or 1 in arr.shape:
        return _as_signal(arr, name, min_len)
    if arr.shape[0] < min_len:
        raise ValueError(f'{name} is too short: {arr.shape[0]} samples, need at least '
                         f'{min_len}')
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad.any(axis=1)))
        raise ValueError(f'{name} contains {int(bad.sum())} non-finite value(s) (NaN/inf), '
                         f'first at sample {i}')
    return arr


def _check_direction(direction) -> str:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS} ('z' vertical, 'y' lateral, "
                         f"'x' longitudinal), got {direction!r}")
    return direction


def _rms(y: np.ndarray) -> float:
    y = np.ravel(y)
    return float(np.sqrt(np.dot(y, y) / y.size))


def _thesis_filter(direction: str) -> WeightingFilter:
    return get_filter('thesis-z' if _check_direction(direction) == 'z' else 'thesis-xy')


# ------------------------------------------------------------------------------------
# Ride indices
# ------------------------------------------------------------------------------------

def ride_index_wz(acc, fs: float, direction: str = 'z') -> float:
    """Ride index (Wertungszahl) Wz = (100 sigma_w)^0.3, thesis eq. 2.1.

    Parameters
    ----------
    acc : array_like
        Car-body acceleration (m/s^2) in ``direction``.
    fs : float
        Sample rate (Hz).
    direction : {'z', 'y', 'x'}
        'z' uses ``thesis-z`` (H_C,z); 'y'/'x' use ``thesis-xy`` (H_C,xy).

    Returns
    -------
    float
        Wz, where sigma_w is the r.m.s. (m/s^2) of the comfort-filtered acceleration
        (ends mirrored) and 100 converts it to cm/s^2.  For a sinusoid of amplitude A at
        f: Wz = (100 A / sqrt(2) |H_C(f)|)^0.3.
    """
    filt = _thesis_filter(direction)
    check_sample_rate(filt.name, fs)
    y = filt._weight(_as_signal(acc), _check_fs(fs), True)
    return float((100.0 * _rms(y)) ** 0.3)


def ride_indices_wz(acc, fs: float, direction: str = 'z') -> np.ndarray:
    """:func:`ride_index_wz` of every column of ``acc`` (samples, channels), filtered in
    one pass: the same numbers as one call per column, at a fraction of the cost."""
    filt = _thesis_filter(direction)
    check_sample_rate(filt.name, fs)
    x = _as_signals(acc)
    y = filt.apply(x, fs, mirror=True).reshape(x.shape[0], -1)
    return (100.0 * np.sqrt(np.mean(np.square(y), axis=0))) ** 0.3


def crest_factor(acc, fs: float, direction: str = 'z') -> float:
    """Crest factor max|a_w| / rms(a_w) of the comfort-filtered acceleration (thesis 2.3).

    Same filter as :func:`ride_index_wz` (ends mirrored).  ISO 2631-1: the r.m.s. method
    is adequate when it is below 9; a sinusoid gives sqrt(2).
    """
    filt = _thesis_filter(direction)
    check_sample_rate(filt.name, fs)
    y = filt.apply(_as_signal(acc), fs, mirror=True)
    r = _rms(y)
    if r == 0.0:
        raise ValueError('acc has zero weighted r.m.s.: crest factor undefined')
    return float(np.max(np.abs(y)) / r)


def a_w_iso(acc, fs: float, direction: str = 'z') -> float:
    """Frequency-weighted r.m.s. acceleration a_w (m/s^2), ISO 2631-1:1997 eq. 1.

    Wk for 'z', Wd for 'y'/'x' (ends mirrored).
    """
    name = 'iso-wk' if _check_direction(direction) == 'z' else 'iso-wd'
    check_sample_rate(name, fs)
    return _rms(get_filter(name).apply(_as_signal(acc), fs, mirror=True))


def wz_sperling(acc, fs: float, direction: str = 'z', segment_s: float = 5.0) -> float:
    """Sperling's ride index Wz, from the power spectrum of the weighted acceleration.

    .. math::  W_z = \\Bigl(\\sum_i (a_i B(f_i))^2\\Bigr)^{3/20}

    the r.m.s. form of Sperling's index (Sperling & Betzhold 1956): for one harmonic of peak
    amplitude ``a`` (cm/s^2) at ``f`` it is ``Wz = (a B(f))^0.3``, exactly as the
    "third power, tenth root" form; for several components the contributions add in power.
    Deng, Zhou, Thompson et al. (Veh. Syst. Dyn. 58(3), 2020, doi 10.1080/00423114.2019.1677923)
    show that only this r.m.s.-based algorithm is stable against the analysis length (the
    cube sum over spectral lines is not: a tone between two lines spreads over several of
    them, and the sum of cubes of the parts is smaller than the cube of the whole, so the
    index depended on where the tone's frequency fell). By Parseval the power of every
    component is kept whatever its frequency, so a tone's index is the closed form above to
    within the variation of ``B^2`` across the window's main lobe.

    The power spectrum is Welch's (Hann window, ``segment_s`` sections, 50 % overlap,
    mean removed, scaled so that the lines sum to the mean square), ``B = B_z`` for 'z' and
    ``B_y = 1.25 B_z`` for 'y'/'x', lines in 0.5-30 Hz (:data:`SPERLING_BAND_HZ`). A record
    shorter than one section is used whole (it must be >= 2 s for the 0.5 Hz line).

    Parameters
    ----------
    acc : array_like
        Car-body acceleration (m/s^2), uniformly sampled.
    fs : float
        Sample rate (Hz).
    direction : {'z', 'y', 'x'}
        Vertical or horizontal weighting.
    segment_s : float
        Section length of the spectral estimate (s).

    Returns
    -------
    float
        Sperling's Wz (dimensionless).
    """
    x = _as_signal(acc)
    fs = _check_fs(fs)
    d = _check_direction(direction)
    check_sample_rate(f'sperling-{"z" if d == "z" else "y"}', fs)
    if not (math.isfinite(segment_s) and segment_s > 0):
        raise ValueError(f'segment_s must be positive, got {segment_s!r}')
    n = x.size
    seg = min(int(round(segment_s * fs)), n)
    if seg / fs < 2.0 - 1e-9:
        raise ValueError(f'acc is too short for Sperling Wz: {n / fs:.3g} s, need at least '
                         f'2 s (spectral line spacing <= 0.5 Hz)')
    f, power = _line_power(x, seg, fs)
    band = (f >= SPERLING_BAND_HZ[0] - 1e-9) & (f <= SPERLING_BAND_HZ[1] + 1e-9)
    # a_i^2 = 2 * power_i (peak amplitude of a line), in cm/s^2
    weighted = 2.0 * 1e4 * float(np.sum(power[band] * sperling_b(f[band], d) ** 2))
    return float(weighted ** 0.15)


def _line_power(x: np.ndarray, seg: int, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch power per spectral line (Hann, 50 % overlap): the lines sum to the mean square."""
    window = np.hanning(seg + 1)[:-1] if seg > 1 else np.ones(1)   # periodic Hann
    step = max(seg // 2, 1)
    starts = range(0, x.size - seg + 1, step)
    acc = np.zeros(seg // 2 + 1)
    for k0 in starts:
        s = x[k0:k0 + seg]
        acc += np.abs(np.fft.rfft((s - s.mean()) * window)) ** 2
    power = acc / (len(starts) * seg * float(np.sum(window ** 2)))
    power[1:(seg + 1) // 2] *= 2.0          # one-sided: every line but DC and Nyquist twice
    return np.fft.rfftfreq(seg, 1.0 / fs), power


def _block_rms_p95(y: np.ndarray, fs: float, block_s: float) -> float:
    nb = int(round(block_s * fs))
    nblk = y.size // nb
    r = np.sqrt(np.mean(np.square(y[:nblk * nb].reshape(nblk, nb)), axis=1))
    return float(np.percentile(r, 95))


def n_mv(fs: float, az=None, ay=None, ax=None, block_s: float = 5.0) -> float:
    """EN 12299 mean comfort, standard method (floor measurements).

    .. math::  N_{MV} = 6 \\sqrt{(a_{XP95}^{W_d})^2 + (a_{YP95}^{W_d})^2 + (a_{ZP95}^{W_b})^2}

    a_XP95 etc. are the 95th percentiles of the r.m.s. values over consecutive,
    non-overlapping ``block_s`` (5 s) blocks of the weighted accelerations (Wd for x, y;
    Wb for z; ends mirrored before filtering).  EN 12299 evaluates over 5 min (60 blocks);
    here the whole record is used and an incomplete last block is dropped.  Axes that are
    not given count as zero (so a single-axis call gives that axis' contribution only).

    Parameters
    ----------
    fs : float
        Sample rate (Hz), common to all axes.
    az, ay, ax : array_like, optional
        Vertical, lateral, longitudinal floor accelerations (m/s^2), equal lengths.
    block_s : float
        Block length (s).
    """
    fs = _check_fs(fs)
    if not (math.isfinite(block_s) and block_s > 0):
        raise ValueError(f'block_s must be positive, got {block_s!r}')
    axes = {'az': az, 'ay': ay, 'ax': ax}
    given = {k: _as_signal(v, k) for k, v in axes.items() if v is not None}
    if not given:
        raise ValueError('n_mv needs at least one of az, ay, ax')
    lengths = {k: v.size for k, v in given.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f'az/ay/ax must have equal lengths, got {lengths}')
    n = next(iter(lengths.values()))
    for k in given:
        check_sample_rate('en-wb' if k == 'az' else 'en-wd', fs)
    nb = int(round(block_s * fs))
    if nb < 1 or n < nb:
        raise ValueError(f'signal too short for N_MV: {n / fs:.3g} s is shorter than one '
                         f'{block_s:g} s block ({nb} samples at {fs:g} Hz)')
    total = 0.0
    for k, v in given.items():
        filt = get_filter('en-wb' if k == 'az' else 'en-wd')
        total += _block_rms_p95(filt.apply(v, fs, mirror=True), fs, block_s) ** 2
    return float(6.0 * math.sqrt(total))


def evaluate(acc, fs: float, direction: str = 'z') -> dict:
    """Every comfort index of one acceleration record.

    Returns
    -------
    dict
        ``wz`` (thesis eq. 2.1), ``crest_factor``, ``wz_sperling``, ``a_w_iso`` (m/s^2),
        ``n_mv`` (single-axis EN 12299 N_MV, other axes zero), ``rms`` (unweighted, m/s^2), ``rms_weighted``
        (thesis filter, m/s^2), ``max_abs_weighted``, ``duration_s``, ``fs_hz``,
        ``n_samples``, ``direction``, ``filters`` (names used), ``notes``.
        ``wz_sperling``, ``a_w_iso`` and ``n_mv`` are ``None``, with a note saying why,
        when the record cannot carry them (shorter than one 5 s block or 2 s spectral
        section; ``fs`` too low for their weighting, :func:`check_sample_rate`).  A
        ``ValueError`` when ``fs`` is too low for the thesis filter of Wz.
    """
    x = _as_signal(acc)
    fs = _check_fs(fs)
    d = _check_direction(direction)
    filt = _thesis_filter(d)
    notes = check_sample_rate(filt.name, fs)
    y = filt.apply(x, fs, mirror=True)
    r = _rms(y)
    try:
        nmv = n_mv(fs, **{f'a{d}': x})
    except ValueError as exc:
        nmv = None
        notes.append(f'n_mv not computed: {exc}')
    try:
        wzs = wz_sperling(x, fs, d)
    except ValueError as exc:
        wzs = None
        notes.append(f'wz_sperling not computed: {exc}')
    try:
        aw = a_w_iso(x, fs, d)
    except ValueError as exc:
        aw = None
        notes.append(f'a_w_iso not computed: {exc}')
    return {
        'direction': d,
        'wz': float((100.0 * r) ** 0.3),
        'crest_factor': float(np.max(np.abs(y)) / r) if r > 0 else None,
        'wz_sperling': wzs,
        'a_w_iso': aw,
        'n_mv': nmv,
        'rms': _rms(x),
        'rms_weighted': r,
        'max_abs_weighted': float(np.max(np.abs(y))),
        'duration_s': x.size / fs,
        'fs_hz': fs,
        'n_samples': int(x.size),
        'filters': {'wz': filt.name, 'a_w_iso': 'iso-wk' if d == 'z' else 'iso-wd',
                    'n_mv': 'en-wb' if d == 'z' else 'en-wd',
                    'wz_sperling': 'sperling-z' if d == 'z' else 'sperling-y'},
        'notes': notes,
    }
