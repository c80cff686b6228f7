"""Exact discretisation and fast offline simulation of large LTI models.

Continuous model (thesis eq. 8.11-8.12)

.. math::

    \\dot x = A x + B u + N w, \\qquad y = C x + D u + M w

is turned into the sampled model (sample time ``dt``)

.. math::

    x_{k+1} = A_d x_k + B_d u_k + N_d w_k, \\qquad y_k = C x_k + D_d u_k + M_d w_k

by :func:`discretize` (exact zero-order hold, or first-order "triangle" hold), and a
discrete model is simulated by :func:`simulate` / :func:`simulate_iter`, which give the
same numbers as the textbook loop :func:`step_loop_reference` but run the recursion as

* ``'modal'``: eigen-decomposition ``A_d = V diag(lambda) V^-1``; the ``n`` decoupled
  first-order recursions ``z_{k+1} = lambda z_k + g_k`` (one per real mode or per
  conjugate pair, held as n real numbers: a real mode one, a pair its re and im) are run
  by the compiled kernel ``modal_scan`` (:mod:`rail_core.compiled`)
  or, without numba or for a short run before numba is loaded, with a block-parallel
  scan (sqrt(T) vectorised numpy steps per chunk of ``T`` samples instead of ``T``); the
  input projection ``g = V^-1 [B_d N_d] v`` (over the inputs that reach a state, the
  disturbance part factored to its numerical rank) and the output map ``y = Re(C V z)``
  are BLAS matrix products per chunk;
* ``'hybrid'``: when a few eigenvalues are defective or badly conditioned (Jordan blocks,
  double integrators, rigid-body modes) they are split off with an ordered real Schur
  form and a Sylvester equation; that small block runs with the block scan below, the
  rest modally;
* ``'cascade'``: when some states are driven by no state outside their own small group
  (``A_d[tail, head] == 0`` exactly: the integrator states of the Appendix-B form, which
  integrate the track inputs and drive the vehicle but are not driven by it, and carry
  its Jordan blocks at z = 1), those run first with the block scan, then the rest
  modally with the tail's states as inputs: no decoupling transform, so nothing of the
  tail's conditioning reaches the modal part;
* ``'block'``: the same block-parallel scan with the full matrix ``A_d`` (matrix powers
  instead of scalar ones): no eigenvectors needed, always valid, BLAS-3 throughout;
* ``'loop'``: the plain loop (the reference).

``method='auto'`` picks by the eigenvector condition number and then CHECKS the chosen
path against the plain loop on a short random run; a path that disagrees by more than
``1e-10`` (relative to the output's peak) is discarded for the next one.

Long runs are processed in chunks of ``chunk_samples`` samples carrying the state, and
:func:`simulate_iter` yields the output chunk by chunk (inputs may be callables that
produce their rows on demand), so an hour at 1 kHz never holds more than one chunk.

:func:`closed_loop` closes a discrete plant with a discrete LTI controller into one
discrete model from ``w`` to the plant outputs and ``u``, which the same fast simulator
runs.
"""
from __future__ import annotations

import dataclasses
import sys
from typing import Iterator, Sequence

import numpy as np

from rail_core import compiled
from rail_core.statespace import NamedStateSpace

__all__ = ['discretize', 'simulate', 'simulate_iter', 'step_loop_reference',
           'closed_loop', 'SimulationResult', 'SIMULATION_METHODS']

SIMULATION_METHODS = ('auto', 'modal', 'cascade', 'hybrid', 'block', 'loop')
_HOLDS = ('zoh', 'foh')
_COND_LIMIT = 1e5        # eigenvector condition (after balancing) accepted for modal
_KAPPA_LIMIT = 1e4       # eigenvalue condition number above which 'hybrid' splits it off
_CHECK_TOL = 1e-10       # self-check tolerance (relative to the reference peak)
_CHECK_SAMPLES = 300
#: Run size (samples x states) from which the compiled modal scan is used even when numba
#: is not loaded yet (loading it costs about half a second): 20 s of a 100-state model at
#: 1 kHz. The callers that simulate that long (rail evaluate, the thesis cases, rail
#: simulate) weight the result for comfort next, which loads numba anyway.
_SCAN_MIN_WORK = 2_000_000


# ====================================================================== discretisation
def discretize(model: NamedStateSpace, dt: float, method: str = 'zoh',
               u_method: str | None = None) -> NamedStateSpace:
    """Exact sampled-data model of a continuous LTI model.

    Zero-order hold (inputs constant over each sample interval) uses the matrix
    exponential of the augmented matrix

    .. math::

        \\exp\\left(\\begin{bmatrix} A & B & N \\\\ 0 & 0 & 0 \\end{bmatrix} dt\\right)
        = \\begin{bmatrix} A_d & B_d & N_d \\\\ 0 & I & 0 \\end{bmatrix},

    with ``C, D, M`` unchanged; it is exact for piecewise-constant inputs.

    First-order hold (``'foh'``, triangle hold: the input is the straight line between
    consecutive samples, exact for piecewise-linear inputs, right for smooth track
    irregularities) uses

    .. math::

        \\exp\\left(\\begin{bmatrix} A dt & G dt & 0 \\\\ 0 & 0 & I \\\\ 0 & 0 & 0
        \\end{bmatrix}\\right) = \\begin{bmatrix} A_d & \\Gamma_0 & \\Gamma_1 \\\\
        \\cdot & \\cdot & \\cdot \\end{bmatrix}, \\quad G = [B\\;N],

    ``G_d = Gamma_0 + (A_d - I) Gamma_1`` and a **changed direct feed-through**
    ``[D_d M_d] = [D M] + C Gamma_1``. The discrete state is then not ``x`` but
    ``xi_k = x(t_k) - Gamma_1 v_k`` (``v = [u; w]``), so that the model stays causal:
    the output ``y_k`` is still exact, an initial state ``x0`` for :func:`simulate`
    is ``xi_0`` (equal to ``x(0)`` when the inputs start at zero), and ``Gamma_1`` is
    stored in ``meta['discretization']['foh_state_shift']`` (n x (n_u + n_w), as
    nested lists) so ``x = xi + Gamma_1 v`` can be recovered.

    Parameters
    ----------
    model : NamedStateSpace
        Continuous-time model (``model.dt is None``).
    dt : float
        Sample time in seconds (> 0).
    method : {'zoh', 'foh'}
        Hold applied to the disturbances ``w`` (and to ``u`` unless ``u_method`` is
        given).
    u_method : {'zoh', 'foh'}, optional
        Hold for the control inputs ``u``. A digital controller holds its output, so
        ``discretize(m, dt, method='foh', u_method='zoh')`` is the natural choice for
        closed-loop runs with smooth track input: ``D`` is then unchanged and no new
        algebraic loop appears in :func:`closed_loop`.

    Returns
    -------
    NamedStateSpace
        Discrete model with ``dt`` set, the same names and units, and
        ``meta['discretization'] = {'method', 'u_method', 'dt'}`` (plus the FOH shift).
    """
    import scipy.linalg as sla
    if not isinstance(model, NamedStateSpace):
        raise ValueError(f'model must be a NamedStateSpace, got {type(model).__name__}')
    if model.is_discrete:
        raise ValueError(f'model is already discrete (dt = {model.dt}); discretize needs '
                         'a continuous-time model')
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f'dt must be a positive number of seconds, got {dt!r}') from None
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be a positive number of seconds, got {dt!r}')
    if method not in _HOLDS:
        raise ValueError(f'method must be one of {_HOLDS}, got {method!r}')
    u_method = method if u_method is None else u_method
    if u_method not in _HOLDS:
        raise ValueError(f'u_method must be one of {_HOLDS}, got {u_method!r}')

    n, nu, nw = model.n_states, model.n_inputs, model.n_disturbances
    m = nu + nw
    G = np.hstack([model.B, model.N])
    foh_cols = np.array([u_method == 'foh'] * nu + [method == 'foh'] * nw, dtype=bool)
    if not foh_cols.any():
        aug = np.zeros((n + m, n + m))
        aug[:n, :n] = model.A * dt
        aug[:n, n:] = G * dt
        E = sla.expm(aug)
        Ad, Gd = E[:n, :n], E[:n, n:]
        DMd = np.hstack([model.D, model.M])
        shift = None
    else:
        aug = np.zeros((n + 2 * m, n + 2 * m))
        aug[:n, :n] = model.A * dt
        aug[:n, n:n + m] = G * dt
        aug[n:n + m, n + m:] = np.eye(m)
        E = sla.expm(aug)
        Ad, gamma0, gamma1 = E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
        gamma1 = gamma1 * foh_cols[None, :]          # ZOH columns: no ramp part
        Gd = gamma0 + (Ad - np.eye(n)) @ gamma1
        DMd = np.hstack([model.D, model.M]) + model.C @ gamma1
        shift = gamma1
    meta = dict(model.meta)
    disc = {'method': method, 'u_method': u_method, 'dt': dt}
    if shift is not None:
        disc['state'] = 'xi = x - foh_state_shift @ [u; w]'
        disc['foh_state_shift'] = shift.tolist()
    meta['discretization'] = disc
    return dataclasses.replace(model, A=Ad, B=Gd[:, :nu].copy(), N=Gd[:, nu:].copy(),
                               D=DMd[:, :nu].copy(), M=DMd[:, nu:].copy(), dt=dt,
                               meta=meta)


