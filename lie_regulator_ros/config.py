"""
Scenario configuration: one parameter table shared by the simulator and the ROS nodes.

A scenario file is a ros2 params file (``--ros-args --params-file FILE``) with a section per
node (``exosystem``, ``regulator``, ``plant``), the wildcard section ``/**`` for parameters
every node needs (group, reference directions, exosystem frequencies, control period), and a
``simulation`` section read only by the simulator.  :data:`PARAMETERS` declares every
parameter once (type, default, range, description); nodes declare their ROS parameters from
it and the simulator validates files against it, so both reject the same bad values with the
same message ``section.name: ...``.
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
import re
from typing import Any, Optional, Sequence

import numpy as np
from scipy.spatial.transform import Rotation
import yaml

from . import lie
from .control.exosystem import constant_velocity_model, Exosystem, Harmonic, harmonic_exosystem
from .control.input_checks import InputLimits
from .control.measurements import MeasurementModel
from .control.regulator import RegulatorConfig
from .control.theorem1 import Gains
from .lie.base import MatrixLieGroup

SECTIONS = ('exosystem', 'regulator', 'plant', 'simulation', 'direction_sensor')
SHARED = '/**'
INF = float('inf')


@dataclass(frozen=True)
class ParamSpec:
    """
    One parameter: kind is 'double', 'double_array', 'integer', 'bool', 'string' or 'names'.

    'names' is a list of ROS node names (each [A-Za-z_][A-Za-z0-9_]*, optionally with its
    namespace: '/ns/recorder').
    """

    name: str
    kind: str
    default: Any
    description: str
    low: float = -INF
    high: float = INF
    low_open: bool = False
    choices: tuple[str, ...] = ()
    allow_inf: bool = False

    def range_text(self) -> str:
        """Describe the allowed values, for error messages and descriptors."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        if self.kind == 'bool':
            return 'true or false'
        if self.kind == 'string':
            return 'any string'
        if self.kind == 'names':
            return "a list of ROS node names, e.g. ['recorder'] or ['/ns/recorder']"
        parts = []
        if self.low > -INF:
            parts.append(('> ' if self.low_open else '>= ') + f'{self.low:g}')
        if self.high < INF:
            parts.append(f'<= {self.high:g}')
        text = ' and '.join(parts) if parts else 'any finite value'
        return text + ' (inf = no limit)' if self.allow_inf else text


def _p(name, kind, default, description, **kw) -> ParamSpec:
    return ParamSpec(name, kind, default, description, **kw)


GROUP_NAMES = ('SO3', 'SE2', 'SE3', 'SL3')

