"""
QoS profiles in rosbag2 Jazzy's serialised form and rosbag2's QoS adaptation rules.

A profile is a plain dict with the keys and order of rosbag2_storage's
``YAML::convert<rclcpp::QoS>::encode`` (metadata version 9)::

    history: keep_last | keep_all | system_default | unknown
    depth: int
    reliability: reliable | best_effort | system_default | best_available | unknown
    durability: volatile | transient_local | system_default | best_available | unknown
    deadline: {sec: int, nsec: int}
    lifespan: {sec: int, nsec: int}
    liveliness: automatic | manual_by_topic | system_default | best_available | unknown
    liveliness_lease_duration: {sec: int, nsec: int}
    avoid_ros_namespace_conventions: bool

(strings from ``rmw_qos_*_policy_to_str``, ``unknown`` for the UNKNOWN values; durations are
``rmw_time_t``, infinite = ``{sec: 9223372036, nsec: 854775807}``, unspecified = ``{0, 0}``).
Bags of metadata version <= 8 stored the enums as integers; :func:`normalize_profile` reads
both. The rclpy conversions import rclpy lazily; everything else is ROS-free.
"""

from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence

from lie_regulator_ros.bag import yamlfmt

INFINITE_NS = 2 ** 63 - 1

# rmw enum values (rmw/types.h), the same numbers as rclpy's *Policy enums.
HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
               4: 'best_available'}
DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
              4: 'best_available'}
LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
              4: 'unknown', 5: 'best_available'}

_POLICIES = {'history': HISTORY, 'reliability': RELIABILITY, 'durability': DURABILITY,
             'liveliness': LIVELINESS}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')


def duration_dict(nanoseconds: int) -> Dict[str, int]:
    """Return the ``rmw_time_t`` form ``{sec, nsec}`` of a duration in nanoseconds (>= 0)."""
    nanoseconds = max(0, int(nanoseconds))
    return {'sec': nanoseconds // 1_000_000_000, 'nsec': nanoseconds % 1_000_000_000}


def duration_ns(value: Mapping[str, Any]) -> int:
    """Return the nanoseconds of a ``{sec, nsec}`` dict (capped at the rmw infinite value)."""
    return min(INFINITE_NS, int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0)))


