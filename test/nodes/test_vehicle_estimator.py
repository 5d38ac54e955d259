"""
The regulator on a vehicle estimator's attitude (``attitude_source: estimator``), over ROS.

config/paper_so3_vehicle.yaml, in process on the test's executor:

* Robustness (lockstep, a peer node in place of the vehicle publishes the directions and
  the Imu, stamps on the step grid): an Imu whose orientation is NaN, of norm 2, zero or
  absent (REP 145: orientation_covariance[0] = -1), and no Imu at all, each for 8 steps
  (input_timeout 0.05 s = 5 steps).  The regulator keeps answering every step with a
  finite command: the earlier estimate stands in for 5 steps (ACTIVE, WARN on
  /diagnostics naming the rejection, rejected_<reason> counted), then SAFE_HOLD stale
  (zero command, ERROR naming the stale input); ACTIVE and OK again once valid estimates
  resume.  An estimator without orientation at the start: SAFE_HOLD no_data, then its
  first estimate initialises the attitude.  It still answers a parameter service call.
* Real time: the step an Imu completes uses that Imu's own orientation.
* The QuaternionStamped (``attitude``) and Odometry (``odom``) sources: the first step's
  attitude is the sent rotation (not the Imu's orientation), the next one moves
  estimator_gain of the way to the estimate; an Odometry with another child_frame_id is
  rejected as wrong_frame (a QuaternionStamped of norm 2 as bad_norm) without waiting for
  the lockstep deadline.
* Set-up 2 of docs/nodes.md: exosystem, plant (publish_directions false),
  direction_sensor_node and the regulator in lockstep for 20 s: the loop completes and
  tr(I - R_e) drops from 3.9 to about 0.16, close to the sampled simulator (whose
  directions come from the true attitude instead of the estimated one: not bit-equal).
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu

from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.lie.so3 import quaternion_to_matrix
from lie_regulator_ros.nodes import cdr
from lie_regulator_ros.nodes.demo import LoopMonitor
from lie_regulator_ros.nodes.demo import publishers_matched
from lie_regulator_ros.nodes.direction_sensor_node import DirectionSensorNode
from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
from lie_regulator_ros.nodes.messages import direction_topic
from lie_regulator_ros.nodes.messages import vector3
from lie_regulator_ros.nodes.plant_node import PlantNode
from lie_regulator_ros.nodes.process import spin_until
from lie_regulator_ros.nodes.qos import lockstep_qos
from lie_regulator_ros.nodes.regulator_node import RegulatorNode
from lie_regulator_ros.nodes.timing import ns_to_stamp
from lie_regulator_ros.nodes.timing import stamp_to_ns
from lie_regulator_ros.sim.closed_loop import simulate

from .conftest import REPO

VEHICLE = REPO / 'config' / 'paper_so3_vehicle.yaml'
ARGS = ['--ros-args', '--params-file', str(VEHICLE)]
Y_RING = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])     # the file's y°_i
RATE = (0.1, -0.05, 0.02)                                   # rad/s, the Imu's rate
#: The vehicle's attitude while the peer stands in for it: 0.3 rad about z.
Q0 = (0.0, 0.0, math.sin(0.15), math.cos(0.15))
TIMEOUT = 0.05                                              # input_timeout, s (5 steps)
WAIT_S = 10.0                                               # liveness limit of one wait
#: Garbage in the Imu's orientation -> the rejection reason of the attitude gate.
GARBAGE = {
    'nan': (dict(q=(math.nan, 0.0, 0.0, 1.0)), 'nonfinite'),
    'non_unit': (dict(q=(0.0, 0.0, 0.0, 2.0)), 'bad_norm'),         # |q| = 2
    'zero': (dict(q=(0.0, 0.0, 0.0, 0.0)), 'zero_norm'),
    'no_orientation': (dict(cov0=-1.0), 'no_orientation'),          # REP 145
}


def _imu(stamp_ns, q=Q0, cov0=0.0, rate=RATE, frame='base_link'):
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = q
    msg.orientation_covariance[0] = cov0
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = rate
    return msg


def _attitude(kind, stamp_ns, q, child='base_link'):
    """Return a QuaternionStamped (frame world) or an Odometry (odom -> child) of q."""
    if kind == 'quaternion':
        msg = QuaternionStamped()
        msg.header.frame_id = 'world'
        target = msg.quaternion
    else:
        msg = Odometry()
        msg.header.frame_id = 'odom'
        msg.child_frame_id = child
        msg.pose.pose.position.x = 3.0
        target = msg.pose.pose.orientation
    msg.header.stamp = ns_to_stamp(stamp_ns)
    target.x, target.y, target.z, target.w = q
    return msg


def _directions(stamp_ns, q=Q0):
    """Return the body directions y_i = R^T y°_i of attitude q, stamped stamp_ns."""
    R = quaternion_to_matrix(*q)
    out = []
    for y in Y_RING @ R:
        msg = Vector3Stamped()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = 'base_link'
        msg.vector.x, msg.vector.y, msg.vector.z = (float(c) for c in y)
        out.append(msg)
    return out


def _wait(executor, done, timeout=WAIT_S):
    """Spin until done() or timeout s (a liveness limit: the caller asserts done())."""
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    return done()


def _angle(A, B):
    """Return the rotation angle (rad) between two rotation matrices."""
    return float(np.arccos(np.clip((np.trace(A.T @ B) - 1.0) / 2.0, -1.0, 1.0)))


def _values(status):
    return {kv.key: kv.value for kv in status.values}


class Vehicle:
    """
    A lockstep regulator of the vehicle file and a peer node standing in for the vehicle.

    The peer publishes measurements/direction_<i>, imu (and attitude or odom) stamped on
    the step grid and collects command/torque and /diagnostics; :meth:`step` sends one
    step's inputs and waits for its command and its diagnostics (diagnostics_period =
    control_period: one DiagnosticArray per step, stamped t_k).
    """

    TOPICS = {'quaternion': ('attitude', QuaternionStamped), 'odometry': ('odom', Odometry)}

    def __init__(self, ros_context, executor, kind='imu', overrides=()):
        """Start the regulator (attitude_topic_type `kind`) and the peer on `executor`."""
        self.executor = executor
        self.kind = kind
        self.reg = RegulatorNode(context=ros_context, cli_args=ARGS, parameter_overrides=[
            Parameter('timing', value='lockstep'),
            Parameter('attitude_topic_type', value=kind),
            Parameter('diagnostics_period', value=0.01), *overrides])
        self.peer = Node('vehicle_peer', context=ros_context, start_parameter_services=False)
        qos = lockstep_qos()
        self.pub_dirs = [self.peer.create_publisher(Vector3Stamped,
                                                    direction_topic('measurements', i), qos)
                         for i in range(2)]
        self.pub_imu = self.peer.create_publisher(Imu, 'imu', qos)
        self.pub_att = None
        if kind in self.TOPICS:
            self.pub_att = self.peer.create_publisher(self.TOPICS[kind][1],
                                                      self.TOPICS[kind][0], qos)
        self.commands = {}              # stamp ns -> torque (3,)
        self.published = []             # every command, in arrival order
        self.diagnostics = []           # (stamp ns, {'inputs': status, 'loop': status})
        self.subs = [
            self.peer.create_subscription(WrenchStamped, 'command/torque',
                                          self._on_command, qos),
            self.peer.create_subscription(DiagnosticArray, '/diagnostics',
                                          self._on_diagnostics, qos)]
        self.k = -1
        executor.add_node(self.reg)
        executor.add_node(self.peer)
        pubs = self.pub_dirs + [self.pub_imu] + ([self.pub_att] if self.pub_att else [])
        assert _wait(executor, lambda: all(p.get_subscription_count() for p in pubs)
                     and all(s.get_publisher_count() for s in self.subs)
                     and all(s.get_publisher_count() for s in self.reg.subscriptions
                             if s.topic_name != '/parameter_events')), 'not matched'

    def _on_command(self, msg):
        torque = vector3(msg.wrench.torque)
        self.commands[stamp_to_ns(msg.header.stamp)] = torque
        self.published.append(torque)

    def _on_diagnostics(self, msg):
        statuses = {s.name.rsplit(': ', 1)[1]: s for s in msg.status}
        self.diagnostics.append((stamp_to_ns(msg.header.stamp), statuses))

    def t(self, k):
        """Return the stamp (ns) of step k."""
        return self.reg.steps.ns(k)

    def step(self, imu=True, attitude=None, directions=None, **imu_fields):
        """
        Publish the next step's inputs; wait for its command and diagnostics; return it.

        The directions (of Q0 unless given), then the Imu (unless imu is False; imu_fields
        as for :func:`_imu`), then `attitude` (an attitude or odom message).
        """
        k = self.k = self.k + 1
        t = self.t(k)
        for pub, msg in zip(self.pub_dirs, directions or _directions(t)):
            pub.publish(msg)
        if imu:
            self.pub_imu.publish(_imu(t, **imu_fields))
        if attitude is not None:
            self.pub_att.publish(attitude)
        assert _wait(self.executor, lambda: t in self.commands and any(
            s == t for s, _ in self.diagnostics)), f'step {k}: no command or diagnostics'
        return self.commands[t]

    def diag(self, k):
        """Return the statuses of the diagnostics published by step k (the first of t_k)."""
        return next(d for s, d in self.diagnostics if s == self.t(k))

    def answers(self):
        """Return attitude_source as the regulator's get_parameters service answers it."""
        client = self.peer.create_client(GetParameters,
                                         f'{self.reg.get_fully_qualified_name()}/get_parameters')
        try:
            assert _wait(self.executor, client.service_is_ready), 'no parameter service'
            future = client.call_async(GetParameters.Request(names=['attitude_source']))
            assert _wait(self.executor, future.done), 'no answer'
            return future.result().values[0].string_value
        finally:
            self.peer.destroy_client(client)

    def close(self):
        """Destroy both nodes."""
        for node in (self.peer, self.reg):
            self.executor.remove_node(node)
            node.destroy_node()


