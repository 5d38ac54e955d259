"""
PNG plots of simulated runs (matplotlib Figure objects rendered by Agg: no pyplot, no display).

:func:`plot_errors` reproduces the paper's Figures 2-5: tr(I - R_e) and |Omega~| over the
whole run and zoomed after 260 s, each on a linear axis (as in the paper) and a log axis
(readable over the many decades of the exponential convergence).  The other functions draw
the comparison of internal models, the Monte-Carlo settling-time histogram and the escape
from the unstable equilibria.
"""

from pathlib import Path
from typing import Mapping, Optional, Sequence

from matplotlib.figure import Figure
import numpy as np

#: Axis labels of the metrics of :mod:`.closed_loop`.
LABELS = {
    'attitude_error': r'$\mathrm{tr}(I - R_e)$',
    'rate_error': r'$|\tilde\Omega|$ (rad/s)',
    'internal_model_error': r'$|w - \delta|$',
}
TITLES = {
    'attitude_error': 'attitude error',
    'rate_error': 'velocity error',
    'internal_model_error': 'internal-model error',
}
COLORS = {'attitude_error': 'C0', 'rate_error': 'C1', 'internal_model_error': 'C2'}
_FLOOR = 1e-16


def _positive(v: np.ndarray) -> np.ndarray:
    """Clip to a tiny positive floor so a log axis can show exact zeros."""
    return np.maximum(np.asarray(v, dtype=float), _FLOOR)


def _panel_keys(metrics: Mapping[str, Optional[np.ndarray]]) -> list[str]:
    return [k for k in ('attitude_error', 'rate_error', 'internal_model_error')
            if metrics.get(k) is not None]


def _errors_figure(t: np.ndarray, metrics: Mapping[str, Optional[np.ndarray]],
                   keys: Sequence[str], title: str, labels: Mapping[str, str],
                   titles: Mapping[str, str]) -> Figure:
    fig = Figure(figsize=(11, 2.7 * len(keys) + 0.8))
    axes = fig.subplots(len(keys), 2, sharex=True, squeeze=False)
    for row, key in enumerate(keys):
        v = np.asarray(metrics[key], dtype=float).reshape(len(t), -1)
        lin, log = axes[row]
        color = COLORS.get(key, f'C{row}')
        lin.plot(t, v, lw=0.8, color=color)
        log.semilogy(t, _positive(v), lw=0.8, color=color)
        lin.set_ylabel(labels.get(key, key))
        lin.set_title(f'{titles.get(key, key)} (linear)', fontsize=10)
        log.set_title(f'{titles.get(key, key)} (log scale)', fontsize=10)
        for ax in (lin, log):
            ax.grid(True, which='major', alpha=0.4)
            ax.set_xlim(t[0], t[-1])
    for ax in axes[-1]:
        ax.set_xlabel('time t (s)')
    fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    return fig


