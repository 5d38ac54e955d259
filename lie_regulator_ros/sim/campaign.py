"""
Robustness campaigns: a scenario swept over parameters and initial attitudes, chunked.

An engineer wants to know where a controller stops working before flying it: for which
inertia errors, gains, sensor errors, disturbance torques and control periods it still
converges, how fast, and from which initial attitudes.  A campaign file (YAML, next to a
scenario file; :func:`load_campaign`) names the scenario, the parameters to vary (named
like the params-file keys, ``regulator.k_i``, an element ``plant.inertia[0]`` or, with
``scale: true``, a factor on the scenario's value), for each a grid or a seeded random
distribution, the number of initial attitudes per point, the duration, the mode, the
metrics and a seed.  It is validated like the scenario files: every key, value and
resulting scenario is checked against :data:`~lie_regulator_ros.config.PARAMETERS`, and a
bad one is refused with a message naming it and the allowed range.

Points and trajectories.  The grid parameters are crossed (their Cartesian product); the
random ones are drawn ``random_points`` times and each draw is crossed with the whole
grid, so that every grid value sees the same random draws.  Every point runs the same
``attitudes`` initial attitudes, uniform (Haar) on SO(3): trajectory j starts at the same
R(0) at every point (common random numbers: a difference between points is the
parameters', not the draw's).  A trajectory is exactly what ``lie-regulator simulate``
computes for the point's scenario with ``vehicle_initial_pose`` = R(0): in sampled mode
one :func:`~.closed_loop.simulate` call per trajectory (the compiled whole-trajectory
sampled loop, ``sim.kernels.sampled_run``, which runs one vehicle per call and releases the
GIL), in continuous mode one batched :func:`~.closed_loop.simulate` call per chunk (the
compiled RKMK4 loop, parallel over the chunk's trajectories).

Reproducibility.  Every random number is a function of the campaign seed and indices
only, never of the worker, the chunking or the order of execution: the random parameters
of draw r come from ``default_rng([seed, POINT_STREAM, r])``, the initial attitude of
trajectory j from ``default_rng([seed, ATTITUDE_STREAM, j])`` and the sensor-noise seed of
(point p, trajectory j) from ``SeedSequence([seed, NOISE_STREAM, p, j])``.  These seeds
are finer than a (point, chunk) seed so that the table is the same bit for bit whatever
the chunk size, and the kernels compute each trajectory on its own (no reduction over a
batch), so it is also the same whichever process, thread count or cluster ran it
(test/sim/test_campaign.py).

Execution.  The work is cut into tasks of at most ``chunk`` trajectories of one point
(:class:`Task`, plain data: it pickles to a Dask worker).  :func:`run_campaign` runs them
on a ``dask.distributed`` client (a ``LocalCluster`` on 127.0.0.1 over all cores by
default, :func:`local_cluster`, or an existing scheduler) or in this process
(``client=None``).  The driver writes each finished task as a Parquet part under
``parts/`` (written to a temporary name and renamed, so a killed run leaves no partial
part); a rerun into the same directory reads which (point, trajectory) ranges are done and
submits only the rest.  ``campaign.json`` stores the campaign's fingerprint (a hash of
the campaign and the scenario's resolved values), and a run refuses a directory that holds
another campaign.  When every part is there, :func:`finish` merges them into
``trajectories.parquet`` (one row per trajectory, sorted by point and trajectory) and
``points.parquet`` / ``points.csv`` (a summary per point).

Metrics of a trajectory (recorded every ``metrics.record_period`` s): converged when the
maximum of tr(I - R_e) over the last ``metrics.window`` s is below
``metrics.threshold`` (NaN counts as not converged); its settling time is the first
recorded time after which tr(I - R_e) stays below the threshold
(:func:`~.experiments.settling_times`; NaN when not converged); the maxima of tr(I - R_e)
and |Omega - Omega^c| over the last window; the final tr(I - R_e) and |w - delta|.
"""

from concurrent.futures import ThreadPoolExecutor
import copy
import dataclasses
from dataclasses import dataclass, field
import hashlib
import itertools
import json
import math
import os
from pathlib import Path
import re
import shutil
import time
from typing import Any, Callable, Iterable, Optional, Sequence

import numba
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from scipy.spatial.transform import Rotation

from ..config import build_input_limits, build_scenario, check_value, load_scenario
from ..config import PARAMETERS, ParamSpec, read_yaml, resolve, Scenario, SECTIONS, SHARED
from . import closed_loop
from .experiments import record_step, settling_times
from .report import write_json

#: Streams of the campaign seed (see the module docstring).
POINT_STREAM, ATTITUDE_STREAM, NOISE_STREAM = 1, 2, 3
#: Version of the table layout; part of the fingerprint.
FORMAT_VERSION = 1
MODES = closed_loop.MODES
DISTRIBUTIONS = ('grid', 'uniform', 'loguniform')


class CampaignError(ValueError):
    """A bad campaign file, or an output directory that holds another campaign."""


def _spec(name: str, kind: str, default: Any, description: str, **kw: Any) -> ParamSpec:
    return ParamSpec(name, kind, default, description, **kw)


