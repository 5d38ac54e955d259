"""
The ROS benchmark's floor sends what the lockstep loop sends (bench/ros_pingpong.py).

The real loop (exosystem, plant, regulator nodes of the paper backstepping scenario) and
the ping-pong each run 250 lockstep steps in a fresh context on loopback (domain 97); every
publisher is wrapped to count its publications.  Both must publish the same topics with
the same types and QoS, the same number of times (15 per step plus /diagnostics every 100
steps), and hold the same subscriptions (types, QoS), so that the floor differs from the
loop only by the computation.
"""

import os

from . import bench_module

STEPS = 250
DOMAIN = 97


def _run(kind: str) -> tuple[dict, dict, int]:
    """Run `kind` ('loop', 'floor', 'serialized_floor') STEPS steps; return counts, graph."""
    lockstep = bench_module('bench_ros_lockstep')
    pingpong = bench_module('ros_pingpong')
    with lockstep.session(kind, 'events', DOMAIN, steps=STEPS) as s:
        nodes, plant = s['nodes'], s['plant']
        counts = pingpong.count_publications(nodes)
        graph = pingpong.graph_signature(nodes)
        plant.start()
        assert pingpong.wait_until(s['executor'], lambda: plant.finished, 30.0), plant.k
        pingpong.wait_until(s['executor'], lambda: False, 0.1)
        return dict(counts), graph, plant.k


def test_pingpong_sends_the_loops_messages_per_step():
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    loop_counts, loop_graph, loop_steps = _run('loop')
    for floor in ('floor', 'serialized_floor'):
        floor_counts, floor_graph, floor_steps = _run(floor)
        assert loop_steps == floor_steps == STEPS
        assert floor_graph == loop_graph
        assert floor_counts == loop_counts
    per_step = {key: n for key, n in loop_counts.items() if n == STEPS + 1}
    assert len(per_step) == 15, sorted(loop_counts.items())
    assert loop_counts['regulator:/diagnostics'] == 3        # steps 0, 100, 200
    topics = {key.split(':', 1)[1] for key in per_step}
    assert topics == {
        '/clock', '/reference/direction_0', '/reference/direction_1', '/reference/velocity',
        '/reference/acceleration', '/reference/attitude', '/reference/pose',
        '/measurements/direction_0', '/measurements/direction_1', '/imu',
        '/ground_truth/attitude', '/ground_truth/pose', '/command/torque',
        '/regulator/internal_model', '/regulator/metrics'}


def test_realtime_pingpong_has_the_loops_graph():
    """The real-time floor (bench_ros_realtime) has the real-time loop's endpoints."""
    import rclpy
    from rclpy.parameter import Parameter
    from lie_regulator_ros.nodes.exosystem_node import ExosystemNode
    from lie_regulator_ros.nodes.plant_node import PlantNode
    from lie_regulator_ros.nodes.regulator_node import RegulatorNode
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    pingpong = bench_module('ros_pingpong')
    harness = bench_module('harness')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    nodes = []
    try:
        args = ['--ros-args', '--params-file', str(harness.SCENARIO)]
        over = [Parameter('timing', value='realtime'), Parameter('control_period', value=0.001)]
        nodes = [cls(context=context, cli_args=list(args), parameter_overrides=list(over))
                 for cls in (ExosystemNode, PlantNode, RegulatorNode)]
        loop = pingpong.graph_signature(nodes)
        for node in nodes:
            node.destroy_node()
        shape = pingpong.LoopShape()
        floors = []
        for serialized in (False, True):
            wire = {'context': context, 'serialized': serialized}
            nodes = [pingpong.RealtimePingSource('exosystem', shape, 0.001, **wire),
                     pingpong.RealtimePingSource('plant', shape, 0.001, **wire),
                     pingpong.RealtimePingRegulator(shape, **wire)]
            floors.append(pingpong.graph_signature(nodes))
            for node in nodes:
                node.destroy_node()
            nodes = []
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert floors == [loop, loop]
