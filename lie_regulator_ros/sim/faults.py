"""
Fault injection in the sampled-data loop: lost, late, noisy and corrupt measurements.

:func:`simulate_faults` runs the sampled loop of :mod:`.closed_loop` (same
:class:`~.components.ReferenceGenerator`, :class:`~.components.SampledPlant`,
:class:`~lie_regulator_ros.control.regulator.SampledRegulator`) but every measurement
travels as a message (direction i: channel i, Imu: channel nu) through a
:class:`FaultModel` before the regulator sees it, and the regulator decides each step with
the ROS regulator node's rules: the messages go through an
:class:`~lie_regulator_ros.control.input_checks.InputGate` (validation, latest valid
sample per input), then :func:`~lie_regulator_ros.control.regulator.safe_step` steps on
the latest valid inputs if none is older than ``regulator.input_timeout``, else holds
(zero command, internal model without innovation).

Lockstep equivalence: in a lockstep ROS run the regulator decides step k when all its
messages are in or at its deadline, and the plant's watchdog re-publishes the step only if
none arrived; here a step whose messages are all dropped is re-sent (attempt 1, 2, ...)
in the same way.  Drop, noise and corruption decisions are pure functions of
(seed, step, channel, attempt) (:func:`message_uniform`), so a ROS test that drops with
:func:`drops_message` loses exactly the messages this simulation loses.
"""

from dataclasses import dataclass, field
import hashlib
import struct
from typing import Optional, Sequence

import numpy as np

from ..config import build_input_limits, Scenario
from ..control.input_checks import DIRECTION, InputGate, InputSpec, RATE
from ..control.regulator import RATE_KEY, safe_step, SampledRegulator
from .closed_loop import attitude_error, Trajectory
from .components import ReferenceGenerator, SampledPlant

_NS = 1_000_000_000
#: Kinds of corruption of a delivered message (FaultModel.corrupt), chosen per message.
CORRUPTIONS = ('nan', 'inf', 'huge', 'zero', 'scaled', 'wrong_frame')
#: Re-publications of a step whose messages were all lost (the plant's watchdog) at most.
MAX_ATTEMPTS = 100
_DROP, _NOISE, _CORRUPT, _KIND = 0, 1, 2, 3


def message_uniform(seed: int, step: int, channel: int, attempt: int, purpose: int) -> float:
    """Return a uniform number in [0, 1) that depends only on the arguments (a hash)."""
    digest = hashlib.blake2b(struct.pack('<5q', seed, step, channel, attempt, purpose),
                             digest_size=8).digest()
    return int.from_bytes(digest, 'little') / 2.0 ** 64


def message_normal(seed: int, step: int, channel: int, attempt: int) -> np.ndarray:
    """Return 3 standard normal numbers that depend only on the arguments."""
    return np.random.default_rng([seed, step, channel, attempt, _NOISE]).standard_normal(3)


@dataclass(frozen=True)
class FaultModel:
    """
    What happens to the measurement messages between the plant and the regulator.

    drop: probability that a message is lost (each direction and the Imu independently,
    re-drawn when the step is re-sent); direction_noise_std / rate_noise_std: Gaussian noise
    added per component (on top of the plant's own noise); corrupt: probability that a
    delivered message is corrupted (one of CORRUPTIONS, all of which the regulator must
    reject; on the Imu 'zero' is a valid rate and becomes 'huge'); delay_steps: every
    message reaches the regulator this many control periods late; blackout: (start, end)
    windows of simulated time (s) in which nothing arrives; restart_steps: the regulator
    restarts (fresh internal model and attitude estimate X(0), empty input memory) at
    these steps, like a killed and restarted node.
    """

    drop: float = 0.0
    direction_noise_std: float = 0.0
    rate_noise_std: float = 0.0
    corrupt: float = 0.0
    delay_steps: int = 0
    blackout: tuple[tuple[float, float], ...] = ()
    restart_steps: tuple[int, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        """Validate the ranges."""
        for name in ('drop', 'corrupt'):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f'{name}: must be in [0, 1), got {value!r}')
        for name in ('direction_noise_std', 'rate_noise_std'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name}: must be >= 0, got {value!r}')
        if self.delay_steps < 0:
            raise ValueError(f'delay_steps: must be >= 0, got {self.delay_steps!r}')

    def in_blackout(self, t: float) -> bool:
        """Return True if nothing arrives at simulated time t."""
        return any(start <= t < end for start, end in self.blackout)


def drops_message(faults: FaultModel, step: int, channel: int, attempt: int) -> bool:
    """Return True if `faults` loses message `channel` of `step` at its `attempt`-th sending."""
    return faults.drop > 0.0 and message_uniform(faults.seed, step, channel, attempt,
                                                 _DROP) < faults.drop