@pytest.fixture
def vehicles(ros_context, executor):
    """Yield a factory of Vehicle rigs; destroy them after the test."""
    made = []

    def make(kind='imu', overrides=()):
        made.append(Vehicle(ros_context, executor, kind, overrides))
        return made[-1]

    yield make
    for rig in made:
        rig.close()


def _check_alive(rig):
    """Check: no internal failure, one finite command per step, and it still answers."""
    assert rig.reg.callback_errors == 0, rig.reg.last_error
    assert rig.published and np.all(np.isfinite(np.array(rig.published)))
    assert len(rig.published) == rig.k + 1          # one command per step, none repeated
    assert rig.answers() == 'estimator'


def _check_recovery(rig, first, last):
    """Check steps first..last (valid estimates): ACTIVE, regulating, OK on /diagnostics."""
    reg = rig.reg
    for k in range(first, last + 1):
        assert _values(rig.diag(k)['loop'])['state'] == 'ACTIVE', k
        assert np.any(rig.commands[rig.t(k)] != 0.0), k
    assert reg.run_state == 'ACTIVE'
    inputs, loop = rig.diag(last)['inputs'], rig.diag(last)['loop']
    assert inputs.level == DiagnosticStatus.OK, inputs.message
    assert loop.level == DiagnosticStatus.OK and loop.message == 'ACTIVE: regulating'


