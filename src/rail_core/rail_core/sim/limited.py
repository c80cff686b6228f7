"""The closed loop of a discrete plant and controller with the command limited.

A force limit and a rate limit on the actuator command make the loop nonlinear, so it
cannot be one linear model run by :func:`rail_core.sim.simulation.simulate`; it is run
sample by sample (thesis Section 9.1: the actuator's rating bounds the force and its
rate):

.. math::

    y_m = C_m x_k + M_m w_k, \\qquad
    u_k = \\mathrm{clip}(\\hat u_k), \\quad \\hat u_k = C_c x_{c,k} + D_c y_m, \\qquad
    x_{c,k+1} = A_c x_{c,k} + B_c y_m + E_c (u_k - \\hat u_k), \\qquad
    x_{k+1} = A_d x_k + B_d u_k + N_d w_k

with the clip first to ``u_{k-1} +- rate * dt``, then to ``+- limit``, and ``E_c`` the
controller's anti-windup (``meta['anti_windup']`` of the controller model, zero without it:
:mod:`rail_core.control.controller_file`). What does not depend on the recursion is taken
out of it: the disturbance's share ``N_d w_k``, ``M_m w_k`` and the outputs ``C_o x_k + M_o
w_k`` are matrix products over a chunk of samples.
The recursion runs in the compiled kernel ``limited_loop`` (:mod:`rail_core.compiled`),
and the plant in real modal form when that form is well conditioned: ``x = T z`` with
``T^-1 A_d T`` block diagonal (1x1 blocks of real eigenvalues, 2x2 blocks ``[[a, b], [-b,
a]]`` of complex pairs ``a +- ib``), so its product costs O(n) per sample instead of
O(n^2). The modal path is checked against the dense one on the run's first samples and
is used only when the two agree to :data:`CHECK_TOL` relative to the peak.
"""
from __future__ import annotations

import numpy as np

from rail_core import compiled
from rail_core.statespace import NamedStateSpace

__all__ = ['simulate_limited', 'anti_windup', 'real_modal_form', 'CHUNK', 'COND_LIMIT',
           'CHECK_TOL']

#: Samples per chunk: the disturbance's share and the state trajectory of a chunk are held
#: at a time (under 1 MB each for the vehicle model, so they stay in the processor's
#: cache), and a long run never holds them whole.
CHUNK = 1024
#: Largest condition number of the modal transform accepted (it bounds the rounding the
#: transform adds, relative to the state's size: COND_LIMIT * eps).
COND_LIMIT = 1e6
#: The modal path must agree with the dense one to this, relative to the peak, on the
#: first CHECK_SAMPLES samples of a run.
CHECK_TOL = 1e-9
CHECK_SAMPLES = 300


def real_modal_form(A: np.ndarray):
    """``(T, d, e, f)`` with ``T^-1 A T`` banded: diagonal ``d``, super- ``e``, sub- ``f``.

    Real eigenvalues give 1x1 blocks, a complex pair ``a +- ib`` with eigenvector ``v``
    the 2x2 block ``[[a, b], [-b, a]]`` on the columns ``Re v, Im v`` (``v`` of unit
    norm, as ``numpy.linalg.eig`` gives it). Returns None when the condition number of
    ``T`` exceeds
    :data:`COND_LIMIT` (defective or nearly defective modes).
    """
    lam, V = np.linalg.eig(A)
    n = A.shape[0]
    T = np.empty((n, n))
    d, e, f = np.zeros(n), np.zeros(n), np.zeros(n)
    used = np.zeros(n, bool)
    col = 0
    for i in np.argsort(-np.abs(lam.imag), kind='stable'):
        if used[i]:
            continue
        used[i] = True
        if lam[i].imag == 0.0 or abs(lam[i].imag) <= 1e-14 * max(abs(lam[i]), 1e-300):
            T[:, col] = V[:, i].real
            d[col] = lam[i].real
            col += 1
            continue
        j = int(np.argmin(np.where(used, np.inf, np.abs(lam - np.conj(lam[i])))))
        used[j] = True
        v = V[:, i] if lam[i].imag > 0 else V[:, j]
        a, b = lam[i].real, abs(lam[i].imag)
        T[:, col], T[:, col + 1] = v.real, v.imag
        d[col] = d[col + 1] = a
        e[col], f[col + 1] = b, -b
        col += 2
    if col != n:
        return None
    if not np.all(np.isfinite(T)) or np.linalg.cond(T) > COND_LIMIT:
        return None
    return T, d, e, f