#: Parameters of each section; '/**' parameters are visible to every node.
PARAMETERS: dict[str, tuple[ParamSpec, ...]] = {
    SHARED: (
        _p('group', 'string', 'SO3', 'matrix Lie group of plant and exosystem',
           choices=GROUP_NAMES),
        _p('reference_directions', 'double_array', [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
           'known reference vectors y°_i, concatenated (n values each; SO(3): unit '
           'directions in the exosystem frame)'),
        _p('harmonic_frequencies', 'double_array', [1.0, 5.0, 7.0],
           'frequencies (rad/s) of the exosystem velocity, known to the internal model',
           low=0.0, low_open=True),
        _p('include_constant', 'bool', False,
           'exosystem velocity has a constant term (modelled by the internal model)'),
        _p('control_period', 'double', 0.01, 'control period dt (s)', low=1e-5, high=1.0),
        _p('vehicle_initial_attitude_ypr_deg', 'double_array', [],
           'SO(3) initial attitude R(0) of the vehicle (deg, Z-Y-X), known to plant and '
           'regulator; empty = use vehicle_initial_pose'),
        _p('vehicle_initial_pose', 'double_array', [],
           'initial X(0) of the vehicle as an n x n row-major matrix; empty = identity'),
        _p('timing', 'string', 'lockstep',
           'ROS nodes: lockstep (the plant owns /clock and advances one step per command: '
           'deterministic, as fast as the machine allows) or realtime (every node on its own '
           'wall timer at control_period)', choices=('lockstep', 'realtime')),
        _p('start_time', 'double', 1.0,
           'ROS nodes, lockstep: ROS time (s) of step 0 (> 0: sim time reads 0 until the '
           'first /clock); simulator time t = ROS time - start_time', low=0.0, low_open=True,
           high=1e9),
    ),
    'exosystem': (
        _p('harmonic_amplitudes', 'double_array', [1.0, 0.0, 0.0, 0.0, 2.0, 0.0,
                                                   0.0, 0.0, 3.0],
           'velocity amplitude vector per frequency (k values each, rad/s or m/s)'),
        _p('harmonic_phases', 'double_array', [],
           'phase (rad) per frequency and axis (k values each); empty = all zero'),
        _p('constant_velocity', 'double_array', [],
           'constant velocity term (k values); empty = zero'),
        _p('initial_attitude_ypr_deg', 'double_array', [],
           'SO(3) initial attitude of the exosystem: yaw, pitch, roll (deg, Z-Y-X); '
           'empty = use initial_pose'),
        _p('initial_pose', 'double_array', [],
           'initial X_d(0) as an n x n row-major matrix; empty = identity'),
    ),
    'regulator': (
        _p('mode', 'string', 'backstepping',
           'backstepping: torque (Prop. 3); kinematic: body rate (Prop. 2); '
           'general: Theorem 1 body velocity on any group',
           choices=('backstepping', 'kinematic', 'general')),
        _p('law', 'string', 'corrected',
           'backstepping law: corrected (Lyapunov-consistent) or printed (as in the paper)',
           choices=('corrected', 'printed')),
        _p('internal_model', 'string', 'full',
           'full: exosystem model S, C; constant: S = 0, C = I (ACC15 PI); '
           'none: proportional feedback only (k_i = 0)', choices=('full', 'constant', 'none')),
        _p('k_p', 'double', 2.0, 'proportional gain k_p', low=0.0, low_open=True, high=1e6),
        _p('k_i', 'double', 0.4, 'internal-model gain k_I', low=0.0, high=1e6),
        _p('k_d', 'double', 2.0, 'rate gain k_D (backstepping)', low=0.0, high=1e6),
        _p('inertia', 'double_array', [2.0, 1.5, 1.0],
           "controller's inertia J (kg m^2): 3 diagonal entries or 9 row-major"),
        _p('direction_weights', 'double_array', [],
           'positive weight per reference direction; empty = all 1', low=0.0, low_open=True),
        _p('reference_element', 'double_array', [],
           'X_r as an n x n row-major matrix; empty = identity'),
        _p('command_prediction', 'string', 'linear',
           'sampled data: linear sends u_k + (u_k - u_(k-1))/2 (compensates the half-period '
           'delay of the zero-order hold), none sends u_k', choices=('linear', 'none')),
        _p('feedforward', 'bool', False,
           'baseline: subscribe to the inertial reference velocity and use it instead of '
           'the internal model'),
        _p('diagnostics_period', 'double', 1.0,
           'ROS regulator node: period (s of ROS time) of the /diagnostics messages',
           low=0.0, low_open=True, high=3600.0),
        _p('torque_limit', 'double_array', [],
           'backstepping: per-axis bound |Gamma_a| <= limit_a (N m) of the torque command, '
           '3 values; empty = none', low=0.0, low_open=True, allow_inf=True),
        _p('rate_limit', 'double_array', [],
           'kinematic: per-axis bound (rad/s) of the body-rate command, 3 values (general '
           'mode: one per velocity component); empty = none', low=0.0, low_open=True,
           allow_inf=True),
        _p('anti_windup', 'bool', True,
           'while the command saturates, the internal model follows its own dynamics '
           '(no innovation)'),
        _p('input_timeout', 'double', 0.05,
           'a measurement whose last valid sample is older than this (s) is stale: the '
           'regulator publishes the safe (zero) command; >= control_period', low=0.0,
           low_open=True, high=3600.0),
        _p('body_frame', 'string', 'base_link',
           'frame_id required of the measured directions and the Imu; empty = not checked'),
        _p('normalize_tolerance', 'double', 0.05,
           'a measured direction whose norm differs from |y_i^r| by at most this fraction '
           'is rescaled to |y_i^r|; beyond, it is rejected', low=0.0, low_open=True,
           high=1.0),
        _p('max_rate', 'double', 100.0,
           'a measured |angular velocity| above this (rad/s) is rejected', low=0.0,
           low_open=True, high=1e6),
        _p('attitude_source', 'string', 'gyro',
           "gyro: propagate the attitude from the measured rates, starting at "
           "vehicle_initial_attitude; estimator: the vehicle estimator's attitude (see "
           "attitude_topic_type), aligned by stamp with the rate; no X(0) needed",
           choices=('gyro', 'estimator')),
        _p('attitude_topic_type', 'string', 'imu',
           'attitude_source estimator: imu (sensor_msgs/Imu.orientation on imu, used when '
           'orientation_covariance[0] != -1, REP 145), quaternion '
           '(geometry_msgs/QuaternionStamped on attitude) or odometry (nav_msgs/Odometry '
           'on odom, pose.pose.orientation)', choices=('imu', 'quaternion', 'odometry')),
        _p('estimator_gain', 'double', 1.0,
           "attitude_source estimator: fraction kappa of the way from the gyro-propagated "
           "attitude to the estimate taken each period (1: the estimate as is; < 1: a "
           "complementary filter averaging the estimate's white error over ~dt/kappa)",
           low=0.0, low_open=True, high=1.0),
        _p('disturbance_estimate', 'bool', False,
           'backstepping: estimate a constant body-frame disturbance torque d_hat '
           "(d_hat' = k_gamma Omega~) and subtract it from the torque"),
        _p('k_gamma', 'double', 1.0, 'adaptation gain k_gamma of the disturbance estimate',
           low=0.0, low_open=True, high=1e6),
        _p('disturbance_limit', 'double_array', [],
           'per-axis bound |d_hat_a| <= limit_a (N m) of the disturbance estimate, 3 '
           'values; empty = none', low=0.0, low_open=True, allow_inf=True),
        _p('lockstep_deadline', 'double', 0.1,
           'ROS regulator node, lockstep: wall time (s) from the first message of a step '
           'until the step is decided with the inputs at hand (lost messages)', low=0.0,
           low_open=True, high=60.0),
    ),
    'plant': (
        _p('model', 'string', 'auto',
           'rigid_body (torque input), kinematic (velocity input) or auto (from '
           'regulator mode: backstepping -> rigid_body)',
           choices=('auto', 'rigid_body', 'kinematic')),
        _p('inertia', 'double_array', [2.0, 1.5, 1.0],
           'true inertia J (kg m^2): 3 diagonal entries or 9 row-major'),
        _p('initial_rate', 'double_array', [0.0, 0.0, 0.0], 'initial body rate (rad/s)'),
        _p('integrator_substeps', 'integer', 1,
           'RKMK4 substeps per control period', low=1, high=10000),
        _p('direction_noise_std', 'double', 0.0,
           'std of Gaussian noise added to each measured direction', low=0.0, high=10.0),
        _p('rate_noise_std', 'double', 0.0, 'std of Gaussian gyro noise (rad/s)',
           low=0.0, high=100.0),
        _p('noise_seed', 'integer', 0, 'seed of the measurement noise', low=0, high=2**31 - 1),
        _p('gyro_bias', 'double_array', [0.0, 0.0, 0.0],
           'constant gyro bias (rad/s), 3 values, in the raw rate', low=-10.0, high=10.0),
        _p('gyro_bias_random_walk', 'double', 0.0,
           'gyro bias random walk (rad/s/sqrt(s)), per axis', low=0.0, high=10.0),
        _p('estimator', 'bool', False,
           "the vehicle has an attitude estimator: imu carries its attitude "
           "(orientation) and bias-corrected rates, imu/data_raw the raw gyro"),
        _p('estimator_attitude_noise_deg', 'double', 0.0,
           "std (deg, per axis) of the estimator attitude's white error", low=0.0,
           high=180.0),
        _p('estimator_attitude_drift', 'double', 0.0,
           "random-walk rate (deg/sqrt(s), per axis) of the estimator attitude's slow "
           'error', low=0.0, high=100.0),
        _p('estimator_rate_bias', 'double_array', [0.0, 0.0, 0.0],
           'residual bias (rad/s, 3 values) of the estimator\'s bias-corrected rates',
           low=-10.0, high=10.0),
        _p('imu_rate_multiple', 'integer', 1,
           'IMU samples per control period (the IMU may run faster than the control loop)',
           low=1, high=1000),
        _p('disturbance_torque', 'double_array', [0.0, 0.0, 0.0],
           'constant body-frame disturbance torque d (N m, 3 values) on the rigid body',
           low=-1e6, high=1e6),
        _p('publish_directions', 'bool', True,
           'ROS plant node: publish measurements/direction_<i> from the true attitude (a '
           'direct sensor); false when direction_sensor_node computes them'),
        _p('duration', 'double', 0.0,
           'ROS plant node: stop after this simulated time (s); 0 = run until shut down',
           low=0.0, high=1e7),
        _p('watchdog_period', 'double', 0.5,
           'ROS plant node, lockstep: wall time (s) without progress after which the current '
           'step is re-published', low=0.01, high=60.0),
        _p('start_delay', 'double', 0.5,
           'ROS plant node, lockstep: wall time (s) the endpoints must stay matched before '
           'step 0 (lets late subscribers such as recorders match first)', low=0.0,
           high=600.0),
        _p('wait_for_nodes', 'names', [],
           'ROS plant node, lockstep: before step 0, wait until each of these nodes has a '
           'matched subscription on every topic the loop publishes (e.g. an external '
           "recorder: ['recorder']), at most wait_for_nodes_timeout s; [] = no wait"),
        _p('wait_for_nodes_timeout', 'double', 60.0,
           'ROS plant node, lockstep: wall time (s) to wait for wait_for_nodes; then the '
           'loop starts anyway and the log names what was missing', low=0.0, low_open=True,
           high=3600.0),
        _p('command_timeout', 'double', 0.1,
           'ROS plant node, real time: after this long (s, plant clock) without a new '
           'command the plant applies zero (torque or body rate) until one comes; 0 = '
           'hold the last command forever', low=0.0, high=1e6),
    ),
    'simulation': (
        _p('duration', 'double', 400.0, 'simulated time (s)', low=0.0, low_open=True,
           high=1e7),
        _p('mode', 'string', 'continuous',
           'continuous: law inside the integrator stages; sampled: zero-order hold at '
           'control_period, as the ROS node does', choices=('continuous', 'sampled')),
        _p('dt', 'double', 0.0, 'integration step (s) of continuous mode; 0 = control_period',
           low=0.0, high=1.0),
    ),
    'direction_sensor': (
        _p('attitude_topic_type', 'string', 'imu',
           "the vehicle estimator's attitude: imu (sensor_msgs/Imu.orientation on imu, "
           'used when orientation_covariance[0] != -1, REP 145), quaternion '
           '(geometry_msgs/QuaternionStamped on attitude) or odometry (nav_msgs/Odometry '
           'on odom, pose.pose.orientation; child_frame_id must be body_frame)',
           choices=('imu', 'quaternion', 'odometry')),
        _p('direction_noise_std', 'double', 0.0,
           'std of Gaussian noise added to each published direction', low=0.0, high=10.0),
        _p('noise_seed', 'integer', 0, 'seed of the direction noise', low=0, high=2**31 - 1),
        _p('body_frame', 'string', 'base_link',
           'frame_id of the published directions (and required of the Imu frame and the '
           'Odometry child_frame_id; empty = not checked)'),
        _p('max_age', 'double', 0.05,
           'realtime: the newest reference direction is used if its stamp is within this '
           '(s) of the attitude stamp', low=0.0, low_open=True, high=3600.0),
    ),
}


def spec(section: str, name: str) -> ParamSpec:
    """Return the ParamSpec of `section.name` (KeyError with the known names otherwise)."""
    for item in PARAMETERS[section]:
        if item.name == name:
            return item
    raise KeyError(f'{section}.{name}: unknown parameter')


def node_parameters(section: str) -> tuple[ParamSpec, ...]:
    """Parameters a node declares: the shared ones plus its own section."""
    return PARAMETERS[SHARED] + PARAMETERS[section]


def check_value(section: str, item: ParamSpec, value: Any) -> Any:
    """Validate and normalise one value; ValueError 'section.name: ...' otherwise."""
    where = f'{section}.{item.name}'
    if item.kind == 'string':
        if not isinstance(value, str):
            raise ValueError(f'{where}: expected a string ({item.range_text()}), got {value!r}')
        if item.choices and value not in item.choices:
            raise ValueError(f'{where}: must be {item.range_text()}, got {value!r}')
        return value
    if item.kind == 'bool':
        if not isinstance(value, bool):
            raise ValueError(f'{where}: expected true or false, got {value!r}')
        return value
    if item.kind == 'integer':
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f'{where}: expected an integer ({item.range_text()}), '
                             f'got {value!r}')
        _check_range(where, item, float(value))
        return int(value)
    if item.kind == 'double':
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise ValueError(f'{where}: expected a number ({item.range_text()}), got {value!r}')
        _check_range(where, item, float(value))
        return float(value)
    if item.kind == 'double_array':
        if not isinstance(value, (list, tuple, np.ndarray)):
            raise ValueError(f'{where}: expected a list of numbers, got {value!r}')
        out = []
        for j, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)):
                raise ValueError(f'{where}[{j}]: expected a number, got {v!r}')
            _check_range(f'{where}[{j}]', item, float(v))
            out.append(float(v))
        return out
    if item.kind == 'names':
        if not isinstance(value, (list, tuple)):
            raise ValueError(f'{where}: expected {item.range_text()}, got {value!r}')
        for j, v in enumerate(value):
            if not isinstance(v, str) or not _NODE_NAME_RE.match(v):
                raise ValueError(f'{where}[{j}]: expected a ROS node name '
                                 f"([A-Za-z_][A-Za-z0-9_]*, optionally '/ns/name'), got {v!r}")
        return [str(v) for v in value]
    raise AssertionError(item.kind)