# ====================================================================== results
@dataclasses.dataclass
class SimulationResult:
    """Output of a discrete simulation (or one chunk of it).

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times ``k * dt`` in seconds.
    y : ndarray, shape (T, n_selected_outputs)
        Outputs ``y_k`` (column order of ``output_names``).
    output_names, output_units : tuple of str
    x_final : ndarray, shape (n,)
        State after the last sample, ``x_T`` (start state for a continuation).
    method : str
        Recursion path used (``'modal'``, ``'cascade'``, ``'hybrid'``, ``'block'`` or ``'loop'``).
    info : dict
        Plan diagnostics (condition numbers, sizes, self-check error).
    """

    t: np.ndarray
    y: np.ndarray
    output_names: tuple
    output_units: tuple
    x_final: np.ndarray
    method: str = ''
    info: dict = dataclasses.field(default_factory=dict)

    def output(self, name: str) -> np.ndarray:
        """Time series of one output by name."""
        try:
            j = self.output_names.index(name)
        except ValueError:
            raise KeyError(f'unknown output {name!r}; known: {list(self.output_names)}') \
                from None
        return self.y[:, j]

    @property
    def n_samples(self) -> int:
        return self.y.shape[0]


# ====================================================================== plan (engine)
class _ModalPart:
    """The states of one sub-block in real modal coordinates ``zf``: its ``nr`` real modes
    first, one float each, then the real parts of its ``nc`` complex pairs (of the mode
    with Im > 0), then their imaginary parts: ``nr + 2 nc`` floats for as many states,
    none spent on the zero imaginary part of a real mode (the series dampers of the
    vehicle model give it many real modes)."""

    kind = 'modal'

    def __init__(self, lam, nr, Gin_u, Gin_w, Cout, Xout, Win):
        self.lam = lam                  # (k,) complex: real modes, then Im > 0 of each pair
        self.nr, self.nc = nr, lam.size - nr
        self.width = nr + 2 * self.nc
        self._re = slice(nr, nr + self.nc)               # columns of the pairs' re parts
        self._im = slice(nr + self.nc, self.width)       # and of their im parts
        self.lr = np.ascontiguousarray(lam[:nr].real)
        self.cr = np.ascontiguousarray(lam[nr:].real)
        self.ci = np.ascontiguousarray(lam[nr:].imag)
        self.Gin_u, self.Gin_w = Gin_u, Gin_w   # (n_u, m), (n_w, m) real, m = nr + 2 nc
        self.inputs = _InputMap(Gin_u, Gin_w)
        self.Cout = Cout                # (m, p) real
        self.outputs = _OutputMap(Cout)
        self.Xout = Xout                # (m, n) real: x = zf @ Xout
        self.Win = Win                  # (k, n) complex: the modes' z0 = Win @ x0

    def z0(self, x0):
        return self._to_float(self.Win @ x0)

    def x_of(self, z):
        return z @ self.Xout if z.size else np.zeros(self.Xout.shape[1])

    def _to_float(self, zc):
        """Complex mode states -> ``zf``."""
        zf = np.empty(self.width)
        zf[:self.nr] = zc[:self.nr].real
        zf[self._re], zf[self._im] = zc[self.nr:].real, zc[self.nr:].imag
        return zf

    def run(self, z, gu, gw, T, L, Y, work, first=False):
        """Advance ``T`` samples from ``z``; outputs into ``Y`` (T, p), added unless
        ``first``; return z_T."""
        m, nr = self.width, self.nr
        zstart = z
        scan = work.get('scan')
        if scan is not None:                    # compiled: one pass, no padding
            buf = _work_buffer(work, id(self), T, m)
            self.inputs.project(buf, T, gu, gw, work)
            zT = np.array(z, dtype=float)
            scan(self.lr, self.cr, self.ci, buf, zT)
        else:                                   # numpy: the block-parallel scan
            nb = -(-T // L)
            Tp = nb * L
            buf = _work_buffer(work, id(self), Tp, m)
            self.inputs.project(buf, T, gu, gw, work)
            re_, im_ = self._re, self._im
            Zc = np.empty((Tp, self.lam.size), dtype=complex)     # in complex numbers
            Zc[:, :nr] = buf[:, :nr]
            Zc[:, nr:].real, Zc[:, nr:].imag = buf[:, re_], buf[:, im_]
            X = Zc.reshape(nb, L, self.lam.size)
            lam = self.lam
            zc = np.empty(self.lam.size, dtype=complex)
            zc[:nr], zc[nr:] = z[:nr], z[re_] + 1j * z[im_]
            for i in range(1, L):                   # local scans, all blocks at once
                X[:, i] += lam * X[:, i - 1]
            pw = self._powers(L)
            for b in range(nb):                     # carry the block start states
                X[b] += pw * zc
                zc = X[b, L - 1].copy()
            buf[:, :nr] = Zc[:, :nr].real
            buf[:, re_], buf[:, im_] = Zc[:, nr:].real, Zc[:, nr:].imag
            zT = buf[T - 1].copy()
        self.outputs.apply(Y, zstart, buf, T, work, first)
        return zT

    def _powers(self, L):
        if getattr(self, '_pw_L', None) != L:
            e = np.arange(1, L + 1)[:, None]
            with np.errstate(under='ignore'):
                pw = self.lam[None, :] ** e
            pw[np.abs(pw) < 1e-280] = 0.0           # no subnormals in the hot loop
            self._pw, self._pw_L = pw, L
        return self._pw


class _BlockPart:
    """Real sub-block ``A_b`` run with the block-parallel matrix scan."""

    kind = 'block'

    def __init__(self, Ab, Gin_u, Gin_w, Cout, Xout, Win):
        self.Ab, self.AbT = Ab, np.ascontiguousarray(Ab.T)
        self.Gin_u, self.Gin_w = Gin_u, Gin_w   # (n_u, r), (n_w, r)
        self.inputs = _InputMap(Gin_u, Gin_w)
        self.Cout = Cout                # (r, p)
        self.Xout = Xout                # (r, n)
        self.Win = Win                  # (r, n)

    def z0(self, x0):
        return self.Win @ x0

    def x_of(self, z):
        return z @ self.Xout

    def run(self, z, gu, gw, T, L, Y, work, first=False):
        """Advance ``T`` samples from ``z``; outputs into ``Y`` (T, p), added unless
        ``first``, none when ``Y`` is None (the caller adds them from :meth:`states`);
        return z_T."""
        r = self.Ab.shape[0]
        zstart = z
        L = min(L, 32)                          # PW is r x L r: bound its size
        nb = -(-T // L)
        Tp = nb * L
        buf = _work_buffer(work, id(self), Tp, r)
        self.inputs.project(buf, T, gu, gw, work)
        X = buf.reshape(nb, L, r)
        for i in range(1, L):
            X[:, i] += X[:, i - 1] @ self.AbT
        PW = self._powers(L)                    # (r, L*r): z @ PW = [A^1 z, ..., A^L z]
        for b in range(nb):
            X[b] += (z @ PW).reshape(L, r)
            z = X[b, L - 1].copy()
        zT = buf[T - 1].copy()
        if Y is not None:
            _outputs(Y, zstart, buf, self.Cout, T, work, first)
        return zT

    def states(self, work, T):
        """The states at 1..T of the chunk just run (rows of its scan buffer)."""
        r = self.Ab.shape[0]
        return work[id(self)][:T * r].reshape(T, r)

    def _powers(self, L):
        if getattr(self, '_pw_L', None) != L:
            r = self.Ab.shape[0]
            PW = np.empty((r, L * r))
            P = np.eye(r)
            for i in range(L):
                P = P @ self.AbT                # (A^{i+1})^T
                PW[:, i * r:(i + 1) * r] = P
            self._pw, self._pw_L = PW, L
        return self._pw


class _Plan:
    """Prepared simulator for one discrete model, output selection and method."""

    def __init__(self, dmodel: NamedStateSpace, out_idx: list[int], method: str,
                 eig=None):
        """``eig``: ``(scaling, lam, V, cond)`` of the balanced ``A`` when already at hand
        (the automatic choice computes them), so that they are not computed twice."""
        self.n = dmodel.n_states
        self.Ad = dmodel.A
        self.Bd, self.Nd = dmodel.B, dmodel.N
        self.C = dmodel.C[out_idx]
        self.D = dmodel.D[out_idx]
        self.M = dmodel.M[out_idx]
        # feed-through of the input columns that reach a selected output (the others add 0)
        self.jD = np.flatnonzero(np.any(self.D != 0, axis=0))
        self.jM = np.flatnonzero(np.any(self.M != 0, axis=0))
        # [w_jM, u_jD] -> y; its first jM.size rows are M' (w alone), the rest D' (u alone)
        self.FT = np.ascontiguousarray(np.vstack([self.M[:, self.jM].T, self.D[:, self.jD].T]))
        self.method = method
        self.info: dict = {'n_states': self.n}
        self.parts: list = []
        if method == 'loop' or self.n == 0:
            self.method = 'loop' if self.n else 'static'
            return
        if method == 'modal':
            # diagonal balancing (powers of 2, exact) first: position/velocity states of
            # a mechanical model differ by orders of magnitude, balancing fixes that
            if eig is None:
                sc = _balance_scaling(self.Ad)
                lam, V = np.linalg.eig(self.Ad * (1.0 / sc)[:, None] * sc[None, :])
                cond = None
            else:
                sc, lam, V, cond = eig
            self.parts = [self._modal(np.diag(sc), np.diag(1.0 / sc), lam, V, cond)]
        elif method == 'block':
            self.parts = [self._block(self.Ad, np.eye(self.n), np.eye(self.n))]
        elif method == 'cascade':
            parts = self._cascade()
            if parts is None:
                raise ValueError('cascade split not possible for this model (no small group '
                                 'of states undriven by the others with a well-conditioned '
                                 'rest); use method="hybrid" or "block"')
            self.parts = parts
        elif method == 'hybrid':
            parts = self._hybrid()
            if parts is None:
                raise ValueError('hybrid split not possible for this model (no well '
                                 'separated defective block); use method="block"')
            self.parts = parts
        else:  # pragma: no cover - validated by caller
            raise ValueError(method)

    # ---------------------------------------------------------------- builders
    def _modal(self, P, Win, lam, V, cond=None, B=None):
        """Modal part of the sub-block with eigenvalues ``lam``, eigenvectors ``V``, with
        ``x = P z`` and ``z = Win x`` (``cond``: that of the eigenvectors, if known); its
        ``u`` inputs enter through ``B`` (default the model's ``B_d``)."""
        real = lam.imag == 0
        upper = lam.imag > 0
        if upper.sum() != (lam.imag < 0).sum():
            raise np.linalg.LinAlgError('eigenvalues are not in conjugate pairs')
        Vr, Vc = V[:, real].real, V[:, upper]
        Vfull = np.hstack([Vr, Vc, Vc.conj()])
        cond = float(np.linalg.cond(Vfull)) if cond is None else cond
        self.info.setdefault('modal_cond', cond)
        self.info['modal_cond'] = max(self.info['modal_cond'], cond)
        W = np.linalg.inv(Vfull)
        nr, nc = Vr.shape[1], Vc.shape[1]
        Wsel = W[:nr + nc]                              # rows for real modes and Im > 0
        lam_sel = np.concatenate([lam[real].real.astype(complex), lam[upper]])
        weight = np.concatenate([np.ones(nr), 2.0 * np.ones(nc)])
        Vsel = np.hstack([Vr.astype(complex), Vc]) * weight[None, :]
        PV = P @ Vsel                                   # x = Re(PV z)
        Win_z = Wsel @ Win                              # z = Win_z x
        Win_z[:nr] = Win_z[:nr].real
        # real coordinates: real modes one row / column each, complex pairs two (their re
        # parts, then their im parts): x = Re(PV z) = PVr zr + Re(PVc) a - Im(PVc) b
        Xout = np.vstack([PV[:, :nr].real.T, PV[:, nr:].T.real, -PV[:, nr:].T.imag])
        Cout = Xout @ self.C.T
        Gu = Win_z @ (self.Bd if B is None else B)
        Gw = Win_z @ self.Nd

        def cols(G):                                    # (k, c) -> (c, m)
            return np.hstack([G[:nr].real.T, G[nr:].T.real, G[nr:].T.imag])
        return _ModalPart(lam_sel, nr, cols(Gu), cols(Gw), Cout, Xout, Win_z)

    def _block(self, Ab, P, Win):
        Xout = np.ascontiguousarray(P.T)
        return _BlockPart(Ab, np.ascontiguousarray((Win @ self.Bd).T),
                          np.ascontiguousarray((Win @ self.Nd).T),
                          Xout @ self.C.T, Xout, Win)

    def _cascade(self):
        """``[tail block part, head modal part]``: the tail is every state whose
        dependency closure in ``A_d`` (the states it is driven by, transitively) is at most
        a quarter of the states; such a set is closed (``A_d[tail, head] == 0``). The head
        runs modally with the tail states ``x_t,k`` as extra inputs through
        ``A_d[:, tail]``; None when there is no such tail or the head is not modal."""
        A, n = self.Ad, self.n
        reach = (A != 0) | np.eye(n, dtype=bool)
        for _ in range(max(1, int(np.ceil(np.log2(n)))) + 1):    # transitive closure
            nxt = (reach.astype(np.float32) @ reach.astype(np.float32)) > 0
            if (nxt == reach).all():
                break
            reach = nxt
        is_tail = reach.sum(axis=1) <= n // 4
        tail, head = np.flatnonzero(is_tail), np.flatnonzero(~is_tail)
        if not tail.size or not head.size or np.any(A[np.ix_(tail, head)] != 0):
            return None
        Ahh = A[np.ix_(head, head)]
        sc = _balance_scaling(Ahh)
        lam, V = np.linalg.eig(Ahh * (1.0 / sc)[:, None] * sc[None, :])
        real, upper = lam.imag == 0, lam.imag > 0
        cond = float(np.linalg.cond(np.hstack([V[:, real].real, V[:, upper],
                                                V[:, upper].conj()])))
        if not np.isfinite(cond) or cond > _COND_LIMIT:
            return None
        Sh, St = np.eye(n)[:, head], np.eye(n)[:, tail]      # x = Sh x_h + St x_t
        tail_part = self._block(A[np.ix_(tail, tail)], St, St.T)
        head_part = self._modal(Sh * sc[None, :], (1.0 / sc)[:, None] * Sh.T, lam, V, cond,
                                B=np.hstack([self.Bd, A[:, tail]]))
        self.info.update(cascade_tail_size=int(tail.size))
        # [u_k, x_t,k, w_jM,k] -> y: the input feed-through and the tail's outputs
        self._ux_out = np.ascontiguousarray(np.vstack([self.D.T, tail_part.Cout,
                                                       self.FT[:self.jM.size]]))
        return [tail_part, head_part]

    def _hybrid(self):
        """Split defective / ill-conditioned eigenvalues off with an ordered Schur form."""
        import scipy.linalg as sla
        A = self.Ad
        n = self.n
        lam, VL, VR = sla.eig(A, left=True, right=True)
        s = np.abs(np.sum(VL.conj() * VR, axis=0))
        kappa = 1.0 / np.maximum(s, 1e-300)
        bad = lam[kappa > _KAPPA_LIMIT]
        if bad.size == 0:
            return None
        bad = np.concatenate([bad, bad.conj()])
        tol = 1e-6 * max(1.0, float(np.max(np.abs(lam))))
        # closure: everything within tol of a bad eigenvalue joins the block
        near = (np.abs(lam[:, None] - lam[None, :]) <= tol) | \
            (np.abs(lam[:, None] - lam[None, :].conj()) <= tol)
        flag = np.min(np.abs(lam[:, None] - bad[None, :]), axis=1) <= tol
        for _ in range(n):                              # transitive closure of "near"
            new = flag | near[:, flag].any(axis=1)
            if new.sum() == flag.sum():
                break
            flag = new
        bad = np.concatenate([lam[flag], lam[flag].conj()])
        r = int(flag.sum())
        if r == 0 or r > n // 2:
            return None
        bad_set = bad

        def pick(re, im):
            return bool(np.min(np.abs(bad_set - complex(re, im))) <= 10 * tol)

        T, Q, sdim = sla.schur(A, output='real', sort=pick)
        if sdim != r or sdim == n:
            return None
        T11, T12, T22 = T[:r, :r], T[:r, r:], T[r:, r:]
        X = sla.solve_sylvester(T11, -T22, -T12)        # T11 X - X T22 = -T12
        xnorm = float(np.linalg.norm(X, 2))
        if not np.isfinite(xnorm) or xnorm > 1e4:
            return None
        Q1, Q2 = Q[:, :r], Q[:, r:]
        P1, P2 = Q1, Q1 @ X + Q2                        # x = P1 z1 + P2 z2
        W1, W2 = Q1.T - X @ Q2.T, Q2.T                  # z = S^-1 Q^T x
        lam2, V2 = np.linalg.eig(T22)
        self.info.update(hybrid_block_size=r, sylvester_norm=xnorm)
        return [self._block(T11, P1, W1), self._modal(P2, W2, lam2, V2)]

    # ---------------------------------------------------------------- running
    def start(self, x0):
        return [p.z0(x0) for p in self.parts] if self.parts else [x0.copy()]

    def state(self, zs):
        if not self.parts:
            return zs[0].copy()
        x = np.zeros(self.n)
        for p, z in zip(self.parts, zs):
            x = x + p.x_of(z)
        return x

    def run_chunk(self, zs, u, w, Y=None, work=None):
        """Advance one chunk; write outputs into ``Y`` (T, p); return (Y, new zs)."""
        T = (w if w is not None else u).shape[0]
        p = self.C.shape[0]
        work = {} if work is None else work
        if Y is None:
            Y = np.empty((T, p))
        if self.method in ('loop', 'static'):
            Y[...] = 0.0
            self._feedthrough(Y, u, w, work)
            x = zs[0]
            if self.n:
                G = np.zeros((T, self.n))
                if w is not None:
                    G += w @ self.Nd.T
                if u is not None:
                    G += u @ self.Bd.T
                Xs = np.empty((T, self.n))
                Ad = self.Ad
                for k in range(T):
                    Xs[k] = x
                    x = Ad @ x + G[k]
                Y += Xs @ self.C.T
            return Y, [x]
        L = _block_length(T)
        if self.method == 'cascade':
            return self._run_cascade(zs, u, w, T, L, Y, work)
        new = []
        for i, (part, z) in enumerate(zip(self.parts, zs)):
            new.append(part.run(z, u if part.Gin_u.size else None,
                                w if part.Gin_w.size else None, T, L, Y, work, i == 0))
        self._feedthrough(Y, u, w, work)
        return Y, new

    def _run_cascade(self, zs, u, w, T, L, Y, work):
        """The tail over the chunk, then the head driven by the tail's states."""
        tail, head = self.parts
        zt, zh = zs
        r, nu = tail.Ab.shape[0], self.Bd.shape[1]
        nm = self.jM.size if w is not None else 0
        ztT = tail.run(zt, u if tail.Gin_u.size else None, w if tail.Gin_w.size else None,
                       T, L, None, work)
        ux = _work_buffer(work, 'cascade_inputs', T, nu + r + nm)   # [u_k, x_t,k, w_jM,k]
        ux[:, :nu] = 0.0 if u is None else u
        ux[0, nu:nu + r] = zt
        ux[1:, nu:nu + r] = tail.states(work, T)[:T - 1]
        if nm:
            ux[:, nu + r:] = w[:, self.jM]
        # the head's large output product writes Y; the tail's outputs and the input
        # feed-through add to it as one product: [u_k, x_t,k, w_jM,k] [D'; C_t'; M']
        zhT = head.run(zh, ux[:, :nu + r], w if head.Gin_w.size else None, T, L, Y, work,
                       True)
        _addmul(Y, ux, self._ux_out if nm else self._ux_out[:nu + r], work)
        return Y, [ztT, zhT]

    def _feedthrough(self, Y, u, w, work):
        """``Y += w M' + u D'`` over the input columns that reach an output, as one
        product ``[w_jM, u_jD] [M'; D']`` when both reach one."""
        nm = self.jM.size if w is not None else 0
        nd = self.jD.size if u is not None else 0
        if nm and nd:
            f = _work_buffer(work, 'feedthrough', Y.shape[0], nm + nd)
            f[:, :nm] = w[:, self.jM]
            f[:, nm:] = u[:, self.jD]
            _addmul(Y, f, self.FT, work)
        elif nm:
            _addmul(Y, w[:, self.jM], self.FT[:nm], work)
        elif nd:
            _addmul(Y, u[:, self.jD], self.FT[self.jM.size:], work)


def _work_buffer(work: dict, key, rows: int, cols: int) -> np.ndarray:
    """Zeroed (rows, cols) view of a buffer kept across chunks (fresh pages are slow)."""
    buf = work.get(key)
    if buf is None or buf.shape[0] < rows * cols:
        buf = np.empty(rows * cols)
        work[key] = buf
    return buf[:rows * cols].reshape(rows, cols)


#: Singular values of the column-scaled input matrix below this, relative to the largest,
#: are dropped from its factorisation (rounding-level terms; the plan's self-check
#: compares the result with the plain loop).
_RANK_TOL = 1e-13


class _InputMap:
    """``g = u Gu + w Gw`` of a chunk as one product ``[u, w] [Gu; Gw]``: the columns of
    ``w`` that reach no state dropped, and ``Gw`` factored to its numerical rank when that
    saves a fifth of the work (the vehicle's 37 track inputs span 13 directions of its
    state: ``[u, w P] [Gu; Q]``)."""

    def __init__(self, Gu, Gw):
        self.jw = np.flatnonzero(np.any(Gw != 0, axis=1))
        G = Gw[self.jw]
        self.P, Q = None, G
        m, c = G.shape
        if m and c:
            scale = np.linalg.norm(G, axis=1)
            U, s, Vt = np.linalg.svd(G / scale[:, None], full_matrices=False)
            r = int(np.sum(s > _RANK_TOL * s[0]))
            if r * (m + c) < 0.8 * m * c:
                self.P = np.ascontiguousarray(U[:, :r] * s[:r] * scale[:, None])
                Q = Vt[:r]
        self.nu = Gu.shape[0]
        self.Gu = Gu
        self.Q = np.ascontiguousarray(Q)
        self.G = np.ascontiguousarray(np.vstack([Gu, Q]))       # rows: u, then w (or w P)

    def project(self, buf, T, gu, gw, work):
        """buf[:T] = gu Gu + gw Gw; padding rows zero."""
        out = buf[:T]
        use_w = gw is not None and self.jw.size
        if use_w and gu is not None:
            v = _work_buffer(work, ('v', id(self)), T, self.G.shape[0])
            v[:, :self.nu] = gu
            if self.P is None:
                v[:, self.nu:] = gw[:, self.jw]
            else:
                np.matmul(gw[:, self.jw], self.P, out=v[:, self.nu:])
            np.matmul(v, self.G, out=out)
        elif use_w:
            wj = gw[:, self.jw]
            np.matmul(wj if self.P is None else wj @ self.P, self.Q, out=out)
        elif gu is not None:
            np.matmul(gu, self.Gu, out=out)
        else:
            out[...] = 0.0
        buf[T:] = 0.0


class _OutputMap:
    """``y = z C_out`` of a part's states, ``C_out`` (s, p). When its numerical rank r
    (columns scaled: outputs of mixed units) makes ``r (s + p)`` under 0.8 of ``s p``, the
    product runs through r of its columns: ``C_out = C_out[:, basis] F`` with ``F`` the
    identity on the basis (column-pivoted QR picks it, so ``F`` stays small), and
    ``y = (z C_out[:, basis]) F``: a vehicle's outputs (accelerations, deflections, forces
    of the same few bodies) span far fewer directions of its state than there are
    outputs."""

    def __init__(self, Cout):
        self.C, self.E, self.F, self.basis = Cout, None, None, None
        s, p = Cout.shape
        if not (s and p):
            return
        import scipy.linalg as sla
        scale = np.linalg.norm(Cout, axis=0)
        scale[scale == 0] = 1.0
        Cs = Cout / scale
        _, R, piv = sla.qr(Cs, mode='economic', pivoting=True)
        d = np.abs(np.diag(R))
        r = int(np.sum(d > _RANK_TOL * d[0])) if d.size and d[0] > 0 else 0
        if not r or r * (s + p) >= 0.8 * s * p:
            return
        basis = np.sort(piv[:r])
        # in scaled columns (each output relative to its own size), then back
        Ks, *_ = np.linalg.lstsq(Cs[:, basis], Cs, rcond=None)
        Ks[:, basis] = np.eye(r)                        # a basis output is itself
        if np.abs(Cs[:, basis] @ Ks - Cs).max() > 64 * np.finfo(float).eps * max(s, p):
            return
        K = Ks / scale[basis][:, None] * scale[None, :]
        K[:, basis] = np.eye(r)                         # exactly, after the rescaling
        self.E, self.F = np.ascontiguousarray(Cout[:, basis]), np.ascontiguousarray(K)
        self.basis = basis

    def apply(self, Y, z0, buf, T, work, first):
        """Row 0 from the start state ``z0``, row j from ``buf[j - 1]`` (the state at j);
        written into ``Y`` when ``first``, else added."""
        if self.E is None:
            _outputs(Y, z0, buf, self.C, T, work, first)
            return
        Yb = _work_buffer(work, ('basis', id(self)), T, self.E.shape[1])
        np.matmul(z0, self.E, out=Yb[0])
        if T > 1:
            np.matmul(buf[:T - 1], self.E, out=Yb[1:])
        if first:
            np.matmul(Yb, self.F, out=Y)
        else:
            _addmul(Y, Yb, self.F, work)


def _outputs(Y, z0, buf, Cout, T, work, first):
    """Outputs of a part: row 0 from the start state ``z0``, row j from ``buf[j - 1]``
    (the state at j); written into ``Y`` when ``first``, else added."""
    if first:
        np.matmul(z0, Cout, out=Y[0])
        if T > 1:
            np.matmul(buf[:T - 1], Cout, out=Y[1:])
        return
    Y[0] += z0 @ Cout
    if T > 1:
        _addmul(Y[1:], buf[:T - 1], Cout, work)


def _scan_kernel(T: int, n: int):
    """The compiled modal scan for a run of ``T`` samples of ``n`` states, or None (the
    numpy block scan): compiled when numba is enabled and either already loaded by this
    process or the run at least :data:`_SCAN_MIN_WORK`."""
    if 'numba' not in sys.modules and T * n < _SCAN_MIN_WORK:
        return None
    if not compiled.numba_enabled():
        return None
    return compiled.get('modal_scan')


def _addmul(Y, a, b, work):
    """``Y += a @ b``: BLAS ``dgemm`` with ``beta = 1`` into ``Y`` itself (C-ordered
    float64 ``Y`` is the transposed, Fortran-ordered operand it updates in place: no
    scratch product and no second pass over ``Y``); otherwise through a reused scratch
    buffer."""
    if Y.flags.c_contiguous and Y.dtype == np.float64 and a.dtype == np.float64 and \
            b.dtype == np.float64 and Y.size:
        from scipy.linalg.blas import dgemm
        out = dgemm(1.0, b.T, a.T, beta=1.0, c=Y.T, overwrite_c=True)
        if out.ctypes.data != Y.ctypes.data:        # the wrapper copied after all
            Y[...] = out.T
        return
    tmp = _work_buffer(work, ('tmp', Y.shape[1]), Y.shape[0], Y.shape[1])
    np.matmul(a, b, out=tmp)
    Y += tmp


def _balance_scaling(A: np.ndarray) -> np.ndarray:
    """Diagonal scaling ``s`` with ``diag(s)^-1 A diag(s)`` balanced (no permutation)."""
    import scipy.linalg as sla
    _, (s, _perm) = sla.matrix_balance(A, permute=False, separate=True)
    return np.asarray(s, dtype=float)


def _block_length(T: int) -> int:
    return int(min(max(4, round(np.sqrt(T))), max(T, 1)))


_PLAN_CACHE: dict = {}


def _get_plan(dmodel: NamedStateSpace, out_idx: list[int], method: str) -> _Plan:
    key = (dmodel.hash(), tuple(out_idx), method)
    plan = _PLAN_CACHE.get(key)
    if plan is not None:
        return plan
    if method != 'auto':
        plan = _Plan(dmodel, out_idx, method)
    else:
        plan = _auto_plan(dmodel, out_idx)
    if len(_PLAN_CACHE) >= 8:
        _PLAN_CACHE.pop(next(iter(_PLAN_CACHE)))
    _PLAN_CACHE[key] = plan
    return plan


def _auto_plan(dmodel: NamedStateSpace, out_idx: list[int]) -> _Plan:
    n = dmodel.n_states
    if n == 0:
        return _Plan(dmodel, out_idx, 'loop')
    candidates = []
    eig = None
    try:
        sc = _balance_scaling(dmodel.A)
        lam, V = np.linalg.eig(dmodel.A * (1.0 / sc)[:, None] * sc[None, :])
        real, upper = lam.imag == 0, lam.imag > 0
        Vf = np.hstack([V[:, real].real, V[:, upper], V[:, upper].conj()])
        cond = float(np.linalg.cond(Vf))
        eig = (sc, lam, V, cond)
    except np.linalg.LinAlgError:
        cond = np.inf
    if cond <= _COND_LIMIT:
        candidates.append('modal')
    candidates += ['cascade', 'hybrid', 'block']
    ref = None
    rejected = {}
    for method in candidates:
        try:
            plan = _Plan(dmodel, out_idx, method, eig if method == 'modal' else None)
        except (ValueError, np.linalg.LinAlgError) as exc:
            rejected[method] = str(exc)
            continue
        if ref is None:
            ref = _check_case(dmodel, out_idx)
        err = _check_error(plan, ref)
        if err <= _CHECK_TOL:
            plan.info.update(eigvec_cond=cond, check_error=err, rejected=rejected)
            return plan
        rejected[method] = f'self-check error {err:.2e}'
    plan = _Plan(dmodel, out_idx, 'loop')
    plan.info.update(eigvec_cond=cond, rejected=rejected)
    return plan


def _check_case(dmodel, out_idx):
    rng = np.random.default_rng(12345)
    T = _CHECK_SAMPLES
    x0 = rng.standard_normal(dmodel.n_states)
    u = rng.standard_normal((T, dmodel.n_inputs)) if dmodel.n_inputs else None
    w = rng.standard_normal((T, dmodel.n_disturbances)) if dmodel.n_disturbances else None
    if u is None and w is None:
        w = np.zeros((T, 0))
    A, C = dmodel.A, dmodel.C[out_idx]
    D, M = dmodel.D[out_idx], dmodel.M[out_idx]
    G = np.zeros((T, dmodel.n_states))
    Y = np.zeros((T, len(out_idx)))
    mag = np.zeros((T, len(out_idx)))         # size of the summands: rounding scale
    if w is not None:
        G += w @ dmodel.N.T
        Y += w @ M.T
        mag += np.abs(w) @ np.abs(M).T
    if u is not None:
        G += u @ dmodel.B.T
        Y += u @ D.T
        mag += np.abs(u) @ np.abs(D).T
    Xs = np.empty((T, dmodel.n_states))
    x = x0.copy()
    for k in range(T):
        Xs[k] = x
        x = A @ x + G[k]
    Y += Xs @ C.T
    mag += np.abs(Xs) @ np.abs(C).T
    y_scale = np.maximum(np.max(mag, axis=0), 1e-300)
    x_scale = max(float(np.max(np.abs(Xs))), float(np.max(np.abs(x))), 1e-300)
    return x0, u, w, Y, x, y_scale, x_scale


def _check_error(plan, ref):
    """Largest deviation of the plan from the reference run, over each scan a run may use
    (the numpy block scan, and the compiled scan when numba is loaded)."""
    scans = [None]
    if 'numba' in sys.modules and compiled.numba_enabled():
        scans.append(compiled.get('modal_scan'))
    return max(_check_error_with(plan, ref, {'scan': scan}) for scan in scans)


def _check_error_with(plan, ref, work):
    x0, u, w, Yref, xref, y_scale, x_scale = ref
    Y1, z1 = plan.run_chunk(plan.start(x0), u if u is None else u[:137],
                            w if w is None else w[:137], work=dict(work))
    Y2, z2 = plan.run_chunk(z1, u if u is None else u[137:], w if w is None else w[137:],
                            work=dict(work))
    Y = np.vstack([Y1, Y2])
    x = plan.state(z2)
    ey = float(np.max(np.abs(Y - Yref) / y_scale)) if Y.size else 0.0
    ex = float(np.max(np.abs(x - xref)) / x_scale) if xref.size else 0.0
    return max(ey, ex)


# ====================================================================== public runners
def _check_discrete(dmodel, fn):
    if not isinstance(dmodel, NamedStateSpace):
        raise ValueError(f'dmodel must be a NamedStateSpace, got {type(dmodel).__name__}')
    if not dmodel.is_discrete:
        raise ValueError(f'dmodel is continuous-time (dt is None): {fn} needs a discrete '
                         'model; call discretize(model, dt) first')


def _all_finite(arr: np.ndarray) -> bool:
    """Whether every element of the float array ``arr`` is finite. Its sum is finite only
    then (a NaN or an infinity makes it NaN or infinite), and summing needs no temporary
    array; the elementwise test runs only when the sum is not finite, which a sum of
    finite values past the largest float also makes."""
    with np.errstate(over='ignore', invalid='ignore'):
        if np.isfinite(np.sum(arr)):
            return True
    return bool(np.all(np.isfinite(arr)))


def _as_signal(name, value, n_cols, n_rows=None):
    if value is None:
        return None
    if callable(value):
        return value
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and n_cols == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f'{name} must have shape (T, {n_cols}), got shape {arr.shape}')
    if arr.shape[1] != n_cols:
        raise ValueError(f'{name} has {arr.shape[1]} columns, the model has {n_cols} '
                         f'{"disturbances" if name == "w" else "inputs"}')
    if n_rows is not None and arr.shape[0] != n_rows:
        raise ValueError(f'{name} has {arr.shape[0]} samples, expected {n_rows}')
    if not isinstance(arr, np.memmap) and not _all_finite(arr):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f'{name} contains non-finite values (first at sample {bad[0]}, '
                         f'column {bad[1]})')
    return arr


