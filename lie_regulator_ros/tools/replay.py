"""
Replay a recorded bag: republish the raw messages with their original timing and ``/clock``.

Messages are published serialised (``Publisher.publish(bytes)``, rclpy 7.1's raw publish; no
deserialisation), in log-time order, at ``first_log_time + (wall - wall_start) * rate``.
Before the messages that are due (one per :meth:`BagPlayer.step`), and at
``clock_frequency`` Hz in between, a ``rosgraph_msgs/Clock`` with the current bag time (at
least the log time of each message published after it) is published on ``/clock`` (best
effort, keep last 1, as rosbag2's player with ``--clock``), so nodes with ``use_sim_time``
follow the bag. A recorded ``/clock`` topic is not republished while the player publishes
its own. Publisher QoS comes from the recorded offered profiles
(``Rosbag2QoS::adapt_offer_to_recorded_offers``).

:class:`BagPlayer` works on a node the caller owns (one executor, in process): drive it with
:meth:`BagPlayer.step` (e.g. from a timer, :meth:`BagPlayer.start_timer`) or run it with
:meth:`BagPlayer.run`. :func:`replay` is the blocking, self-contained form used by the CLI.
:meth:`BagPlayer.publish` and :meth:`BagPlayer.publish_clock_at` publish one message or clock
tick now, for a caller that paces the replay itself (:mod:`.open_loop` feeds a regulator one
step at a time).
"""

import os
import time
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Union

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.reader import BagMessage
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.rostypes import import_message_type
from lie_regulator_ros.nodes.process import flush_publishers
import rclpy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock

PathLike = Union[str, os.PathLike]
CLOCK_TOPIC = '/clock'


