"""Model reduction of the vehicle model (thesis Chapter 8).

All methods work on :class:`~rail_core.statespace.NamedStateSpace` in continuous time and
keep the names of inputs ``u``, disturbances ``w`` and outputs ``y``.

====================================== ==================================================
:mod:`~rail_core.reduction.modal`      :func:`reduce_tailored`, the tailored modal
                                       algorithm of Section 8.3.2 (Figure 8.2), versions
                                       a and b
:mod:`~rail_core.reduction.balanced`   one square-root balancing core (Sections
                                       8.1.4-8.1.5) for :func:`reduce_bt` (balanced
                                       truncation, SLICOT ``AB09AD``, Matlab ``balred``),
                                       :func:`reduce_fwbt` (frequency-weighted, Enns,
                                       SLICOT ``fwbred``, Section 8.3.3) and
                                       :func:`balanced_residualization` (balanced
                                       singular perturbation approximation, DC exact)
:mod:`~rail_core.reduction.weights`    :func:`thesis_weights` (H_C,z on accelerations,
                                       H_bp of eq. 8.15 on deflections),
                                       :func:`bandpass_weight`,
                                       :func:`default_output_weights`
:mod:`~rail_core.reduction.comparison` :func:`compare_reductions` (comfort-weighted
                                       errors over 1-40 Hz, Sections 8.2/8.4) and
                                       :func:`plot_bode_overlays` (Figures 8.5-8.15)
:mod:`~rail_core.reduction.common`     :class:`ReductionReport`,
                                       :func:`split_slow_modes`, input checks, assembly
====================================== ==================================================

The tailored algorithm: diagonalise (eq. 8.7-8.10), drop modes above ``f_max_hz``, drop
near-unobservable modes (normalised column sums of ``|C|``), drop near-uncontrollable
modes (normalised row sums of ``|B|``, version a, or the set rule eq. 8.13, version b),
then return to a real block-diagonal form.  The transfer function of the result is the
sum of the kept modal terms, eq. 8.14 / C.8.

Unstable and near-zero modes (integrators, rigid-body modes, the wheelset rotations of
Section 8.3.1) are split off with an ordered real Schur form and a Sylvester equation
before balanced truncation, and kept unreduced (``unstable='keep'``, what ``balred`` and
``fwbred`` do) or removed (``unstable='drop'``, what the thesis does by hand before
calling them, Section 8.3.3).  The tailored algorithm by default passes them through its
own criteria (``unstable='criteria'``: "they disappear automatically since they are
unobservable", Section 8.3.2).

Notes
-----
Truncation does not preserve the DC gain (Section 8.3.1, "State Removal": the thesis
deliberately does not compensate).  ``reduce_tailored(..., dc_match=True)`` adds the
static contribution of the dropped stable modes to ``D``/``M`` (modal residualisation);
:func:`balanced_residualization` residualises the weak balanced states.
"""
from __future__ import annotations

from rail_core.reduction.balanced import balanced_residualization, reduce_bt, reduce_fwbt
from rail_core.reduction.common import ReductionReport, split_slow_modes
from rail_core.reduction.comparison import ComparisonTable, compare_reductions, plot_bode_overlays
from rail_core.reduction.modal import reduce_tailored
from rail_core.reduction.weights import (BANDPASS_W1, BANDPASS_W2, DEFLECTION_WEIGHT_K,
                                         bandpass_weight, default_output_weights,
                                         thesis_weights)

__all__ = ['ReductionReport', 'reduce_tailored', 'reduce_bt', 'reduce_fwbt',
           'balanced_residualization', 'thesis_weights', 'bandpass_weight',
           'split_slow_modes', 'compare_reductions', 'ComparisonTable', 'plot_bode_overlays',
           'DEFLECTION_WEIGHT_K', 'BANDPASS_W1', 'BANDPASS_W2', 'default_output_weights']