_NODE_NAME_RE = re.compile(r'^(/[A-Za-z_][A-Za-z0-9_]*)*/?[A-Za-z_][A-Za-z0-9_]*$')


def _check_range(where: str, item: ParamSpec, v: float) -> None:
    ok = (math.isfinite(v) or (item.allow_inf and v == INF)) and v <= item.high and (
        v > item.low if item.low_open else v >= item.low)
    if not ok:
        raise ValueError(f'{where}: must be {item.range_text()}, got {v!r}')


def resolve(section: str, values: dict[str, Any]) -> dict[str, Any]:
    """Defaults of `section` (shared + own) overridden by `values`, all validated."""
    out = {}
    known = {item.name: item for item in node_parameters(section)}
    for name, value in values.items():
        if name not in known and name != 'use_sim_time':
            raise ValueError(f'{section}.{name}: unknown parameter (known: '
                             f'{", ".join(sorted(known))})')
    for name, item in known.items():
        out[name] = check_value(section, item, values.get(name, item.default))
    return out


# --------------------------------------------------------------------------- builders
def _matrix(where: str, flat: Sequence[float], n: int) -> Optional[np.ndarray]:
    if len(flat) == 0:
        return None
    if len(flat) != n * n:
        raise ValueError(f'{where}: expected {n * n} values (an {n} x {n} row-major matrix), '
                         f'got {len(flat)}')
    return np.asarray(flat, dtype=float).reshape(n, n)


