"""Compiled kernels of the 1 kHz hot paths (numba), each beside its numpy reference.

The controller update and the plant step are a handful of small-vector operations. In
numpy each operation is a separate call with a fixed cost, which grows when the process
has just woken from sleeping between samples (cold caches and predictors), as a 1 kHz
loop does: the number of calls, not the arithmetic, sets the time of a step. A compiled
kernel does a step's arithmetic in one call, and its variants fold in what the step does
around it: the finiteness check of the measurement (``checked_lti_limits``) and its read
from the message bytes (``frame_lti_limits``), so that the steady stream costs one call
per sample. ``benchmarks/bench_controller_step.py`` and ``bench_plant_step.py`` measure
the kernels against numpy, back-to-back and paced.

Every kernel has a numpy twin with the same contract; :func:`get` returns the compiled one
when numba is importable and ``RAIL_NUMBA`` is not ``0`` (and the caller does not ask for
the twin), else the twin. Tests run both and compare them (summation order differs:
results agree to rounding, not bit for bit). Compiled code is cached on disk (numba
``cache=True``), so a node's start-up pays the compilation once per machine; the first
:func:`get` runs every kernel once, so that the first real sample does not.

Kernels

``lti_limits(M, E, z, y, nx, u_prev, du, f, u_out) -> int``
    One step of the discrete controller ``[u_raw; x+] = M [x; y]`` with ``z = [x; y]``
    (``z[:nx]`` is the controller state, updated in place; ``y`` is copied into
    ``z[nx:]``), then the limits ``u = clip(u_raw, max(u_prev - du, -f),
    min(u_prev + du, f))`` written to ``u_out``, and where they cut the command the
    anti-windup ``x+ += E (u - u_raw)`` (``E``: ``nx x nu``, the controller file's ``Ec``).
    Returns 1 when a limit was active (``u != u_raw``), else 0. ``y`` must be finite
    (checked by the caller).
``checked_lti_limits(M, E, z, y, nx, u_prev, du, f, u_out, y_keep) -> int``
    ``lti_limits`` on a measurement ``y`` not yet checked: -1 with nothing written when
    an element of ``y`` is not finite, else ``y`` copied to ``y_keep`` and ``lti_limits``'s
    result. The measurement-triggered update in one call.
``frame_lti_limits(data, tmpl, at, stamp_ns, M, E, z, nx, u_prev, du, f, u_out, y_keep)``
    ``checked_lti_limits`` on a measurement still in its message bytes ``data`` (a
    serialized, little-endian CDR ``sensor_msgs/msg/JointState``): -2 with nothing written
    unless ``data`` is the template ``tmpl`` (uint8) in every byte but the stamp (bytes
    4-12: ``int32`` sec, ``uint32`` nanosec) and the ``len(y_keep)`` float64 values at byte
    ``at``, and its stamp is ``stamp_ns``; the values are then copied to ``y_keep`` and the
    result is ``checked_lti_limits``'s (-1 when one is not finite: ``y_keep`` written, the
    controller state and ``u_out`` not). The steady stream's read, checks and update in
    one call.
``all_finite(v) -> bool``
    True when every element of the 1-D float array ``v`` is finite.
``plant_step(ABN, z, x, u, w, nu, f, du) -> int``
    Actuator limits on the held command ``u`` (force clip to ``+-f``, then rate clip to
    ``F +- du`` around the applied forces ``F = x[-nu:]``; ``u`` is overwritten with the
    limited command) and the state update ``x <- ABN [x; u; w]`` in place (``z`` is
    scratch of length ``ABN.shape[1]``). Returns ``1 * force_limited + 2 * rate_limited``.
``matvec2(A, x, B, w, out) -> None``
    ``out = A x + B w`` (outputs of a state-space model at one sample).
``limited_loop(Ad, d, e, f, Bd, Cm, Ac, Bc, Cc, Dc, Ec, NW, MmW, x, xc, u_prev, flim, du,
X, U) -> int``
    The offline closed loop of a discrete plant and controller with the command limited
    (force ``+-flim``, rate ``+-du`` per sample): per sample ``y_m = C_m x + MmW[k]``,
    ``u_raw = C_c x_c + D_c y_m``, ``u = clip(u_raw)``, ``X[k] = x``, ``U[k] = u``, ``x_c
    <- A_c x_c + B_c y_m + E_c (u - u_raw)``, ``x <- A x + B_d u + NW[k]``. ``A`` is ``Ad``
    when it has rows, else the banded matrix of a real modal form (diagonal ``d``,
    superdiagonal ``e[i]`` at ``(i, i+1)``, subdiagonal ``f[i]`` at ``(i, i-1)``: the 2x2
    blocks of complex pairs), whose product costs O(n) instead of O(n^2). The
    disturbance's share (``NW = W N_d'``, ``MmW = W M_m'``) and the outputs (from ``X``)
    are matrix products done by the caller. ``x``, ``xc`` and ``u_prev`` carry the state in
    and out (a long run goes chunk by chunk); returns the number of samples at which a
    limit was active. Not part of :func:`warm_up`: no node calls it.
``modal_scan(lr, cr, ci, G, z) -> None``
    The decoupled first-order recursions of a modal simulation over a chunk, in place:
    ``z <- lam * z + G[t]; G[t] = z`` for ``t = 0 .. len(G) - 1``, in real numbers: the
    ``nr`` real modes (eigenvalues ``lr``) first, one column each, then the ``nc`` complex
    ones (eigenvalues ``cr + i ci``), two columns each: their real parts (columns ``nr ..
    nr + nc - 1``), then their imaginary parts (the next ``nc``). ``G`` (T, nr + 2 nc)
    float: the projected inputs in, the states ``z_1 .. z_T`` out; ``z`` (nr + 2 nc) the
    state carried in and out. No column is spent on the zero imaginary part of a real
    mode. Offline, like ``limited_loop``.
``weighting_filter(x, pad, reflect, ex, b0, b1, wt, d, y) -> None``
    A filter in modal form over the columns of ``x`` (n, channels) into ``y`` (n,
    channels): the record padded by ``pad`` samples at each end (reflected, as numpy's
    ``pad`` mode 'reflect', or repeating the end samples), pre-emphasised by the 3-tap
    FIR ``(7 p_t - (p_{t-1} + p_{t+1}) / 2) / 6`` (its two end samples kept), filtered
    per mode ``i`` (complex ``ex``, ``b0``, ``b1``) by ``xi_t = ex xi_{t-1} + b0 v_t + b1
    v_{t-1}`` from zero, ``out_t = d v_t + sum_i wt_i Re(xi_t)`` (real weights: 2 for
    one mode of a conjugate pair), and cut back to the ``n`` samples of ``x``. The
    comfort weightings' time-domain filter (:mod:`rail_core.comfort`). Offline.
"""
from __future__ import annotations