def _rows(name, sig, k0, k1, n_cols):
    if sig is None:
        return None
    if callable(sig):
        arr = np.asarray(sig(k0, k1), dtype=float)
        if arr.shape != (k1 - k0, n_cols):
            raise ValueError(f'{name}({k0}, {k1}) returned shape {arr.shape}, expected '
                             f'{(k1 - k0, n_cols)}')
    else:
        arr = np.asarray(sig[k0:k1], dtype=float)
    if (callable(sig) or isinstance(sig, np.memmap)) and not _all_finite(arr):
        raise ValueError(f'{name} contains non-finite values in samples {k0}..{k1 - 1}')
    return arr


def _prepare(dmodel, w, u, x0, outputs, chunk_samples, n_samples, fn):
    _check_discrete(dmodel, fn)
    if isinstance(chunk_samples, bool) or not isinstance(chunk_samples, (int, np.integer)) \
            or chunk_samples < 1:
        raise ValueError(f'chunk_samples must be a positive integer, got {chunk_samples!r}')
    w = _as_signal('w', w, dmodel.n_disturbances)
    u = _as_signal('u', u, dmodel.n_inputs)
    lengths = {nm: s.shape[0] for nm, s in (('w', w), ('u', u))
               if s is not None and not callable(s)}
    if n_samples is not None:
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
                or n_samples < 1:
            raise ValueError(f'n_samples must be a positive integer, got {n_samples!r}')
        for nm, ln in lengths.items():
            if ln < n_samples:
                raise ValueError(f'{nm} has {ln} samples, fewer than n_samples={n_samples}')
        T = int(n_samples)
    elif lengths:
        if len(set(lengths.values())) > 1:
            raise ValueError(f'w and u have different lengths: {lengths}')
        T = next(iter(lengths.values()))
    else:
        raise ValueError('n_samples is needed when neither w nor u is an array')
    if T < 1:
        raise ValueError('w and u have no samples (T = 0)')
    if x0 is None:
        x0 = np.zeros(dmodel.n_states)
    else:
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.shape != (dmodel.n_states,):
            raise ValueError(f'x0 has {x0.size} elements, the model has {dmodel.n_states} '
                             'states')
        if not np.all(np.isfinite(x0)):
            raise ValueError('x0 contains non-finite values')
    if outputs is None:
        out_idx = list(range(dmodel.n_outputs))
    else:
        if isinstance(outputs, str):
            outputs = [outputs]
        try:
            out_idx = dmodel.output_index(list(outputs))
        except KeyError as exc:
            raise ValueError(f'outputs: {exc.args[0]}') from None
    if dmodel.n_disturbances == 0:
        w = None
    if dmodel.n_inputs == 0:
        u = None
    return w, u, x0, out_idx, T