def _inertia(where: str, flat: Sequence[float]) -> np.ndarray:
    if len(flat) == 3:
        J = np.diag(flat)
    elif len(flat) == 9:
        J = np.asarray(flat, dtype=float).reshape(3, 3)
    else:
        raise ValueError(f'{where}: expected 3 diagonal entries or 9 row-major values, '
                         f'got {len(flat)}')
    if np.max(np.abs(J - J.T)) > 1e-9 * max(1.0, np.max(np.abs(J))):
        raise ValueError(f'{where}: must be symmetric, got {J.tolist()}')
    eig = np.linalg.eigvalsh(J)
    if eig[0] <= 0.0:
        raise ValueError(f'{where}: must be positive definite, eigenvalues {eig.tolist()}')
    return J


def ypr_to_matrix(ypr_deg: Sequence[float]) -> np.ndarray:
    """Rotation R = Rz(yaw) Ry(pitch) Rx(roll) from degrees, (3, 3)."""
    return Rotation.from_euler('ZYX', ypr_deg, degrees=True).as_matrix()


def _initial_element(section: str, group: MatrixLieGroup, values: dict,
                     prefix: str = '') -> np.ndarray:
    ypr_key, pose_key = f'{prefix}initial_attitude_ypr_deg', f'{prefix}initial_pose'
    ypr = values.get(ypr_key, [])
    if ypr:
        if group.name != 'SO3':
            raise ValueError(f'{section}.{ypr_key}: only for group SO3 '
                             f'(group is {group.name}); use {section}.{pose_key}')
        if len(ypr) != 3:
            raise ValueError(f'{section}.{ypr_key}: expected 3 values '
                             f'(yaw, pitch, roll in degrees), got {len(ypr)}')
        return ypr_to_matrix(ypr)
    X = _matrix(f'{section}.{pose_key}', values.get(pose_key, []), group.matrix_dim)
    if X is None:
        return np.eye(group.matrix_dim)
    group.check_element(X, name=f'{section}.{pose_key}')
    return X


