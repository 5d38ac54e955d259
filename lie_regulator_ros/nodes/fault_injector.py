"""
In-loop fault injection for the ROS nodes: lose, perturb and corrupt measurement messages.

:class:`PublisherFaults` wraps the plant node's measurement publishers
(``measurements/direction_<i>`` = channel i, ``imu`` = channel nu) in place: each message
the plant publishes goes through a :class:`~lie_regulator_ros.sim.faults.FaultModel`
(drop, noise, corruption decided by (seed, step, channel, attempt), exactly as
:func:`~lie_regulator_ros.sim.faults.simulate_faults` decides them; the attempt counts the
plant's watchdog re-publications of the step), or through a custom ``drop_when`` /
``corrupt_when`` rule (e.g. a window of steps or of wall time).  It counts what was really
published per topic, including the corrupt messages (the recorder must keep them all).

:func:`run_lockstep_with_faults` runs the three nodes in one process with the wrapper (and
optionally the bag recorder) for tests and experiments.
"""

import copy
import time
from typing import Any, Callable, Optional

import numpy as np
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

from ..sim.faults import corrupt_message
from ..sim.faults import drops_message
from ..sim.faults import FaultModel
from ..sim.faults import Message
from ..sim.faults import message_normal
from .demo import LoopMonitor
from .demo import publishers_matched
from .exosystem_node import ExosystemNode
from .messages import set_vector3
from .messages import vector3
from .plant_node import PlantNode
from .process import make_executor
from .process import spin_until
from .regulator_node import RegulatorNode

#: rule(step or sequence number, channel) -> True to drop / corrupt that message.
Rule = Callable[[int, int], bool]


class PublisherFaults:
    """
    Faults on the plant's measurement publishers (install once, before the loop starts).

    faults: the seeded FaultModel (drop, noise, corruption); drop_when / corrupt_when:
    extra rules; corrupt_with: how corrupt_when corrupts a (copied) message, default NaN
    in x.  In lockstep the step is the stamp's step; in real time a per-channel sequence
    number.  Counters: published (topic -> messages really published), dropped,
    corrupted.
    """

    def __init__(self, plant: Any, faults: Optional[FaultModel] = None,
                 drop_when: Optional[Rule] = None, corrupt_when: Optional[Rule] = None,
                 corrupt_with: Optional[Callable[[Any, int], None]] = None) -> None:
        """Wrap `plant`'s measurement and Imu publishers."""
        self.plant = plant
        self.faults = faults or FaultModel()
        self.drop_when = drop_when
        self.corrupt_when = corrupt_when
        self.corrupt_with = corrupt_with or _nan_x
        self.published: dict[str, int] = {}
        self.dropped = 0
        self.corrupted = 0
        self._attempts: dict[tuple[int, int], int] = {}
        self._sequence: dict[int, int] = {}
        pubs = list(plant._pub_meas) + [plant._pub_imu]
        self.nu = len(plant._pub_meas)
        for channel, pub in enumerate(pubs):
            pub.publish = self._wrap(channel, pub.topic_name, pub.publish)

    def _step(self, msg: Any, channel: int) -> int:
        k = self.plant.steps.step_of(msg.header.stamp)
        if k is not None and self.plant.timing == 'lockstep':
            return k
        seq = self._sequence.get(channel, 0)
        self._sequence[channel] = seq + 1
        return seq

    def _wrap(self, channel: int, topic: str, publish: Callable[[Any], None]
              ) -> Callable[[Any], None]:
        field = 'angular_velocity' if channel == self.nu else 'vector'
        faults = self.faults
        msg_type = self.plant._pubs_out[channel].msg_type

        def wrapper(msg: Any) -> None:
            if isinstance(msg, bytes):      # the plant publishes serialised messages
                msg = deserialize_message(msg, msg_type)
            k = self._step(msg, channel)
            attempt = self._attempts.get((k, channel), 0)
            self._attempts[(k, channel)] = attempt + 1
            if drops_message(faults, k, channel, attempt) or (
                    self.drop_when is not None and self.drop_when(k, channel)):
                self.dropped += 1
                return
            out = msg
            std = faults.rate_noise_std if channel == self.nu else faults.direction_noise_std
            if std > 0.0 or faults.corrupt > 0.0:
                out = copy.deepcopy(msg)
                m = Message(channel, 0, vector3(getattr(out, field)), out.header.frame_id)
                if std > 0.0:
                    m.value = m.value + std * message_normal(faults.seed, k, channel, attempt)
                if corrupt_message(faults, m, k, attempt, out.header.frame_id,
                                   self.nu) is not None:
                    self.corrupted += 1
                set_vector3(getattr(out, field), m.value)
                out.header.frame_id = m.frame_id
            if self.corrupt_when is not None and self.corrupt_when(k, channel):
                out = copy.deepcopy(out)
                self.corrupt_with(out, channel)
                self.corrupted += 1
            self.published[topic] = self.published.get(topic, 0) + 1
            publish(out)

        return wrapper