#: The top-level keys of a campaign file (validated by config.check_value, like a scenario
#: file's parameters). A default of None means the key is required.
CAMPAIGN_KEYS: tuple[ParamSpec, ...] = (
    _spec('scenario', 'string', None,
          'scenario file (params-file form), relative to the campaign file'),
    _spec('mode', 'string', 'sampled', 'continuous (law in the integrator stages) or '
          'sampled (zero-order hold at control_period, as the ROS node)', choices=MODES),
    _spec('duration', 'double', None, 'simulated time of every trajectory (s)', low=0.0,
          low_open=True, high=1e6),
    _spec('attitudes', 'integer', None, 'initial attitudes per point (uniform on SO(3))',
          low=1, high=10_000_000),
    _spec('random_points', 'integer', 1, 'draws of the randomly distributed parameters, '
          'each crossed with the whole grid (1 when none is random)', low=1, high=100_000),
    _spec('seed', 'integer', 0, 'campaign seed: parameters, attitudes and sensor noise',
          low=0, high=2**32 - 1),
    _spec('chunk', 'integer', 50, 'trajectories per task (a task runs one point)', low=1,
          high=1_000_000),
)
#: Keys of the ``metrics`` mapping.
METRIC_KEYS: tuple[ParamSpec, ...] = (
    _spec('threshold', 'double', 1e-3, 'converged when max tr(I - R_e) over the last '
          'window is below this', low=0.0, low_open=True, high=4.0),
    _spec('window', 'double', 50.0, 'length of the final window (s)', low=0.0,
          low_open=True, high=1e6),
    _spec('record_period', 'double', 0.1, 'metrics are recorded every this many s (the '
          'resolution of the settling time)', low=0.0, low_open=True, high=100.0),
)
_TOP_LEVEL = tuple(s.name for s in CAMPAIGN_KEYS) + ('metrics', 'maps', 'parameters')
_SWEEP_KEYS = DISTRIBUTIONS + ('scale',)
#: Parameters a campaign sets itself (never swept).
_FIXED = {('plant', 'noise_seed'): 'the campaign derives each trajectory\'s noise seed',
          ('simulation', 'duration'): 'the campaign\'s duration sets it',
          ('simulation', 'mode'): 'the campaign\'s mode sets it',
          (SHARED, 'vehicle_initial_attitude_ypr_deg'): 'the campaign draws R(0)',
          (SHARED, 'vehicle_initial_pose'): 'the campaign draws R(0)'}
_KEY_RE = re.compile(r'^(?:(?P<section>/\*\*|[a-z_]+)\.)?(?P<name>[a-z_0-9]+)'
                     r'(?:\[(?P<index>\d+)\])?$')

#: Columns of trajectories.parquet after the point's parameters.
RESULT_COLUMNS = ('q_x', 'q_y', 'q_z', 'q_w', 'initial_attitude_error', 'converged',
                  'settling_time_s', 'max_attitude_error_window', 'max_rate_error_window',
                  'final_attitude_error', 'final_internal_model_error', 'steps')


@dataclass(frozen=True)
class Sweep:
    """
    One swept parameter: where it goes in the scenario and how its values are chosen.

    section / name / index: the params-file parameter (index: one element of an array
    parameter, None for a scalar or the whole array); scale: the value is a factor on the
    scenario's own value; distribution: 'grid' (values) or 'uniform' / 'loguniform'
    (values = (low, high)), in factor units when scale.
    """

    key: str
    section: str
    name: str
    index: Optional[int]
    scale: bool
    distribution: str
    values: tuple[float, ...]

    @property
    def column(self) -> str:
        """Return the table column: the key, with '/nominal' for a factor."""
        return self.key + ('/nominal' if self.scale else '')

    @property
    def random(self) -> bool:
        """Return whether the values are drawn (not a grid)."""
        return self.distribution != 'grid'

    def draw(self, rng: np.random.Generator) -> float:
        """Draw one value of a random distribution."""
        low, high = self.values
        if self.distribution == 'uniform':
            return float(rng.uniform(low, high))
        return float(math.exp(rng.uniform(math.log(low), math.log(high))))


@dataclass(frozen=True)
class Point:
    """One parameter point: its index and {column: value} of the swept parameters."""

    index: int
    values: dict[str, float]


@dataclass(frozen=True, eq=False)
class Campaign:
    """A validated campaign file (:func:`load_campaign`) with its scenario and points."""

    name: str
    path: Path
    scenario_path: Path
    scenario: Scenario
    mode: str
    duration: float
    attitudes: int
    random_points: int
    seed: int
    chunk: int
    threshold: float
    window: float
    record_period: float
    sweeps: tuple[Sweep, ...]
    maps: tuple[tuple[str, str], ...]
    points: tuple[Point, ...] = field(repr=False)
    point_values: tuple[dict, ...] = field(repr=False)

    @property
    def columns(self) -> list[str]:
        """Return the parameter columns, in the file's order."""
        return [s.column for s in self.sweeps]

    def dt(self, point: int) -> float:
        """Return the step of a point's trajectories (the control period when sampled)."""
        v = self.point_values[point]
        if self.mode == 'sampled':
            return float(v['regulator']['control_period'])
        return float(v['simulation']['dt'] or v['regulator']['control_period'])

    def steps(self, point: int) -> int:
        """Return the steps of one trajectory of a point."""
        return int(round(self.duration / self.dt(point)))

    def total_steps(self) -> int:
        """Return the trajectory-steps of the whole campaign."""
        return self.attitudes * sum(self.steps(p) for p in range(len(self.points)))

    def description(self) -> dict[str, Any]:
        """Return the campaign as plain data (campaign.json; the fingerprint's input)."""
        return {'name': self.name, 'scenario': str(self.scenario_path.name),
                'mode': self.mode, 'duration': self.duration, 'attitudes': self.attitudes,
                'random_points': self.random_points, 'seed': self.seed,
                'metrics': {'threshold': self.threshold, 'window': self.window,
                            'record_period': self.record_period},
                'parameters': [{'key': s.key, 'column': s.column, 'scale': s.scale,
                                'distribution': s.distribution, 'values': list(s.values)}
                               for s in self.sweeps],
                'points': len(self.points), 'trajectories': len(self.points) * self.attitudes}

    def fingerprint(self) -> str:
        """Return a hash of what determines the results (not the chunking or the maps)."""
        data = {'format': FORMAT_VERSION, 'campaign': self.description(),
                'scenario_values': self.scenario.values}
        text = json.dumps(data, sort_keys=True, default=_json_default)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f'not JSON serialisable: {obj!r}')