def simulate_iter(dmodel: NamedStateSpace, w=None, u=None, x0=None, outputs=None,
                  chunk_samples: int = 1024, n_samples: int | None = None,
                  method: str = 'auto') -> Iterator[SimulationResult]:
    """Simulate a discrete model chunk by chunk (bounded memory).

    Same arguments as :func:`simulate`; additionally ``w`` and ``u`` may be callables
    ``f(k0, k1) -> ndarray (k1 - k0, n_cols)`` producing rows on demand (then give
    ``n_samples``). Yields one :class:`SimulationResult` per chunk with absolute times
    ``t`` and ``x_final`` = state after that chunk.
    """
    if method not in SIMULATION_METHODS:
        raise ValueError(f'method must be one of {SIMULATION_METHODS}, got {method!r}')
    w, u, x0, out_idx, T = _prepare(dmodel, w, u, x0, outputs, chunk_samples, n_samples,
                                    'simulate_iter')
    return _iterate(dmodel, w, u, x0, out_idx, T, int(chunk_samples), method)


def _chunks(dmodel, w, u, x0, out_idx, T, chunk, method, out=None):
    """``(plan, k0, k1, Y, zs)`` of each chunk run, ``Y`` a view of ``out`` if given."""
    plan = _get_plan(dmodel, out_idx, method)
    work: dict = {'scan': _scan_kernel(T, dmodel.n_states)}
    zs = plan.start(x0)
    nw, nu = dmodel.n_disturbances, dmodel.n_inputs
    for k0 in range(0, T, chunk):
        k1 = min(T, k0 + chunk)
        wc = _rows('w', w, k0, k1, nw)
        uc = _rows('u', u, k0, k1, nu)
        if wc is None and uc is None:
            wc = np.zeros((k1 - k0, nw))
        Y, zs = plan.run_chunk(zs, uc, wc, None if out is None else out[k0:k1], work)
        yield plan, k0, k1, Y, zs