# ------------------------------------------------------------------------- robustness
@pytest.mark.parametrize('garbage', list(GARBAGE))
def test_garbage_estimate_is_rejected_then_held_then_recovered(vehicles, garbage):
    """
    Steps 0-2 valid, 3-10 the garbage orientation, 11-13 valid again.

    The last valid estimate (step 2) stands in while it is at most input_timeout old
    (steps 3-7: ACTIVE, propagated by the rate); from step 8 it is stale: SAFE_HOLD.
    """
    fields, reason = GARBAGE[garbage]
    rig = vehicles()
    reg = rig.reg
    for _ in range(3):
        assert np.any(rig.step() != 0.0)
    assert reg.run_state == 'ACTIVE' and reg.gate.rejected == 0
    for _ in range(8):
        rig.step(**fields)
    for _ in range(3):
        rig.step()
    counts = {r: c for r, c in reg.gate.counts.items() if c}
    assert counts == {reason: 8}, counts                # the rate was valid throughout
    assert reg.fallback_steps == 5 and reg.holds == 3 and reg.hold_counts['stale'] == 3
    for k in range(3, 11):
        inputs, loop = rig.diag(k)['inputs'], rig.diag(k)['loop']
        assert _values(inputs)[f'rejected_{reason}'] == str(k - 2), k
        torque = rig.commands[rig.t(k)]
        if k <= 7:
            assert _values(loop)['state'] == 'ACTIVE' and np.any(torque != 0.0), k
            assert inputs.level != DiagnosticStatus.ERROR, (k, inputs.message)
        else:
            assert torque.tolist() == [0.0, 0.0, 0.0], k
            assert loop.level == DiagnosticStatus.ERROR, k
            assert loop.message.startswith('SAFE_HOLD (stale'), loop.message
            assert inputs.level == DiagnosticStatus.ERROR, k
            assert inputs.message.startswith('stale: ') and 'attitude' in inputs.message \
                and 'imu' not in inputs.message, inputs.message
    # WARN naming the rejection (in the step's status, or in a stalled-loop status of
    # wall time that took the rejection into its period first)
    warned = [d['inputs'].message for s, d in rig.diagnostics
              if rig.t(2) <= s <= rig.t(10) and d['inputs'].level == DiagnosticStatus.WARN]
    assert any(f'last: attitude: {reason}: ' in m for m in warned), warned
    _check_recovery(rig, 11, 13)
    _check_alive(rig)