import os

import numpy as np

__all__ = ['get', 'numba_enabled', 'status', 'warm_up', 'REFERENCE', 'OFFLINE']


# ---------------------------------------------------------------------------- numpy twins
def _lti_limits_np(M, E, z, y, nx, u_prev, du, f, u_out):
    nu = u_out.shape[0]
    z[nx:] = y
    out = M @ z
    u_raw = out[:nu]
    z[:nx] = out[nu:]
    lo = np.maximum(u_prev - du, -f)
    hi = np.minimum(u_prev + du, f)
    np.minimum(np.maximum(u_raw, lo), hi, out=u_out)
    sat = int((u_out != u_raw).any())
    if sat:
        z[:nx] += E @ (u_out - u_raw)
    return sat


def _all_finite_np(v):
    return bool(np.isfinite(v).all())


def _checked_lti_limits_np(M, E, z, y, nx, u_prev, du, f, u_out, y_keep):
    if not np.isfinite(y).all():
        return -1                        # nothing written
    y_keep[:] = y
    return _lti_limits_np(M, E, z, y, nx, u_prev, du, f, u_out)


def _frame_lti_limits_np(data, tmpl, at, stamp_ns, M, E, z, nx, u_prev, du, f, u_out,
                         y_keep):
    b = np.frombuffer(data, np.uint8)
    n8 = 8 * y_keep.shape[0]
    if b.shape[0] != tmpl.shape[0] or at < 12 or at + n8 > b.shape[0] or \
            not (np.array_equal(b[:4], tmpl[:4]) and np.array_equal(b[12:at], tmpl[12:at])
                 and np.array_equal(b[at + n8:], tmpl[at + n8:])):
        return -2
    sec, nanosec = int(b[4:8].view('<i4')[0]), int(b[8:12].view('<u4')[0])
    if nanosec >= 1_000_000_000 or sec * 1_000_000_000 + nanosec != stamp_ns:
        return -2
    y_keep[:] = b[at:at + n8].view('<f8')
    return _checked_lti_limits_np(M, E, z, y_keep, nx, u_prev, du, f, u_out, y_keep)