def vehicle_initial_pose(values: dict) -> np.ndarray:
    """Vehicle's X(0) from the shared vehicle_initial_* parameters (identity if empty)."""
    group = lie.get_group(values['group'])
    return _initial_element('/**', group, values, prefix='vehicle_')


def _directions(values: dict, group: MatrixLieGroup) -> np.ndarray:
    flat = values['reference_directions']
    n = group.matrix_dim
    if len(flat) == 0 or len(flat) % n:
        raise ValueError(f'/**.reference_directions: expected a multiple of {n} values '
                         f'({group.name} acts on R^{n}), got {len(flat)}')
    return np.asarray(flat, dtype=float).reshape(-1, n)


def build_directions(values: dict) -> np.ndarray:
    """Return the reference vectors y°_i (nu, n) of the shared reference_directions."""
    return _directions(values, lie.get_group(values['group']))


def build_exosystem(values: dict) -> tuple[Exosystem, np.ndarray]:
    """Build the true exosystem (S, C, w0) and X_d(0) from resolved 'exosystem' values."""
    group = lie.get_group(values['group'])
    k = group.tangent_dim
    freqs = values['harmonic_frequencies']
    amps = values['harmonic_amplitudes']
    phases = values['harmonic_phases'] or [0.0] * (k * len(freqs))
    if len(amps) != k * len(freqs):
        raise ValueError(f'exosystem.harmonic_amplitudes: expected {k} values per frequency '
                         f'({len(freqs)} frequencies -> {k * len(freqs)}), got {len(amps)}')
    if len(phases) != k * len(freqs):
        raise ValueError(f'exosystem.harmonic_phases: expected {k * len(freqs)} values '
                         f'({k} per frequency) or none, got {len(phases)}')
    harmonics = [Harmonic(f, amps[j * k:(j + 1) * k], phases[j * k:(j + 1) * k])
                 for j, f in enumerate(freqs)]
    const = values['constant_velocity'] or None
    if const is not None and not values['include_constant']:
        raise ValueError('exosystem.constant_velocity: set /**.include_constant: true so the '
                         'internal model knows about the constant term')
    if const is not None and len(const) != k:
        raise ValueError(f'exosystem.constant_velocity: expected {k} values, got {len(const)}')
    if not harmonics and not values['include_constant']:
        raise ValueError('/**.harmonic_frequencies: empty; give at least one frequency or set '
                         '/**.include_constant: true')
    exo = harmonic_exosystem(harmonics, k, constant=const,
                             include_constant=values['include_constant'])
    return exo, _initial_element('exosystem', group, values)


