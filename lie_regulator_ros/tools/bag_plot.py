"""
``lie-regulator plot BAG``: the paper's figures from a recorded run of the loop.

The error metrics are computed from the recorded topics alone, as the demo's monitor does
from the live ones:

* tr(I - R_e), R_e = R^T R_d X_r^-1, from ``ground_truth/attitude`` (R) and
  ``reference/attitude`` (R_d), geometry_msgs/QuaternionStamped matched by stamp; X_r from
  the scenario (identity without one);
* |Omega~| = ``regulator/metrics[1]`` (one message per step, in step order; NaN in the
  kinematic mode, then not drawn);
* |w - delta| from ``regulator/internal_model`` and the exosystem of the scenario
  (w_k = expm(S dt)^k w0, as the simulator's reference generator), when the scenario is
  known and has the full internal model.

Time t = stamp - start_time (the simulator's time) with the scenario, else stamp - first
stamp. The scenario is the one ``lie-regulator demo`` stores in the bag
(:mod:`lie_regulator_ros.bag.loopbag`) unless ``--config`` names another. The figures are drawn by
:func:`lie_regulator_ros.sim.plots.plot_errors`, the simulator's function (whole run and a
zoom after 260 s); the same run gives the same curves as ``lie-regulator simulate
--mode sampled`` (tested to 1e-9). Needs rclpy to deserialise the messages.
"""

from dataclasses import dataclass
from dataclasses import field
import os
from pathlib import Path
from typing import Dict, List, Optional, Union

from lie_regulator_ros import config
from lie_regulator_ros.bag.loopbag import bag_scenario
from lie_regulator_ros.bag.loopbag import decode
from lie_regulator_ros.bag.loopbag import find_topic
from lie_regulator_ros.bag.loopbag import stamp_ns
from lie_regulator_ros.bag.reader import BagError
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.lie.so3 import quaternion_to_matrix
from lie_regulator_ros.sim.plots import plot_errors
import numpy as np

PathLike = Union[str, os.PathLike]
TRUTH = 'ground_truth/attitude'
REFERENCE = 'reference/attitude'
METRICS = 'regulator/metrics'
INTERNAL_MODEL = 'regulator/internal_model'


@dataclass
class BagMetrics:
    """
    The error metrics of a recorded run, one value per step with both attitudes.

    :ivar t: (T,) time in s (simulator time when the scenario is known).
    :ivar stamps: (T,) the steps' stamps in ns.
    :ivar metrics: ``attitude_error``, ``rate_error``, ``internal_model_error`` ((T,) or
        None), the keys of :func:`lie_regulator_ros.sim.plots.plot_errors`.
    :ivar notes: what was left out and why.
    """

    t: np.ndarray
    stamps: np.ndarray
    metrics: Dict[str, Optional[np.ndarray]]
    scenario: Optional[config.Scenario] = None
    scenario_source: str = 'none (X_r = I, t from the first stamp)'
    notes: List[str] = field(default_factory=list)


def _quaternions(reader: BagReader, topic: str) -> Dict[int, np.ndarray]:
    out: Dict[int, np.ndarray] = {}
    for message in reader.messages([topic]):
        msg = decode(message)
        q = msg.quaternion
        out.setdefault(stamp_ns(msg), quaternion_to_matrix(q.x, q.y, q.z, q.w))
    return out


def _arrays(reader: BagReader, topic: Optional[str]) -> List[np.ndarray]:
    if topic is None:
        return []
    return [np.array(decode(m).data, dtype=float) for m in reader.messages([topic])]


def _exosystem_states(scenario: config.Scenario, steps: np.ndarray) -> np.ndarray:
    """Return w(k dt) for the (sorted) steps: w_{k+1} = expm(S dt) w_k from w0."""
    exo = scenario.exosystem
    phi = exo.transition(scenario.control_period)
    out = np.empty((len(steps), exo.state_dim))
    w, at = exo.w0.copy(), 0
    for j, k in enumerate(steps.tolist()):
        while at < k:
            w = phi @ w
            at += 1
        out[j] = w
    return out


