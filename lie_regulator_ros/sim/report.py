"""
Summaries of simulated runs: checkpoints, steady-state maxima, assumption reports, files.

A run's ``summary.json`` (written by ``lie-regulator simulate``) holds the scenario, the
mode, duration and step, the wall time, the metrics at the checkpoints of the paper's
figures (:data:`CHECKPOINT_TIMES`, those within the run), their maxima over the last
50 s (``max_last_50s``) and the reports of Assumptions 1 and 3.  Undefined metrics (the rate
error of a kinematic plant, the internal-model error without the full internal model) are
``null``.  Metrics of a batched run are reduced by their maximum over the batch.
"""

import csv
import json
import math
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence

import numpy as np

from ..config import Scenario
from ..control.assumptions import AssumptionReport, check_assumption1, check_assumption3
from .closed_loop import Trajectory

#: Times (s) of the checkpoints in summary.json (those within the run are reported).
CHECKPOINT_TIMES = (0.0, 10.0, 50.0, 100.0, 200.0, 260.0, 300.0, 400.0)
#: The metric names, in the order of every table.
METRIC_KEYS = ('attitude_error', 'rate_error', 'internal_model_error')
#: Length (s) of the final window of ``max_last_50s``.
STEADY_WINDOW = 50.0


def _scalar(values: Optional[np.ndarray]) -> Optional[float]:
    """Reduce a metric sample (scalar or batch) to its maximum; None if undefined."""
    if values is None:
        return None
    v = float(np.max(values))
    return v if math.isfinite(v) else None


def metric_at(traj: Trajectory, key: str, time: float) -> Optional[float]:
    """Return metric `key` at the recorded sample nearest to `time` (None if undefined)."""
    values = traj.metrics.get(key)
    if values is None:
        return None
    i = int(np.argmin(np.abs(traj.t - time)))
    return _scalar(values[i])


def checkpoints(traj: Trajectory,
                times: Sequence[float] = CHECKPOINT_TIMES) -> list[dict[str, Any]]:
    """
    Metrics at the checkpoint times within the run, one dict per time.

    Each entry is ``{"t", "attitude_error", "rate_error", "internal_model_error"}``, taken at
    the recorded sample nearest to t (record_every > 1 makes that slightly off t).
    """
    t_end = float(traj.t[-1])
    tol = 0.5 * traj.dt
    out = []
    for time in times:
        if time > t_end + tol:
            continue
        entry: dict[str, Any] = {'t': float(time)}
        for key in METRIC_KEYS:
            entry[key] = metric_at(traj, key, time)
        out.append(entry)
    return out


def window_max(traj: Trajectory, window: float = STEADY_WINDOW) -> dict[str, Optional[float]]:
    """Maximum of each metric over the final `window` seconds (the whole run if shorter)."""
    mask = traj.t >= traj.t[-1] - window - 1e-9
    out: dict[str, Optional[float]] = {}
    for key in METRIC_KEYS:
        values = traj.metrics.get(key)
        out[key] = None if values is None else _scalar(values[mask])
    return out


def assumption_reports(scenario: Scenario) -> list[AssumptionReport]:
    """Check Assumption 1 (any group) and, on SO(3), Assumption 3 for the scenario."""
    reg = scenario.regulator
    reports = [check_assumption1(scenario.group, reg.measurements)]
    if scenario.group.name == 'SO3':
        reports.append(check_assumption3(reg.measurements, reg.gains.k_p))
    return reports


def report_dict(report: AssumptionReport) -> dict[str, Any]:
    """JSON-ready form of an AssumptionReport."""
    return {'ok': report.ok, 'message': report.message,
            'eigenvalues': [float(v) for v in report.eigenvalues]}