# --------------------------------------------------------------------------- loading
def load_campaign(path: str | Path) -> Campaign:
    """Load and validate a campaign file; CampaignError naming the bad key otherwise."""
    path = Path(path)
    data = read_yaml(path, 'campaign file', CampaignError)
    if not isinstance(data, dict):
        raise CampaignError(f'{path}: expected a mapping of campaign keys at the top level '
                            f'(known: {", ".join(_TOP_LEVEL)})')
    try:
        return _build(path, data)
    except CampaignError:
        raise
    except ValueError as err:
        raise CampaignError(f'{path}: {err}') from None


def _keys(where: str, data: Any, specs: Sequence[ParamSpec],
          extra: Sequence[str] = ()) -> dict[str, Any]:
    """Validate a mapping against specs (unknown keys, missing ones, ranges)."""
    if not isinstance(data, dict):
        raise ValueError(f'{where or "top level"}: expected a mapping, got {data!r}')
    known = [s.name for s in specs] + list(extra)
    for key in data:
        if key not in known:
            raise ValueError(f'{where}{key}: unknown key (known: {", ".join(known)})')
    out = {}
    for item in specs:
        if item.name not in data:
            if item.default is None:
                raise ValueError(f'{where}{item.name}: missing ({item.description})')
            out[item.name] = item.default
            continue
        out[item.name] = _check(f'{where}{item.name}', item, data[item.name])
    return out


def _check(where: str, item: ParamSpec, value: Any) -> Any:
    """config.check_value with the message naming `where` (the campaign file's key)."""
    try:
        return check_value('', item, value)
    except ValueError as err:
        raise ValueError(where + str(err)[len(f'.{item.name}'):]) from None


def _build(path: Path, data: dict) -> Campaign:
    top = _keys('', data, CAMPAIGN_KEYS, ('metrics', 'maps', 'parameters'))
    metrics = _keys('metrics.', data.get('metrics', {}) or {}, METRIC_KEYS)
    scenario_path = (path.parent / top['scenario']).resolve()
    try:
        scenario = load_scenario(scenario_path)
    except ValueError as err:
        raise ValueError(f'scenario: {err}') from None
    if scenario.group.name != 'SO3':
        raise ValueError(f'scenario: a campaign draws initial attitudes on SO(3); '
                         f'{scenario_path.name} is on {scenario.group.name}')
    if 'parameters' not in data:
        raise ValueError('parameters: missing (a mapping of params-file keys to '
                         'distributions, e.g. regulator.k_i: {grid: [0.2, 0.4]})')
    sweeps = _sweeps(data['parameters'], scenario)
    random_points = top['random_points']
    if random_points > 1 and not any(s.random for s in sweeps):
        raise ValueError(f'random_points: {random_points} draws, but no parameter has a '
                         f'random distribution (uniform or loguniform); use 1')
    if metrics['window'] >= top['duration']:
        raise ValueError(f'metrics.window: {metrics["window"]:g} s must be shorter than the '
                         f'duration ({top["duration"]:g} s)')
    maps = _maps(data.get('maps'), sweeps)
    points = expand_points(sweeps, random_points, top['seed'])
    values = tuple(_point_scenario_values(scenario, sweeps, p, top['mode'], top['duration'])
                   for p in points)
    campaign = Campaign(
        name=path.stem, path=path, scenario_path=scenario_path, scenario=scenario,
        mode=top['mode'], duration=top['duration'], attitudes=top['attitudes'],
        random_points=random_points, seed=top['seed'], chunk=top['chunk'],
        threshold=metrics['threshold'], window=metrics['window'],
        record_period=metrics['record_period'], sweeps=sweeps, maps=maps,
        points=points, point_values=values)
    for p in range(len(points)):
        if campaign.steps(p) < 1:
            raise ValueError(f'duration: {campaign.duration:g} s is shorter than one step '
                             f'of {campaign.dt(p):g} s (point {p})')
    return campaign


def _parameter(key: Any) -> tuple[str, str, Optional[int], ParamSpec]:
    """Resolve a parameters key to (section, name, index, spec); ValueError otherwise."""
    where = f'parameters.{key}'
    match = _KEY_RE.match(key) if isinstance(key, str) else None
    if match is None:
        raise ValueError(f'{where}: expected section.name or section.name[index] (e.g. '
                         f'regulator.k_i, plant.inertia[0], /**.control_period)')
    section = match['section'] or SHARED
    name, index = match['name'], match['index']
    if section != SHARED and section not in SECTIONS:
        raise ValueError(f'{where}: unknown section {section!r} (known: {SHARED}, '
                         f'{", ".join(SECTIONS)})')
    table = {s.name: s for s in PARAMETERS[section]}
    if section != SHARED and name not in table and name in {
            s.name for s in PARAMETERS[SHARED]}:
        section, table = SHARED, {s.name: s for s in PARAMETERS[SHARED]}
    if name not in table:
        raise ValueError(f'{where}: unknown parameter {section}.{name} (known: '
                         f'{", ".join(sorted(table))})')
    item = table[name]
    if (section, name) in _FIXED:
        raise ValueError(f'{where}: cannot be swept ({_FIXED[(section, name)]})')
    if item.description.startswith('ROS '):
        raise ValueError(f'{where}: a ROS node parameter; the simulator does not read it')
    if item.kind not in ('double', 'integer', 'double_array'):
        raise ValueError(f'{where}: only numbers can be swept (a double, an integer or an '
                         f'element of a double array); {section}.{name} is a {item.kind}')
    if item.kind != 'double_array' and index is not None:
        raise ValueError(f'{where}: {section}.{name} is a single number; no [index]')
    return section, name, None if index is None else int(index), item