def _nan_x(msg: Any, channel: int) -> None:
    """Set the x component of a direction or of the Imu rate to NaN."""
    target = msg.angular_velocity if hasattr(msg, 'angular_velocity') else msg.vector
    target.x = float('nan')


def run_lockstep_with_faults(path: str, duration: float, context: Context, *,
                             faults: Optional[FaultModel] = None,
                             drop_when: Optional[Rule] = None,
                             corrupt_when: Optional[Rule] = None,
                             overrides: Optional[dict[str, list[Parameter]]] = None,
                             recorder: Optional[Node] = None, timeout: float = 120.0,
                             prepare: Optional[Callable[[Node, Node, Node], None]] = None
                             ) -> dict[str, Any]:
    """
    Run exosystem, plant and regulator in lockstep in `context` with measurement faults.

    Returns {'monitor': LoopMonitor (full), 'plant', 'regulator' (destroyed nodes with
    their counters), 'faults': the PublisherFaults, 'completed', 'wall_s'}.  A recorder
    node (already created in `context`) is spun with the loop and must have subscribed to
    every loop topic before the plant starts.  prepare(exosystem, plant, regulator) runs
    before the loop starts (e.g. to wrap more publishers).
    """
    extra = overrides or {}
    args = ['--ros-args', '--params-file', str(path)]
    lockstep = [Parameter('timing', value='lockstep')]
    nodes: list[Node] = []
    executor = make_executor(context, 'events')
    try:
        nodes.append(ExosystemNode(context=context, cli_args=list(args),
                                   parameter_overrides=lockstep + extra.get('exosystem', [])))
        plant = PlantNode(context=context, autostart=False, cli_args=list(args),
                          parameter_overrides=lockstep + [
                              Parameter('duration', value=float(duration))]
                          + extra.get('plant', []))
        nodes.append(plant)
        reg = RegulatorNode(context=context, cli_args=list(args),
                            parameter_overrides=lockstep + extra.get('regulator', []))
        nodes.append(reg)
        injector = PublisherFaults(plant, faults, drop_when, corrupt_when)
        if prepare is not None:
            prepare(nodes[0], plant, reg)
        monitor = LoopMonitor(plant.steps, context=context, nu=plant.nu, mode=reg.mode,
                              full=True)
        nodes.append(monitor)
        for node in nodes + ([recorder] if recorder is not None else []):
            executor.add_node(node)
        loop = nodes[:]
        topics = {p.topic_name for n in loop for p in n.publishers} - {
            '/rosout', '/parameter_events'}

        def ready() -> bool:
            if recorder is not None and not topics <= set(recorder.subscribed_topics):
                return False
            return plant.endpoints_matched() and publishers_matched(loop)

        spin_until(executor, ready, 20.0, poll=0.01)
        start = time.monotonic()
        plant.start()
        spin_until(executor, lambda: plant.finished, timeout, wake=plant.finished_future)
        last = plant.k
        spin_until(executor, lambda: last in monitor.truth and last in monitor.command, 2.0,
                   poll=0.01)
        spin_until(executor, lambda: False, 0.2)
        return {'monitor': monitor, 'plant': plant, 'regulator': reg, 'faults': injector,
                'completed': plant.finished, 'wall_s': time.monotonic() - start,
                'truth': np.array([monitor.truth[k] for k in sorted(monitor.truth)])}
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
