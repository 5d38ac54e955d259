"""
Publisher taps: the recorder writes an in-process publisher's messages in its publish call.

rclpy has no intra-process delivery, so a subscription in the same process costs the
executor a take and a callback per message, more than the loop's own work per message.  A
tapped publisher writes its payload to the bag inside ``publish`` instead (log time =
publish time = the recorder's clock at the call; message objects are serialised first).  A
topic is tapped only while every publisher the graph shows on it belongs to a tapped node
(:meth:`PublisherTaps.state`); when another one appears the recorder untaps it and
subscribes (messages published before that subscription is matched can be missing).
"""

import time
from typing import Any, Callable, Dict, List, Sequence, Set, Tuple

from rclpy.node import Node
from rclpy.serialization import serialize_message

from lie_regulator_ros.bag.writer import BagWriter


class PublisherTaps:
    """The taps of one recorder: candidates per topic, installed taps, pause and removal."""

    def __init__(self, writer: BagWriter, now_ns: Callable[[], int], sim_time: bool) -> None:
        """
        Tap into `writer`; log times from now_ns() if `sim_time`, else the system clock.

        With the system clock the bag writer's own tap (:meth:`BagWriter.tap`) is used.
        """
        self.writer = writer
        self.now_ns = now_ns
        self.sim_time = sim_time
        self.nodes: Set[Tuple[str, str]] = set()     # (namespace, name) of tapped nodes
        self.candidates: Dict[str, List[Any]] = {}   # topic -> their publishers
        # topic -> [(publisher, its own instance-level publish or None, the tap)]
        self.tapped: Dict[str, List[Any]] = {}
        self.dropped = 0

    def add_nodes(self, nodes: Sequence[Node], wants: Callable[[str], bool],
                  subscribed: Callable[[str], bool]) -> None:
        """Make the wanted, not yet subscribed topics of `nodes`' publishers candidates."""
        for node in nodes:
            self.nodes.add((node.get_namespace(), node.get_name()))
            for pub in node.publishers:
                if wants(pub.topic_name) and not subscribed(pub.topic_name):
                    self.candidates.setdefault(pub.topic_name, []).append(pub)

    def state(self, name: str, endpoints: Sequence[Any]) -> str:
        """Return 'tap', 'subscribe' or 'wait' (the graph does not show every tapped one)."""
        candidates = self.candidates.get(name)
        if not candidates:
            return 'subscribe'
        foreign = [e for e in endpoints if (e.node_namespace, e.node_name) not in self.nodes]
        if foreign or len(endpoints) > len(candidates):
            return 'subscribe'
        return 'tap' if len(endpoints) == len(candidates) else 'wait'

    def start(self, name: str, on: bool) -> int:
        """Tap every candidate publisher of `name` (installed if `on`); return how many."""
        write = self.writer.channel_writer(name)

        def record(msg: Any) -> None:
            try:
                write(msg if type(msg) is bytes else serialize_message(msg),
                      self.now_ns() if self.sim_time else time.time_ns())
            except ValueError:
                self.dropped += 1          # published after close(): nothing to write to

        taps = []
        for pub in self.candidates[name]:
            publish = pub.publish
            own = vars(pub).get('publish')      # an instance-level wrapper (e.g. faults)
            if self.sim_time:
                def tapped(msg: Any, _publish: Any = publish) -> None:
                    _publish(msg)
                    record(msg)
            else:
                tapped = self.writer.tap(name, publish, record)
            taps.append((pub, own, tapped))
        self.tapped[name] = taps
        self.install(name, on)
        return len(taps)

    def install(self, name: str, on: bool) -> None:
        """Put the taps of `name` in its publishers (on) or give them their publish back."""
        for pub, own, tapped in self.tapped.get(name, ()):
            installed = vars(pub).get('publish') is tapped
            if on and not installed:
                pub.publish = tapped
            elif not on and installed:
                if own is None:
                    del pub.publish         # the class's publish again
                else:
                    pub.publish = own

    def install_all(self, on: bool) -> None:
        """Install (pause: remove) the taps of every tapped topic."""
        for name in self.tapped:
            self.install(name, on)

    def untap(self, name: str, forget: bool = False) -> None:
        """Give the publishers of `name` their publish back; `forget` drops the candidates."""
        self.install(name, False)
        self.tapped.pop(name, None)
        if forget:
            self.candidates.pop(name, None)