def build_regulator(values: dict) -> RegulatorConfig:
    """Build the RegulatorConfig from resolved 'regulator' values (what it knows)."""
    group = lie.get_group(values['group'])
    k = group.tangent_dim
    y_ring = _directions(values, group)
    weights = values['direction_weights'] or None
    if weights is not None and len(weights) != y_ring.shape[0]:
        raise ValueError(f'regulator.direction_weights: expected {y_ring.shape[0]} values (one '
                         f'per reference direction), got {len(weights)}')
    X_r = _matrix('regulator.reference_element', values['reference_element'],
                  group.matrix_dim)
    if X_r is not None:
        group.check_element(X_r, name='regulator.reference_element')
    meas = MeasurementModel(y_ring, X_r=X_r, weights=weights)
    k_i = values['k_i']
    model = values['internal_model']
    if model == 'full':
        freqs = values['harmonic_frequencies']
        exo = harmonic_exosystem([Harmonic(f, [0.0] * k) for f in freqs], k,
                                 include_constant=values['include_constant'])
    else:
        exo = constant_velocity_model(k)
        if model == 'none':
            k_i = 0.0
    mode = values['mode']
    if group.name != 'SO3' and mode != 'general':
        raise ValueError(f"regulator.mode: '{mode}' needs group SO3; use 'general' for "
                         f'{group.name}')
    return RegulatorConfig(
        mode=mode, gains=Gains(values['k_p'], k_i, values['k_d']), internal_model=exo,
        measurements=meas, group=group, law=values['law'],
        command_prediction=values['command_prediction'],
        inertia=_inertia('regulator.inertia', values['inertia']),
        command_limit=command_limit(values), anti_windup=values.get('anti_windup', True),
        disturbance_estimate=values['disturbance_estimate'] and _backstepping(values),
        k_gamma=values['k_gamma'], estimator_gain=values['estimator_gain'],
        disturbance_limit=_three('regulator.disturbance_limit', values['disturbance_limit'],
                                 empty_ok=True))


def _backstepping(values: dict) -> bool:
    if values['mode'] != 'backstepping':
        raise ValueError(f"regulator.disturbance_estimate: needs mode backstepping (a torque "
                         f"input), got mode {values['mode']!r}")
    return True


def _three(where: str, flat: Sequence[float], empty_ok: bool = False) -> Optional[np.ndarray]:
    """Return 3 values as an array (None for an empty list when empty_ok)."""
    if empty_ok and len(flat) == 0:
        return None
    if len(flat) != 3:
        raise ValueError(f'{where}: expected 3 values (one per axis)'
                         + (' or none' if empty_ok else '') + f', got {len(flat)}')
    return np.asarray(flat, dtype=float)


def command_limit(values: dict) -> Optional[np.ndarray]:
    """
    Return the per-axis command bound of the active mode (None: no limit).

    torque_limit bounds the backstepping torque, rate_limit the kinematic body rate (or the
    general body velocity); both are checked (3 values, or tangent_dim for rate_limit in
    mode general, or none) whichever mode is active.
    """
    group = lie.get_group(values['group'])
    mode = values['mode']
    rate_dim = group.tangent_dim if mode == 'general' else 3
    limits = {}
    for name, n in (('torque_limit', 3), ('rate_limit', rate_dim)):
        flat = values.get(name, [])
        if len(flat) not in (0, n):
            raise ValueError(f'regulator.{name}: expected {n} values (one per axis) or none, '
                             f'got {len(flat)}')
        limits[name] = np.asarray(flat, dtype=float) if len(flat) else None
    limit = limits['torque_limit' if mode == 'backstepping' else 'rate_limit']
    if limit is None or np.all(np.isinf(limit)):
        return None
    return limit