class BagPlayer:
    """
    Republish a bag through publishers of ``node``, paced by a monotonic wall clock.

    :param node: the rclpy node that owns the publishers.
    :param bag: bag directory or ``.mcap`` file.
    :param rate: playback speed factor (> 0; 2.0 plays twice as fast).
    :param topics: only these topics (default all recorded topics).
    :param loop: start over at the end (forever, until :meth:`stop`).
    :param publish_clock: publish ``/clock`` from the bag's log times.
    :param clock_frequency: Hz of the ``/clock`` updates between messages (0: only with
        each message).
    :param wall_clock: monotonic time source in seconds.
    """

    def __init__(self, node: Any, bag: PathLike, *, rate: float = 1.0,
                 topics: Optional[Iterable[str]] = None, loop: bool = False,
                 publish_clock: bool = True, clock_frequency: float = 100.0,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        """Open the bag and create one publisher per replayed topic (+ ``/clock``)."""
        if not rate > 0:
            raise ValueError(f'rate must be > 0, got {rate!r}')
        if clock_frequency < 0:
            raise ValueError(f'clock_frequency must be >= 0 Hz, got {clock_frequency!r}')
        self.node = node
        self.reader = BagReader(bag)
        self.rate = float(rate)
        self.loop = bool(loop)
        self.publish_clock = bool(publish_clock)
        self._clock_period = 1.0 / clock_frequency if clock_frequency > 0 else None
        self._wall = wall_clock
        recorded = self.reader.topics
        wanted = set(topics) if topics is not None else set(recorded)
        unknown = wanted - set(recorded)
        if unknown:
            node.get_logger().warning(f'topics not in the bag: {sorted(unknown)}')
        self.publishers: Dict[str, Any] = {}
        for name in sorted(wanted & set(recorded)):
            if self.publish_clock and name == CLOCK_TOPIC:
                continue
            info = recorded[name]
            msg_cls = import_message_type(info.type)
            if msg_cls is None:
                node.get_logger().warning(
                    f"cannot replay '{name}': type '{info.type}' has no Python bindings")
                continue
            profile = qos_mod.adapt_offer_to_recorded_offers(info.offered_qos_profiles)
            self.publishers[name] = node.create_publisher(
                msg_cls, name, qos_mod.profile_to_rclpy(profile))
        self._clock_pub = None
        if self.publish_clock:
            self._clock_msg = Clock()
            self._clock_pub = node.create_publisher(
                Clock, CLOCK_TOPIC, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.published = 0
        self.published_per_topic: Dict[str, int] = {name: 0 for name in self.publishers}
        self.loops = 0
        self._timer = None
        self._stopped = False
        self._iter: Optional[Iterator[BagMessage]] = None
        self._next: Optional[BagMessage] = None
        self._start_wall: Optional[float] = None
        self._start_bag = 0
        self._last_clock_wall = -1e18
        self._last_clock_ns = -1

    # -- pacing --------------------------------------------------------------------------
    def _restart(self) -> None:
        self._iter = self.reader.messages(list(self.publishers))
        self._next = next(self._iter, None)
        self._start_wall = self._wall()
        meta = self.reader.metadata
        self._start_bag = meta.starting_time if meta.message_count else 0
        if self._next is not None:
            self._start_bag = min(self._start_bag, self._next.log_time)

    def bag_time(self) -> int:
        """Return the current bag time (ns) implied by the wall clock and the rate."""
        if self._start_wall is None:
            return self._start_bag
        return self._start_bag + int((self._wall() - self._start_wall) * self.rate * 1e9)

    @property
    def done(self) -> bool:
        """Return True once every message was published (never while looping) or stopped."""
        return self._stopped or (self._start_wall is not None and self._next is None)

    def time_to_next(self) -> Optional[float]:
        """Return wall seconds until the next message is due (0 if due), None if done."""
        if self._start_wall is None:
            return 0.0
        if self._next is None:
            return None
        due = self._start_wall + (self._next.log_time - self._start_bag) / (self.rate * 1e9)
        return max(0.0, due - self._wall())

    def _publish_clock(self, stamp_ns: int) -> None:
        if self._clock_pub is None or stamp_ns < self._last_clock_ns:
            return
        msg = self._clock_msg          # reused: publish serialises at once
        msg.clock.sec, msg.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._clock_pub.publish(msg)
        self._last_clock_ns = stamp_ns
        self._last_clock_wall = self._wall()

    def publish(self, message: BagMessage) -> None:
        """
        Publish one recorded message now, whatever its time (for driving a node step by step).

        :raises KeyError: if its topic is not replayed by this player.
        """
        self.publishers[message.topic].publish(message.data)
        self.published += 1
        self.published_per_topic[message.topic] += 1

    def publish_clock_at(self, stamp_ns: int) -> None:
        """Publish ``/clock`` = ``stamp_ns`` now (if this player publishes the clock)."""
        self._publish_clock(int(stamp_ns))

    def step(self) -> int:
        """
        Publish every message due by now (and a ``/clock`` tick if one is due).

        :returns: the number of messages published by this call.
        """
        if self._stopped:
            return 0
        if self._start_wall is None:
            self._restart()
        now_bag = self.bag_time()
        due = []
        while self._next is not None and self._next.log_time <= now_bag:
            due.append(self._next)
            self._next = next(self._iter, None)
        if due:
            # One /clock for the messages due now, at the latest of their log times (a clock
            # before each message would double the publications at high rates).
            self._publish_clock(due[-1].log_time)
        publishers, per_topic = self.publishers, self.published_per_topic
        for message in due:
            publishers[message.topic].publish(message.data)
            per_topic[message.topic] += 1
        count = len(due)
        self.published += count
        if due and self._next is None and self.loop:
            self.loops += 1
            self._restart()
            self._last_clock_ns = -1  # the clock jumps back on a loop, as in rosbag2
            return count
        if (self._clock_period is not None and self._next is not None
                and self._wall() - self._last_clock_wall >= self._clock_period):
            self._publish_clock(min(self.bag_time(), self._next.log_time))
        return count

    def start_timer(self, period: float = 0.002) -> Any:
        """Drive :meth:`step` from a node timer (``period`` seconds); returns the timer."""
        if self._timer is None:
            self._timer = self.node.create_timer(period, self._on_timer)
        return self._timer

    def _on_timer(self) -> None:
        self.step()
        if self.done and self._timer is not None:
            self._timer.cancel()

    def run(self, timeout: Optional[float] = None, executor: Any = None,
            max_sleep: float = 0.01) -> int:
        """
        Play until done, ``timeout`` seconds or :meth:`stop`; returns messages published.

        :param timeout: wall-time bound in seconds (None: none; needed with ``loop``).
        :param executor: spin it while waiting (in-process subscribers), else sleep.
        :param max_sleep: longest wait between two steps, seconds.
        """
        deadline = None if timeout is None else self._wall() + timeout
        context = getattr(self.node, 'context', None)
        last_spin = self._wall()
        while not self.done:
            if context is not None and not context.ok():
                break
            self.step()
            wait = self.time_to_next()
            if wait is None:
                break
            if deadline is not None:
                remaining = deadline - self._wall()
                if remaining <= 0:
                    break
                wait = min(wait, remaining)
            wait = min(wait, max_sleep)
            if executor is not None:
                # Behind schedule (the next message is due): publish on, and spin only
                # every max_sleep (an executor round trip costs ~0.1 ms).
                now = self._wall()
                if wait > 0 or now - last_spin >= max_sleep:
                    executor.spin_once(timeout_sec=wait)
                    last_spin = now
            elif wait > 0:
                time.sleep(wait)
        return self.published

    def stop(self) -> None:
        """Stop publishing (a later :meth:`step` does nothing)."""
        self._stopped = True
        if self._timer is not None:
            self._timer.cancel()

    def wait_for_subscribers(self, timeout: float, executor: Any = None) -> bool:
        """
        Wait until every replay publisher is matched by at least one subscription.

        :returns: True if all matched within ``timeout`` seconds.
        """
        deadline = self._wall() + timeout
        while True:
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return True
            if self._wall() >= deadline:
                return False
            if executor is not None:
                executor.spin_once(timeout_sec=0.02)
            else:
                time.sleep(0.02)

    def wait_for_acks(self, timeout: float) -> bool:
        """
        Wait until the reliable subscribers acknowledged everything published (or timeout).

        Destroying a publisher drops what its subscribers have not received yet; call this
        before :meth:`close` when the last messages matter.  Returns True if all acked.
        """
        pubs = list(self.publishers.values()) + ([self._clock_pub] if self._clock_pub else [])
        return not flush_publishers(pubs, timeout)

    def close(self) -> None:
        """Stop and destroy the publishers and the timer (the node stays)."""
        self.stop()
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None
        for pub in list(self.publishers.values()):
            self.node.destroy_publisher(pub)
        self.publishers.clear()
        if self._clock_pub is not None:
            self.node.destroy_publisher(self._clock_pub)
            self._clock_pub = None


#: replay(): longest wait at the end for the subscribers to acknowledge the last messages.
ACK_TIMEOUT_S = 2.0


def replay(bag: PathLike, rate: float = 1.0, topics: Optional[List[str]] = None,
           loop: bool = False, context: Any = None, *, publish_clock: bool = True,
           clock_frequency: float = 100.0, node_name: str = 'lie_regulator_replay',
           wait_for_subscribers: float = 0.0, timeout: Optional[float] = None,
           domain_id: Optional[int] = None) -> int:
    """
    Replay a bag (blocking) on its own node; returns the number of messages published.

    :param bag: bag directory or ``.mcap`` file.
    :param rate: playback speed factor (> 0).
    :param topics: only these topics (default all).
    :param loop: start over at the end; then stop with ``timeout`` or Ctrl-C.
    :param context: an initialised ``rclpy.Context``; None: a new one is initialised (with
        ``domain_id``) and shut down at the end.
    :param publish_clock: publish ``/clock`` from the log times.
    :param clock_frequency: Hz of ``/clock`` updates between messages.
    :param node_name: name of the replay node.
    :param wait_for_subscribers: seconds to wait, before the first message, for every topic
        to have a subscriber (0: do not wait).
    :param timeout: wall-time bound in seconds (None: none).
    :param domain_id: ROS domain of a new context (default ``$ROS_DOMAIN_ID``).
    """
    own = context is None
    if own:
        context = rclpy.Context()
        kwargs = {} if domain_id is None else {'domain_id': domain_id}
        rclpy.init(context=context, **kwargs)
    node = rclpy.create_node(node_name, context=context)
    player = None
    try:
        player = BagPlayer(node, bag, rate=rate, topics=topics, loop=loop,
                           publish_clock=publish_clock, clock_frequency=clock_frequency)
        if wait_for_subscribers > 0:
            player.wait_for_subscribers(wait_for_subscribers)
        try:
            return player.run(timeout=timeout)
        except KeyboardInterrupt:
            return player.published
    finally:
        if player is not None:
            player.wait_for_acks(ACK_TIMEOUT_S)
            player.close()
        node.destroy_node()
        if own:
            rclpy.try_shutdown(context=context)