def bag_metrics(bag: PathLike, config_path: Optional[PathLike] = None,
                namespace: Optional[str] = None) -> BagMetrics:
    """
    Compute tr(I - R_e), |Omega~| and |w - delta| per step from a bag of the loop.

    :param bag: bag directory or ``.mcap`` file.
    :param config_path: scenario file (default: the one stored in the bag, if any).
    :param namespace: the loop's namespace when the bag holds several loops.
    :raises BagError: if the bag lacks the attitude topics.
    :raises ValueError: for an invalid scenario file.
    """
    reader = BagReader(bag)
    topics = list(reader.topics)
    truth_topic = find_topic(topics, TRUTH, namespace)
    reference_topic = find_topic(topics, REFERENCE, namespace)
    if truth_topic is None or reference_topic is None:
        raise BagError(f'{bag}: needs the topics {TRUTH} and {REFERENCE} of the loop '
                       f'(recorded: {", ".join(sorted(topics)) or "none"})')
    source = bag_scenario(reader.metadata, config_path)
    scenario = source.scenario if source is not None else None
    if source is not None:
        source.cleanup()
    truth = _quaternions(reader, truth_topic)
    reference = _quaternions(reader, reference_topic)
    stamps = np.array(sorted(set(truth) & set(reference)), dtype=np.int64)
    if stamps.size == 0:
        raise BagError(f'{bag}: no stamp has both {truth_topic} and {reference_topic}')
    notes: List[str] = []
    X_r = np.eye(3)
    if scenario is not None and scenario.regulator.measurements.X_r is not None:
        X_r = scenario.regulator.measurements.X_r
    X_r_inv = np.linalg.inv(X_r)
    R = np.stack([truth[s] for s in stamps.tolist()])
    R_d = np.stack([reference[s] for s in stamps.tolist()])
    attitude = 3.0 - np.einsum('kba,kbc,ca->k', R, R_d, X_r_inv)

    if scenario is not None:
        start_ns = int(round(scenario.values['regulator']['start_time'] * 1e9))
        dt_ns = int(round(scenario.control_period * 1e9))
    else:
        start_ns = int(stamps[0])
        dt_ns = int(np.min(np.diff(stamps))) if stamps.size > 1 else 1
    steps = (stamps - start_ns) // dt_ns
    on_grid = ((stamps - start_ns) % dt_ns == 0) & (steps >= 0)
    if not np.all(on_grid):
        notes.append(f'{int(np.count_nonzero(~on_grid))} stamps off the step grid')
    t = (stamps - start_ns) / 1e9

    metrics = _arrays(reader, find_topic(topics, METRICS, namespace))
    rate_error = None
    if metrics and len(metrics) > int(steps.max()) and np.all(on_grid):
        values = np.array([m[1] if m.size > 1 else np.nan for m in metrics])[steps]
        rate_error = None if np.all(np.isnan(values)) else values
    elif metrics:
        notes.append(f'|Omega~|: {len(metrics)} regulator/metrics messages for '
                     f'{int(steps.max()) + 1} steps; not drawn')
    else:
        notes.append('|Omega~|: no regulator/metrics topic')

    im_error = None
    deltas = _arrays(reader, find_topic(topics, INTERNAL_MODEL, namespace))
    if scenario is None:
        notes.append('|w - delta|: needs the scenario (--config)')
    elif not deltas:
        notes.append('|w - delta|: no regulator/internal_model topic')
    elif scenario.values['regulator']['internal_model'] != 'full' or \
            scenario.regulator.internal_model.state_dim != scenario.exosystem.state_dim:
        notes.append('|w - delta|: the internal model is not the full exosystem')
    elif len(deltas) > int(steps.max()) and np.all(on_grid):
        delta = np.stack([deltas[k] for k in steps.tolist()])
        im_error = np.linalg.norm(_exosystem_states(scenario, steps) - delta, axis=1)
    else:
        notes.append(f'|w - delta|: {len(deltas)} internal-model messages for '
                     f'{int(steps.max()) + 1} steps; not drawn')
    return BagMetrics(
        t=t, stamps=stamps, scenario=scenario,
        scenario_source=(source.source if source is not None
                         else 'none (X_r = I, t from the first stamp)'),
        metrics={'attitude_error': attitude, 'rate_error': rate_error,
                 'internal_model_error': im_error}, notes=notes)


def plot_bag(bag: PathLike, out_dir: Optional[PathLike] = None,
             config_path: Optional[PathLike] = None, namespace: Optional[str] = None,
             zoom_after: float = 260.0) -> tuple[List[Path], BagMetrics]:
    """
    Draw ``<name>_bag_errors.png`` (and ``..._zoom.png`` after ``zoom_after`` s) from a bag.

    :param out_dir: output directory (default: the directory that contains the bag).
    :returns: the PNG paths and the metrics drawn.
    """
    data = bag_metrics(bag, config_path, namespace)
    bag_path = Path(bag)
    bag_dir = bag_path if bag_path.is_dir() else bag_path.parent
    out = Path(out_dir) if out_dir is not None else bag_dir.resolve().parent
    name = data.scenario.name if data.scenario is not None else bag_dir.name
    paths = plot_errors(data.t, data.metrics, out, f'{name}_bag', zoom_after=zoom_after,
                        title=f'{name}: from the bag {bag_path} ({len(data.t)} steps)')
    return paths, data