def _sweeps(data: Any, scenario: Scenario) -> tuple[Sweep, ...]:
    if not isinstance(data, dict) or not data:
        raise ValueError(f'parameters: expected a non-empty mapping of params-file keys to '
                         f'distributions, got {data!r}')
    out, columns = [], set()
    for key, body in data.items():
        section, name, index, item = _parameter(key)
        where = f'parameters.{key}'
        if not isinstance(body, dict):
            raise ValueError(f'{where}: expected a mapping with one of '
                             f'{", ".join(DISTRIBUTIONS)} (and optionally scale: true)')
        for k in body:
            if k not in _SWEEP_KEYS:
                raise ValueError(f'{where}.{k}: unknown key (known: {", ".join(_SWEEP_KEYS)})')
        given = [d for d in DISTRIBUTIONS if d in body]
        if len(given) != 1:
            raise ValueError(f'{where}: give exactly one of {", ".join(DISTRIBUTIONS)}')
        dist = given[0]
        scale = body.get('scale', False)
        if not isinstance(scale, bool):
            raise ValueError(f'{where}.scale: expected true or false, got {scale!r}')
        base = _base_value(scenario, section, name)
        if item.kind == 'double_array':
            if index is not None and index >= len(base):
                raise ValueError(f'{where}: index {index} out of range ({section}.{name} has '
                                 f'{len(base)} values in {scenario.name})')
            if index is None and not scale:
                raise ValueError(f'{where}: {section}.{name} is an array: sweep one element '
                                 f'({key}[0]) or a factor on all of them (scale: true)')
        if item.kind == 'integer' and (scale or dist != 'grid'):
            raise ValueError(f'{where}: {section}.{name} is an integer: give a grid of '
                             f'integers (no scale, no random distribution)')
        raw = body[dist]
        if not isinstance(raw, list) or not raw or (dist != 'grid' and len(raw) != 2):
            raise ValueError(f'{where}.{dist}: expected '
                             + ('a non-empty list of values' if dist == 'grid'
                                else '[low, high]') + f', got {raw!r}')
        values = []
        for j, v in enumerate(raw):
            kind = ParamSpec('', 'integer' if item.kind == 'integer' else 'double', 0, '')
            values.append(_check(f'{where}.{dist}[{j}]', kind, v))
        if dist != 'grid':
            low, high = values
            if not low < high:
                raise ValueError(f'{where}.{dist}: low must be < high, got {raw!r}')
            if dist == 'loguniform' and not low > 0:
                raise ValueError(f'{where}.{dist}: low must be > 0, got {low!r}')
        elif len(set(values)) != len(values):
            raise ValueError(f'{where}.grid: repeated value in {raw!r}')
        for j, v in enumerate(values):
            actual = _apply(base, index, scale, v)
            try:
                check_value(section, item, actual)
            except ValueError as err:
                label = f'{dist}[{j}]' + (f' (x {base if index is None else base[index]})'
                                          if scale else '')
                raise ValueError(f'{where}.{label}: {err}') from None
        sweep = Sweep(key, section, name, index, scale, dist, tuple(values))
        if sweep.column in columns:
            raise ValueError(f'{where}: given twice')
        columns.add(sweep.column)
        out.append(sweep)
    return tuple(out)


def _base_value(scenario: Scenario, section: str, name: str) -> Any:
    target = 'plant' if section == SHARED else section
    return scenario.values[target][name]


def _apply(base: Any, index: Optional[int], scale: bool, v: float) -> Any:
    """Return the parameter's value for swept value v (element, factor, or the value)."""
    if isinstance(base, list):
        out = list(base)
        if index is None:
            return [b * v for b in out]
        out[index] = out[index] * v if scale else v
        return out
    return base * v if scale else v


def _maps(data: Any, sweeps: Sequence[Sweep]) -> tuple[tuple[str, str], ...]:
    names = {s.key: s.column for s in sweeps} | {s.column: s.column for s in sweeps}
    if data is None:
        cols = [s.column for s in sweeps]
        return tuple(itertools.combinations(cols, 2)) if len(cols) > 1 else ()
    if not isinstance(data, list):
        raise ValueError(f'maps: expected a list of [x, y] parameter pairs, got {data!r}')
    out = []
    for i, pair in enumerate(data):
        if not (isinstance(pair, list) and len(pair) == 2):
            raise ValueError(f'maps[{i}]: expected [x, y] (two swept parameters), '
                             f'got {pair!r}')
        for v in pair:
            if v not in names:
                raise ValueError(f'maps[{i}]: {v!r} is not a swept parameter (swept: '
                                 f'{", ".join(s.key for s in sweeps)})')
        if names[pair[0]] == names[pair[1]]:
            raise ValueError(f'maps[{i}]: x and y must differ, got {pair!r}')
        out.append((names[pair[0]], names[pair[1]]))
    return tuple(out)


def map_pairs(campaign: Campaign, pairs: Sequence[Sequence[str]]) -> tuple[tuple[str, str], ...]:
    """Validate [x, y] pairs of swept parameters (keys or columns) as the file's maps are."""
    return _maps([list(p) for p in pairs], campaign.sweeps)