def _names_units(dmodel, out_idx):
    return (tuple(dmodel.output_names[i] for i in out_idx),
            tuple(dmodel.output_units[i] for i in out_idx))


def _iterate(dmodel, w, u, x0, out_idx, T, chunk, method):
    names, units = _names_units(dmodel, out_idx)
    for plan, k0, k1, Y, zs in _chunks(dmodel, w, u, x0, out_idx, T, chunk, method):
        yield SimulationResult(t=np.arange(k0, k1) * dmodel.dt, y=Y, output_names=names,
                               output_units=units, x_final=plan.state(zs),
                               method=plan.method, info=dict(plan.info))


def simulate(dmodel: NamedStateSpace, w=None, u=None, x0=None, outputs=None,
             chunk_samples: int = 1024, n_samples: int | None = None,
             method: str = 'auto') -> SimulationResult:
    """Fast simulation of a discrete model ``x_{k+1} = A x + B u + N w, y = C x + D u + M w``.

    Parameters
    ----------
    dmodel : NamedStateSpace
        Discrete-time model (``dt`` set), e.g. from :func:`discretize` or
        :func:`closed_loop`.
    w : array_like, shape (T, n_w), optional
        Disturbance samples; ``None`` = zero.
    u : array_like, shape (T, n_u), optional
        Control input samples; ``None`` = zero.
    x0 : array_like, shape (n,), optional
        Initial state (zero by default).
    outputs : sequence of str, optional
        Output names to compute (all by default); fewer outputs = less work.
    chunk_samples : int
        Samples per chunk (memory ~ chunk_samples x n x 8 bytes). The default 1024
        keeps the work buffers in cache, which measured fastest for n = 100-300.
    n_samples : int, optional
        Number of samples when neither ``w`` nor ``u`` is given (or to run fewer).
    method : {'auto', 'modal', 'cascade', 'hybrid', 'block', 'loop'}
        Recursion path (see the module docstring); ``'auto'`` chooses and self-checks.

    Returns
    -------
    SimulationResult
        ``t`` (T,), ``y`` (T, n_selected_outputs), names, units, ``x_final``.

    Raises
    ------
    ValueError
        Continuous model, wrong column count or length, non-finite values, unknown output.
    """
    if method not in SIMULATION_METHODS:
        raise ValueError(f'method must be one of {SIMULATION_METHODS}, got {method!r}')
    w, u, x0, out_idx, T = _prepare(dmodel, w, u, x0, outputs, chunk_samples, n_samples,
                                    'simulate')
    Y = np.empty((T, len(out_idx)))
    for plan, _, _, _, zs in _chunks(dmodel, w, u, x0, out_idx, T, int(chunk_samples), method,
                                     Y):
        pass
    names, units = _names_units(dmodel, out_idx)
    return SimulationResult(t=np.arange(T) * dmodel.dt, y=Y, output_names=names,
                            output_units=units, x_final=plan.state(zs), method=plan.method,
                            info=dict(plan.info))


