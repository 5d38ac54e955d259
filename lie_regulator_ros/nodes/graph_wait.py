"""
Waiting for named nodes before the lockstep loop starts (the plant's ``wait_for_nodes``).

An external recorder (``recorder_node``, as ``ros2 bag record`` would be) subscribes to the
topics it sees in the ROS graph one poll at a time.  A lockstep loop started before it has
subscribed to all of them loses the first steps of those topics in the bag.  With
``wait_for_nodes: ['recorder']`` the plant holds step 0 until the recorder subscribes to
every topic of the loop, at most a timeout; this class holds that rule without ROS (the
plant node hands it the graph as plain names).
"""

from typing import Callable, Iterable, List, Optional, Sequence, Set, Tuple, Union

#: Topics of every node that no loop message goes through.
IGNORED_TOPICS = frozenset({'/rosout', '/parameter_events'})


class WaitForNodes:
    """Until when and for which (node, topic) pairs the loop waits before step 0."""

    def __init__(self, names: Sequence[str], timeout: float) -> None:
        """Wait for the nodes `names` ('recorder' or '/ns/recorder'), at most `timeout` s."""
        self.names = list(names)
        self.timeout = timeout
        self.deadline: Optional[float] = None
        self.gave_up: List[str] = []

    def missing(self, topics: Union[Iterable[str], Callable[[], Iterable[str]]],
                subscribers: Callable[[str], Iterable[Tuple[str, str]]]) -> List[str]:
        """
        Return '<node> on <topic>' for each named node not subscribed to a loop topic.

        `topics` (or topics(), called only when there is a node to wait for) are the loop's
        topics; subscribers(topic) gives the (namespace, name) of the nodes subscribed to
        it.  Nothing is missing once the wait has given up (:meth:`expired`).
        """
        if not self.names:
            return []
        topics = topics() if callable(topics) else topics
        out = []
        for topic in sorted(set(topics) - IGNORED_TOPICS):
            present = set()
            for namespace, name in subscribers(topic):
                present.update((name, namespace.rstrip('/') + '/' + name))
            out.extend(f'{node} on {topic}' for node in self.names if node not in present)
        return out

    def expired(self, now: float, missing: Sequence[str]) -> bool:
        """
        Return True once, when `timeout` s have passed since the first call and `missing`.

        The wait then stops (the loop starts without those nodes); :attr:`gave_up` keeps
        what was missing for the log.
        """
        if not self.names:
            return False
        if self.deadline is None:
            self.deadline = now + self.timeout
        if missing and now >= self.deadline:
            self.gave_up = list(missing)
            self.names = []
            return True
        return False

    def describe(self) -> str:
        """Return the log text of the wait: what it waits for, or what it gave up on."""
        if self.gave_up:
            return (f'wait_for_nodes: still missing after {self.timeout:g} s: '
                    f'{", ".join(self.gave_up)}; starting without them')
        return (f'wait_for_nodes {self.names}: waiting up to {self.timeout:g} s for a '
                'subscription on every topic of the loop')


def peer_topics(peers: Iterable[Tuple[str, str]],
                topics_of: Callable[[str, str], Iterable[str]]) -> Set[str]:
    """
    Return the topics the (name, namespace) peers publish, as topics_of(name, namespace) says.

    Never raises: a peer the graph cannot list yet (discovery in progress; rclpy raises for a
    node name it does not know) gives a placeholder topic nobody subscribes to, so that the
    wait goes on until the graph is complete.
    """
    out: Set[str] = set()
    for name, namespace in peers:
        try:
            out.update(topics_of(name, namespace))
        except Exception:  # noqa: B902 - any graph error: the peer is not listed yet
            out.add(f'(the topics of {namespace.rstrip("/")}/{name}, not listed yet)')
    return out