def expand_points(sweeps: Sequence[Sweep], random_points: int, seed: int) -> tuple[Point, ...]:
    """
    Return the campaign's points: each random draw r crossed with the grid's product.

    Point index = r * (grid size) + g (g in itertools.product order of the grid
    parameters); the random values of draw r come from ``default_rng([seed,
    POINT_STREAM, r])``, one value per random parameter in the file's order.
    """
    grid = [s for s in sweeps if not s.random]
    rand = [s for s in sweeps if s.random]
    combos = list(itertools.product(*[s.values for s in grid]))
    out = []
    for r in range(random_points):
        rng = np.random.default_rng([seed, POINT_STREAM, r])
        drawn = {s.column: s.draw(rng) for s in rand}
        for combo in combos:
            chosen = dict(drawn)
            chosen.update({s.column: float(v) for s, v in zip(grid, combo)})
            out.append(Point(len(out), {s.column: chosen[s.column] for s in sweeps}))
    return tuple(out)


def _point_scenario_values(scenario: Scenario, sweeps: Sequence[Sweep], point: Point,
                           mode: str, duration: float) -> dict:
    """Return the resolved scenario values of one point, validated by building it."""
    values = copy.deepcopy(scenario.values)
    for s in sweeps:
        v = point.values[s.column]
        targets = SECTIONS if s.section == SHARED else (s.section,)
        for t in targets:
            if s.name in values[t]:
                values[t][s.name] = _apply(values[t][s.name], s.index, s.scale, v)
    values['simulation'] = dict(values['simulation'], mode=mode, duration=duration)
    try:
        values = {t: resolve(t, values[t]) for t in SECTIONS}
        sc = build_scenario(scenario.name, values)
        build_input_limits(values['regulator'])         # what the regulator node checks
        if mode == 'continuous':
            vehicle = closed_loop.vehicle_features(sc)
            if vehicle:
                raise ValueError(f'{vehicle[0]}: the vehicle\'s sensors, estimator and '
                                 f'disturbance run in mode sampled only')
    except ValueError as err:
        desc = ', '.join(f'{k} = {v:.6g}' for k, v in point.values.items())
        raise ValueError(f'point {point.index} ({desc}): {err}') from None
    return values


# --------------------------------------------------------------------------- the work
def initial_attitudes(seed: int, start: int, stop: int) -> np.ndarray:
    """
    Return the unit quaternions (x, y, z, w) of trajectories start .. stop - 1, (n, 4).

    Trajectory j's quaternion is a normalised 4-D standard Gaussian drawn from
    ``default_rng([seed, ATTITUDE_STREAM, j])``: uniform on S^3, so R(0) is Haar-uniform
    on SO(3), and independent of how the trajectories are chunked.
    """
    q = np.array([np.random.default_rng([seed, ATTITUDE_STREAM, j]).standard_normal(4)
                  for j in range(start, stop)]).reshape(-1, 4)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def noise_seed(seed: int, point: int, trajectory: int) -> int:
    """Return the plant noise_seed of one trajectory (a valid params-file noise_seed)."""
    state = np.random.SeedSequence([seed, NOISE_STREAM, point, trajectory]).generate_state(1)
    return int(state[0]) % (2**31 - 1)


@dataclass(frozen=True)
class Task:
    """
    Trajectories start .. stop - 1 of one point: everything a worker needs, as plain data.

    values: the point's resolved scenario values; threads: the numba / thread-pool width
    inside the task (1 on a Dask worker, one process per core; all cores in process).
    """

    name: str
    values: dict
    point: int
    start: int
    stop: int
    seed: int
    mode: str
    duration: float
    record_period: float
    threshold: float
    window: float
    threads: int = 1


def make_tasks(campaign: Campaign, done: Optional[dict[int, list]] = None,
               chunk: Optional[int] = None, threads: int = 1) -> list[Task]:
    """
    Return the tasks of the trajectories not yet done, at most `chunk` trajectories each.

    done: {point: [(start, stop), ...]} ranges already written (:func:`done_ranges`).
    """
    chunk = chunk or campaign.chunk
    tasks = []
    for p in range(len(campaign.points)):
        for a, b in _missing(campaign.attitudes, (done or {}).get(p, [])):
            for s in range(a, b, chunk):
                tasks.append(Task(campaign.scenario.name, campaign.point_values[p], p, s,
                                  min(b, s + chunk), campaign.seed, campaign.mode,
                                  campaign.duration, campaign.record_period,
                                  campaign.threshold, campaign.window, threads))
    return tasks


