"""
Robustness-map figures of a campaign (matplotlib Figure objects rendered by Agg).

:func:`plot_robustness_map` draws, over two swept parameters x and y, three maps: the
converged fraction, the median settling time of the converged trajectories and the median
of max tr(I - R_e) over the last window (log colour: it shows how far from converging the
others are, where the first two maps are empty).  Each cell pools every trajectory with
that (x, y), whatever the other parameters.  Below, one row per other parameter draws the
same three quantities as a line over that parameter (pooled over everything else), with
each point's own value as a grey dot, so a map never hides what the parameters off its
axes do.  A grid parameter is drawn on a categorical axis (one column per value), a
randomly drawn one on a numeric axis (its line pools :data:`BINS` equal-width bins).  A
diverged trajectory (NaN metrics) counts as tr(I - R_e) = 4, the largest value.  A panel
with nothing to show (no trajectory converged) says so.
"""

from pathlib import Path
from typing import Mapping, Sequence

from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
import numpy as np

#: Bins of a randomly drawn parameter in the line panels.
BINS = 5
#: A categorical axis has at most this many values.
MAX_CATEGORIES = 15
_ERR_FLOOR = 1e-12
_WORST = 4.0


#: Cells of a categorical map above which the values are not written in the cells.
MAX_LABELS = 30


def _fmt(v: float) -> str:
    return f'{v:.3g}'


def _groups(keys: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Return (unique rows (G, k), group index per trajectory) of the key columns."""
    stacked = np.stack(keys, axis=1)
    unique, index = np.unique(stacked, axis=0, return_inverse=True)
    return unique, index.ravel()


def _reduce(index: np.ndarray, n: int, converged: np.ndarray, settling: np.ndarray,
            error: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per group: converged fraction, median settling (converged only), median error."""
    frac, settle, err = np.empty(n), np.full(n, np.nan), np.empty(n)
    for g in range(n):
        sel = index == g
        frac[g] = converged[sel].mean()
        s = settling[sel]
        s = s[np.isfinite(s)]
        if s.size:
            settle[g] = np.median(s)
        err[g] = np.median(error[sel])
    return frac, settle, err


def _binned(values: np.ndarray, categorical: bool) -> np.ndarray:
    """Return each trajectory's value of a grid parameter, or its bin centre (BINS bins)."""
    if categorical:
        return values
    edges = np.linspace(values.min(), values.max(), BINS + 1)
    idx = np.clip(np.searchsorted(edges, values, side='right') - 1, 0, BINS - 1)
    return (0.5 * (edges[:-1] + edges[1:]))[idx]


def plot_robustness_map(data: Mapping[str, np.ndarray], x: str, y: str,
                        others: Sequence[str], path: Path, title: str, threshold: float,
                        grid: Sequence[str] = ()) -> Path:
    """
    Draw the robustness map over (x, y) with a line per other parameter; return the path.

    data: the trajectories table's columns (at least 'point', x, y, others, 'converged',
    'settling_time_s', 'max_attitude_error_window'); grid: the columns swept on a grid
    (categorical axes; the others are numeric).
    """
    converged = np.asarray(data['converged'], dtype=float)
    settling = np.asarray(data['settling_time_s'], dtype=float)
    error = np.asarray(data['max_attitude_error_window'], dtype=float)
    error = np.where(np.isfinite(error), error, _WORST)
    point = np.asarray(data['point'])
    cat = {c: c in grid and len(np.unique(data[c])) <= MAX_CATEGORIES for c in (x, y, *others)}
    fig = Figure(figsize=(15, 4.4 + 3.0 * len(others)))
    heights = [1.45] + [1.0] * len(others)
    axes = fig.subplots(1 + len(others), 3, squeeze=False,
                        gridspec_kw={'height_ratios': heights})
    xs, ys = np.asarray(data[x], dtype=float), np.asarray(data[y], dtype=float)
    unique, index = _groups([xs, ys])
    frac, settle, err = _reduce(index, len(unique), converged, settling, error)
    finite = settling[np.isfinite(settling)]
    panels = (
        (frac, 'converged fraction', dict(cmap='viridis', vmin=0.0, vmax=1.0), '{:.2f}'),
        (settle, 'median settling time (s), converged only',
         dict(cmap='magma_r', vmin=finite.min() if finite.size else 0.0,
              vmax=finite.max() if finite.size else 1.0), '{:.0f}'),
        (err, r'median max $\mathrm{tr}(I - R_e)$ over the last window',
         dict(cmap='cividis', norm=LogNorm(vmin=max(_ERR_FLOOR, min(error.min(), threshold)),
                                           vmax=max(_WORST, error.max()))), '{:.2g}'),
    )
    none = f'no trajectory converged\n(threshold {threshold:g})'
    for k, (ax, (value, label, style, text)) in enumerate(zip(axes[0], panels)):
        _map(fig, ax, unique[:, 0], unique[:, 1], value, style, text, x, y, cat[x], cat[y])
        ax.set_title(label, fontsize=10)
        if k == 1 and not finite.size:
            _say(ax, none)
    _, per_point = _groups([point])
    n_points = int(per_point.max()) + 1
    pf, ps, pe = _reduce(per_point, n_points, converged, settling, error)
    for row, other in enumerate(others, start=1):
        values = np.asarray(data[other], dtype=float)
        present, idx = _groups([_binned(values, cat[other])])      # the bins holding points
        centres = present[:, 0]
        f, s, e = _reduce(idx, len(centres), converged, settling, error)
        at = np.array([values[per_point == p][0] for p in range(n_points)])
        how = '' if cat[other] else f' ({BINS} bins)'
        for ax, value, dots, label in zip(
                axes[row], (f, s, e), (pf, ps, pe),
                ('converged fraction', 'median settling time (s)',
                 r'median max $\mathrm{tr}(I - R_e)$')):
            ax.plot(at, dots, '.', color='0.6', ms=4, label='per point')
            ax.plot(centres, value, 'o-', color='C0', ms=4, label='pooled' + how)
            ax.set_xlabel(other)
            ax.set_ylabel(label, fontsize=9)
            ax.grid(True, alpha=0.4)
            if cat[other]:
                log = bool(np.all(centres > 0) and centres.max() / centres.min() > 8)
                ax.set_xscale('log' if log else 'linear')
                pad = (centres.max() / centres.min()) ** 0.05 if log else None
                span = 0.05 * (np.ptp(centres) or max(abs(centres.max()), 1.0))
                ax.set_xlim(*((centres.min() / pad, centres.max() * pad) if log else
                              (centres.min() - span, centres.max() + span)))
                ax.set_xticks(centres, [_fmt(v) for v in centres], fontsize=8)
                ax.minorticks_off()
        axes[row][0].set_ylim(-0.05, 1.05)
        if not finite.size:
            _say(axes[row][1], none)
        axes[row][2].set_yscale('log')
        axes[row][2].axhline(threshold, color='C3', lw=0.8, ls='--', label='threshold')
        axes[row][2].legend(fontsize=7, loc='best')
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=90)
    return path