def step_loop_reference(dmodel: NamedStateSpace, w=None, u=None, x0=None,
                        n_samples: int | None = None) -> SimulationResult:
    """Plain loop ``x_{k+1} = A_d x_k + B_d u_k + N_d w_k``, ``y_k = C x_k + D u_k + M w_k``.

    The textbook recursion, one matrix-vector product per sample: the reference that
    :func:`simulate` is tested and benchmarked against. Arguments as in :func:`simulate`.
    """
    w, u, x0, out_idx, T = _prepare(dmodel, w, u, x0, None, 1, n_samples,
                                    'step_loop_reference')
    A, B, N, C, D, M = dmodel.A, dmodel.B, dmodel.N, dmodel.C, dmodel.D, dmodel.M
    Y = np.empty((T, dmodel.n_outputs))
    x = x0.copy()
    for k in range(T):
        uk = u[k] if u is not None else np.zeros(dmodel.n_inputs)
        wk = w[k] if w is not None else np.zeros(dmodel.n_disturbances)
        Y[k] = C @ x + D @ uk + M @ wk
        x = A @ x + B @ uk + N @ wk
    return SimulationResult(t=np.arange(T) * dmodel.dt, y=Y,
                            output_names=dmodel.output_names,
                            output_units=dmodel.output_units, x_final=x, method='reference')


