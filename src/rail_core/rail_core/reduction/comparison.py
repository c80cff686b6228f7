"""Evaluation of reduced models (thesis Sections 8.2 and 8.4).

- :func:`compare_reductions` -- comfort-weighted relative errors over 1-40 Hz per channel
  and in-band H-infinity errors, one row per reduced model, as a :class:`ComparisonTable`
  (Markdown, CSV, JSON);
- :func:`plot_bode_overlays` -- Bode overlays of the full and the reduced models like
  Figures 8.5-8.15, drawn by :mod:`rail_core.plotting`.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from rail_core.plotting import bode_panels, figure
from rail_core.reduction.common import _check_model
from rail_core.reduction.weights import _is_acc, _output_weight_response
from rail_core.report import format_table
from rail_core.statespace import NamedStateSpace

__all__ = ['ComparisonTable', 'compare_reductions', 'plot_bode_overlays']

#: The evaluation band of Section 8.2 (Hz), shaded in the Bode overlays.
EVALUATION_BAND_HZ = (1.0, 40.0)


@dataclasses.dataclass
class ComparisonTable:
    """Rows of :func:`compare_reductions` with Markdown / CSV / JSON writers."""

    headers: list
    rows: list
    definitions: dict
    notes: list

    def as_lists(self) -> list[list]:
        return [[r.get(h) for h in self.headers] for r in self.rows]

    def to_markdown(self) -> str:
        text = format_table(self.headers, self.as_lists(), floatfmt='.4g')
        defs = '\n'.join(f'- `{k}`: {v}' for k, v in self.definitions.items())
        extra = ''.join(f'\n- note: {n}' for n in self.notes)
        return text + '\n\n' + defs + extra + '\n'

    def to_csv(self) -> str:
        buf = io.StringIO()
        wr = csv.writer(buf, lineterminator='\n')
        wr.writerow(self.headers)
        for row in self.as_lists():
            wr.writerow(['' if v is None else v for v in row])
        return buf.getvalue()

    def to_dict(self) -> dict:
        return {'headers': self.headers, 'rows': self.rows, 'definitions': self.definitions,
                'notes': self.notes}


def _unpack(value):
    if isinstance(value, tuple) and len(value) == 2 and isinstance(value[0], NamedStateSpace):
        return value
    if isinstance(value, NamedStateSpace):
        return value, None
    raise TypeError('reduced_models values must be NamedStateSpace or (model, report), got '
                    f'{type(value).__name__}')


def _channel_errors(G, Gr, W):
    """Per-channel relative weighted L2 error over the grid; zero channels are skipped."""
    num = np.sqrt(np.sum(np.abs(W[:, :, None] * (G - Gr)) ** 2, axis=0))
    den = np.sqrt(np.sum(np.abs(W[:, :, None] * G) ** 2, axis=0))
    ok = den > 1e-12 * max(float(den.max()) if den.size else 0.0, 1e-300)
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = np.where(ok, num / np.where(ok, den, 1.0), np.nan)
    return rel, ok


def _hinf_rel(G, Gr, W):
    if G.shape[1] == 0 or G.shape[2] == 0:
        return None
    E = W[:, :, None] * (G - Gr)
    R = W[:, :, None] * G
    se = np.linalg.svd(E, compute_uv=False)[:, 0].max()
    sr = np.linalg.svd(R, compute_uv=False)[:, 0].max()
    return float(se / sr) if sr > 0 else None


def _check_band(f_band, n_freq) -> tuple[float, float]:
    lo, hi = (float(f_band[0]), float(f_band[1]))
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f'f_band must be (low, high) with 0 < low < high, got {f_band!r}')
    if isinstance(n_freq, bool) or not isinstance(n_freq, (int, np.integer)) or n_freq < 2:
        raise ValueError(f'n_freq must be an integer >= 2, got {n_freq!r}')
    return lo, hi


def _compare_one(full, red, rep, key, f, W, Gu, Gw) -> dict[str, Any]:
    """One row of the comparison table."""
    if (red.output_names != full.output_names or red.input_names != full.input_names
            or red.disturbance_names != full.disturbance_names):
        raise ValueError(f'reduced model {key!r} has different signal names than the '
                         'full model')
    method, _, order = str(key).partition('/')
    row: dict[str, Any] = {'method': method, 'order': order or None,
                           'n_states': red.n_states,
                           'stable': bool(red.n_states == 0 or red.is_stable())}
    for tag, G in (('u', Gu), ('w', Gw)):
        if G.shape[2] == 0:
            row.update({f'err_{tag}_worst': None, f'err_{tag}_median': None,
                        f'hinf_rel_{tag}': None})
            continue
        Gr = red.freqresp(f, inputs=tag)
        rel, ok = _channel_errors(G, Gr, W)
        vals = rel[ok]
        row[f'err_{tag}_worst'] = float(np.max(vals)) if vals.size else None
        row[f'err_{tag}_median'] = float(np.median(vals)) if vals.size else None
        row[f'hinf_rel_{tag}'] = _hinf_rel(G, Gr, W)
    rt = rep.runtime_s if rep is not None else red.meta.get('reduction', {}).get('runtime_s')
    row['runtime_s'] = None if rt is None else float(rt)
    return row


def compare_reductions(full: NamedStateSpace, reduced_models: Mapping[str, Any],
                       f_band: tuple[float, float] = EVALUATION_BAND_HZ, n_freq: int = 200,
                       weight_outputs: bool = True,
                       progress: Callable[[str], None] | None = None,
                       mapper: Callable | None = None) -> ComparisonTable:
    """Accuracy of reduced models against the full one over ``f_band`` (Section 8.2).

    On a log-spaced grid ``f_1..f_K`` in ``f_band`` and per channel ``(i, j)``:
    ``e_ij = ||W_i (G_ij - Gr_ij)||_2 / ||W_i G_ij||_2`` (sums over the grid), with
    ``W_i`` = H_C,z for acceleration outputs and H_bp (eq. 8.15) for deflections
    (``weight_outputs=False``: 1).  Reported per model: worst and median ``e_ij`` over the
    u->y channels and the w->y channels (zero channels skipped), the relative in-band
    H-infinity error ``max_f sigma_max(W (G - Gr)) / max_f sigma_max(W G)`` for u and w,
    stability, order and reduction runtime.

    Parameters
    ----------
    full : NamedStateSpace
    reduced_models : mapping name -> NamedStateSpace or (NamedStateSpace, ReductionReport)
        Names like ``'tailored-a/21'``; the part before ``/`` becomes the ``method``
        column and after it the ``order`` column.
    f_band : (float, float)
        Frequency band in Hz.
    n_freq : int
        Number of grid points.
    weight_outputs : bool
    progress : callable, optional
        Called with a message per model.
    mapper : callable, optional
        ``mapper(fn, arg_tuples, labels) -> [fn(*a) for a in arg_tuples]``, in order: how
        the rows are computed (e.g. on a cluster: ``rail reduce --compare --workers``);
        default: one after the other here.  The rows are the same either way.
    """
    _check_model(full, 'full')
    lo, hi = _check_band(f_band, n_freq)
    f = np.logspace(np.log10(lo), np.log10(hi), int(n_freq))
    W = (_output_weight_response(full, f) if weight_outputs
         else np.ones((f.size, full.n_outputs), complex))
    Gu = full.freqresp(f, inputs='u')
    Gw = full.freqresp(f, inputs='w')
    jobs, labels = [], []
    for key, value in reduced_models.items():
        red, rep = _unpack(value)
        jobs.append((full, red, rep, key, f, W, Gu, Gw))
        labels.append(f'comparing {key} ({red.n_states} states)')
    if mapper is None:
        rows = []
        for job, label in zip(jobs, labels):
            if progress:
                progress(label)
            rows.append(_compare_one(*job))
    else:
        rows = list(mapper(_compare_one, jobs, labels))
    headers = ['method', 'order', 'n_states', 'stable', 'err_u_worst', 'err_u_median',
               'err_w_worst', 'err_w_median', 'hinf_rel_u', 'hinf_rel_w', 'runtime_s']
    wdesc = ('W = H_C,z on accelerations, H_bp (eq. 8.15) on deflections' if weight_outputs
             else 'W = 1')
    definitions = {
        'err_*': f'per channel ||W (G - Gr)||_2 / ||W G||_2 over {n_freq} log-spaced points '
                 f'in {lo:g}-{hi:g} Hz ({wdesc}); worst / median over the u->y (w->y) '
                 'channels',
        'hinf_rel_*': 'max_f sigma_max(W (G - Gr)) / max_f sigma_max(W G) on the same grid',
        'runtime_s': 'wall-clock time of the reduction',
    }
    return ComparisonTable(headers, rows, definitions, [])


# ====================================================================== plots
def _default_channels(model: NamedStateSpace) -> list[tuple[str, str]]:
    """The channels of thesis Figures 8.5-8.15 when the names exist, else a generic pick."""
    want = [('act_front_right', 'acc_front_right'), ('act_front_right', 'defl_front_right'),
            ('act_rear_right', 'acc_rear_right'), ('act_rear_right', 'defl_rear_right')]
    out = [(i, o) for i, o in want if i in model.input_names and o in model.output_names]
    if 'acc_front_right' in model.output_names:
        for d in ('lat', 'vert', 'roll'):
            for kind in ('pos', 'acc'):
                nm = f'ws1_{d}_{kind}'
                if nm in model.disturbance_names:
                    out.append((nm, 'acc_front_right'))
                    break
    if not out:
        if model.n_inputs:
            out.append((model.input_names[0], model.output_names[0]))
            if model.n_outputs > 1:
                out.append((model.input_names[0], model.output_names[-1]))
        if model.n_disturbances:
            out.append((model.disturbance_names[0], model.output_names[0]))
    return out


def plot_bode_overlays(full: NamedStateSpace, models: Mapping[str, Any], out_dir,
                       channels: Sequence[tuple[str, str]] | None = None,
                       f_range: tuple[float, float] = (0.3, 100.0), n_freq: int = 400,
                       weight_outputs: bool = True, prefix: str = 'bode') -> list[Path]:
    """Bode overlays of full and reduced models, one PNG per channel (Figures 8.5-8.15).

    ``channels`` are ``(input_or_disturbance_name, output_name)``; acceleration outputs
    are multiplied by the comfort filter H_C,z when ``weight_outputs`` (Section 8.2), the
    1-40 Hz evaluation band is shaded.  Files ``<prefix>_<nn>_<src>_to_<dst>.png`` in
    ``out_dir``.
    """
    _check_model(full, 'full')
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    f = np.logspace(np.log10(f_range[0]), np.log10(f_range[1]), n_freq)
    W = _output_weight_response(full, f) if weight_outputs else None
    chans = list(channels) if channels is not None else _default_channels(full)
    all_models = {'full': (full, None)}
    all_models.update({k: _unpack(v) for k, v in models.items()})
    resp: dict = {}
    paths = []
    for ci, (src, dst) in enumerate(chans):
        kind = 'u' if src in full.input_names else 'w'
        j = (full.input_index(src) if kind == 'u' else full.disturbance_index(src))[0]
        i = full.output_index(dst)[0]
        weighted = W is not None and _is_acc(dst, full.output_units[i])
        wgt = W[:, i] if weighted else 1.0
        curves = []
        for name, (mdl, _rep) in all_models.items():
            if (name, kind) not in resp:
                resp[name, kind] = mdl.freqresp(f, inputs=kind)
            h = resp[name, kind][:, i, j] * wgt
            if name == 'full':
                curves.append((name, h, dict(lw=2.5, color='k')))
            else:
                curves.append((f'{name} ({mdl.n_states} states)', h, dict(lw=1.2)))
        src_unit = full.input_units[j] if kind == 'u' else full.disturbance_units[j]
        panels = bode_panels(
            f, curves, band=EVALUATION_BAND_HZ,
            title=f'{src} -> {dst}{" (comfort weighted)" if weighted else ""}',
            magnitude_label=f'|G| ({full.output_units[i] or "-"} / {src_unit or "-"})')
        paths.append(figure(out_dir / f'{prefix}_{ci + 1:02d}_{src}_to_{dst}.png', panels,
                            sharex=True))
    return paths
