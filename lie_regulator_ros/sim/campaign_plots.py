"""
Robustness-map figures of a campaign (matplotlib Figure objects rendered by Agg).

:func:`plot_robustness_map` draws, over two swept parameters x and y, three maps: the
converged fraction, the median settling time of the converged trajectories and the median
of max tr(I - R_e) over the last window (log colour: it shows how far from converging the
others are, where the first two maps are empty).  Each cell pools every trajectory with
that (x, y), whatever the other parameters.  Below, one row per other parameter draws the
same three quantities as a line over that parameter (pooled over everything else), so a
map never hides what the parameters off its axes do.  A grid parameter is drawn on a
categorical axis (one column per value), a randomly drawn one on a numeric axis (the lines
bin it into at most :data:`BINS` equal-width bins).  A diverged trajectory (NaN metrics)
counts as tr(I - R_e) = 4, the largest value.
"""

from pathlib import Path
from typing import Mapping, Sequence

from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
import numpy as np

#: Bins of a randomly drawn parameter in the line panels.
BINS = 8
#: A categorical axis has at most this many values.
MAX_CATEGORIES = 15
_ERR_FLOOR = 1e-12
_WORST = 4.0


def _categorical(values: np.ndarray) -> bool:
    return len(np.unique(values)) <= MAX_CATEGORIES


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


def _binned(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (bin centre per trajectory, centres) of a numeric parameter."""
    if _categorical(values):
        centres = np.unique(values)
        return values, centres
    edges = np.linspace(values.min(), values.max(), BINS + 1)
    idx = np.clip(np.searchsorted(edges, values, side='right') - 1, 0, BINS - 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return centres[idx], centres


def plot_robustness_map(data: Mapping[str, np.ndarray], x: str, y: str,
                        others: Sequence[str], path: Path, title: str,
                        threshold: float) -> Path:
    """
    Draw the robustness map over (x, y) with a line per other parameter; return the path.

    data: the trajectories table's columns (at least x, y, others, 'converged',
    'settling_time_s', 'max_attitude_error_window').
    """
    converged = np.asarray(data['converged'], dtype=float)
    settling = np.asarray(data['settling_time_s'], dtype=float)
    error = np.asarray(data['max_attitude_error_window'], dtype=float)
    error = np.where(np.isfinite(error), error, _WORST)
    rows = 1 + len(others)
    fig = Figure(figsize=(15, 4.2 + 2.9 * len(others)))
    heights = [1.45] + [1.0] * len(others)
    axes = fig.subplots(rows, 3, squeeze=False, gridspec_kw={'height_ratios': heights})
    xs, ys = np.asarray(data[x], dtype=float), np.asarray(data[y], dtype=float)
    unique, index = _groups([xs, ys])
    frac, settle, err = _reduce(index, len(unique), converged, settling, error)
    panels = (
        (frac, 'converged fraction', dict(cmap='viridis', vmin=0.0, vmax=1.0), '{:.2f}'),
        (settle, 'median settling time (s), converged only',
         dict(cmap='magma_r', vmin=np.nanmin(settling) if np.isfinite(settling).any()
              else 0.0, vmax=np.nanmax(settling) if np.isfinite(settling).any() else 1.0),
         '{:.0f}'),
        (err, r'median max $\mathrm{tr}(I - R_e)$ over the last window',
         dict(cmap='cividis', norm=LogNorm(vmin=max(_ERR_FLOOR, min(error.min(), threshold)),
                                           vmax=max(_WORST, error.max()))), '{:.1e}'),
    )
    for ax, (value, label, style, text) in zip(axes[0], panels):
        _map(fig, ax, unique[:, 0], unique[:, 1], value, style, text, x, y)
        ax.set_title(label, fontsize=10)
    for row, other in enumerate(others, start=1):
        centre, centres = _binned(np.asarray(data[other], dtype=float))
        _, idx = _groups([centre])
        f, s, e = _reduce(idx, len(centres), converged, settling, error)
        for ax, value, label in zip(axes[row], (f, s, e),
                                    ('converged fraction', 'median settling time (s)',
                                     r'median max $\mathrm{tr}(I - R_e)$')):
            ax.plot(centres, value, 'o-', color='C0', ms=4)
            ax.set_xlabel(other + ('' if _categorical(np.asarray(data[other]))
                                   else f' (binned, {BINS} bins)'))
            ax.set_ylabel(label, fontsize=9)
            ax.grid(True, alpha=0.4)
        axes[row][0].set_ylim(-0.05, 1.05)
        axes[row][2].set_yscale('log')
        axes[row][2].axhline(threshold, color='C3', lw=0.8, ls='--', label='threshold')
        axes[row][2].legend(fontsize=8, loc='best')
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=90)
    return path


def _map(fig: Figure, ax, xv: np.ndarray, yv: np.ndarray, value: np.ndarray, style: dict,
         text: str, xname: str, yname: str) -> None:
    """Draw one map: cells on categorical axes, square markers on numeric ones."""
    cat_x, cat_y = _categorical(xv), _categorical(yv)
    ux, uy = np.unique(xv), np.unique(yv)
    px = np.searchsorted(ux, xv) if cat_x else xv
    py = np.searchsorted(uy, yv) if cat_y else yv
    shown = np.ma.masked_invalid(value)
    if cat_x and cat_y:
        grid = np.full((len(uy), len(ux)), np.nan)
        grid[py, px] = value
        im = ax.imshow(np.ma.masked_invalid(grid), origin='lower', aspect='auto', **style)
        if len(ux) * len(uy) <= 64:
            for i, j, v in zip(px, py, value):
                if np.isfinite(v):
                    ax.text(i, j, text.format(v), ha='center', va='center', fontsize=7,
                            color='w')
    else:
        ax.scatter(px[shown.mask], py[shown.mask], marker='x', color='0.5', s=30,
                   label='none')
        im = ax.scatter(px, py, c=shown, marker='s', s=90, edgecolors='k', linewidths=0.3,
                        **style)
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