def _missing(n: int, ranges: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    """Return the sub-ranges of 0 .. n not covered by `ranges`."""
    out, at = [], 0
    for a, b in sorted(ranges):
        if a > at:
            out.append((at, a))
        at = max(at, b)
    if at < n:
        out.append((at, n))
    return out


def run_task(task: Task) -> dict[str, Any]:
    """
    Run one task; return its columns {name: array} and 'compute_s', 'steps', 'host'.

    The worker-side function of the Dask graph (importable, stateless apart from numba's
    thread count, which it sets from the task).
    """
    start = time.perf_counter()
    numba.set_num_threads(max(1, min(task.threads, numba.config.NUMBA_NUM_THREADS)))
    scenario = build_scenario(task.name, task.values)
    q = initial_attitudes(task.seed, task.start, task.stop)
    R0 = Rotation.from_quat(q).as_matrix()
    dt = (scenario.control_period if task.mode == 'sampled' else scenario.sim_dt)
    every = record_step(dt, task.record_period)
    if task.mode == 'continuous':
        traj = closed_loop.simulate(scenario, task.duration, dt, 'continuous',
                                    initial_poses=R0, record_every=every, full_state=False)
        t, metrics, steps = traj.t, traj.metrics, traj.steps
    else:
        def one(j: int) -> closed_loop.Trajectory:
            plant = dataclasses.replace(
                scenario.plant, initial_pose=R0[j],
                noise_seed=noise_seed(task.seed, task.point, task.start + j))
            return closed_loop.simulate(dataclasses.replace(scenario, plant=plant),
                                        task.duration, dt, 'sampled', record_every=every,
                                        full_state=False)
        if task.threads > 1 and len(R0) > 1:
            with ThreadPoolExecutor(task.threads) as pool:
                trajs = list(pool.map(one, range(len(R0))))
        else:
            trajs = [one(j) for j in range(len(R0))]
        t, steps = trajs[0].t, trajs[0].steps
        metrics = {k: (None if trajs[0].metrics[k] is None else
                       np.stack([tr.metrics[k] for tr in trajs], axis=1))
                   for k in trajs[0].metrics}
    out = trajectory_metrics(t, metrics, task.threshold, task.window)
    n = len(R0)
    out.update({'point': np.full(n, task.point, dtype=np.int32),
                'trajectory': np.arange(task.start, task.stop, dtype=np.int32),
                'q_x': q[:, 0], 'q_y': q[:, 1], 'q_z': q[:, 2], 'q_w': q[:, 3],
                'steps': np.full(n, steps, dtype=np.int64)})
    out['compute_s'] = time.perf_counter() - start
    out['host'] = os.uname().nodename
    return out


def trajectory_metrics(t: np.ndarray, metrics: dict, threshold: float,
                       window: float) -> dict[str, np.ndarray]:
    """Reduce recorded metrics (T, N) to the per-trajectory columns (module docstring)."""
    att = np.asarray(metrics['attitude_error'], dtype=float).reshape(len(t), -1)
    n = att.shape[1]
    last = t >= t[-1] - window - 1e-9

    def wmax(key: str) -> np.ndarray:
        m = metrics.get(key)
        if m is None:
            return np.full(n, np.nan)
        return np.max(np.asarray(m, dtype=float).reshape(len(t), -1)[last], axis=0)

    max_att = wmax('attitude_error')
    converged = max_att < threshold                    # NaN: not converged
    settle = np.where(converged, settling_times(t, att, threshold), np.nan)
    im = metrics.get('internal_model_error')
    return {'initial_attitude_error': att[0].copy(), 'converged': converged,
            'settling_time_s': settle, 'max_attitude_error_window': max_att,
            'max_rate_error_window': wmax('rate_error'), 'final_attitude_error': att[-1].copy(),
            'final_internal_model_error': (np.full(n, np.nan) if im is None else
                                           np.asarray(im, dtype=float).reshape(len(t), -1)[-1])}


# --------------------------------------------------------------------------- tables
def schema(campaign: Campaign) -> pa.Schema:
    """Return the schema of trajectories.parquet (and of every part)."""
    fields = [pa.field('point', pa.int32()), pa.field('trajectory', pa.int32())]
    fields += [pa.field(c, pa.float64()) for c in campaign.columns]
    for c in RESULT_COLUMNS:
        kind = pa.bool_() if c == 'converged' else pa.int64() if c == 'steps' else pa.float64()
        fields.append(pa.field(c, kind))
    return pa.schema(fields, metadata={b'fingerprint': campaign.fingerprint().encode()})


def part_table(campaign: Campaign, result: dict[str, Any]) -> pa.Table:
    """Return the table of one finished task (its point's parameters as columns)."""
    n = len(result['trajectory'])
    point = campaign.points[int(result['point'][0])]
    cols = {'point': result['point'], 'trajectory': result['trajectory']}
    cols.update({c: np.full(n, point.values[c]) for c in campaign.columns})
    cols.update({c: result[c] for c in RESULT_COLUMNS})
    return pa.Table.from_pydict(cols, schema=schema(campaign))


_PART_RE = re.compile(r'^p(\d+)_t(\d+)-(\d+)\.parquet$')


def part_path(out: Path, point: int, start: int, stop: int) -> Path:
    """Return the file of the part holding trajectories start .. stop - 1 of a point."""
    return out / 'parts' / f'p{point:06d}_t{start:08d}-{stop:08d}.parquet'


def write_part(out: Path, table: pa.Table, point: int, start: int, stop: int) -> Path:
    """Write a part atomically (temporary name, then rename): a kill leaves no half part."""
    path = part_path(out, point, start, stop)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def done_ranges(out: Path) -> dict[int, list[tuple[int, int]]]:
    """Return {point: [(start, stop), ...]} of the parts under out/parts."""
    done: dict[int, list[tuple[int, int]]] = {}
    for path in sorted((out / 'parts').glob('p*.parquet')):
        m = _PART_RE.match(path.name)
        if m:
            done.setdefault(int(m[1]), []).append((int(m[2]), int(m[3])))
    return done


def prepare_output(campaign: Campaign, out: Path, fresh: bool = False) -> dict:
    """
    Create or reopen the output directory; return {point: done ranges}.

    Refuses (CampaignError) a directory whose campaign.json has another fingerprint,
    unless `fresh`, which removes its parts and results first.
    """
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / 'campaign.json'
    fp = campaign.fingerprint()
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text()).get('fingerprint')
        except (OSError, ValueError):
            old = None
        if old != fp:
            if not fresh:
                raise CampaignError(
                    f'{out}: holds the results of another campaign (fingerprint {old}, this '
                    f'one {fp}); choose another output directory or start it afresh '
                    f'(--fresh removes the old parts)')
    if fresh:
        shutil.rmtree(out / 'parts', ignore_errors=True)
        for name in ('trajectories.parquet', 'points.parquet', 'points.csv'):
            (out / name).unlink(missing_ok=True)
    for stale in (out / 'parts').glob('.*.tmp') if (out / 'parts').is_dir() else ():
        stale.unlink(missing_ok=True)             # a killed run's half-written part
    manifest.write_text(json.dumps({'fingerprint': fp, 'campaign': campaign.description(),
                                    'config': str(campaign.path)}, indent=1) + '\n')
    return done_ranges(out)