def plot_errors(t: np.ndarray, metrics: Mapping[str, Optional[np.ndarray]], out_dir: Path,
                prefix: str, zoom_after: float = 260.0, title: Optional[str] = None,
                attitude_label: Optional[str] = None) -> list[Path]:
    """
    Plot the error metrics of a run (the paper's Figures 2-5); return the PNG paths.

    Writes ``{prefix}_errors.png`` (whole run) and, when the run lasts longer than
    `zoom_after` seconds, ``{prefix}_errors_zoom.png`` (t >= zoom_after, as the paper's
    zoomed figures).  Rows: tr(I - R_e), |Omega~| and |w - delta| where defined (None
    metrics are skipped); columns: linear and log axes.  A batched metric (T, B) draws one
    line per trajectory.  attitude_label replaces the attitude axis label (e.g. |log E_r|
    on groups other than SO(3), whose panels are then titled 'relative pose error').
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = np.asarray(t, dtype=float)
    keys = _panel_keys(metrics)
    labels, titles = dict(LABELS), dict(TITLES)
    if attitude_label:
        labels['attitude_error'] = attitude_label
        titles['attitude_error'] = 'relative pose error'
    title = title or prefix
    paths = []
    fig = _errors_figure(t, metrics, keys, title, labels, titles)
    path = out_dir / f'{prefix}_errors.png'
    fig.savefig(path, dpi=110)
    paths.append(path)
    mask = t >= zoom_after
    if zoom_after > t[0] and np.count_nonzero(mask) >= 2:
        zoomed = {k: np.asarray(metrics[k])[mask] for k in keys}
        fig = _errors_figure(t[mask], zoomed, keys, f'{title}, after {zoom_after:g} s', labels,
                             titles)
        path = out_dir / f'{prefix}_errors_zoom.png'
        fig.savefig(path, dpi=110)
        paths.append(path)
    return paths


def plot_compare(curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 steady: Mapping[str, float], path: Path, title: str,
                 window: float = 50.0) -> Path:
    """
    Overlay attitude-error curves of several regulators and bar their steady-state error.

    curves: label -> (t, attitude_error); steady: label -> max of the error over the last
    `window` seconds.
    """
    path = Path(path)
    fig = Figure(figsize=(12, 4.2))
    ax, bar = fig.subplots(1, 2, gridspec_kw={'width_ratios': [2.2, 1]})
    for i, (label, (t, err)) in enumerate(curves.items()):
        ax.semilogy(t, _positive(err), lw=0.8, color=f'C{i}', label=label)
    t_end = max(float(c[0][-1]) for c in curves.values())
    ax.axvspan(t_end - window, t_end, color='0.85', zorder=0,
               label=f'steady-state window (last {window:g} s)')
    ax.set_xlabel('time t (s)')
    ax.set_ylabel(LABELS['attitude_error'])
    ax.set_title('attitude error, log scale', fontsize=10)
    ax.grid(True, alpha=0.4)
    ax.legend(fontsize=8, loc='lower left')
    labels = list(steady)
    values = [max(float(steady[k]), _FLOOR) for k in labels]
    bars = bar.bar(range(len(labels)), values, color=[f'C{i}' for i in range(len(labels))])
    bar.set_yscale('log')
    bar.set_ylim(10.0 ** (np.floor(np.log10(min(values))) - 1),
                 10.0 ** (np.ceil(np.log10(max(values))) + 0.3))
    bar.set_xticks(range(len(labels)))
    bar.set_xticklabels([lab.split(' (')[0].replace(' ', '\n', 1) for lab in labels],
                        fontsize=8)
    for rect, v in zip(bars, values):
        bar.annotate(f'{v:.1e}', (rect.get_x() + rect.get_width() / 2, v),
                     ha='center', va='bottom', fontsize=8)
    bar.set_ylabel('max ' + LABELS['attitude_error'] + f', last {window:g} s')
    bar.set_title('steady-state attitude error', fontsize=10)
    bar.grid(True, axis='y', alpha=0.4)
    fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_settling_histogram(settling: np.ndarray, path: Path, title: str,
                            threshold: float, duration: float,
                            t: Optional[np.ndarray] = None,
                            attitude_error: Optional[np.ndarray] = None) -> Path:
    """
    Histogram of Monte-Carlo settling times (s), with the error envelope if given.

    settling: (N,) first time after which tr(I - R_e) stays below `threshold` (NaN: not
    settled, counted in the title).  With t (T,) and attitude_error (T, N) a left panel
    shows the median, the 5-95 % band and the min-max range of tr(I - R_e) over the N runs.
    """
    path = Path(path)
    settling = np.asarray(settling, dtype=float)
    ok = settling[np.isfinite(settling)]
    envelope = t is not None and attitude_error is not None
    fig = Figure(figsize=(12.5 if envelope else 7.5, 4.4))
    if envelope:
        env, ax = fig.subplots(1, 2, gridspec_kw={'width_ratios': [1.3, 1]})
        err = _positive(np.asarray(attitude_error).reshape(len(t), -1))
        lo, p5, med, p95, hi = np.percentile(err, [0, 5, 50, 95, 100], axis=1)
        env.fill_between(t, lo, hi, color='C0', alpha=0.15, lw=0, label='min-max')
        env.fill_between(t, p5, p95, color='C0', alpha=0.35, lw=0, label='5-95 %')
        env.semilogy(t, med, color='C0', lw=1.0, label='median')
        env.axhline(threshold, color='C3', ls='--', lw=0.9, label=f'threshold {threshold:g}')
        env.set_xlim(t[0], t[-1])
        env.set_xlabel('time t (s)')
        env.set_ylabel(LABELS['attitude_error'])
        env.set_title(f'attitude error over the {err.shape[1]} runs', fontsize=10)
        env.grid(True, alpha=0.4)
        env.legend(fontsize=8, loc='lower left')
    else:
        ax = fig.subplots()
    if ok.size:
        span = float(ok.max() - ok.min())
        pad = max(0.1 * span, 1.0)
        lo_x, hi_x = max(0.0, float(ok.min()) - pad), min(duration, float(ok.max()) + pad)
        if hi_x <= lo_x:
            hi_x = lo_x + 1.0
        ax.hist(ok, bins=np.linspace(lo_x, hi_x, 41), color='C0')
        ax.axvline(np.median(ok), color='C3', lw=1.2,
                   label=f'median {np.median(ok):.1f} s')
        ax.set_xlim(lo_x, hi_x)
        ax.legend(fontsize=9)
    else:
        ax.set_xlim(0, duration)
    ax.set_xlabel(f'settling time (s): tr(I - R_e) < {threshold:g} from then on')
    ax.set_ylabel('number of initial attitudes')
    n_bad = settling.size - ok.size
    ax.set_title(f'{ok.size} of {settling.size} settled within {duration:g} s'
                 + (f' ({n_bad} did not)' if n_bad else ''), fontsize=10)
    ax.grid(True, alpha=0.4)
    fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_equilibria(t: np.ndarray, distance: np.ndarray, attitude_error: np.ndarray,
                    labels: Sequence[str], path: Path, title: str,
                    leave_angle: float) -> Path:
    """
    Escape from the unstable equilibria: distance to R_ej* and tr(I - R_e) against time.

    distance, attitude_error: (T, B) with B = len(labels) trajectories (one color per
    distinct label).
    """
    path = Path(path)
    fig = Figure(figsize=(12, 4.2))
    ax, ax2 = fig.subplots(1, 2, sharex=True)
    colors = {lab: f'C{i}' for i, lab in enumerate(dict.fromkeys(labels))}
    seen = set()
    for b, lab in enumerate(labels):
        kw = {'color': colors[lab], 'lw': 0.8, 'alpha': 0.8}
        if lab not in seen:
            kw['label'] = lab
            seen.add(lab)
        ax.semilogy(t, _positive(distance[:, b]), **kw)
        ax2.semilogy(t, _positive(attitude_error[:, b]), **kw)
    ax.axhline(leave_angle, color='k', ls='--', lw=0.8, label=f'left: {leave_angle:g} rad')
    ax.set_ylabel(r'angle of $R_{ej}^{*\top} R_e$ (rad)')
    ax.set_title('distance from the equilibrium', fontsize=10)
    ax2.set_ylabel(LABELS['attitude_error'])
    ax2.set_title('attitude error (0 = regulated)', fontsize=10)
    for a in (ax, ax2):
        a.set_xlabel('time t (s)')
        a.grid(True, alpha=0.4)
    ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
