"""
ROS graph, namespacing, the feedforward baseline, the watchdog and real-time mode.

* The regulator subscribes only to what a vehicle measures (no reference/* topic) unless
  feedforward is on.
* All topics are relative: a namespace moves the whole loop.
* feedforward: the known-reference law (pure, in the core) equals the internal-model law
  at delta = w; over ROS it equals a sampled loop of the same step functions.
* Lost messages: the plant's watchdog re-publishes the current step and the run still
  equals the simulator.
* Real-time: every node on its own timer; the loop makes progress.
"""

import time

import numpy as np
from rclpy.parameter import Parameter

from lie_regulator_ros import config
from lie_regulator_ros.control import so3 as so3_laws
from lie_regulator_ros.control.regulator import feedforward_law, SampledRegulator
from lie_regulator_ros.control.theorem1 import Gains
from lie_regulator_ros.nodes import cdr
from lie_regulator_ros.nodes import demo
from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
from lie_regulator_ros.nodes.plant_node import PlantNode
from lie_regulator_ros.nodes.regulator_node import RegulatorNode
from lie_regulator_ros.sim.closed_loop import simulate
from lie_regulator_ros.sim.components import ReferenceGenerator, SampledPlant

from .conftest import BACKSTEPPING, KINEMATIC


def _args(path=BACKSTEPPING):
    return ['--ros-args', '--params-file', str(path)]


def test_regulator_subscribes_to_measurements_only(ros_context, executor):
    reg = RegulatorNode(context=ros_context, cli_args=_args())
    ff = RegulatorNode('regulator_ff', context=ros_context, cli_args=_args(),
                       parameter_overrides=[Parameter('feedforward', value=True)])
    executor.add_node(reg)
    executor.add_node(ff)
    try:
        def topics(node):
            return {name for name, _ in node.get_subscriber_names_and_types_by_node(
                node.get_name(), '/')}

        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and (len(topics(reg)) < 3 or len(topics(ff)) < 5):
            executor.spin_once(timeout_sec=0.05)
        assert topics(reg) == {'/measurements/direction_0', '/measurements/direction_1',
                               '/imu'}, topics(reg)
        assert not any(t.startswith('/reference') for t in topics(reg))
        assert {'/reference/velocity', '/reference/acceleration'} <= topics(ff)
        published = {name for name, _ in reg.get_publisher_names_and_types_by_node(
            'regulator', '/')}
        assert {'/command/torque', '/regulator/internal_model', '/regulator/metrics',
                '/diagnostics'} <= published
    finally:
        reg.destroy_node()
        ff.destroy_node()


def test_namespace_moves_the_whole_loop(ros_domain_id, tmp_path):
    """With '/**/<node>' section keys the params file also reaches namespaced nodes."""
    text = BACKSTEPPING.read_text()
    for section in ('exosystem', 'regulator', 'plant', 'simulation'):
        text = text.replace(f'\n{section}:\n', f'\n/**/{section}:\n')
    path = tmp_path / 'namespaced.yaml'
    path.write_text(text)
    result = demo.run_lockstep(str(path), 0.5, domain_id=ros_domain_id,
                               namespace='/vehicle1', full_monitor=True, timeout=60.0)
    assert result['completed'] and result['steps'] == 50
    assert '/vehicle1/imu' in result['published']
    assert '/vehicle1/command/torque' in result['published']
    assert '/clock' in result['published'] and '/diagnostics' in result['published']
    subs = {name for name, _ in result['graph']['regulator']}
    assert '/vehicle1/measurements/direction_0' in subs
    sim = simulate(config.load_scenario(BACKSTEPPING), mode='sampled', duration=0.5)
    np.testing.assert_allclose(result['plant_state'].X, sim.states['X'][-1], atol=1e-12)


def test_feedforward_law_is_the_internal_model_law_at_delta_w():
    """Known Omega_d and Omega_d' = C S w give the same command as delta = w, k_i = 0."""
    rng = np.random.default_rng(3)
    for path in (BACKSTEPPING, KINEMATIC):
        sc = config.load_scenario(path)
        cfg = sc.regulator
        exo = sc.exosystem
        for _ in range(5):
            R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            R *= np.sign(np.linalg.det(R))
            R_d = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            R_d *= np.sign(np.linalg.det(R_d))
            y = (R.T @ R_d @ sc.y_ring.T).T
            w = rng.normal(size=exo.state_dim)
            om = rng.normal(size=3)
            cmd, _, _ = feedforward_law(cfg, R, om, y, exo.velocity(w), exo.velocity(exo.S @ w))
            gains = Gains(cfg.gains.k_p, 0.0, cfg.gains.k_d)
            if cfg.mode == 'backstepping':
                ref = so3_laws.backstepping_law(R, om, y, w, cfg.inertia, gains, exo,
                                                cfg.measurements, law=cfg.law).torque
            else:
                ref = so3_laws.kinematic_law(R, y, w, gains, exo, cfg.measurements)[0]
            np.testing.assert_allclose(cmd, ref, atol=1e-12)