# --------------------------------------------------------------------------- running
@dataclass
class RunStats:
    """What one :func:`run_campaign` call did: tasks, trajectory-steps, times (s)."""

    tasks_total: int = 0
    tasks_run: int = 0
    trajectories_run: int = 0
    trajectory_steps_run: int = 0
    wall_s: float = 0.0
    compute_s: float = 0.0
    hosts: dict = field(default_factory=dict)
    executor: str = ''

    @property
    def steps_per_s(self) -> float:
        """Return the trajectory-steps per second of wall time of this call."""
        return self.trajectory_steps_run / self.wall_s if self.wall_s > 0 else 0.0


Progress = Optional[Callable[[float], None]]


def run_campaign(campaign: Campaign, out: str | Path, client: Any = None,
                 progress: Progress = None, chunk: Optional[int] = None,
                 threads: Optional[int] = None, fresh: bool = False,
                 on_part: Optional[Callable[[Path], None]] = None) -> RunStats:
    """
    Run the campaign's missing chunks into `out`, then merge the tables (:func:`finish`).

    client: a dask.distributed Client (tasks run on its workers, one numba thread each
    unless `threads`), or None to run in this process, one task after another, each
    parallel over all cores (continuous: the parallel kernel; sampled: a thread pool over
    the trajectories).  progress(fraction) counts trajectory-steps, done ones included.
    on_part(path) is called after each part is written (tests use it to interrupt).
    """
    out = Path(out)
    done = prepare_output(campaign, out, fresh)
    width = threads or (1 if client is not None else (os.cpu_count() or 1))
    tasks = make_tasks(campaign, done, chunk, width)
    total = campaign.total_steps()
    todo = sum((t.stop - t.start) * campaign.steps(t.point) for t in tasks)
    stats = RunStats(tasks_total=len(tasks),
                     executor='in-process' if client is None else 'dask')
    finished = total - todo

    def report(result: dict) -> None:
        nonlocal finished
        p, a, b = int(result['point'][0]), int(result['trajectory'][0]), \
            int(result['trajectory'][-1]) + 1
        path = write_part(out, part_table(campaign, result), p, a, b)
        steps = (b - a) * campaign.steps(p)
        finished += steps
        stats.tasks_run += 1
        stats.trajectories_run += b - a
        stats.trajectory_steps_run += steps
        stats.compute_s += result['compute_s']
        stats.hosts[result['host']] = stats.hosts.get(result['host'], 0) + 1
        if progress is not None:
            progress(finished / total)
        if on_part is not None:
            on_part(path)

    if progress is not None:
        progress(finished / total)
    start = time.perf_counter()
    if client is None:
        for task in tasks:
            report(run_task(task))
    else:
        _run_dask(client, tasks, report)
    stats.wall_s = time.perf_counter() - start
    finish(campaign, out)
    return stats


def _run_dask(client: Any, tasks: Sequence[Task], report: Callable[[dict], None]) -> None:
    """Submit every task to the client; report each result as it arrives."""
    # dask.distributed: imported only when a campaign runs on a cluster (a heavy import)
    from distributed import as_completed
    futures = client.map(run_task, list(tasks), pure=False)
    try:
        for future in as_completed(futures):
            report(future.result())
    finally:
        client.cancel(futures)


def local_cluster(workers: Optional[int] = None, threads: int = 1) -> Any:
    """
    Start a dask.distributed LocalCluster on this machine, listening on loopback only.

    One worker process per core by default (`workers`), each with `threads` task thread
    (a task runs one numba thread: the cores are shared out as processes); scheduler,
    nannies, workers and the scheduler's HTTP endpoint (a random port) listen on 127.0.0.1
    only, the workers have no HTTP endpoint.
    """
    # dask.distributed: imported only when a campaign runs on a cluster (a heavy import)
    from distributed import LocalCluster
    return LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=threads,
                        processes=True, host='127.0.0.1', dashboard_address='127.0.0.1:0',
                        worker_dashboard_address=None)


# --------------------------------------------------------------------------- results
def read_parts(campaign: Campaign, out: Path) -> pa.Table:
    """Return every part's rows, sorted by (point, trajectory), checked for completeness."""
    paths = sorted((out / 'parts').glob('p*.parquet'))
    fp = campaign.fingerprint().encode()
    tables = []
    for path in paths:
        table = pq.read_table(path)
        if (table.schema.metadata or {}).get(b'fingerprint') != fp:
            raise CampaignError(f'{path}: a part of another campaign')
        tables.append(table)
    if not tables:
        return schema(campaign).empty_table()
    table = pa.concat_tables(tables).sort_by([('point', 'ascending'),
                                              ('trajectory', 'ascending')])
    return table.replace_schema_metadata(schema(campaign).metadata)