@dataclass
class Message:
    """A measurement message: channel (direction i or nu = Imu), stamp (ns), value, frame."""

    channel: int
    stamp_ns: int
    value: np.ndarray
    frame_id: str = 'base_link'


def corrupt_message(faults: FaultModel, msg: Message, step: int, attempt: int,
                    frame: str, nu: int) -> Optional[str]:
    """
    Corrupt `msg` (channel nu: the Imu) in place with probability faults.corrupt.

    Returns the kind of corruption (one of CORRUPTIONS) or None.
    """
    if faults.corrupt <= 0.0 or message_uniform(faults.seed, step, msg.channel, attempt,
                                                _CORRUPT) >= faults.corrupt:
        return None
    u = message_uniform(faults.seed, step, msg.channel, attempt, _KIND)
    kind = CORRUPTIONS[int(u * len(CORRUPTIONS))]
    if kind == 'zero' and msg.channel == nu:
        kind = 'huge'                 # a zero rate is a valid sample, not a corruption
    v = msg.value.copy()
    if kind == 'nan':
        v[int(u * 97) % 3] = np.nan
    elif kind == 'inf':
        v[int(u * 89) % 3] = -np.inf
    elif kind == 'huge':
        v = np.full(3, 1e308)
    elif kind == 'zero':
        v = np.zeros(3)
    elif kind == 'scaled':
        # A direction 10x too long (bad_norm); a rate 1000x too fast (too_fast): plausible
        # but wrong values (a rate 10x too fast) cannot be told from good ones.
        v = v * (10.0 if msg.channel < nu else 1e3) + 1e3 * (not np.any(v))
    else:
        msg.frame_id = frame + '_wrong' if frame else 'wrong'
    msg.value = v
    return kind


@dataclass
class FaultRun:
    """
    Result of :func:`simulate_faults`.

    trajectory: as :func:`~.closed_loop.simulate` (metrics attitude_error, rate_error,
    internal_model_error); held: (T,) True where the step was a safe hold; hold_reasons,
    rejected: counts per reason; delivered/dropped/corrupted/republished: message counts;
    saturated: steps whose command saturated; fallback_steps: steps that used an earlier
    sample for at least one input.
    """

    trajectory: Trajectory
    held: np.ndarray
    hold_reasons: dict[str, int]
    rejected: dict[str, int]
    delivered: int = 0
    dropped: int = 0
    corrupted: int = 0
    republished: int = 0
    saturated: int = 0
    fallback_steps: int = 0
    commands: np.ndarray = field(default=None, repr=False)

    def first_hold_after(self, t: float) -> Optional[float]:
        """Return the time of the first safe hold at or after t (s), or None."""
        times = self.trajectory.t[(self.trajectory.t >= t - 1e-12) & self.held]
        return float(times[0]) if times.size else None


def input_specs(scenario: Scenario) -> dict:
    """Return the InputGate specs of the regulator node: directions 0 .. nu-1 and the Imu."""
    values = scenario.values['regulator']
    frame = values.get('body_frame', 'base_link')
    norms = np.linalg.norm(scenario.regulator.measurements.y_ref, axis=1)
    specs = {i: InputSpec(DIRECTION, f'direction {i}', float(n), frame)
             for i, n in enumerate(norms)}
    specs[RATE_KEY] = InputSpec(RATE, 'imu', 1.0, frame)
    return specs