def simulate_limited(dplant: NamedStateSpace, dcontroller: NamedStateSpace, measured,
                     W: np.ndarray, limit: float, rate_limit: float, outputs, *,
                     use_compiled: bool = True, modal: bool | None = None):
    """``(Y, U, n_saturated)`` of the limited closed loop over the disturbance rows ``W``.

    Parameters
    ----------
    dplant, dcontroller : NamedStateSpace
        Discrete plant (inputs u = the commands) and controller (inputs = the plant
        outputs ``measured``, outputs = u), same sample time; the controller's
        ``meta['anti_windup']`` (``n_states x n_outputs``), when there, is its ``E_c``.
    measured : sequence of str
        Plant outputs the controller reads, in its input order.
    W : ndarray, shape (T, n_disturbances)
        Plant disturbances per sample.
    limit, rate_limit : float
        Force limit (N) and rate limit (N/s) of the command.
    outputs : sequence of str
        Plant outputs returned in ``Y``.
    use_compiled : bool
        Compiled kernel (else its numpy twin).
    modal : bool or None
        Real modal form of the plant: None = when well conditioned and it passes the
        check against the dense path, True = required (ValueError when not available),
        False = dense.

    Returns
    -------
    Y : ndarray (T, len(outputs)); U : ndarray (T, n_inputs); n_saturated : int
    """
    im, io = dplant.output_index(measured), dplant.output_index(outputs)
    kernel = compiled.get('limited_loop', compiled=use_compiled)
    ctrl = [_own(a) for a in (dcontroller.A, dcontroller.B, dcontroller.C, dcontroller.D,
                              anti_windup(dcontroller))]
    W = np.ascontiguousarray(W, dtype=float)
    dense = _Plant(dplant.A, None, dplant.B, dplant.C[im], dplant.N, dplant.M[im],
                   dplant.C[io], dplant.M[io])
    plant = dense
    if modal is not False:
        cand = _modal_plant(dplant, tuple(im), tuple(io))
        if cand is None and modal:
            raise ValueError('the plant has no well-conditioned real modal form')
        if cand is not None and (modal or _agrees(kernel, cand, dense, ctrl,
                                                  W[:CHECK_SAMPLES], limit,
                                                  rate_limit * dplant.dt)):
            plant = cand
    T_ = W.shape[0]
    nx, nu = dplant.n_states, dplant.n_inputs
    Y = np.empty((T_, len(io)))
    U = np.empty((T_, nu))
    work = _Work(min(CHUNK, T_), plant)
    state = (np.zeros(nx), np.zeros(dcontroller.n_states), np.zeros(nu))
    n_sat = 0
    for k0 in range(0, T_, CHUNK):
        Wk = W[k0:k0 + CHUNK]
        n_sat += plant.run(kernel, ctrl, Wk, state, float(limit),
                           float(rate_limit * dplant.dt), work, U[k0:k0 + len(Wk)])
        plant.outputs(Wk, work, Y[k0:k0 + len(Wk)])
    return Y, U, n_sat


def anti_windup(dcontroller: NamedStateSpace) -> np.ndarray:
    """The controller model's anti-windup ``E_c`` (``meta['anti_windup']``; zero without)."""
    shape = (dcontroller.n_states, dcontroller.n_outputs)
    Ec = dcontroller.meta.get('anti_windup')
    if Ec is None:
        return np.zeros(shape)
    Ec = np.asarray(Ec, dtype=float)
    if Ec.shape != shape:
        raise ValueError(f"the controller's anti_windup has shape {Ec.shape}, expected {shape}")
    return Ec


def _own(a) -> np.ndarray:
    """A writable C-ordered float64 copy: the one array type the kernel is compiled for (a
    read-only or strided array would compile, and cache, another specialisation)."""
    return np.array(a, dtype=float, order='C', copy=True)


#: The real modal form of a plant, by the plant and its measured and returned outputs:
#: evaluations and tuning runs repeat the same truth plant with other controllers.
_MODAL_CACHE: dict = {}
_MODAL_CACHE_SIZE = 8


def _modal_plant(dplant: NamedStateSpace, im: tuple, io: tuple):
    """The plant in real modal form (a :class:`_Plant`), or None (cached)."""
    key = (dplant.hash(), im, io)
    if key not in _MODAL_CACHE:
        form = real_modal_form(dplant.A)
        cand = None
        if form is not None:
            im, io = list(im), list(io)
            T, d, e, f = form
            Tinv = np.linalg.inv(T)
            cand = _Plant(np.zeros((0, 0)), (d, e, f), Tinv @ dplant.B, dplant.C[im] @ T,
                          Tinv @ dplant.N, dplant.M[im], dplant.C[io] @ T, dplant.M[io],
                          low_rank=True)
        if len(_MODAL_CACHE) >= _MODAL_CACHE_SIZE:
            _MODAL_CACHE.pop(next(iter(_MODAL_CACHE)))
        _MODAL_CACHE[key] = cand
    return _MODAL_CACHE[key]