def test_no_imu_for_longer_than_the_timeout_holds_then_recovers(vehicles):
    """Steps 3-10 without any Imu (directions only): decided at the lockstep deadline."""
    rig = vehicles()
    reg = rig.reg
    for _ in range(3):
        rig.step()
    for _ in range(8):
        rig.step(imu=False)
    for _ in range(3):
        rig.step()
    assert reg.deadline_steps == 8 and reg.gate.rejected == 0
    assert reg.fallback_steps == 5 and reg.hold_counts['stale'] == 3
    for k in range(3, 8):
        assert _values(rig.diag(k)['loop'])['state'] == 'ACTIVE', k
        assert np.any(rig.commands[rig.t(k)] != 0.0), k
    for k in range(8, 11):
        inputs, loop = rig.diag(k)['inputs'], rig.diag(k)['loop']
        assert rig.commands[rig.t(k)].tolist() == [0.0, 0.0, 0.0], k
        assert loop.level == DiagnosticStatus.ERROR and \
            loop.message.startswith('SAFE_HOLD (stale'), loop.message
        assert inputs.level == DiagnosticStatus.ERROR and 'imu' in inputs.message \
            and 'attitude' in inputs.message, inputs.message
        assert _values(inputs)['age_attitude'] == f'{(k - 2) * 0.01:.6g}'
    _check_recovery(rig, 11, 13)
    _check_alive(rig)


def test_estimator_without_orientation_at_start_then_its_first_estimate_initialises(
        vehicles):
    """
    An estimator not yet initialised (Imu without orientation): SAFE_HOLD no_data.

    The first valid estimate (2.5 rad from the configured X(0) = I) is the regulator's
    attitude at once, although safe holds came before it (no X(0) needed).
    """
    rig = vehicles()
    reg = rig.reg
    for k in range(3):
        assert rig.step(cov0=-1.0).tolist() == [0.0, 0.0, 0.0]
        inputs, loop = rig.diag(k)['inputs'], rig.diag(k)['loop']
        assert loop.level == DiagnosticStatus.ERROR and \
            loop.message.startswith('SAFE_HOLD (no_data'), loop.message
        assert inputs.level == DiagnosticStatus.ERROR and \
            inputs.message == 'no_data: no valid sample yet of attitude', inputs.message
    assert reg.gate.counts['no_orientation'] == 3 and reg.hold_counts['no_data'] == 3
    q = (0.0, 0.0, math.sin(1.25), math.cos(1.25))
    rig.step(q=q, directions=_directions(rig.t(3), q))
    assert reg.run_state == 'ACTIVE'
    np.testing.assert_allclose(reg.state.attitude, quaternion_to_matrix(*q), rtol=0,
                               atol=1e-12)
    _check_alive(rig)