def _plant_step_np(ABN, z, x, u, w, nu, f, du):
    uf = np.minimum(np.maximum(u, -f), f)
    F = x[x.shape[0] - nu:]
    ur = np.minimum(np.maximum(uf, F - du), F + du)
    flags = int((uf != u).any()) + 2 * int((ur != uf).any())
    u[:] = ur
    nx = x.shape[0]
    z[:nx] = x
    z[nx:nx + nu] = u
    z[nx + nu:] = w
    np.dot(ABN, z, out=x)
    return flags


def _matvec2_np(A, x, B, w, out):
    np.add(A @ x, B @ w, out=out)


def _limited_loop_np(Ad, d, e, f, Bd, Cm, Ac, Bc, Cc, Dc, Ec, NW, MmW, x, xc, u_prev, flim,
                     du, X, U):
    n_sat = 0
    for k in range(NW.shape[0]):
        ym = Cm @ x + MmW[k]
        u = Cc @ xc + Dc @ ym
        u_lim = np.clip(np.clip(u, u_prev - du, u_prev + du), -flim, flim)
        n_sat += int(np.any(u_lim != u))
        X[k] = x
        U[k] = u_lim
        xc[:] = Ac @ xc + Bc @ ym + Ec @ (u_lim - u)
        if Ad.shape[0]:
            Ax = Ad @ x
        else:
            Ax = d * x
            Ax[:-1] += e[:-1] * x[1:]
            Ax[1:] += f[1:] * x[:-1]
        x[:] = Ax + Bd @ u_lim + NW[k]
        u_prev[:] = u_lim
    return n_sat


def _modal_scan_np(lr, cr, ci, G, z):
    nr, nc = lr.shape[0], cr.shape[0]
    a, b = slice(nr, nr + nc), slice(nr + nc, nr + 2 * nc)
    for t in range(G.shape[0]):
        re, im = z[a].copy(), z[b].copy()
        z[:nr] = lr * z[:nr] + G[t, :nr]
        z[a] = cr * re - ci * im + G[t, a]
        z[b] = cr * im + ci * re + G[t, b]
        G[t] = z