def _sampled_feedforward(sc, duration):
    ref = ReferenceGenerator(sc.exosystem, sc.group, sc.y_ring)
    plant = SampledPlant(sc.plant, sc.group)
    reg = SampledRegulator(sc.regulator)
    rs, ps = ref.initial_state(sc.exosystem_initial), plant.initial_state()
    gs = reg.initial_state(attitude=sc.plant.initial_pose)
    dt = sc.control_period
    X = []
    for k in range(int(round(duration / dt)) + 1):
        y, rate = plant.measure(ps, ref.directions(rs))
        acc = sc.exosystem.velocity(sc.exosystem.S @ rs.w)
        command, gs, _ = reg.step_feedforward(gs, y, rate, dt, ref.velocity(rs), acc)
        X.append(ps.X)
        ps, rs = plant.advance(ps, command, dt), ref.advance(rs, dt)
    return np.array(X)


def test_feedforward_baseline_over_ros(ros_domain_id):
    duration = 3.0
    result = demo.run_lockstep(
        str(BACKSTEPPING), duration, domain_id=ros_domain_id, timeout=60.0, full_monitor=True,
        overrides={'regulator': [Parameter('feedforward', value=True)]})
    assert result['completed']
    mon = result['monitor']
    assert mon.delta == []                      # no internal model in the baseline
    X = _sampled_feedforward(config.load_scenario(BACKSTEPPING), duration)
    assert sorted(mon.truth) == list(range(len(X)))
    assert max(np.max(np.abs(mon.truth[k] - X[k])) for k in mon.truth) < 1e-9
    err = result['metrics']['attitude_error']
    assert err[-1] < 1e-2 * err[0]


def test_watchdog_recovers_lost_messages(ros_context, executor):
    """Drop one command and one /clock: the watchdog re-publishes; the run is unchanged."""
    over = [Parameter('duration', value=0.3), Parameter('watchdog_period', value=0.05)]
    exo = ExosystemNode(context=ros_context, cli_args=_args())
    plant = PlantNode(context=ros_context, cli_args=_args(), parameter_overrides=over)
    reg = RegulatorNode(context=ros_context, cli_args=_args())
    nodes = [exo, plant, reg]
    dropped = []

    def dropping(pub, step_of_msg, k):
        publish = pub.publish

        def wrapper(msg):
            if step_of_msg(msg) == k and k not in dropped:
                dropped.append(k)
                return
            publish(msg)
        pub.publish = wrapper

    dropping(reg._pub_cmd, lambda m: reg.steps.step_of_ns(cdr.READ_TORQUE(m)[0]), 3)
    dropping(plant._pub_clock, lambda m: plant.steps.step_of_ns(cdr.read_clock(m)), 7)
    for node in nodes:
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 30.0
        while not plant.finished and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert plant.finished and dropped == [3, 7]
        assert plant.watchdog_republished >= 2 and reg.republished >= 1
        assert reg.steps_done == 31 and reg.rejected == 0
        sim = simulate(config.load_scenario(BACKSTEPPING), mode='sampled', duration=0.3)
        np.testing.assert_array_equal(plant.state.X, sim.states['X'][-1])
        np.testing.assert_array_equal(reg.last_command, sim.states['command'][-1])
    finally:
        for node in nodes:
            node.destroy_node()


def test_realtime_mode_runs_on_timers(ros_context, executor):
    over = [Parameter('timing', value='realtime')]
    exo = ExosystemNode(context=ros_context, cli_args=_args(), parameter_overrides=over)
    plant = PlantNode(context=ros_context, cli_args=_args(), parameter_overrides=over)
    reg = RegulatorNode(context=ros_context, cli_args=_args(), parameter_overrides=over)
    nodes = [exo, plant, reg]
    for node in nodes:
        executor.add_node(node)
    try:
        assert reg.get_parameter('use_sim_time').value is False
        start = time.monotonic()
        # Bounded by steps, not by wall time: a loaded machine delays the timers.
        while time.monotonic() - start < 20.0 and (
                reg.steps_done < 30 or plant.k < 100 or exo.k < 100):
            executor.spin_once(timeout_sec=0.01)
        assert reg.steps_done >= 30 and reg.rejected == 0, (reg.steps_done, reg.stale)
        assert np.all(np.isfinite(reg.last_command))
        # The plant and the exosystem step only on their timers: each tick after the first
        # is one period on plus the periods the ticker found skipped (the ticker's own
        # test feeds it known tick times; bench_ros_realtime measures the timing).
        for node, per_period in ((plant, plant.imu_per_period), (exo, 1)):
            assert node.k >= 100
            periods = node.ticker.ticks - 1 + node.ticker.missed
            assert node.k == periods // per_period, (node.get_name(), node.k, periods)
    finally:
        for node in nodes:
            node.destroy_node()