def build_input_limits(values: dict) -> InputLimits:
    """Build the measurement acceptance limits from resolved 'regulator' values."""
    timeout = values['input_timeout']
    period = values['control_period']
    if timeout < period * (1.0 - 1e-9):
        raise ValueError(f'regulator.input_timeout: must be >= control_period ({period:g} s), '
                         f'got {timeout!r}')
    return InputLimits(normalize_tolerance=values['normalize_tolerance'],
                       max_rate=values['max_rate'], timeout=timeout)


@dataclass(frozen=True, eq=False)
class PlantConfig:
    """
    True plant: model 'rigid_body' | 'kinematic', inertia J (3, 3), X(0), rate(0), noise.

    initial_pose is the vehicle's X(0) (shared with a gyro-propagating regulator, which
    then propagates it from the measured rates).  The sensors (:mod:`.sim.sensors`): gyro
    bias (constant plus random walk, rad/s and rad/s/sqrt(s)), gyro noise rate_noise_std,
    and with `estimator` an attitude estimate R exp(eps) whose error eps is white (std
    estimator_attitude_noise, rad) plus a random walk (estimator_attitude_drift,
    rad/sqrt(s)), with bias-corrected rates (residual bias estimator_rate_bias);
    imu_rate_multiple IMU samples per control period; disturbance_torque: a constant
    body-frame torque d added to the command (rigid body).
    """

    model: str
    inertia: np.ndarray
    initial_pose: np.ndarray
    initial_rate: np.ndarray
    substeps: int
    direction_noise_std: float
    rate_noise_std: float
    noise_seed: int
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_bias_random_walk: float = 0.0
    estimator: bool = False
    estimator_attitude_noise: float = 0.0
    estimator_attitude_drift: float = 0.0
    estimator_rate_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    imu_rate_multiple: int = 1
    disturbance_torque: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def has_sensor_errors(self) -> bool:
        """Return whether any gyro bias or estimator error is configured."""
        return bool(np.any(self.gyro_bias != 0.0) or self.gyro_bias_random_walk > 0.0
                    or (self.estimator and (self.estimator_attitude_noise > 0.0
                                            or self.estimator_attitude_drift > 0.0
                                            or np.any(self.estimator_rate_bias != 0.0))))


def build_plant(values: dict, regulator_mode: str) -> PlantConfig:
    """Build the PlantConfig from resolved 'plant' values ('auto' follows the regulator)."""
    group = lie.get_group(values['group'])
    model = values['model']
    if model == 'auto':
        model = 'rigid_body' if regulator_mode == 'backstepping' else 'kinematic'
    if model == 'rigid_body' and group.name != 'SO3':
        raise ValueError(f'plant.model: rigid_body needs group SO3 (group is {group.name})')
    rate = np.asarray(values['initial_rate'], dtype=float)
    if model == 'rigid_body' and rate.shape != (3,):
        raise ValueError(f'plant.initial_rate: expected 3 values, got {rate.size}')
    disturbance = _three('plant.disturbance_torque', values['disturbance_torque'])
    if model != 'rigid_body' and np.any(disturbance != 0.0):
        raise ValueError(f'plant.disturbance_torque: only for a rigid_body plant (model is '
                         f'{model})')
    return PlantConfig(model=model, inertia=_inertia('plant.inertia', values['inertia']),
                       initial_pose=vehicle_initial_pose(values),
                       initial_rate=rate if model == 'rigid_body' else np.zeros(0),
                       substeps=values['integrator_substeps'],
                       direction_noise_std=values['direction_noise_std'],
                       rate_noise_std=values['rate_noise_std'],
                       noise_seed=values['noise_seed'],
                       gyro_bias=_three('plant.gyro_bias', values['gyro_bias']),
                       gyro_bias_random_walk=values['gyro_bias_random_walk'],
                       estimator=values['estimator'],
                       estimator_attitude_noise=math.radians(
                           values['estimator_attitude_noise_deg']),
                       estimator_attitude_drift=math.radians(values['estimator_attitude_drift']),
                       estimator_rate_bias=_three('plant.estimator_rate_bias',
                                                  values['estimator_rate_bias']),
                       imu_rate_multiple=values['imu_rate_multiple'],
                       disturbance_torque=disturbance)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A whole validated scenario file: raw resolved values plus the built dataclasses."""

    name: str
    values: dict[str, dict[str, Any]]
    group: MatrixLieGroup
    exosystem: Exosystem
    exosystem_initial: np.ndarray
    regulator: RegulatorConfig
    plant: PlantConfig
    control_period: float
    duration: float
    sim_mode: str
    sim_dt: float
    y_ring: np.ndarray = field(repr=False, default=None)


def read_yaml(path: str | Path, what: str, error: type = ValueError) -> Any:
    """Return the YAML document in `path`; `error` '<path>: <what> not found' or not YAML."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise error(f'{path}: {what} not found') from None
    except yaml.YAMLError as exc:
        raise error(f'{path}: not valid YAML: {exc}') from None


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ros2 params file into {section: {name: value}} (sections without namespace)."""
    data = read_yaml(path, 'scenario file')
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a mapping of node sections at the top level')
    out: dict[str, dict[str, Any]] = {}
    for key, body in data.items():
        section = str(key) if key == SHARED else str(key).strip('/').split('/')[-1]
        if section != SHARED and section not in SECTIONS:
            raise ValueError(f'{path}: unknown section {key!r} (known: {SHARED}, '
                             f'{", ".join(SECTIONS)})')
        if not isinstance(body, dict) or set(body) != {'ros__parameters'} \
                or not isinstance(body['ros__parameters'], dict):
            raise ValueError(f'{path}: section {key!r} must contain exactly one mapping '
                             f'"ros__parameters"')
        out.setdefault(section, {}).update(body['ros__parameters'])
    return out


def section_values(raw: dict[str, dict[str, Any]], section: str) -> dict[str, Any]:
    """Resolve the values a node named `section` sees: '/**' merged under its section."""
    shared = raw.get(SHARED, {})
    unknown_shared = set(shared) - {p.name for p in PARAMETERS[SHARED]} - {'use_sim_time'}
    if unknown_shared:
        raise ValueError(f'{SHARED}.{sorted(unknown_shared)[0]}: unknown shared parameter '
                         f'(known: {", ".join(p.name for p in PARAMETERS[SHARED])})')
    return resolve(section, {**shared, **raw.get(section, {})})


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file; ValueError naming the offending key otherwise."""
    raw = load_params_file(path)
    values = {s: section_values(raw, s) for s in SECTIONS}
    return build_scenario(Path(path).stem, values)