def simulate_faults(scenario: Scenario, faults: FaultModel, duration: Optional[float] = None,
                    record_every: int = 1) -> FaultRun:
    """
    Run the sampled loop of `scenario` with `faults` on the measurement path.

    The regulator applies the node's rules (input_timeout, normalize_tolerance, max_rate,
    body_frame, torque_limit / rate_limit, anti_windup of the scenario's regulator
    section).  record_every: keep one sample in that many steps (held is kept for all).
    """
    if scenario.group.name != 'SO3' or scenario.regulator.mode == 'general':
        raise ValueError('scenario: fault simulation runs the SO(3) modes of the ROS nodes')
    dt = scenario.control_period
    duration = scenario.duration if duration is None else float(duration)
    n = int(round(duration / dt))
    if n < 1:
        raise ValueError(f'duration: {duration} s is shorter than one step of {dt} s')
    dt_ns = int(round(dt * _NS))
    nu = scenario.y_ring.shape[0]
    frame = scenario.values['regulator'].get('body_frame', 'base_link')
    ref = ReferenceGenerator(scenario.exosystem, scenario.group, scenario.y_ring)
    plant = SampledPlant(scenario.plant, scenario.group)
    reg = SampledRegulator(scenario.regulator)
    gate = InputGate(input_specs(scenario), build_input_limits(scenario.values['regulator']))
    rng = np.random.default_rng(scenario.plant.noise_seed)
    rs = ref.initial_state(scenario.exosystem_initial)
    ps = plant.initial_state()
    gs = reg.initial_state(attitude=scenario.plant.initial_pose)
    restarts = set(faults.restart_steps)
    queue: dict[int, list[Message]] = {}
    counts = {'delivered': 0, 'dropped': 0, 'corrupted': 0, 'republished': 0,
              'saturated': 0, 'fallback': 0}
    hold_reasons: dict[str, int] = {}
    held = np.zeros(n + 1, dtype=bool)
    rec: dict[str, list] = {k: [] for k in ('t', 'X', 'X_d', 'rate', 'delta', 'w', 'command',
                                            'omega_c')}
    commands = np.zeros((n + 1, 3))
    exo = scenario.exosystem
    for k in range(n + 1):
        t = k * dt
        y, rate = plant.measure(ps, ref.directions(rs), rng)
        arrived = _send(faults, k, k * dt_ns, y, rate, frame, counts) \
            if not faults.in_blackout(t) else []
        if faults.delay_steps:
            queue.setdefault(k + faults.delay_steps, []).extend(arrived)
            arrived = queue.pop(k, [])
        if k in restarts:
            gs = reg.initial_state(attitude=scenario.plant.initial_pose)
            gate.reset()
        for msg in arrived:
            key = RATE_KEY if msg.channel == nu else msg.channel
            gate.offer(key, msg.value, msg.stamp_ns, msg.frame_id)
        selection = gate.select(k * dt_ns)
        delta = gs.delta
        command, gs_next, info, reason = safe_step(reg, gs, selection, nu, dt)
        if reason:
            held[k] = True
            hold_reasons[reason] = hold_reasons.get(reason, 0) + 1
        elif selection.fallback:
            counts['fallback'] += 1
        counts['saturated'] += bool(info.saturated)
        commands[k] = command
        if k % record_every == 0 or k == n:
            rec['t'].append(t)
            rec['X'].append(ps.X)
            rec['X_d'].append(rs.X_d)
            rec['rate'].append(ps.rate)
            rec['delta'].append(delta)
            rec['w'].append(rs.w)
            rec['command'].append(command)
            rec['omega_c'].append(info.omega_c if info.omega_c is not None
                                  else np.full(3, np.nan))
        if k == n:
            break
        ps = plant.advance(ps, command, dt)
        rs = ref.advance(rs, dt)
        gs = gs_next
    states = {key: np.asarray(v) for key, v in rec.items() if key != 't'}
    backstepping = scenario.regulator.mode == 'backstepping'
    full_model = (scenario.values['regulator']['internal_model'] == 'full'
                  and scenario.regulator.internal_model.state_dim == exo.state_dim)
    metrics = {
        'attitude_error': attitude_error(scenario, states['X'], states['X_d']),
        'rate_error': (np.linalg.norm(states['rate'] - states['omega_c'], axis=-1)
                       if backstepping else None),
        'internal_model_error': (np.linalg.norm(states['w'] - states['delta'], axis=-1)
                                 if full_model else None),
    }
    traj = Trajectory(np.asarray(rec['t']), states, metrics, 'sampled', dt, 0.0, n,
                      extra={'faults': faults})
    sampled = np.zeros(n + 1, dtype=bool)
    sampled[::record_every] = True
    sampled[n] = True
    return FaultRun(traj, held[sampled], hold_reasons, dict(gate.counts),
                    counts['delivered'], counts['dropped'], counts['corrupted'],
                    counts['republished'], counts['saturated'], counts['fallback'],
                    commands)


def _send(faults: FaultModel, k: int, stamp_ns: int, y: np.ndarray, rate: np.ndarray,
          frame: str, counts: dict) -> list[Message]:
    """Return the messages of step k that reach the regulator (drop, noise, corruption)."""
    nu = y.shape[0]
    values: Sequence[np.ndarray] = [y[i] for i in range(nu)] + [rate]
    for attempt in range(MAX_ATTEMPTS):
        out = []
        for channel, value in enumerate(values):
            if drops_message(faults, k, channel, attempt):
                counts['dropped'] += 1
                continue
            msg = Message(channel, stamp_ns, np.array(value, dtype=float), frame)
            std = faults.rate_noise_std if channel == nu else faults.direction_noise_std
            if std > 0.0:
                msg.value = msg.value + std * message_normal(faults.seed, k, channel, attempt)
            if corrupt_message(faults, msg, k, attempt, frame, nu) is not None:
                counts['corrupted'] += 1
            out.append(msg)
        if out:
            counts['delivered'] += len(out)
            return out
        counts['republished'] += 1           # the plant's watchdog sends the step again
    return []
