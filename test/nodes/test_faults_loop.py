"""
Faults in the closed loop over ROS 2, in one process (nodes/fault_injector.py).

* 20 % of the measurement messages dropped (seeded): the regulator decides each incomplete
  step at its lockstep deadline with the latest valid samples; the run equals the
  deterministic fault simulation (sim/faults.py) with the same seed and converges.
* Every input invalid for 0.6 s (lockstep): the safe (zero) command from the first step
  whose inputs are older than input_timeout, ERROR on /diagnostics, recovery afterwards;
  equal to the simulated blackout.
* Real time: no measurement for 0.5 s of wall time: zero command within one control period
  after the timeout (plus timer latency), then regulating again.
* The recorder keeps every message of a faulty run, the bad ones included.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.nodes import cdr
from lie_regulator_ros.nodes.demo import message_info_compat
from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.timing import stamp_to_ns
from lie_regulator_ros.nodes.fault_injector import PublisherFaults, run_lockstep_with_faults
from lie_regulator_ros.nodes.plant_node import PlantNode
from lie_regulator_ros.nodes.recorder_node import Recorder
from lie_regulator_ros.nodes.regulator_node import RegulatorNode
from lie_regulator_ros.sim.faults import FaultModel, simulate_faults

from .conftest import BACKSTEPPING

FAST = {'regulator': [Parameter('lockstep_deadline', value=0.01)],
        'plant': [Parameter('watchdog_period', value=0.1)]}


def _commands(monitor):
    ks = sorted(monitor.command)
    return np.array(ks), np.array([monitor.command[k] for k in ks])


def test_dropping_20_percent_of_the_measurements(ros_context):
    duration = 5.0
    faults = FaultModel(drop=0.2, seed=11)
    result = run_lockstep_with_faults(str(BACKSTEPPING), duration, ros_context,
                                      faults=faults, overrides=FAST, timeout=90.0)
    reg, plant = result['regulator'], result['plant']
    assert result['completed'] and plant.k == 500
    sim = simulate_faults(load_scenario(BACKSTEPPING), faults, duration=duration)
    truth = result['truth']
    diff = float(np.max(np.abs(truth - sim.trajectory.states['X'])))
    err = sim.trajectory.metrics['attitude_error']
    print(f"drop 20 %: {result['faults'].dropped} messages dropped (simulation "
          f'{sim.dropped}), {reg.deadline_steps} steps decided at the deadline, '
          f'{reg.fallback_steps} on an earlier sample, holds {reg.holds} '
          f"{ {r: c for r, c in reg.hold_counts.items() if c} }, late {reg.gate.counts['late']}, "
          f'watchdog re-publications {plant.watchdog_republished} (simulation '
          f"{sim.republished}), wall {result['wall_s']:.1f} s, max |X_ros - X_sim| {diff:.1e}, "
          f'tr(I - R_e) {err[0]:.2f} -> {err[-1]:.3f}')
    assert result['faults'].dropped > 0.15 * 3 * 501
    assert reg.deadline_steps > 100 and reg.fallback_steps > 100
    assert reg.callback_errors == 0
    _, cmd = _commands(result['monitor'])
    assert np.all(np.isfinite(cmd)) and np.all(np.isfinite(truth))
    # The same messages are lost in the simulation, which decides by the same rules: unless
    # a message arrived after its step's deadline (late), the runs are the same.
    if reg.gate.counts['late'] == 0 and plant.watchdog_republished == sim.republished:
        assert diff < 1e-9
    assert err[-1] < 0.05                 # 3.9 -> 0.02 in 5 s (fault-free: 0.02)


def test_stale_input_gives_the_safe_command_and_recovers(ros_context):
    """All inputs NaN over steps [100, 160): hold from step 105 (timeout 0.05 s), resume."""
    bad = range(100, 160)
    diagnostics = []

    def prepare(exo, plant, reg):
        publish = reg._pub_diag.publish
        reg._pub_diag.publish = lambda msg: (
            diagnostics.append(deserialize_message(msg, DiagnosticArray)), publish(msg))

    over = {'regulator': FAST['regulator'] + [Parameter('diagnostics_period', value=0.05)],
            'plant': FAST['plant']}
    result = run_lockstep_with_faults(str(BACKSTEPPING), 2.5, ros_context,
                                      corrupt_when=lambda k, ch: k in bad, overrides=over,
                                      prepare=prepare, timeout=60.0)
    reg = result['regulator']
    ks, cmd = _commands(result['monitor'])
    zero = np.all(cmd == 0.0, axis=1)
    held = ks[zero]
    # Last valid sample at step 99 (t = 0.99 s); stale once older than 0.05 s: step 105.
    assert held.tolist() == list(range(105, 160)), held
    assert np.all(np.abs(cmd[ks >= 160]).sum(axis=1) > 0)      # regulating again
    assert reg.hold_counts['stale'] == 55 and reg.fallback_steps == 5
    assert reg.gate.counts['nonfinite'] == 3 * 60 and reg.run_state == 'ACTIVE'
    sim = simulate_faults(load_scenario(BACKSTEPPING), FaultModel(blackout=((1.0, 1.6),)),
                          duration=2.5)
    assert np.max(np.abs(result['truth'] - sim.trajectory.states['X'])) < 1e-9
    # /diagnostics: ERROR naming the stale inputs during the hold, then no longer.
    loops = [(stamp_to_ns(d.header.stamp), s) for d in diagnostics for s in d.status
             if s.name.endswith(': loop')]
    inputs = [s for d in diagnostics for s in d.status if s.name.endswith(': inputs')]
    errors = [s for _, s in loops if s.level == s.ERROR]
    assert errors and all('SAFE_HOLD (stale' in s.message for s in errors)
    assert any(s.level == s.ERROR and 'input_timeout' in s.message for s in inputs)
    assert loops[-1][1].level != loops[-1][1].ERROR and 'ACTIVE' in loops[-1][1].message
    keys = {kv.key: kv.value for kv in inputs[-1].values}
    assert keys['rejected_nonfinite'] == '180'
    print(f'stale inputs: safe command at steps {held[0]}..{held[-1]}, '
          f'{len(diagnostics)} diagnostics, last loop status: {loops[-1][1].message}')


def test_realtime_stale_input_gives_the_safe_command_within_a_period(ros_context):
    args = ['--ros-args', '--params-file', str(BACKSTEPPING)]
    over = [Parameter('timing', value='realtime')]
    exo = ExosystemNode(context=ros_context, cli_args=args, parameter_overrides=over)
    plant = PlantNode(context=ros_context, cli_args=args, parameter_overrides=over)
    reg = RegulatorNode(context=ros_context, cli_args=args, parameter_overrides=over)
    nodes = [exo, plant, reg]
    blackout = {'on': False}
    faults = PublisherFaults(plant, drop_when=lambda seq, ch: blackout['on'])
    sent = []                       # (stamp ns, command) of every command published
    publish = reg._pub_cmd.publish
    reg._pub_cmd.publish = lambda m: (sent.append((cdr.READ_TORQUE(m)[0],
                                                   np.array(cdr.READ_TORQUE(m)[2]))),
                                      publish(m))
    last_valid = []
    imu_publish = plant._pub_imu.publish
    plant._pub_imu.publish = lambda m: (
        None if blackout['on'] else last_valid.append(cdr.READ_IMU_RATE(m)[0]),
        imu_publish(m))
    executor = make_executor(ros_context)
    for node in nodes:
        executor.add_node(node)

    def spin(seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            executor.spin_once(timeout_sec=0.005)

    try:
        spin(20.0, lambda: reg.steps_done >= 50 and reg.run_state == 'ACTIVE')
        assert reg.run_state == 'ACTIVE', (reg.run_state, reg.hold_detail)
        blackout['on'] = True
        spin(0.5)
        assert reg.run_state == 'SAFE_HOLD' and reg.hold_reason == 'stale', reg.hold_detail
        t_last = last_valid[-1]
        first_zero = next(t for t, c in sent if t > t_last and not np.any(c))
        reaction = (first_zero - t_last) / 1e9
        blackout['on'] = False
        spin(10.0, lambda: reg.run_state == 'ACTIVE' and sent and np.any(sent[-1][1]))
        assert reg.run_state == 'ACTIVE' and np.any(sent[-1][1])
        nonzero_before = [c for t, c in sent if t <= t_last]
        assert np.any(nonzero_before[-1])
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    timeout, period = 0.05, 0.01
    print(f'real time: last valid Imu -> first zero command {reaction * 1e3:.1f} ms '
          f'(timeout {timeout * 1e3:.0f} ms, period {period * 1e3:.0f} ms); '
          f'{faults.dropped} messages dropped, {reg.holds} safe holds')
    # Stale once older than the timeout; the next tick (<= one period) holds.  Slack of
    # 40 ms for the timer latency of a loaded machine.
    assert timeout < reaction <= timeout + period + 0.04


def test_recorder_keeps_every_message_of_a_faulty_run(ros_context, tmp_path):
    """Drops, NaN and wrong frames: the bag holds exactly what was published, bad included."""
    commands = []

    def prepare(exo, plant, reg):
        publish = reg._pub_cmd.publish
        reg._pub_cmd.publish = lambda m: (commands.append(m), publish(m))

    recorder = Recorder(bag_path=str(tmp_path / 'bag'), poll_period=0.05, context=ros_context)
    message_info_compat(recorder)
    faults = FaultModel(drop=0.2, corrupt=0.2, seed=5)
    try:
        result = run_lockstep_with_faults(
            str(BACKSTEPPING), 1.0, ros_context, faults=faults, overrides=FAST,
            recorder=recorder, prepare=prepare, timeout=60.0)
        meta = recorder.close()
    finally:
        recorder.destroy_node()
    assert result['completed']
    injector = result['faults']
    counts: dict[str, int] = {}
    for msg in BagReader(tmp_path / 'bag').messages():
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
    print(f'published (after drops) {injector.published}, {injector.dropped} dropped, '
          f'{injector.corrupted} corrupt; bag {meta.message_count} messages')
    assert injector.corrupted > 0 and injector.dropped > 0
    for topic, n in injector.published.items():
        assert counts.get(topic) == n, (topic, counts.get(topic), n)
    assert counts['/command/torque'] == len(commands)
    reg = result['regulator']
    assert reg.gate.rejected > 0 and reg.callback_errors == 0


def test_a_stalled_regulator_still_reports_on_diagnostics(ros_context):
    """No input at all: WAITING on /diagnostics every diagnostics_period s of wall time."""
    reg = RegulatorNode(context=ros_context, cli_args=['--ros-args', '--params-file',
                                                       str(BACKSTEPPING)],
                        parameter_overrides=[Parameter('diagnostics_period', value=0.2)])
    sent = []
    reg._pub_diag.publish = lambda msg: sent.append(deserialize_message(msg, DiagnosticArray))
    executor = make_executor(ros_context)
    executor.add_node(reg)
    try:
        end = time.monotonic() + 1.1
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    finally:
        executor.shutdown(timeout_sec=1.0)
        reg.destroy_node()
    assert 3 <= len(sent) <= 6                       # bounded rate: one per period
    loop = [s for s in sent[-1].status if s.name.endswith(': loop')][0]
    assert loop.level == loop.WARN and 'WAITING' in loop.message