def test_realtime_step_uses_the_attitude_of_its_own_imu(ros_context):
    """
    Real time, callbacks called directly (no timer), stamps 2 ms apart from the node's now.

    The Imu completes each set (directions first, as the plant publishes them): the step
    uses that Imu's orientation (estimator_gain 1: the attitude is the estimate), not the
    previous sample's; a NaN orientation is rejected and the earlier one stands in,
    propagated by the rate over the 2 ms.
    """
    reg = RegulatorNode(context=ros_context, cli_args=ARGS, parameter_overrides=[
        Parameter('timing', value='realtime'), Parameter('estimator_gain', value=1.0)])
    reg._timer.cancel()             # the test calls the callbacks itself
    imu_key = reg.sequencer.keys[2]
    h = 2_000_000
    t0 = reg.get_clock().now().nanoseconds

    def send(k, q, imu_q):
        t = t0 + k * h
        for i, msg in enumerate(_directions(t, q)):
            reg.on_raw(i, serialize_message(msg), cdr.READ_VECTOR3)
        reg.on_raw(imu_key, serialize_message(_imu(t, q=imu_q)), cdr.READ_IMU_ESTIMATE)

    try:
        for k in range(4):
            q = (0.0, 0.0, math.sin(0.1 * k), math.cos(0.1 * k))
            send(k, q, q)
            assert reg.steps_done == k + 1 and reg.run_state == 'ACTIVE'
            np.testing.assert_allclose(reg.state.attitude, quaternion_to_matrix(*q),
                                       rtol=0, atol=1e-12)
        assert reg.fallback_steps == 0 and reg.gate.rejected == 0
        before = reg.state.attitude.copy()
        send(4, q, (math.nan, 0.0, 0.0, 1.0))
        assert reg.steps_done == 5 and reg.run_state == 'ACTIVE'
        assert reg.gate.counts['nonfinite'] == 1 and reg.fallback_steps == 1
        assert np.all(np.isfinite(reg.last_command)) and np.any(reg.last_command != 0.0)
        assert _angle(reg.state.attitude, before) == pytest.approx(
            h / 1e9 * float(np.linalg.norm(RATE)), rel=1e-6)
        assert reg.callback_errors == 0
    finally:
        reg.destroy_node()


# ------------------------------------------------------- QuaternionStamped / Odometry
@pytest.mark.parametrize('kind', ['quaternion', 'odometry'])
def test_attitude_from_quaternion_stamped_and_odometry(vehicles, kind):
    rig = vehicles(kind)
    reg = rig.reg
    rot = Rotation.from_euler('zyx', [0.7, -0.4, 1.1])
    q0 = tuple(rot.as_quat())                       # (x, y, z, w)
    R0 = rot.as_matrix()
    # The Imu carries another (valid) orientation: ignored, the rate only is read.
    rig.step(attitude=_attitude(kind, rig.t(0), q0), directions=_directions(rig.t(0), q0))
    assert reg.run_state == 'ACTIVE' and reg.gate.rejected == 0
    np.testing.assert_allclose(reg.state.attitude, R0, rtol=0, atol=1e-12)
    # Next step: estimator_gain (0.02) of the way from the gyro propagation to the estimate.
    q1 = tuple(Rotation.from_euler('zyx', [0.9, -0.4, 1.1]).as_quat())
    R1 = quaternion_to_matrix(*q1)
    dt = reg.steps.dt
    Rp = R0 @ Rotation.from_rotvec(dt * np.array(RATE)).as_matrix()
    rig.step(attitude=_attitude(kind, rig.t(1), q1), directions=_directions(rig.t(1), q1))
    kappa = reg.regulator.config.estimator_gain
    assert kappa == 0.02
    assert _angle(reg.state.attitude, R1) == pytest.approx((1 - kappa) * _angle(Rp, R1),
                                                           rel=1e-9)
    # A rejected attitude counts as this step's attitude input: no wait for the deadline.
    if kind == 'odometry':
        bad, reason = _attitude(kind, rig.t(2), q1, child='base_footprint'), 'wrong_frame'
        detail = "attitude: wrong_frame: child_frame_id 'base_footprint', expected 'base_link'"
    else:
        bad, reason = _attitude(kind, rig.t(2), (0.0, 0.0, 0.0, 2.0)), 'bad_norm'
        detail = 'attitude: bad_norm: |q| = 2, expected 1 within 5 %'
    torque = rig.step(attitude=bad, directions=_directions(rig.t(2), q1))
    assert {r: c for r, c in reg.gate.counts.items() if c} == {reason: 1}
    assert reg.gate.last_rejection == detail
    assert reg.deadline_steps == 0 and reg.fallback_steps == 1
    assert reg.run_state == 'ACTIVE' and np.all(np.isfinite(torque))
    assert _values(rig.diag(2)['inputs'])[f'rejected_{reason}'] == '1'
    assert any(d['inputs'].level == DiagnosticStatus.WARN and detail in d['inputs'].message
               for s, d in rig.diagnostics if rig.t(1) <= s <= rig.t(2))
    rig.step(attitude=_attitude(kind, rig.t(3), q1), directions=_directions(rig.t(3), q1))
    assert reg.run_state == 'ACTIVE' and reg.fallback_steps == 1
    _check_alive(rig)