def finish(campaign: Campaign, out: str | Path) -> Optional[pa.Table]:
    """
    Merge the parts into trajectories.parquet and the per-point summary, when complete.

    Returns the trajectories table, or None while chunks are missing.
    """
    out = Path(out)
    table = read_parts(campaign, out)
    n = len(campaign.points) * campaign.attitudes
    if table.num_rows != n:
        return None
    point = table['point'].to_numpy()
    traj = table['trajectory'].to_numpy()
    expected_p = np.repeat(np.arange(len(campaign.points)), campaign.attitudes)
    expected_t = np.tile(np.arange(campaign.attitudes), len(campaign.points))
    if not (np.array_equal(point, expected_p) and np.array_equal(traj, expected_t)):
        raise CampaignError(f'{out}/parts: overlapping or missing trajectories')
    pq.write_table(table, out / 'trajectories.parquet')
    points = point_summary(campaign, table)
    pq.write_table(points, out / 'points.parquet')
    _write_csv(points, out / 'points.csv')
    return table


def _stat(v: np.ndarray, fn: Callable) -> float:
    v = v[np.isfinite(v)]
    return float(fn(v)) if v.size else math.nan


def point_summary(campaign: Campaign, table: pa.Table) -> pa.Table:
    """Return one row per point: its parameters, converged fraction, settling statistics."""
    needed = ('point', 'converged', 'settling_time_s', 'max_attitude_error_window',
              'final_internal_model_error')
    cols = {c: table[c].to_numpy(zero_copy_only=False) for c in needed}
    rows: dict[str, list] = {'point': []}
    rows.update({c: [] for c in campaign.columns})
    names = ('n', 'n_converged', 'converged_fraction', 'settling_time_median_s',
             'settling_time_p90_s', 'settling_time_max_s', 'max_attitude_error_window_median',
             'max_attitude_error_window_max', 'final_internal_model_error_median')
    rows.update({c: [] for c in names})
    A = campaign.attitudes
    for p, point in enumerate(campaign.points):
        sl = slice(p * A, (p + 1) * A)
        conv, settle = cols['converged'][sl], cols['settling_time_s'][sl]
        werr = cols['max_attitude_error_window'][sl]
        rows['point'].append(p)
        for c in campaign.columns:
            rows[c].append(point.values[c])
        rows['n'].append(A)
        rows['n_converged'].append(int(conv.sum()))
        rows['converged_fraction'].append(float(conv.mean()))
        rows['settling_time_median_s'].append(_stat(settle, np.median))
        rows['settling_time_p90_s'].append(_stat(settle, lambda v: np.percentile(v, 90)))
        rows['settling_time_max_s'].append(_stat(settle, np.max))
        rows['max_attitude_error_window_median'].append(_stat(werr, np.median))
        # NaN (a diverged trajectory) makes the maximum NaN: the worst case is unbounded
        rows['max_attitude_error_window_max'].append(float(np.max(werr)))
        rows['final_internal_model_error_median'].append(
            _stat(cols['final_internal_model_error'][sl], np.median))
    return pa.Table.from_pydict(rows)


def _write_csv(table: pa.Table, path: Path) -> None:
    names = table.column_names
    data = [table[c].to_pylist() for c in names]
    lines = [','.join(names)]
    for row in zip(*data):
        lines.append(','.join('' if v is None or (isinstance(v, float) and math.isnan(v))
                              else repr(v) if isinstance(v, float) else str(v) for v in row))
    path.write_text('\n'.join(lines) + '\n')


def overall(campaign: Campaign, points: pa.Table) -> dict[str, Any]:
    """Return the campaign's headline figures from the per-point summary."""
    rows = points.to_pylist()
    n_conv = sum(r['n_converged'] for r in rows)

    def key(r: dict) -> tuple:
        err = r['max_attitude_error_window_median']
        return (r['converged_fraction'], -(err if math.isfinite(err) else math.inf))

    def brief(r: dict) -> dict:
        return {'point': r['point'], 'parameters': {c: r[c] for c in campaign.columns},
                'converged_fraction': r['converged_fraction'],
                'settling_time_median_s': r['settling_time_median_s'],
                'max_attitude_error_window_median': r['max_attitude_error_window_median']}

    return {'n_trajectories': len(rows) * campaign.attitudes, 'n_converged': n_conv,
            'converged_fraction': n_conv / (len(rows) * campaign.attitudes),
            'points_all_converged': sum(r['n_converged'] == r['n'] for r in rows),
            'points_none_converged': sum(r['n_converged'] == 0 for r in rows),
            'best_point': brief(max(rows, key=key)), 'worst_point': brief(min(rows, key=key))}


def write_report(campaign: Campaign, out: str | Path, stats: RunStats,
                 files: Sequence[str]) -> dict[str, Any]:
    """Write campaign.json: the campaign, its fingerprint, this run's figures, the files."""
    out = Path(out)
    points = pq.read_table(out / 'points.parquet')
    report = {'fingerprint': campaign.fingerprint(), 'campaign': campaign.description(),
              'config': str(campaign.path),
              'definitions': {
                  'converged': f'max tr(I - R_e) over the last {campaign.window:g} s < '
                               f'{campaign.threshold:g}',
                  'settling_time_s': 'first recorded time after which tr(I - R_e) stays below '
                                     'the threshold (converged trajectories; else NaN)',
                  'initial_attitudes': 'trajectory j: quaternion (q_x, q_y, q_z, q_w) = '
                                       'normalised standard normal 4-vector of '
                                       f'default_rng([seed, {ATTITUDE_STREAM}, j])'},
              'overall': overall(campaign, points),
              'last_run': dataclasses.asdict(stats) | {'steps_per_s': stats.steps_per_s},
              'files': ['campaign.json'] + list(files)}
    write_json(out / 'campaign.json', report)
    return report