def summary(scenario: Scenario, traj: Trajectory, duration: float,
            config: Optional[str] = None) -> dict[str, Any]:
    """Build the summary.json content of one run (see the module docstring)."""
    out: dict[str, Any] = {
        'scenario': scenario.name,
        'config': config,
        'group': scenario.group.name,
        'regulator_mode': scenario.regulator.mode,
        'law': scenario.regulator.law,
        'internal_model': scenario.values['regulator']['internal_model'],
        'plant_model': scenario.plant.model,
        'mode': traj.mode,
        'duration': float(duration),
        'dt': float(traj.dt),
        'steps': int(traj.steps),
        'wall_time_s': float(traj.wall_time_s),
        'compile_time_s': float(traj.compile_time_s),
        'metric_definitions': {
            'attitude_error': ('tr(I - R_e), R_e = R^T R_d X_r^-1' if scenario.group.name == 'SO3'
                               else '|log(E_r)|, E_r = X^-1 X_d X_r^-1'),
            'rate_error': '|Omega - Omega^c| (backstepping only, else null)',
            'internal_model_error': '|w - delta| (full internal model only, else null)'},
        'checkpoints': checkpoints(traj),
        'max_last_50s': window_max(traj),
        'final': {key: metric_at(traj, key, float(traj.t[-1])) for key in METRIC_KEYS},
        'assumptions': {r.name: report_dict(r) for r in assumption_reports(scenario)},
    }
    return out


def _json_clean(obj: Any) -> Any:
    """Replace non-finite floats by None and numpy scalars/arrays by Python objects."""
    if isinstance(obj, dict):
        return {str(k): _json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, obj: Any) -> Path:
    """Write `obj` as indented JSON (NaN/Inf as null, numpy types converted)."""
    path = Path(path)
    path.write_text(json.dumps(_json_clean(obj), indent=2, allow_nan=False) + '\n')
    return path


def write_trajectory(out_dir: Path, traj: Trajectory) -> list[Path]:
    """
    Write ``trajectory.npz`` (t, states ``state_*``, metrics ``metric_*``) and ``metrics.csv``.

    The CSV has one row per recorded instant with t and the defined metrics.
    """
    out_dir = Path(out_dir)
    arrays = {'t': traj.t}
    arrays.update({f'state_{k}': v for k, v in traj.states.items()})
    arrays.update({f'metric_{k}': v for k, v in traj.metrics.items() if v is not None})
    npz = out_dir / 'trajectory.npz'
    np.savez_compressed(npz, **arrays)
    keys = [k for k in METRIC_KEYS if traj.metrics.get(k) is not None]
    columns = [traj.t] + [np.max(traj.metrics[k].reshape(len(traj.t), -1), axis=1)
                          for k in keys]
    path = out_dir / 'metrics.csv'
    with path.open('w', newline='') as fh:
        writer = csv.writer(fh)
        writer.writerow(['t'] + keys)
        for row in zip(*columns):
            writer.writerow([f'{v:.10g}' for v in row])
    return [npz, path]


def _fmt(v: Optional[float], width: int = 12) -> str:
    if v is None:
        return '-'.rjust(width)
    if isinstance(v, float) and not math.isfinite(v):
        return 'nan'.rjust(width)
    return f'{v:.3e}'.rjust(width)


def format_table(rows: Iterable[dict[str, Any]], columns: Sequence[tuple[str, str]],
                 first: tuple[str, str]) -> str:
    """
    Plain-text table: `first` = (key, header) of the label column, `columns` the numbers.

    Numbers print as %.3e, None as '-'.
    """
    rows = list(rows)
    label_w = max([len(first[1])] + [len(str(r[first[0]])) for r in rows])
    widths = [max(12, len(h) + 1) for _, h in columns]
    header = ''.join(h.rjust(w) for (_, h), w in zip(columns, widths))
    lines = [first[1].ljust(label_w) + header]
    lines.append('-' * len(lines[0]))
    for r in rows:
        lines.append(str(r[first[0]]).ljust(label_w)
                     + ''.join(_fmt(r.get(k), w) for (k, _), w in zip(columns, widths)))
    return '\n'.join(lines)


def format_checkpoints(entries: Sequence[dict[str, Any]],
                       extra: Optional[dict[str, dict[str, Any]]] = None,
                       attitude_header: str = 'tr(I-R_e)') -> str:
    """Checkpoint table of a summary as plain text; `extra`: label -> metrics rows."""
    rows = [dict(e, label=f'{e["t"]:g}') for e in entries]
    rows += [dict(v, label=k) for k, v in (extra or {}).items()]
    return format_table(rows, [('attitude_error', attitude_header),
                               ('rate_error', '|Omega~|'),
                               ('internal_model_error', '|w-delta|')], ('label', 't (s)'))