# ------------------------------------------------------------ closed loop, set-up 2
def test_closed_loop_through_the_direction_sensor(ros_context, executor):
    """
    Set-up 2: the directions from the estimated attitude, lockstep, 20 s simulated.

    exosystem -> plant (imu with the estimate, no directions) -> direction_sensor_node
    (y_i = R_hat^T d_i) -> regulator.
    """
    duration = 20.0
    lockstep = [Parameter('timing', value='lockstep')]
    exo = ExosystemNode(context=ros_context, cli_args=ARGS, parameter_overrides=lockstep)
    plant = PlantNode(context=ros_context, autostart=False, cli_args=ARGS,
                      parameter_overrides=lockstep + [
                          Parameter('duration', value=duration),
                          Parameter('publish_directions', value=False)])
    sensor = DirectionSensorNode(context=ros_context, cli_args=ARGS,
                                 parameter_overrides=lockstep)
    reg = RegulatorNode(context=ros_context, cli_args=ARGS, parameter_overrides=lockstep)
    monitor = LoopMonitor(plant.steps, context=ros_context, nu=plant.nu, mode=reg.mode)
    nodes = [exo, plant, sensor, reg, monitor]
    for node in nodes:
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: plant.endpoints_matched()
                          and publishers_matched(nodes), timeout=20.0, poll=0.01)
        # The regulator's directions come from the sensor only.
        for i in range(2):
            names = [p.node_name for p in reg.get_publishers_info_by_topic(
                f'/{direction_topic("measurements", i)}')]
            assert names == ['direction_sensor'], names
        start = time.perf_counter()
        plant.start()
        spin_until(executor, lambda: plant.finished, timeout=120.0, poll=0.05,
                   wake=plant.finished_future)
        wall = time.perf_counter() - start
        last = plant.k
        assert spin_until(executor, lambda: last in monitor.truth and last in
                          monitor.reference, timeout=5.0, poll=0.01)
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
    n = int(round(duration / plant.steps.dt))
    assert plant.finished and plant.k == n
    assert sensor.published == n + 1 and sensor.rejected == 0 and sensor.malformed == 0
    assert reg.steps_done == n + 1 and reg.holds == 0 and reg.gate.rejected == 0
    assert reg.deadline_steps == 0 and reg.callback_errors == 0
    ks, err = monitor.attitude_error()            # X_r = identity in the file
    assert ks.tolist() == list(range(n + 1)) and np.all(np.isfinite(err))
    assert err[0] > 3.5 and err[-1] < 0.5 * err[0] and err[-1] < 0.25, (err[0], err[-1])
    sim = simulate(load_scenario(VEHICLE), mode='sampled', duration=duration)
    err_sim = sim.metrics['attitude_error']
    X = np.stack([monitor.truth[k] for k in ks])
    dX = float(np.max(np.abs(X - sim.states['X'])))
    d_err = float(np.max(np.abs(err - err_sim)))
    print(f'set-up 2, {n} steps in {wall:.2f} s wall: tr(I - R_e) {err[0]:.3f} -> '
          f'{err[-1]:.4f} (simulator {err_sim[-1]:.4f}); max |X_ros - X_sim| {dX:.2e}, '
          f'max |error difference| {d_err:.2e}')
    # Directions from R_hat = R exp(eps) (0.2 deg white error) instead of R: close to the
    # simulator (measured 1.7e-3 and 1.4e-3), but not the same run.
    assert 1e-6 < dX < 1e-2 and d_err < 1e-2