def build_scenario(name: str, values: dict[str, dict[str, Any]]) -> Scenario:
    """Build a Scenario from resolved values {section: {name: value}} (all SECTIONS)."""
    exo, X_d0 = build_exosystem(values['exosystem'])
    reg = build_regulator(values['regulator'])
    plant = build_plant(values['plant'], reg.mode)
    if plant.model == 'rigid_body' and reg.mode != 'backstepping':
        raise ValueError('plant.model: rigid_body takes a torque; regulator.mode must be '
                         f"backstepping (got {reg.mode!r})")
    if plant.model == 'kinematic' and reg.mode == 'backstepping':
        raise ValueError("plant.model: kinematic takes a velocity; regulator.mode "
                         "'backstepping' outputs a torque")
    if values['regulator']['attitude_source'] == 'estimator' and not plant.estimator:
        raise ValueError('regulator.attitude_source: estimator needs a vehicle with an '
                         'estimator; set plant.estimator: true (or attitude_source: gyro)')
    if values['regulator']['attitude_source'] == 'estimator' and reg.group.name != 'SO3':
        raise ValueError(f'regulator.attitude_source: estimator needs group SO3 (group is '
                         f'{reg.group.name})')
    sim = values['simulation']
    period = values['regulator']['control_period']
    return Scenario(
        name=name, values=values, group=reg.group, exosystem=exo,
        exosystem_initial=X_d0, regulator=reg,
        plant=plant, control_period=period, duration=sim['duration'], sim_mode=sim['mode'],
        sim_dt=sim['dt'] or period, y_ring=reg.measurements.y_ring)


def scenario_with(scenario: Scenario, section: str, name: Optional[str] = None,
                  **overrides: Any) -> Scenario:
    """
    Return a copy of `scenario` with parameters of one section replaced, revalidated.

    section: a node section ('regulator', 'plant', ...) or '/**' for a shared parameter
    (then every section sees the new value).  The values go through the same validation
    as a scenario file (ValueError 'section.name: ...'); name: the new scenario's name
    (default: unchanged).  Example: ``scenario_with(s, 'regulator', internal_model='none')``.
    """
    if section != SHARED and section not in SECTIONS:
        raise ValueError(f'{section}: unknown section (known: {SHARED}, {", ".join(SECTIONS)})')
    values = {s: dict(v) for s, v in scenario.values.items()}
    if section == SHARED:
        shared = {item.name for item in PARAMETERS[SHARED]}
        for key in overrides:
            if key not in shared:
                raise ValueError(f'{SHARED}.{key}: unknown shared parameter (known: '
                                 f'{", ".join(sorted(shared))})')
        targets: Sequence[str] = SECTIONS
    else:
        targets = (section,)
    for target in targets:
        values[target] = resolve(target, {**values[target], **overrides})
    return build_scenario(scenario.name if name is None else name, values)
