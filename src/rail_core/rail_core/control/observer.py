"""Track disturbance model, discrete Kalman filter and observer-based compensator.

The thesis assumed every state measured (Section 9.3: "All states have been measured.
Therefore, no observer has been used") and named the observer as the missing piece
(Sections 9.1.3 and 9.4).  This module provides it:

- :func:`shaping_filter` -- the track irregularity spectrum as a time-domain shaping filter
  at the running speed.  For the ERRI B176 vertical spectrum
  ``S(Omega) = A Omega_c^2 / ((Omega^2 + Omega_r^2)(Omega^2 + Omega_c^2))`` (one-sided,
  m^2/(rad/m)) the time-domain PSD at speed ``v`` is ``S_t(omega) = S(omega / v) / v``, which
  is ``|H(j omega)|^2 / pi`` for unit-intensity white noise driving

      H(s) = sqrt(pi A Omega_c^2 v^3) / ((s + v Omega_r)(s + v Omega_c))

  (second order; its states are the position and the velocity of the irregularity).  The
  cross-level spectrum ``(2b)^2 (A/b^2) Omega_c^2 Omega^2 / ((Omega^2+Omega_r^2)
  (Omega^2+Omega_c^2)(Omega^2+Omega_s^2))`` gives a third-order filter with a zero at
  ``s = 0`` (moved to ``-ROLL_ZERO_RAD_S``, see there); the roll input is cross level /
  (2 b0).  The alignment (lateral) has the vertical form with its own ``A``; it is in the
  model only with ``lateral=True``: it rolls the car body, and the vertical accelerations
  at the actuator positions, off the centre line, feel that roll (a model without it
  underestimates their passive Wz against a run on a generated track).
- :func:`track_disturbance_model` -- the filters for the four wheelsets, either independent
  (``preview=False``) or, with ``preview=True``, ONE filter pair driven by the front
  wheelset's white noise, whose copies for wheelsets 2-4 are driven by the same noise delayed
  by ``(x1 - xk) / v`` through a cascade of first-order Pade all-pass sections
  ``(1 - s h/2) / (1 + s h/2)`` (unit magnitude at every frequency, phase error
  ``~ omega^3 tau h^2 / 12``).  The delay line is part of the state, so an observer that sees
  the front of the car estimates what the rear wheelsets are about to receive.
- :func:`augment_with_disturbance_model` -- plant plus disturbance model (the track inputs
  also become outputs, named as the disturbances, for the perfect-knowledge bound).
- :func:`kalman_filter` -- the discrete Kalman filter (stationary).  Form used: the
  CURRENT estimator (Franklin, Powell and Workman, "Digital Control of Dynamic Systems",
  Section 8.3): ``x^[k|k] = x^[k|k-1] + K_f (y[k] - C x^[k|k-1] - D u[k])`` and
  ``x^[k+1|k] = A x^[k|k] + B u[k]``; the force ``u[k]`` uses ``x^[k|k]``, so the
  measurement of sample ``k`` acts at sample ``k`` (the controller has feed-through ``Dc``).
  The predictor gain ``K_p = A K_f`` (python-control ``dlqe``) is also returned.
- :func:`observer_compensator` -- state feedback ``u = -L x^`` plus the Kalman filter as one
  discrete LTI :class:`~rail_core.control.controller_file.Controller`.

Process noise is continuous-time white noise of unit intensity on the shaping-filter
inputs, discretised exactly (Van Loan); measurement noise is the per-sample white noise of
:class:`rail_core.model.actuator.SensorNoise`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rail_core.control.controller_file import (DEFAULT_INPUT_UNITS, DEFAULT_INPUTS,
                                               DEFAULT_OUTPUTS, Controller)
from rail_core.model.actuator import SensorNoise
from rail_core.model.forms import disturbance_names as eq43_disturbance_names
from rail_core.statespace import NamedStateSpace
from rail_core.track.irregularities import spectrum as track_spectrum

__all__ = ['shaping_filter', 'track_disturbance_model', 'augment_with_disturbance_model',
           'van_loan_noise', 'KalmanFilter', 'kalman_filter', 'observer_compensator',
           'TWO_B0_M']

#: contact-point distance 2 b0 (m): roll = cross level / (2 b0)
TWO_B0_M = 1.5
#: the cross-level spectrum vanishes like Omega^2 at Omega -> 0 (a zero at s = 0); a Kalman
#: filter then has an estimator pole at z -> 1 (cheap-sensing limit: estimator poles go to
#: the noise-to-output zeros).  The zero is moved to s = -0.1 rad/s (a 3.5 km wavelength at
#: 200 km/h: no effect in the band that matters).
ROLL_ZERO_RAD_S = 0.1


# ====================================================================== track model
def _poly_from_roots(roots) -> np.ndarray:
    return np.real(np.poly(roots))


def _companion(den: np.ndarray, num_gain: float, zero: float | None):
    """Controllable canonical form of ``g / den(s)`` or ``g (s + zero) / den(s)``.

    Returns (A, B, C_pos, C_vel, C_acc, D_acc): the filter output (position), its derivative
    (velocity) and second derivative (acceleration, with a direct white-noise term when the
    relative degree is 2).
    """
    n = den.size - 1
    a = den[1:] / den[0]
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1] = -a[::-1]
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    c = np.zeros(n)
    if zero is None:
        c[0] = num_gain
    else:
        c[0], c[1] = num_gain * zero, num_gain
    C_pos = c[None, :]
    C_vel = C_pos @ A
    C_acc = C_vel @ A
    D_acc = C_vel @ B
    if abs(float((C_pos @ B)[0, 0])) > 0:
        raise ValueError('shaping filter must have relative degree >= 2')
    return A, B, C_pos, C_vel, C_acc, D_acc


def shaping_filter(spectrum: str = 'erri-high', channel: str = 'vertical_m', *,
                   speed_mps: float, irregularity_factor: float = 1.0):
    """Time-domain shaping filter of a track spectrum at ``speed_mps``.

    Parameters
    ----------
    spectrum : str
        ``'erri-low'`` or ``'erri-high'`` (ERRI B176 / ORE B176).
    channel : {'vertical_m', 'lateral_m', 'cross_level_m', 'roll'}
        ``'roll'`` is the cross level divided by 2 b0 (rad), the wheelset roll input;
        ``'lateral_m'`` the alignment.
    speed_mps : float
    irregularity_factor : float
        Amplitude scale of the track (as ``EvalSpec.irregularity_factor``).

    Returns
    -------
    (A, B, C_pos, C_vel)
        Unit-intensity white noise ``xi`` -> ``x' = A x + B xi``, position ``C_pos x`` and
        velocity ``C_vel x`` of the irregularity; the output PSD equals the spectrum's
        one-sided time-domain PSD ``S(omega / v) / v``.
    """
    if not (isinstance(speed_mps, (int, float)) and math.isfinite(speed_mps) and speed_mps > 0):
        raise ValueError(f'speed_mps must be a positive number, got {speed_mps!r}')
    if not (math.isfinite(irregularity_factor) and irregularity_factor >= 0):
        raise ValueError(f'irregularity_factor must be >= 0, got {irregularity_factor!r}')
    if not str(spectrum).startswith('erri-'):
        raise ValueError(f'shaping_filter supports the ERRI spectra (erri-low, erri-high), '
                         f'got {spectrum!r}')
    scale = 1.0
    if channel == 'roll':
        channel, scale = 'cross_level_m', 1.0 / TWO_B0_M
    if channel not in ('vertical_m', 'cross_level_m', 'lateral_m'):
        raise ValueError(f"channel must be 'vertical_m', 'lateral_m', 'cross_level_m' or "
                         f"'roll', got {channel!r}")
    par = track_spectrum(spectrum, channel).params
    v = float(speed_mps)
    wc, wr = par['omega_c'] * v, par['omega_r'] * v
    a = par['A_m_rad']
    if channel in ('vertical_m', 'lateral_m'):
        # alignment has the vertical profile's form with its own A (A_a)
        g = math.sqrt(math.pi * a * par['omega_c'] ** 2 * v ** 3)
        den = _poly_from_roots([-wr, -wc])
        zero = None
    else:
        b = par['b_m']
        ws = par['omega_s'] * v
        g = math.sqrt(math.pi * (2 * b) ** 2 * (a / b ** 2) * par['omega_c'] ** 2 * v ** 3)
        den = _poly_from_roots([-wr, -wc, -ws])
        zero = ROLL_ZERO_RAD_S
    A, B, Cp, Cv, _, _ = _companion(den, g * scale * irregularity_factor, zero)
    return A, B, Cp, Cv


def _pade_section(section_s: float, order: int):
    """One all-pass Pade section of ``section_s`` seconds: ``(A, b, c, d)``.

    Order 1: ``(1 - s h/2) / (1 + s h/2)``; order 2: ``(1 - s h/2 + (s h)^2/12) /
    (1 + s h/2 + (s h)^2/12)``, written ``1 - (12/h) s / den`` (states ``x1' = x2``).  The
    phase error per section is ``(omega h)^3 / 12`` for order 1 and ``(omega h)^5 / 720``
    for order 2: for a delay ``tau`` on ``n`` states, order 2's error is about
    ``3.75 (n / (omega tau))^2`` times smaller.
    """
    h = float(section_s)
    if order == 1:
        k = 2.0 / h
        return np.array([[-k]]), np.array([1.0]), np.array([2 * k]), -1.0
    if order == 2:
        A = np.array([[0.0, 1.0], [-12.0 / h ** 2, -6.0 / h]])
        return A, np.array([0.0, 1.0]), np.array([0.0, -12.0 / h]), 1.0
    raise ValueError(f'pade_order must be 1 or 2, got {order!r}')


def _pade_chain(n_sections: int, section_s: float, prefix: str, order: int = 1):
    """Cascade of all-pass sections (:func:`_pade_section`): states, input column, output
    row, D.  Section j: ``x_j' = A_s x_j + b_s in_j``, ``out_j = c_s x_j + d_s in_j``,
    ``in_0 = xi``, ``in_{j+1} = out_j``; ``out_j = c_j x + d_j xi`` over the chain."""
    As, bs, cs, ds = _pade_section(section_s, order)
    q = As.shape[0]
    n = n_sections * q
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    c_prev = np.zeros(n)
    d_prev = 1.0
    for j in range(n_sections):
        sl = slice(j * q, (j + 1) * q)
        A[sl] += np.outer(bs, c_prev)
        B[sl, 0] = bs * d_prev
        A[sl, sl] += As
        c_new = ds * c_prev
        c_new[sl] += cs
        c_prev, d_prev = c_new, ds * d_prev
    return A, B, c_prev, d_prev, [f'{prefix}.pade{j + 1}' for j in range(n)]


def track_disturbance_model(speed_mps: float, spectrum: str = 'erri-high', *,
                            delays_s=None, preview: bool = False, pade_section_s: float = 0.01,
                            pade_order: int = 1,
                            irregularity_factor: float = 1.0,
                            disturbance_names=None, lateral: bool = False) -> NamedStateSpace:
    """Shaping filters producing the eq. 4.3 track inputs of the four wheelsets.

    Parameters
    ----------
    speed_mps : float
    spectrum : str
        ERRI spectrum of the vertical and cross-level irregularities.
    delays_s : sequence of 4 float
        Wheelset delays ``(x1 - xk) / v`` (vehicle ``meta['wheelset_delays_s']``); needed for
        ``preview=True``.
    preview : bool
        ``False``: four independent filter pairs (white inputs ``xi_ws{k}_vert``,
        ``xi_ws{k}_roll``).  ``True``: one pair of white inputs ``xi_vert``, ``xi_roll`` at
        the front wheelset, delayed to the others by Pade all-pass chains of sections of
        ``pade_section_s`` seconds each (the delay line is in the state).
    pade_order : {1, 2}
        Order of each Pade section (:func:`_pade_section`; order 2 has two states).
    disturbance_names : sequence of str
        The plant's disturbance names (default: eq. 4.3 with ``qs_lateral_acc``); the model's
        outputs are exactly these, the ones not modelled (lateral unless ``lateral``,
        accelerations, quasi-static) are identically zero.
    lateral : bool
        Also the alignment (``ws{k}_lat_pos``, ``ws{k}_lat_vel``; white input ``xi_lat`` or
        ``xi_ws{k}_lat``): it rolls the car body, which the vertical accelerations at the
        actuator positions (off the centre line) feel.

    Returns
    -------
    NamedStateSpace
        No control input; disturbances = the white noises (unit intensity); outputs = the
        track inputs named as the plant disturbances.
    """
    if disturbance_names is None:
        disturbance_names = eq43_disturbance_names('eq43')
    disturbance_names = list(disturbance_names)
    if preview:
        _check_delays(delays_s, pade_section_s)
    kinds = ('vert', 'roll') + (('lat',) if lateral else ())
    channel = dict(vert='vertical_m', roll='roll', lat='lateral_m')
    xi_names = ([f'xi_ws{k}_{kind}' for k in range(1, 5) for kind in kinds]
                if not preview else [f'xi_{kind}' for kind in kinds])
    pieces = []
    for kind in kinds:
        filt = shaping_filter(spectrum, channel[kind],
                              speed_mps=speed_mps, irregularity_factor=irregularity_factor)
        if preview:
            pieces += _preview_pieces(kind, filt, xi_names, delays_s, pade_section_s,
                                      chain_index=len(pieces), order=pade_order)
        else:
            pieces += _independent_pieces(kind, filt, xi_names)
    A, Bxi, C, state_names = _assemble(pieces, disturbance_names, len(xi_names))
    return NamedStateSpace.build(
        A, None, Bxi, C, None, None, state_names=state_names, disturbance_names=xi_names,
        output_names=disturbance_names,
        meta=dict(kind='track_disturbance_model', spectrum=spectrum, speed_mps=speed_mps,
                  preview=bool(preview), pade_section_s=pade_section_s if preview else None,
                  pade_order=int(pade_order) if preview else None,
                  delays_s=None if delays_s is None else [float(x) for x in delays_s],
                  irregularity_factor=irregularity_factor, lateral=bool(lateral),
                  note='ERRI shaping filters (vertical 2nd order, roll 3rd order'
                       + (', alignment 2nd order' if lateral else '; lateral inputs not '
                          'modelled') + '); white-noise intensity 1'))


def _check_delays(delays_s, pade_section_s) -> None:
    """The wheelset delays and Pade section length a preview model needs, or ValueError."""
    if delays_s is None or len(delays_s) != 4:
        raise ValueError('delays_s must give the 4 wheelset delays for preview=True')
    d = np.asarray(delays_s, float)
    if not (np.all(np.isfinite(d)) and d[0] == 0 and np.all(np.diff(d) >= 0)):
        raise ValueError(f'delays_s must start at 0 and increase, got {list(delays_s)}')
    if not (math.isfinite(pade_section_s) and pade_section_s > 0):
        raise ValueError(f'pade_section_s must be positive, got {pade_section_s!r}')


# A piece of the track model is a block of states: (A_block, B_block (n_b x n_xi),
# {track input name: output row over the block}, state names[, (index of the piece
# driving this one, coupling matrix)]).
def _wheelset_rows(kind: str, k: int, Cp, Cv) -> dict:
    return {f'ws{k}_{kind}_pos': Cp[0], f'ws{k}_{kind}_vel': Cv[0]}


def _wheelset_states(kind: str, k: int, nf: int) -> list[str]:
    return [f'track.ws{k}_{kind}.x{i + 1}' for i in range(nf)]


def _independent_pieces(kind: str, filt, xi_names) -> list[tuple]:
    """One shaping filter per wheelset, each driven by its own white noise."""
    A, B, Cp, Cv = filt
    nf = A.shape[0]
    pieces = []
    for k in range(1, 5):
        Bb = np.zeros((nf, len(xi_names)))
        Bb[:, xi_names.index(f'xi_ws{k}_{kind}')] = B[:, 0]
        pieces.append((A, Bb, _wheelset_rows(kind, k, Cp, Cv), _wheelset_states(kind, k, nf)))
    return pieces


def _delay_chain(delays_s, pade_section_s, order: int = 1):
    """The delay line xi -> pade(tau2) -> pade(tau3 - tau2) -> pade(tau4 - tau3) as one block.

    Returns ``(A, B, taps)``: the chain's state matrices and, per wheelset 1..4, the
    ``(c_row over the chain, d)`` of the delayed noise that feeds it.
    """
    nsec = [int(math.ceil(round((delays_s[k] - delays_s[k - 1]) / pade_section_s, 9)))
            for k in (1, 2, 3)]
    secs = [((delays_s[k + 1] - delays_s[k]) / n if n else 0.0) for k, n in enumerate(nsec)]
    nchain = sum(nsec) * int(order)
    Ach = np.zeros((nchain, nchain))
    Bch = np.zeros((nchain, 1))
    taps = []
    c_in, d_in = np.zeros(nchain), 1.0
    taps.append((c_in.copy(), d_in))
    pos = 0
    for n, h in zip(nsec, secs):
        if n:
            As, Bs, cs, ds, _ = _pade_chain(n, h, 'x', order)
            sl = slice(pos, pos + As.shape[0])
            Ach[sl, sl] = As
            Ach[sl] += Bs @ c_in[None, :]
            Bch[sl] += Bs * d_in
            c_out = np.zeros(nchain)
            c_out[sl] = cs
            c_out += ds * c_in
            c_in, d_in = c_out, ds * d_in
            pos += As.shape[0]
        taps.append((c_in.copy(), d_in))
    return Ach, Bch, taps


def _preview_pieces(kind: str, filt, xi_names, delays_s, pade_section_s,
                    chain_index: int, order: int = 1) -> list[tuple]:
    """The delay line of the front wheelset's noise and the four filters it feeds.

    ``chain_index`` is the index the delay line's piece gets in the list of all pieces.
    """
    A, B, Cp, Cv = filt
    nf = A.shape[0]
    n_xi = len(xi_names)
    kind_i = xi_names.index(f'xi_{kind}')
    Ach, Bch, taps = _delay_chain(delays_s, pade_section_s, order)
    nchain = Ach.shape[0]
    Bb = np.zeros((nchain, n_xi))
    Bb[:, kind_i] = Bch[:, 0]
    pieces = [(Ach, Bb, {}, [f'track.delay_{kind}.pade{j + 1}' for j in range(nchain)])]
    for k in range(1, 5):
        c_tap, d_tap = taps[k - 1]
        # filter of wheelset k: x_f' = A x_f + B (c_tap x_chain + d_tap xi)
        Bb = np.zeros((nf, n_xi))
        Bb[:, kind_i] = B[:, 0] * d_tap
        pieces.append((A, Bb, _wheelset_rows(kind, k, Cp, Cv), _wheelset_states(kind, k, nf),
                       (chain_index, B[:, 0:1] @ c_tap[None, :])))
    return pieces


def _assemble(pieces, disturbance_names, n_xi):
    """Block-diagonal state matrices of the pieces, their couplings and output rows."""
    sizes = [p[0].shape[0] for p in pieces]
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    n = int(starts[-1])
    A = np.zeros((n, n))
    Bxi = np.zeros((n, n_xi))
    C = np.zeros((len(disturbance_names), n))
    state_names = []
    for i, p in enumerate(pieces):
        sl = slice(starts[i], starts[i + 1])
        A[sl, sl] = p[0]
        Bxi[sl] = p[1]
        if len(p) > 4:
            ci, coupling = p[4]
            A[sl, starts[ci]:starts[ci + 1]] = coupling
        for wname, row in p[2].items():
            if wname in disturbance_names:
                C[disturbance_names.index(wname), sl] = row
        state_names += p[3]
    return A, Bxi, C, state_names


def augment_with_disturbance_model(plant: NamedStateSpace, dist: NamedStateSpace,
                                   track_outputs: bool = True) -> NamedStateSpace:
    """States ``[x; x_d]``: the plant driven by the disturbance model's outputs.

    ``dist`` outputs must be named as (a subset of) the plant disturbances.  The result has
    the plant's control inputs, the white noises of ``dist`` as disturbances, and the plant
    outputs (plus, with ``track_outputs``, the modelled track inputs as outputs named as the
    disturbances, e.g. ``ws1_vert_pos``).
    """
    if plant.is_discrete or dist.is_discrete:
        raise ValueError('augment_with_disturbance_model needs continuous models')
    iw = plant.disturbance_index(list(dist.output_names))
    Np, Mp = plant.N[:, iw], plant.M[:, iw]
    n, nd = plant.n_states, dist.n_states
    A = np.block([[plant.A, Np @ dist.C], [np.zeros((nd, n)), dist.A]])
    B = np.vstack([plant.B, np.zeros((nd, plant.n_inputs))])
    N = np.vstack([Np @ dist.M, dist.N])
    C = np.hstack([plant.C, Mp @ dist.C])
    D = plant.D
    M = Mp @ dist.M
    onames, ounits = list(plant.output_names), list(plant.output_units)
    if track_outputs:
        used = [i for i in range(dist.n_outputs) if np.any(dist.C[i])]
        C = np.vstack([C, np.hstack([np.zeros((len(used), n)), dist.C[used]])])
        D = np.vstack([D, np.zeros((len(used), plant.n_inputs))])
        M = np.vstack([M, dist.M[used]])
        onames += [dist.output_names[i] for i in used]
        ounits += [plant.disturbance_units[plant.disturbance_index(dist.output_names[i])[0]]
                   for i in used]
    return NamedStateSpace.build(
        A, B, N, C, D, M, state_names=list(plant.state_names) + list(dist.state_names),
        input_names=plant.input_names, input_units=plant.input_units,
        disturbance_names=dist.disturbance_names, output_names=onames, output_units=ounits,
        meta=dict(plant.meta, disturbance_model=dist.meta, n_plant_states=n,
                  n_disturbance_states=nd))


# ====================================================================== Kalman filter
def van_loan_noise(A: np.ndarray, G: np.ndarray, W: np.ndarray, dt: float) -> np.ndarray:
    """``Q_d = int_0^dt e^{A t} G W G' e^{A' t} dt`` (Van Loan 1978): sampled process noise."""
    import scipy.linalg as sla
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = G @ W @ G.T
    M[n:, n:] = A.T
    E = sla.expm(M * dt)
    Q = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (Q + Q.T)


@dataclass
class KalmanFilter:
    """Stationary discrete Kalman filter (current-estimator form, see module docstring).

    ``P`` is the a-priori (one-step prediction) error covariance, ``P_filtered`` the
    a-posteriori one, ``K_f`` the filter (measurement-update) gain and ``K_p = A K_f`` the
    predictor gain.
    """
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K_f: np.ndarray
    K_p: np.ndarray
    P: np.ndarray
    P_filtered: np.ndarray
    measured: tuple
    dt: float
    form: str = 'current'
    state_names: tuple = ()
    meta: dict = field(default_factory=dict)


def kalman_filter(dmodel: NamedStateSpace, measured, *, process_noise=None,
                  measurement_noise=None, noise: SensorNoise | None = None,
                  process_noise_scale: float = 1.0,
                  measurement_noise_scale: float = 1.0) -> KalmanFilter:
    """Stationary Kalman filter of a discrete model from measured outputs.

    Parameters
    ----------
    dmodel : NamedStateSpace
        Discrete (the ``N`` columns are the white process noises).
    measured : sequence of str
        Output names the filter reads (default use: the eight measurements of eq. 4.2).
    process_noise : (n, n) array, optional
        Sampled process-noise covariance ``Q_d`` (default: ``dmodel.meta['process_noise_Qd']``
        if present, else ``N N' dt``).
    measurement_noise : (p, p) array or sequence of p std values, optional
        Default from ``noise`` (``SensorNoise()``): ``acc_std^2``, ``defl_std^2`` per sample.
    process_noise_scale, measurement_noise_scale : float
        Tuning factors on ``Q_d`` and ``R``.
    """
    import scipy.linalg as sla
    if not dmodel.is_discrete:
        raise ValueError('kalman_filter needs a discrete model (discretise it first)')
    measured = list(measured)
    if not measured:
        raise ValueError('measured must name at least one output')
    im = dmodel.output_index(measured)
    for nm, v in (('process_noise_scale', process_noise_scale),
                  ('measurement_noise_scale', measurement_noise_scale)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f'{nm} must be positive, got {v!r}')
    n = dmodel.n_states
    if process_noise is None:
        Qd = dmodel.meta.get('process_noise_Qd')
        Qd = np.asarray(Qd) if Qd is not None else dmodel.N @ dmodel.N.T * dmodel.dt
    else:
        Qd = np.asarray(process_noise, float)
    if Qd.shape != (n, n) or not np.all(np.isfinite(Qd)):
        raise ValueError(f'process_noise must be a finite {n}x{n} matrix')
    if np.any(np.abs(dmodel.M[im]) > 0):
        raise ValueError('measured outputs have direct white-noise feed-through M; not '
                         'supported (use a strictly proper disturbance model)')
    if measurement_noise is None:
        noise = noise or SensorNoise()
        R = np.diag([noise.std_of(m) ** 2 for m in measured])
    else:
        R = np.asarray(measurement_noise, float)
        if R.ndim == 1:
            R = np.diag(R ** 2)
    if R.shape != (len(im), len(im)) or not np.all(np.isfinite(R)):
        raise ValueError(f'measurement_noise must be {len(im)}x{len(im)} (or {len(im)} std)')
    if np.any(np.linalg.eigvalsh(R) <= 0):
        raise ValueError('measurement noise covariance must be positive definite')
    Qd = Qd * process_noise_scale
    R = R * measurement_noise_scale
    A, C = dmodel.A, dmodel.C[im]
    P = sla.solve_discrete_are(A.T, C.T, Qd, R)
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + R
    K_f = np.linalg.solve(S, C @ P).T
    P_f = P - K_f @ C @ P
    return KalmanFilter(A, dmodel.B, C, dmodel.D[im], Qd, R, K_f, A @ K_f, P,
                        0.5 * (P_f + P_f.T), tuple(measured), dmodel.dt, 'current',
                        tuple(dmodel.state_names))


def observer_compensator(kf: KalmanFilter, L: np.ndarray, rate_hz: float, *,
                         output_names=DEFAULT_OUTPUTS, input_units=None,
                         provenance: dict | None = None, force_limit_n: float = 37e3,
                         rate_limit_n_per_s: float = 2e6) -> Controller:
    """State feedback ``u = -L x^[k|k]`` with the current-form Kalman filter, as a Controller.

    Controller state = the one-step prediction ``x^[k|k-1]``::

        u[k]      = -L (x^ + K_f (y - C x^ - D u))          (solved for u)
        x^[k+1]   = A (x^ + K_f (y - C x^ - D u)) + B u

    ``L`` has one row per control input of the filter's model (a design that leaves an
    actuator unused gives it a zero row).  The inputs of the controller are ``kf.measured``.
    The anti-windup ``Ec = B - A K_f D`` (the prediction's input matrix) makes the filter
    predict with the force applied where a limit cuts the command
    (:mod:`rail_core.control.controller_file`).
    """
    L = np.asarray(L, float)
    A, B, C, D, K = kf.A, kf.B, kf.C, kf.D, kf.K_f
    n, m = A.shape[0], B.shape[1]
    if L.shape != (m, n):
        raise ValueError(f'L must be {m}x{n} (inputs x states), got {L.shape}')
    if abs(1.0 / rate_hz - kf.dt) > 1e-12:
        raise ValueError(f'rate_hz {rate_hz} does not match the filter sample time {kf.dt}')
    E = np.eye(m) - L @ K @ D
    Cc = -np.linalg.solve(E, L @ (np.eye(n) - K @ C))
    Dc = -np.linalg.solve(E, L @ K)
    Bu = B - A @ K @ D
    Ac = A @ (np.eye(n) - K @ C) + Bu @ Cc
    Bc = A @ K + Bu @ Dc
    prov = dict(provenance or {})
    prov.setdefault('observer', dict(kind='Kalman filter', form='current estimator',
                                     states=n, measured=list(kf.measured)))
    rho = float(np.max(np.abs(np.linalg.eigvals(Ac)))) if n else 0.0
    prov['controller_spectral_radius'] = rho
    if rho >= 1.0:
        prov['allow_unstable_controller'] = True
    if input_units is None:
        units = dict(zip(DEFAULT_INPUTS, DEFAULT_INPUT_UNITS))
        input_units = tuple(units.get(mm, 'm' if mm.endswith('_pos') and 'vert' in mm
                                      else 'rad' if mm.endswith('_pos')
                                      else 'm/s' if 'vert' in mm else 'rad/s')
                            for mm in kf.measured)
    return Controller(Ac, Bc, Cc, Dc, rate_hz, input_names=tuple(kf.measured),
                      input_units=tuple(input_units), output_names=tuple(output_names),
                      output_units=('N',) * len(output_names),
                      force_limit_n=force_limit_n, rate_limit_n_per_s=rate_limit_n_per_s,
                      provenance=prov, Ec=Bu)