#: Singular values of the (column-scaled) disturbance matrix below this, relative to the
#: largest, are dropped from its factorisation: rounding-level terms only.
RANK_TOL = 1e-13


def _nonzero_columns(*mats) -> np.ndarray:
    """Indices of the columns that are not zero in every matrix: the others add exact 0."""
    return np.flatnonzero(np.any(np.vstack([m != 0 for m in mats]), axis=0))


def _factor(N: np.ndarray):
    """``(P, Q)`` with ``N.T = P @ Q`` up to rounding, ``Q`` of the numerical rank of ``N``
    (column-scaled SVD): ``W @ N.T`` as two thin products."""
    c = np.linalg.norm(N, axis=0)
    c[c == 0] = 1.0
    U_, s, Vt = np.linalg.svd(N / c, full_matrices=False)
    r = int(np.sum(s > RANK_TOL * s[0])) if s.size and s[0] > 0 else 0
    return _own(Vt[:r].T * c[:, None]), _own((U_[:, :r] * s[:r]).T)


class _Plant:
    """The plant's matrices in one coordinate system, for the kernel.

    The disturbance enters as ``W N'`` (its share of the state) and ``W M_m'`` (of the
    measured outputs), products over a chunk taken outside the recursion; columns of
    ``W`` that no matrix uses are dropped, and with ``low_rank`` ``N'`` is factored to its
    numerical rank (the vehicle's 37 track inputs span 13 directions of its state)."""

    def __init__(self, A, bands, Bd, Cm, N, Mm, Co, Mo, low_rank=False):
        self.A = _own(A)
        n = Bd.shape[0]
        bands = bands if bands is not None else (np.zeros(n), np.zeros(n), np.zeros(n))
        self.bands = tuple(_own(b) for b in bands)
        self.Bd, self.Cm, self.CoT = _own(Bd), _own(Cm), _own(np.transpose(Co))
        self.jn = _nonzero_columns(N)
        self.jm, self.jo = _nonzero_columns(Mm), _nonzero_columns(Mo)
        Nn = N[:, self.jn]
        if low_rank and Nn.size:
            self.P, self.Q = _factor(Nn)
        else:
            self.P, self.Q = _own(Nn.T), None
        self.MmT, self.MoT = _own(Mm[:, self.jm].T), _own(Mo[:, self.jo].T)

    def run(self, kernel, ctrl, W, state, flim, du, work, U) -> int:
        """The recursion over the chunk ``W`` (its states into ``work.X``)."""
        n = len(W)
        NW, MmW = work.NW[:n], work.MmW[:n]
        if self.Q is None:
            np.matmul(W[:, self.jn], self.P, out=NW)
        else:
            np.matmul(np.matmul(W[:, self.jn], self.P, out=work.WP[:n]), self.Q, out=NW)
        np.matmul(W[:, self.jm], self.MmT, out=MmW)
        d, e, f = self.bands
        x, xc, u_prev = state
        return int(kernel(self.A, d, e, f, self.Bd, self.Cm, *ctrl, NW, MmW, x, xc, u_prev,
                          flim, du, work.X[:n], U))

    def outputs(self, W, work, Y) -> None:
        """``Y = X C_o' + W M_o'`` of the chunk just run."""
        np.matmul(work.X[:len(W)], self.CoT, out=Y)
        if self.jo.size:
            Y += W[:, self.jo] @ self.MoT


class _Work:
    """Buffers of one chunk, kept across chunks (fresh pages cost more than the products)."""

    def __init__(self, rows: int, plant: _Plant):
        nx = plant.Bd.shape[0]
        self.X, self.NW = np.empty((rows, nx)), np.empty((rows, nx))
        self.MmW = np.empty((rows, plant.MmT.shape[1]))
        self.WP = np.empty((rows, plant.P.shape[1]))


def _agrees(kernel, cand: _Plant, dense: _Plant, ctrl, W, flim, du) -> bool:
    """The modal and the dense path give the same outputs and commands on ``W``."""
    out = []
    for p in (cand, dense):
        n, nx, nu = len(W), p.Bd.shape[0], p.Bd.shape[1]
        U, Y = np.empty((n, nu)), np.empty((n, p.CoT.shape[1]))
        state = (np.zeros(nx), np.zeros(ctrl[0].shape[0]), np.zeros(nu))
        work = _Work(n, p)
        p.run(kernel, ctrl, W, state, flim, du, work, U)
        p.outputs(W, work, Y)
        out.append((Y, U))
    (Yc, Uc), (Yd, Ud) = out
    scale_y, scale_u = max(np.abs(Yd).max(), 1e-300), max(np.abs(Ud).max(), 1e-300)
    return bool(np.abs(Yc - Yd).max() <= CHECK_TOL * scale_y
                and np.abs(Uc - Ud).max() <= CHECK_TOL * scale_u)