def _weighting_filter_np(x, pad, reflect, ex, b0, b1, wt, d, y):
    # the padded, pre-emphasised record, then per channel the block-parallel scan
    # (sqrt(T) vectorised steps instead of T)
    n, nch = x.shape
    p = np.pad(x, ((pad, pad), (0, 0)), mode='reflect' if reflect else 'edge')
    v = p.copy()
    v[1:-1] = (7.0 * p[1:-1] - 0.5 * (p[:-2] + p[2:])) / 6.0
    T = pad + n
    k = ex.shape[0]
    L = max(4, int(round(np.sqrt(T))))
    nb = -(-T // L)
    with np.errstate(under='ignore'):
        pw = ex[None, :] ** np.arange(1, L + 1)[:, None]
    for c in range(nch):
        u = v[:T, c]
        g = np.zeros((nb * L, k), complex)
        g[:T] = u[:, None] * b0[None, :]
        g[1:T] += u[:-1, None] * b1[None, :]
        X = g.reshape(nb, L, k)
        for i in range(1, L):
            X[:, i] += ex * X[:, i - 1]
        for b in range(1, nb):
            X[b] += pw * X[b - 1, L - 1]
        y[:, c] = (d * u + g[:T].real @ wt)[pad:]


#: kernels no node runs: not compiled by :func:`warm_up`
OFFLINE = ('limited_loop', 'modal_scan', 'weighting_filter')

#: the numpy reference of every kernel, by name
REFERENCE = {'lti_limits': _lti_limits_np, 'all_finite': _all_finite_np,
             'checked_lti_limits': _checked_lti_limits_np,
             'frame_lti_limits': _frame_lti_limits_np,
             'plant_step': _plant_step_np, 'matvec2': _matvec2_np,
             'limited_loop': _limited_loop_np, 'modal_scan': _modal_scan_np,
             'weighting_filter': _weighting_filter_np}


# ---------------------------------------------------------------------------- compiled
def _jit():
    """numba's ``njit`` with the kernels' options (imports numba: ImportError without it)."""
    import numba

    # nogil=False: a kernel is a few small loops; no other thread gains from the GIL
    # being released meanwhile (and neither setting touches the DDS stalls a killed peer
    # can cause: rail_controller_node.runtime.ControllerRuntime.record_stall). cache=True:
    # compiled once per machine, then loaded.
    return numba.njit(cache=True, nogil=False, fastmath=False, boundscheck=False)


# The kernels in numba's dialect, at module level: compiled by _compile, which replaces each
# _nb_<name> by its numba dispatcher, so a kernel calling another (``checked_lti_limits``
# calls ``lti_limits``) refers to a module global, which numba's on-disk cache accepts (a
# kernel that calls a jitted closure is compiled anew in every process).
def _nb_lti_limits(M, E, z, y, nx, u_prev, du, f, u_out):
    nu = u_out.shape[0]
    ny = y.shape[0]
    nc = M.shape[1]
    for i in range(ny):
        z[nx + i] = y[i]
    xn = np.empty(nx)
    for r in range(nx):
        s = 0.0
        for c in range(nc):
            s += M[nu + r, c] * z[c]
        xn[r] = s
    sat = 0
    for r in range(nu):
        s = 0.0
        for c in range(nc):
            s += M[r, c] * z[c]
        lo = max(u_prev[r] - du, -f)
        hi = min(u_prev[r] + du, f)
        v = min(max(s, lo), hi)
        if v != s:
            sat = 1
            cut = v - s                 # applied - asked: the anti-windup's input
            for i in range(nx):
                xn[i] += E[i, r] * cut
        u_out[r] = v
    for r in range(nx):
        z[r] = xn[r]
    return sat


def _nb_all_finite(v):
    for i in range(v.shape[0]):
        if not np.isfinite(v[i]):
            return False
    return True


def _nb_checked_lti_limits(M, E, z, y, nx, u_prev, du, f, u_out, y_keep):
    # the measurement's finiteness check, its copy and the update in one call: after
    # the loop's sleep a call costs more than the arithmetic it does
    for i in range(y.shape[0]):
        if not np.isfinite(y[i]):
            return -1                # nothing written
    for i in range(y.shape[0]):
        y_keep[i] = y[i]
    return _nb_lti_limits(M, E, z, y, nx, u_prev, du, f, u_out)


def _nb_frame_lti_limits(data, tmpl, at, stamp_ns, M, E, z, nx, u_prev, du, f, u_out,
                         y_keep):
    # the message's parse and checked_lti_limits in one call (little-endian host: the
    # values are copied byte for byte into y_keep's float64)
    nb = len(data)
    n8 = 8 * y_keep.shape[0]
    if nb != tmpl.shape[0] or at < 12 or at + n8 > nb:
        return -2
    for i in range(4):
        if data[i] != tmpl[i]:
            return -2
    for i in range(12, at):
        if data[i] != tmpl[i]:
            return -2
    for i in range(at + n8, nb):
        if data[i] != tmpl[i]:
            return -2
    sec = np.int64(0)
    nanosec = np.int64(0)
    for i in range(4):
        sec |= np.int64(data[4 + i]) << np.int64(8 * i)
        nanosec |= np.int64(data[8 + i]) << np.int64(8 * i)
    if sec >= np.int64(2147483648):
        sec -= np.int64(4294967296)
    if nanosec >= np.int64(1000000000) or \
            sec * np.int64(1000000000) + nanosec != stamp_ns:
        return -2
    yb = y_keep.view(np.uint8)
    for i in range(n8):
        yb[i] = data[at + i]
    return _nb_checked_lti_limits(M, E, z, y_keep, nx, u_prev, du, f, u_out, y_keep)


def _nb_plant_step(ABN, z, x, u, w, nu, f, du):
    nx = x.shape[0]
    flags_f = 0
    flags_r = 0
    for i in range(nu):
        ui = u[i]
        uf = min(max(ui, -f), f)
        if uf != ui:
            flags_f = 1
        Fi = x[nx - nu + i]
        ur = min(max(uf, Fi - du), Fi + du)
        if ur != uf:
            flags_r = 2
        u[i] = ur
    for i in range(nx):
        z[i] = x[i]
    for i in range(nu):
        z[nx + i] = u[i]
    nw = w.shape[0]
    for i in range(nw):
        z[nx + nu + i] = w[i]
    nc = ABN.shape[1]
    for r in range(nx):
        s = 0.0
        for c in range(nc):
            s += ABN[r, c] * z[c]
        x[r] = s
    return flags_f + flags_r


def _nb_matvec2(A, x, B, w, out):
    for r in range(out.shape[0]):
        s = 0.0
        for c in range(x.shape[0]):
            s += A[r, c] * x[c]
        for c in range(w.shape[0]):
            s += B[r, c] * w[c]
        out[r] = s


def _nb_ym(Cm, xp, MmW, k, ym):
    # ym = Cm x + MmW[k], four outputs at a time, each summed in two interleaved halves
    # (even and odd states): eight independent chains of additions instead of one
    nm, nx = Cm.shape
    i = 0
    while i + 4 <= nm:
        a0 = 0.0; a1 = 0.0; a2 = 0.0; a3 = 0.0
        b0 = 0.0; b1 = 0.0; b2 = 0.0; b3 = 0.0
        r = 0
        while r + 2 <= nx:
            x0 = xp[r + 1]
            x1 = xp[r + 2]
            a0 += Cm[i, r] * x0
            a1 += Cm[i + 1, r] * x0
            a2 += Cm[i + 2, r] * x0
            a3 += Cm[i + 3, r] * x0
            b0 += Cm[i, r + 1] * x1
            b1 += Cm[i + 1, r + 1] * x1
            b2 += Cm[i + 2, r + 1] * x1
            b3 += Cm[i + 3, r + 1] * x1
            r += 2
        if r < nx:
            x0 = xp[r + 1]
            a0 += Cm[i, r] * x0
            a1 += Cm[i + 1, r] * x0
            a2 += Cm[i + 2, r] * x0
            a3 += Cm[i + 3, r] * x0
        ym[i] = (a0 + b0) + MmW[k, i]
        ym[i + 1] = (a1 + b1) + MmW[k, i + 1]
        ym[i + 2] = (a2 + b2) + MmW[k, i + 2]
        ym[i + 3] = (a3 + b3) + MmW[k, i + 3]
        i += 4
    while i < nm:
        s = 0.0
        for r in range(nx):
            s += Cm[i, r] * xp[r + 1]
        ym[i] = s + MmW[k, i]
        i += 1


def _nb_limited_loop(Ad, d, e, f, Bd, Cm, Ac, Bc, Cc, Dc, Ec, NW, MmW, x, xc, u_prev, flim,
                     du, X, U):
    # The products that update a vector are taken column by column on transposed copies:
    # each inner loop updates the whole vector elementwise, which the compiler vectorises
    # without reordering any sum (a row-by-row dot product is one chain of dependent
    # additions, which it may not reorder: fastmath is off). The plant's state is held
    # padded by a zero at each end, so the banded product has no branches.
    nx, nc, nu, nm = Bd.shape[0], Ac.shape[0], Bd.shape[1], Cm.shape[0]
    dense = Ad.shape[0] > 0
    AdT, BdT = np.ascontiguousarray(Ad.T), np.ascontiguousarray(Bd.T)
    # the controller as one matrix: [u_raw; xc+] = K [xc; ym], K = [[Cc, Dc], [Ac, Bc]]
    KT = np.empty((nc + nm, nu + nc))
    for r in range(nu):
        for c in range(nc):
            KT[c, r] = Cc[r, c]
        for c in range(nm):
            KT[nc + c, r] = Dc[r, c]
    for r in range(nc):
        for c in range(nc):
            KT[c, nu + r] = Ac[r, c]
        for c in range(nm):
            KT[nc + c, nu + r] = Bc[r, c]
    xp = np.zeros(nx + 2)
    for r in range(nx):
        xp[r + 1] = x[r]
    zc = np.empty(nc + nm)
    for r in range(nc):
        zc[r] = xc[r]
    ym = np.empty(nm)
    out = np.empty(nu + nc)
    xn = np.empty(nx)
    EcT = np.ascontiguousarray(Ec.T)
    n_sat = 0
    for k in range(NW.shape[0]):
        for r in range(nx):
            X[k, r] = xp[r + 1]
        _nb_ym(Cm, xp, MmW, k, ym)
        for i in range(nm):
            zc[nc + i] = ym[i]
        for r in range(nu + nc):
            out[r] = 0.0
        for c in range(nc + nm):
            zv = zc[c]
            for r in range(nu + nc):
                out[r] += KT[c, r] * zv
        sat = False
        for i in range(nu):
            raw = out[i]
            v = min(max(min(max(raw, u_prev[i] - du), u_prev[i] + du), -flim), flim)
            if v != raw:
                sat = True
                # anti-windup: the controller's state learns the force applied
                cut = v - raw
                for r in range(nc):
                    out[nu + r] += EcT[i, r] * cut
            U[k, i] = v
            u_prev[i] = v
        n_sat += 1 if sat else 0
        for r in range(nc):
            zc[r] = out[nu + r]
        if dense:
            for r in range(nx):
                xn[r] = NW[k, r]
            for c in range(nx):
                xv = xp[c + 1]
                for r in range(nx):
                    xn[r] += AdT[c, r] * xv
        else:
            for r in range(nx):
                xn[r] = d[r] * xp[r + 1] + e[r] * xp[r + 2] + f[r] * xp[r] + NW[k, r]
        for c in range(nu):
            uc = u_prev[c]
            for r in range(nx):
                xn[r] += BdT[c, r] * uc
        for r in range(nx):
            xp[r + 1] = xn[r]
    for r in range(nx):
        x[r] = xp[r + 1]
    for r in range(nc):
        xc[r] = zc[r]
    return n_sat


def _nb_modal_scan(lr, cr, ci, G, z):
    # one pass over the chunk: every mode's recursion advanced a sample at a time, the
    # modes elementwise (independent), in place; real modes, then the complex pairs' re
    # and im parts. The eigenvalues and states in local copies and the row's three
    # column ranges as separate views: no two arrays of a loop may alias, so the loops
    # over the modes are vectorised
    nr, nc = lr.shape[0], cr.shape[0]
    lr, cr, ci = lr.copy(), cr.copy(), ci.copy()
    zr, zre, zim = z[:nr].copy(), z[nr:nr + nc].copy(), z[nr + nc:nr + 2 * nc].copy()
    for t in range(G.shape[0]):
        g = G[t]
        gr, gre, gim = g[:nr], g[nr:nr + nc], g[nr + nc:nr + 2 * nc]
        for i in range(nr):
            zr[i] = lr[i] * zr[i] + gr[i]
        for j in range(nc):
            re, im = zre[j], zim[j]
            zre[j] = cr[j] * re - ci[j] * im + gre[j]
            zim[j] = cr[j] * im + ci[j] * re + gim[j]
        for i in range(nr):
            gr[i] = zr[i]
        for j in range(nc):
            gre[j] = zre[j]
            gim[j] = zim[j]
    z[:nr] = zr
    z[nr:nr + nc] = zre
    z[nr + nc:nr + 2 * nc] = zim


def _nb_padded_index(j, n, pad, reflect):
    # index into x of sample j of the record padded by pad samples at each end
    i = j - pad
    if i >= 0 and i < n:
        return i
    if not reflect or n == 1:
        return 0 if i < 0 else n - 1
    m = i % (2 * (n - 1))
    return m if m < n else 2 * (n - 1) - m


def _nb_weighting_filter_1(x, pad, reflect, ex, b0, b1, wt, d, y):
    # weighting_filter of one channel: scalars, the loop over the modes innermost
    n = x.shape[0]
    k = ex.shape[0]
    N = n + 2 * pad
    er, ei = ex.real.copy(), ex.imag.copy()
    p0, q0, p1, q1 = b0.real.copy(), b0.imag.copy(), b1.real.copy(), b1.imag.copy()
    zr, zi = np.zeros(k), np.zeros(k)
    prev = 0.0
    for t in range(pad + n):
        if pad + 1 <= t < pad + n - 1:             # inside the record: no padding
            i0 = t - pad
            v = (7.0 * x[i0, 0] - 0.5 * (x[i0 - 1, 0] + x[i0 + 1, 0])) / 6.0
        else:
            j0 = _nb_padded_index(t, n, pad, reflect)
            if t == 0 or t == N - 1:
                v = x[j0, 0]
            else:
                jm = _nb_padded_index(t - 1, n, pad, reflect)
                jp = _nb_padded_index(t + 1, n, pad, reflect)
                v = (7.0 * x[j0, 0] - 0.5 * (x[jm, 0] + x[jp, 0])) / 6.0
        acc = d * v
        for i in range(k):
            vr = er[i] * zr[i] - ei[i] * zi[i] + p0[i] * v + p1[i] * prev
            vi = er[i] * zi[i] + ei[i] * zr[i] + q0[i] * v + q1[i] * prev
            zr[i] = vr
            zi[i] = vi
            acc += wt[i] * vr
        if t >= pad:
            y[t - pad, 0] = acc
        prev = v


def _nb_weighting_filter(x, pad, reflect, ex, b0, b1, wt, d, y):
    # One pass over the padded record, padding and pre-emphasis read on the fly; only its
    # first pad + n samples are run (the filter is causal, the pre-emphasis looks one
    # sample ahead: the end padding changes nothing kept). The modes in real arithmetic,
    # every channel of a sample at once (the innermost loops run over the channels:
    # independent, vectorised).
    n, nch = x.shape
    if nch == 1:
        _nb_weighting_filter_1(x, pad, reflect, ex, b0, b1, wt, d, y)
        return
    k = ex.shape[0]
    N = n + 2 * pad
    zr, zi = np.zeros((k, nch)), np.zeros((k, nch))
    v, prev, acc = np.zeros(nch), np.zeros(nch), np.zeros(nch)
    for t in range(pad + n):
        j0 = _nb_padded_index(t, n, pad, reflect)
        if t == 0 or t == N - 1:
            for c in range(nch):
                v[c] = x[j0, c]
        else:
            jm = _nb_padded_index(t - 1, n, pad, reflect)
            jp = _nb_padded_index(t + 1, n, pad, reflect)
            for c in range(nch):
                v[c] = (7.0 * x[j0, c] - 0.5 * (x[jm, c] + x[jp, c])) / 6.0
        for c in range(nch):
            acc[c] = d * v[c]
        for i in range(k):
            er, ei = ex[i].real, ex[i].imag
            p0, q0, p1, q1 = b0[i].real, b0[i].imag, b1[i].real, b1[i].imag
            w = wt[i]
            for c in range(nch):
                vr = er * zr[i, c] - ei * zi[i, c] + p0 * v[c] + p1 * prev[c]
                vi = er * zi[i, c] + ei * zr[i, c] + q0 * v[c] + q1 * prev[c]
                zr[i, c] = vr
                zi[i, c] = vi
                acc[c] += w * vr
        if t >= pad:
            for c in range(nch):
                y[t - pad, c] = acc[c]
        for c in range(nch):
            prev[c] = v[c]


#: Kernel name -> its numba-dialect function; helpers the kernels call are compiled too.
_NUMBA_SOURCES = {'lti_limits': _nb_lti_limits, 'all_finite': _nb_all_finite,
                  'checked_lti_limits': _nb_checked_lti_limits,
                  'frame_lti_limits': _nb_frame_lti_limits, 'plant_step': _nb_plant_step,
                  'matvec2': _nb_matvec2, 'ym': _nb_ym,
                  'limited_loop': _nb_limited_loop, 'modal_scan': _nb_modal_scan,
                  'padded_index': _nb_padded_index,
                  'weighting_filter_1': _nb_weighting_filter_1,
                  'weighting_filter': _nb_weighting_filter}


def _compile() -> dict:
    """Every kernel compiled (lazily, by numba), by name; ImportError without numba."""
    jit = _jit()
    module = globals()
    for name, fn in _NUMBA_SOURCES.items():
        module[f'_nb_{name}'] = jit(fn)
    return {name: module[f'_nb_{name}'] for name in _NUMBA_SOURCES if name in REFERENCE}


_compiled = None
_failed: str | None = None
_warm = False


def numba_enabled() -> bool:
    """True when the compiled kernels are used (numba importable, ``RAIL_NUMBA`` != 0)."""
    global _compiled, _failed
    if os.environ.get('RAIL_NUMBA', '1') == '0':
        return False
    if _compiled is None and _failed is None:
        try:
            _compiled = _compile()
        except ImportError as exc:            # numba missing: the numpy twins still work
            _failed = str(exc)
    return _compiled is not None


def status() -> str:
    """Which kernels run, and why (for a node's start-up log line)."""
    if numba_enabled():
        import numba
        return f'compiled (numba {numba.__version__})'
    if os.environ.get('RAIL_NUMBA', '1') == '0':
        return 'numpy (RAIL_NUMBA=0)'
    return f'numpy (numba not importable: {_failed})'


def get(name: str, compiled: bool = True):
    """The kernel ``name``: compiled when ``compiled`` and :func:`numba_enabled`, else its
    numpy twin. The first node kernel handed out compiles (or loads from the on-disk
    cache) all of them with the hot-path types (:func:`warm_up`), so that a node pays it
    at start-up, not at its first sample; the offline kernel (``limited_loop``) compiles
    on its first call only."""
    if name not in REFERENCE:
        raise KeyError(f'no kernel {name!r}; kernels: {sorted(REFERENCE)}')
    if not (compiled and numba_enabled()):
        return REFERENCE[name]
    if not _warm and name not in OFFLINE:
        warm_up()
    return _compiled[name]


def warm_up() -> None:
    """Compile (or load from the on-disk cache) every kernel with the hot-path types."""
    global _warm
    if not numba_enabled():
        return
    k = _compiled
    M, z, y = np.zeros((3, 3)), np.zeros(3), np.zeros(2)
    E = np.zeros((1, 2))
    k['lti_limits'](M, E, z, y, 1, np.zeros(2), 1.0, 1.0, np.zeros(2))
    k['all_finite'](y)
    k['checked_lti_limits'](M, E, z, y, 1, np.zeros(2), 1.0, 1.0, np.zeros(2), np.zeros(2))
    y.flags.writeable = False                 # a view of message bytes is read-only: its
    k['all_finite'](y)                        # own specialisation, compiled here too
    k['checked_lti_limits'](M, E, z, y, 1, np.zeros(2), 1.0, 1.0, np.zeros(2), np.zeros(2))
    frame = bytes(12) + np.zeros(2).tobytes()
    k['frame_lti_limits'](frame, np.frombuffer(frame, np.uint8).copy(), 12, 0, M, E, z, 1,
                          np.zeros(2), 1.0, 1.0, np.zeros(2), np.zeros(2))
    k['plant_step'](np.zeros((2, 4)), np.zeros(4), np.zeros(2), np.zeros(1), np.zeros(1),
                    1, 1.0, 1.0)
    k['matvec2'](M, z, M, z, z.copy())
    _warm = True
