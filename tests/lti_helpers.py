"""Comparison of LTI frequency responses at the precision their computation allows.

A response ``G(s) = C (sI - A)^-1 B + D`` is computed with a linear solve whose relative
error is about ``eps * cond(sI - A)``, large for a stiff model with states of mixed units.
An entry that is zero in exact arithmetic then comes out as roundoff of the size of its
output's other terms times that precision, and that roundoff differs between CPUs and
BLAS builds, so one tolerance for all outputs (of mixed units), or one far below
``eps * cond``, is not a test of the model.  :func:`assert_lti_close` compares per output, with a tolerance derived from
the conditioning and the size of the terms.

Import from a test module with::

    sys.path.insert(0, str(Path(__file__).parent))
    from lti_helpers import assert_lti_close  # noqa: E402
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

EPS = np.finfo(float).eps


def solve_precision(A, s) -> np.ndarray:
    """``eps * cond(s_k I - A)`` per frequency ``s_k``: the relative precision of a solve.

    ``A`` may be a sequence of state matrices; the worst conditioned counts.
    """
    mats = [A] if isinstance(A, np.ndarray) else list(A)
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    cond = np.array([max(np.linalg.cond(sk * np.eye(a.shape[0]) - a) for a in mats) for sk in s])
    return EPS * cond


def assert_lti_close(G1, G2, A, s, *, terms=None, factor: float = 100.0,
                     output_names: Sequence[str] | None = None) -> None:
    """Assert two frequency responses of one system agree to within roundoff, per output.

    Parameters
    ----------
    G1, G2 : complex arrays, shape (n_f, n_outputs, n_inputs)
        The responses at the frequencies ``s``.
    A : array (n, n) or sequence of arrays
        State matrix of the model(s) whose solves produced ``G1`` and ``G2``.
    s : complex array, shape (n_f,)
        Laplace variable of each frequency (``2j pi f``).
    terms : array, shape (n_f, n_outputs, n_inputs), optional
        Magnitudes of the terms summed into the responses (e.g. ``|G_a| + |G_b|`` when a
        response is built as ``G_a + G_b``); default ``max(|G1|, |G2|)``.
    factor : float
        Multiple of the roundoff estimate allowed.
    output_names : sequence of str, optional
        Names for the failure message.

    Notes
    -----
    For output ``i`` at frequency ``s_k`` the tolerance is
    ``factor * eps * cond(s_k I - A) * max_{k', j} terms[k', i, j]``: the precision of the
    solve times the largest term of that output over all inputs and frequencies.
    """
    G1, G2 = np.asarray(G1), np.asarray(G2)
    if G1.shape != G2.shape or G1.ndim != 3:
        raise ValueError(f'responses must have one shape (n_f, n_out, n_in), got {G1.shape} '
                         f'and {G2.shape}')
    size = (np.maximum(np.abs(G1), np.abs(G2)) if terms is None else np.asarray(terms, float))
    prec = solve_precision(A, s)
    tol = factor * prec[:, None, None] * size.max(axis=(0, 2), keepdims=True)
    err = np.abs(G1 - G2)
    bad = err > tol
    if bad.any():
        ratio = np.zeros(err.shape)
        np.divide(err, np.broadcast_to(tol, err.shape), out=ratio,
                  where=np.broadcast_to(tol > 0, err.shape))
        ratio[bad & (tol == 0)] = np.inf
        k, i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        name = output_names[i] if output_names is not None else f'output {i}'
        raise AssertionError(
            f'{int(bad.sum())} of {bad.size} entries differ beyond roundoff; worst: {name}, '
            f'input {j}, s = {complex(np.atleast_1d(s)[k]):.4g}: |G1 - G2| = {err[k, i, j]:.3g} '
            f'> tol {tol[k, i, 0]:.3g} (eps cond = {prec[k]:.3g}, factor {factor:g})')