def make_profile(history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
                 durability: str = 'volatile', deadline_ns: int = 0, lifespan_ns: int = 0,
                 liveliness: str = 'system_default', liveliness_lease_duration_ns: int = 0,
                 avoid_ros_namespace_conventions: bool = False) -> Dict[str, Any]:
    """Build a profile dict; the defaults are ``rmw_qos_profile_default`` (Rosbag2QoS{})."""
    return {
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': duration_dict(deadline_ns),
        'lifespan': duration_dict(lifespan_ns),
        'liveliness': liveliness,
        'liveliness_lease_duration': duration_dict(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def _policy(name: str, value: Any) -> str:
    table = _POLICIES[name]
    if isinstance(value, bool):
        raise ValueError(f'QoS {name}: {value!r} is not a policy')
    if isinstance(value, int):
        return table.get(value, 'unknown')
    text = str(value).strip().lower()
    if text in table.values():
        return text
    raise ValueError(f'QoS {name}: {value!r} not one of {sorted(set(table.values()))}')


def normalize_profile(raw: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return a complete version-9 profile dict from a parsed YAML profile (v8 ints or v9 names).

    :raises ValueError: for a policy value that is neither a known name nor an integer.
    """
    profile = make_profile()
    for key in profile:
        if key not in raw:
            continue
        value = raw[key]
        if key in _POLICIES:
            profile[key] = _policy(key, value)
        elif key in _DURATIONS:
            profile[key] = duration_dict(duration_ns(value or {}))
        elif key == 'depth':
            profile[key] = int(value)
        else:
            profile[key] = bool(value)
    return profile


def dump_profiles(profiles: Sequence[Mapping[str, Any]]) -> str:
    """
    Serialise a list of profiles as rosbag2's ``serialize_rclcpp_qos_vector`` (YAML::Dump).

    :returns: the MCAP channel-metadata value ``offered_qos_profiles``; ``[]`` for no profile.
    """
    return yamlfmt.dump([dict(p) for p in profiles])


def parse_profiles(value: Any) -> List[Dict[str, Any]]:
    """
    Parse ``offered_qos_profiles``: a YAML string (MCAP, metadata v4-8) or a list (v9).

    :returns: a list of version-9 profile dicts; an empty/None value gives ``[]``.
    :raises ValueError: for a malformed value.
    """
    if value is None or value == '':
        return []
    if isinstance(value, str):
        value = yamlfmt.load(value)
        if value is None:
            return []
    if not isinstance(value, list):
        raise ValueError(f'offered_qos_profiles is not a list: {value!r}')
    return [normalize_profile(p) for p in value]


def adapt_request_to_offers(offers: Sequence[Mapping[str, Any]],
                            depth: Optional[int] = 10) -> Dict[str, Any]:
    """
    Return a subscription profile compatible with every publisher, as ``Rosbag2QoS`` does.

    Reliable only if all publishers offer reliable, else best effort; transient local only if
    all offer it, else volatile; deadline, lifespan and liveliness left unspecified.

    :param offers: the publishers' offered profiles.
    :param depth: history depth; None requests ``keep_all`` (rosbag2 uses keep_last 10; the
        recorder asks for a deeper history so that nothing is dropped).
    """
    profile = make_profile(history='keep_last' if depth else 'keep_all', depth=depth or 0)
    if not offers:
        return profile
    if any(o.get('reliability') != 'reliable' for o in offers):
        profile['reliability'] = 'best_effort'
    if all(o.get('durability') == 'transient_local' for o in offers):
        profile['durability'] = 'transient_local'
    return profile


def mixed_offers(offers: Sequence[Mapping[str, Any]]) -> List[str]:
    """Return the policies (reliability, durability) on which the offers disagree."""
    return [key for key in ('reliability', 'durability')
            if len({o.get(key) for o in offers}) > 1]


def adapt_offer_to_recorded_offers(profiles: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    Return the publisher profile for playback (``adapt_offer_to_recorded_offers``).

    If all recorded profiles agree on every compatibility policy (all but history, depth and
    lifespan), that profile with the default history (keep_last 10); else the default profile.
    """
    if not profiles:
        return make_profile()
    keys = ('reliability', 'durability', 'deadline', 'liveliness', 'liveliness_lease_duration')
    first = normalize_profile(profiles[0])
    for other in profiles[1:]:
        other = normalize_profile(other)
        if any(first[k] != other[k] for k in keys):
            return make_profile()
    first['history'] = 'keep_last'
    first['depth'] = 10
    return first


def profile_from_rclpy(qos: Any) -> Dict[str, Any]:
    """Convert an ``rclpy.qos.QoSProfile`` (e.g. a publisher's offer) to a profile dict."""
    return {
        'history': HISTORY.get(int(qos.history), 'unknown'),
        'depth': int(qos.depth),
        'reliability': RELIABILITY.get(int(qos.reliability), 'unknown'),
        'durability': DURABILITY.get(int(qos.durability), 'unknown'),
        'deadline': duration_dict(qos.deadline.nanoseconds),
        'lifespan': duration_dict(qos.lifespan.nanoseconds),
        'liveliness': LIVELINESS.get(int(qos.liveliness), 'unknown'),
        'liveliness_lease_duration': duration_dict(qos.liveliness_lease_duration.nanoseconds),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def _enum_value(table: Mapping[int, str], name: str, default: int) -> int:
    for number, text in table.items():
        if text == name and text != 'unknown':
            return number
    return default


def profile_to_rclpy(profile: Mapping[str, Any]) -> Any:
    """
    Convert a profile dict to an ``rclpy.qos.QoSProfile`` usable for a new endpoint.

    ``unknown`` policies become SYSTEM_DEFAULT, a depth of 0 with keep_last becomes 10, and
    infinite durations become unspecified (the rmw default, which is infinite).
    """
    # rclpy only here: the storage layer imports without ROS
    from rclpy.duration import Duration
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    p = normalize_profile(profile)
    history = HistoryPolicy(_enum_value(HISTORY, p['history'], 1))
    depth = p['depth']
    if history in (HistoryPolicy.KEEP_LAST, HistoryPolicy.SYSTEM_DEFAULT) and depth <= 0:
        depth = 10

    def _duration(key: str) -> Duration:
        ns = duration_ns(p[key])
        return Duration(nanoseconds=0 if ns >= INFINITE_NS else ns)

    return QoSProfile(
        history=history,
        depth=depth,
        reliability=ReliabilityPolicy(_enum_value(RELIABILITY, p['reliability'], 0)),
        durability=DurabilityPolicy(_enum_value(DURABILITY, p['durability'], 0)),
        deadline=_duration('deadline'),
        lifespan=_duration('lifespan'),
        liveliness=LivelinessPolicy(_enum_value(LIVELINESS, p['liveliness'], 0)),
        liveliness_lease_duration=_duration('liveliness_lease_duration'),
        avoid_ros_namespace_conventions=p['avoid_ros_namespace_conventions'])


def profiles_from_endpoints(endpoints: Iterable[Any]) -> List[Dict[str, Any]]:
    """Offered profiles of ``rclpy`` ``TopicEndpointInfo`` objects (one per publisher)."""
    return [profile_from_rclpy(e.qos_profile) for e in endpoints]