def _say(ax, text: str) -> None:
    """Write a message across an empty panel."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha='center', va='center', fontsize=10,
            color='0.25', bbox=dict(facecolor='w', edgecolor='0.6', alpha=0.9))


def _map(fig: Figure, ax, xv: np.ndarray, yv: np.ndarray, value: np.ndarray, style: dict,
         text: str, xname: str, yname: str, cat_x: bool, cat_y: bool) -> None:
    """Draw one map: cells on categorical axes, square markers on numeric ones."""
    ux, uy = np.unique(xv), np.unique(yv)
    px = np.searchsorted(ux, xv) if cat_x else xv
    py = np.searchsorted(uy, yv) if cat_y else yv
    shown = np.ma.masked_invalid(value)
    if cat_x and cat_y:
        grid = np.full((len(uy), len(ux)), np.nan)
        grid[py, px] = value
        im = ax.imshow(np.ma.masked_invalid(grid), origin='lower', aspect='auto', **style)
        if len(ux) * len(uy) <= MAX_LABELS:
            for i, j, v in zip(px, py, value):
                if np.isfinite(v):
                    ax.text(i, j, text.format(v), ha='center', va='center', fontsize=7,
                            color='w')
    else:
        bad = np.ma.getmaskarray(shown)                   # NaN cells: grey crosses
        ax.scatter(px[bad], py[bad], marker='x', color='0.5', s=30)
        ok = ~bad
        im = ax.scatter(px[ok], py[ok], c=value[ok], marker='s', s=70, edgecolors='k',
                        linewidths=0.3, **style)
        pad = 0.04 * (np.ptp(xv) or 1.0)
        if not cat_x:
            ax.set_xlim(xv.min() - pad, xv.max() + pad)
    ax.set_facecolor('0.85')
    if cat_x:
        ax.set_xticks(range(len(ux)), [_fmt(v) for v in ux], fontsize=8)
    if cat_y:
        ax.set_yticks(range(len(uy)), [_fmt(v) for v in uy], fontsize=8)
    ax.set_xlabel(xname)
    ax.set_ylabel(yname)
    fig.colorbar(im, ax=ax, fraction=0.05, pad=0.02)


def map_file_name(x: str, y: str) -> str:
    """Return the PNG name of the map over (x, y): map_<x>__<y>.png, file-system safe."""
    def safe(s: str) -> str:
        return ''.join(c if c.isalnum() or c in '._-' else '_' for c in s).strip('_')
    return f'map_{safe(x)}__{safe(y)}.png'