# ====================================================================== closed loop
def closed_loop(dplant: NamedStateSpace, dcontroller: NamedStateSpace,
                measured_outputs: Sequence[str]) -> NamedStateSpace:
    """Discrete plant in feedback with a discrete LTI controller.

    Convention (all at the same sample ``k``)::

        y_m[k]    = C_m x[k] + D_m u[k] + M_m w[k]        (rows of the plant outputs)
        x_c[k+1]  = A_c x_c[k] + B_c y_m[k] (+ N_c w[k])
        u[k]      = C_c x_c[k] + D_c y_m[k] (+ M_c w[k])

    The controller's inputs (``B_c`` columns) are the measured outputs in the order of
    ``measured_outputs``; its outputs (``C_c`` rows) are the plant inputs in plant order.
    A controller may also have disturbance inputs (preview / feed-forward): each must
    be named as a plant disturbance and receives that signal.

    With ``D_c D_m != 0`` there is an algebraic loop ``(I - D_c D_m) u = ...``; it is
    solved exactly when ``I - D_c D_m`` is invertible, otherwise ValueError.

    Returns
    -------
    NamedStateSpace
        Discrete model with states ``[x; x_c]`` (controller states prefixed ``ctrl.``),
        no control inputs, the plant disturbances, and outputs = the plant outputs
        followed by the plant inputs ``u`` (named as the inputs, with their units).
    """
    for nm, mdl in (('dplant', dplant), ('dcontroller', dcontroller)):
        if not isinstance(mdl, NamedStateSpace):
            raise ValueError(f'{nm} must be a NamedStateSpace, got {type(mdl).__name__}')
        if not mdl.is_discrete:
            raise ValueError(f'{nm} is continuous-time: closed_loop needs discrete models')
    if abs(dplant.dt - dcontroller.dt) > 1e-12 * dplant.dt:
        raise ValueError(f'sample times differ: dplant.dt = {dplant.dt}, '
                         f'dcontroller.dt = {dcontroller.dt}')
    if isinstance(measured_outputs, str):
        measured_outputs = [measured_outputs]
    measured_outputs = list(measured_outputs)
    try:
        im = dplant.output_index(measured_outputs)
    except KeyError as exc:
        raise ValueError(f'measured_outputs: {exc.args[0]}') from None
    if dcontroller.n_inputs != len(im):
        raise ValueError(f'dcontroller has {dcontroller.n_inputs} inputs but '
                         f'{len(im)} measured_outputs were given')
    if dcontroller.n_outputs != dplant.n_inputs:
        raise ValueError(f'dcontroller has {dcontroller.n_outputs} outputs, the plant has '
                         f'{dplant.n_inputs} inputs')
    try:
        iw = dplant.disturbance_index(list(dcontroller.disturbance_names))
    except KeyError as exc:
        raise ValueError(f'dcontroller disturbances must be plant disturbances: '
                         f'{exc.args[0]}') from None
    n, nc, nw, nu = dplant.n_states, dcontroller.n_states, dplant.n_disturbances, \
        dplant.n_inputs
    Ad, Bd, Nd = dplant.A, dplant.B, dplant.N
    Cm, Dm, Mm = dplant.C[im], dplant.D[im], dplant.M[im]
    Ac, Bc, Cc, Dc = dcontroller.A, dcontroller.B, dcontroller.C, dcontroller.D
    Ncw = np.zeros((nc, nw))
    Mcw = np.zeros((nu, nw))
    Ncw[:, iw] = dcontroller.N
    Mcw[:, iw] = dcontroller.M
    E = np.eye(nu) - Dc @ Dm
    if nu:
        cond = np.linalg.cond(E)
        if not np.isfinite(cond) or cond > 1e12:
            raise ValueError('algebraic loop: I - Dc @ D_m is singular (condition '
                             f'{cond:.3g}); the controller feed-through Dc and the plant '
                             'feed-through D_m of the measured outputs make u undefined')
    Ku = np.linalg.solve(E, np.hstack([Dc @ Cm, Cc])) if nu else np.zeros((0, n + nc))
    Lu = np.linalg.solve(E, Dc @ Mm + Mcw) if nu else np.zeros((0, nw))
    A = np.block([[Ad, np.zeros((n, nc))], [Bc @ Cm, Ac]]) + \
        np.vstack([Bd, Bc @ Dm]) @ Ku
    Nw = np.vstack([Nd, Bc @ Mm + Ncw]) + np.vstack([Bd, Bc @ Dm]) @ Lu
    Cy = np.hstack([dplant.C, np.zeros((dplant.n_outputs, nc))]) + dplant.D @ Ku
    My = dplant.M + dplant.D @ Lu
    clash = set(dplant.input_names) & set(dplant.output_names)
    if clash:
        raise ValueError(f'plant input names {sorted(clash)} are also output names; the '
                         'closed loop exports u as outputs named as the inputs')
    meta = {'closed_loop': {'plant_meta': dict(dplant.meta),
                            'controller_meta': dict(dcontroller.meta),
                            'measured_outputs': measured_outputs,
                            'convention': 'u[k] = Cc xc[k] + Dc ym[k]; '
                                          'xc[k+1] = Ac xc[k] + Bc ym[k]'}}
    return NamedStateSpace.build(
        A, None, Nw, np.vstack([Cy, Ku]), None, np.vstack([My, Lu]),
        state_names=list(dplant.state_names) + [f'ctrl.{s}'
                                                for s in dcontroller.state_names],
        disturbance_names=dplant.disturbance_names,
        disturbance_units=dplant.disturbance_units,
        output_names=list(dplant.output_names) + list(dplant.input_names),
        output_units=list(dplant.output_units) + list(dplant.input_units),
        dt=dplant.dt, meta=meta)
