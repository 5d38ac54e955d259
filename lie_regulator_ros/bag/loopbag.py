"""
What a bag of the regulator loop holds: the scenario it ran with, its topics, its messages.

``lie-regulator demo`` stores the scenario in the bag's rosbag2 ``custom_data`` (in
``metadata.yaml`` and in the MCAP ``rosbag2`` metadata record, so it survives
``bag-recover`` and a bare ``.mcap``):

* :data:`SCENARIO_KEY`: the text of the params file the nodes were started with;
* :data:`SCENARIO_FILE_KEY`: its path (the scenario name is the file's stem);
* :data:`OVERRIDES_KEY`: parameter overrides given on top of the file, as YAML
  ``{section: {name: value}}`` (only when there were any).

:func:`bag_scenario` rebuilds the :class:`~lie_regulator_ros.config.Scenario` from them (or
from a params file given instead), :func:`find_topic` locates a loop topic in a possibly
namespaced bag, and :func:`decode` deserialises a recorded message with its Python class
(rclpy, imported on first use). Used by the demo (:mod:`lie_regulator_ros.nodes.demo`)
and the bag tools (:mod:`lie_regulator_ros.tools.bag_plot`,
:mod:`lie_regulator_ros.tools.open_loop`).
"""

from dataclasses import dataclass
from dataclasses import field
import os
from pathlib import Path
import tempfile
from typing import Any, Dict, Iterable, Mapping, Optional, Union

from lie_regulator_ros import config
from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.reader import BagError
from lie_regulator_ros.bag.reader import BagMessage
from lie_regulator_ros.bag.rostypes import import_message_type
import yaml

PathLike = Union[str, os.PathLike]
SCENARIO_KEY = 'lie_regulator_ros.scenario'
SCENARIO_FILE_KEY = 'lie_regulator_ros.scenario_file'
OVERRIDES_KEY = 'lie_regulator_ros.overrides'


def scenario_custom_data(path: PathLike, overrides: Optional[Mapping[str, Mapping[str, Any]]]
                         = None) -> Dict[str, str]:
    """
    Return the ``custom_data`` entries that record the scenario a loop runs with.

    :param path: the params file given to the nodes.
    :param overrides: ``{section: {name: value}}`` given on top of it (plain values).
    """
    path = Path(path)
    data = {SCENARIO_FILE_KEY: str(path.resolve()), SCENARIO_KEY: path.read_text()}
    clean = {str(s): {str(k): _plain(v) for k, v in values.items()}
             for s, values in (overrides or {}).items() if values}
    if clean:
        data[OVERRIDES_KEY] = yaml.safe_dump(clean, default_flow_style=True).strip()
    return data


def _plain(value: Any) -> Any:
    """Return a parameter value YAML can dump (arrays and tuples as lists)."""
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    try:
        return [_plain(v) for v in value]
    except TypeError:
        return str(value)


@dataclass
class BagScenario:
    """
    The scenario of a bag: the params file to start nodes with and the validated Scenario.

    :ivar path: a params file (the one given, or the stored text written to a temporary
        directory that lives as long as this object).
    :ivar source: where it came from, for messages (``'bag custom_data (<file>)'`` or the
        given path).
    :ivar overrides: ``{section: {name: value}}`` recorded on top of the file (applied to
        :attr:`scenario`; pass them to the nodes too).
    """

    path: Path
    scenario: config.Scenario
    source: str
    overrides: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    _tmp: Optional[tempfile.TemporaryDirectory] = field(default=None, repr=False)

    def cleanup(self) -> None:
        """Remove the temporary copy of a stored scenario (if any)."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def stored_overrides(meta: BagMetadata) -> Dict[str, Dict[str, Any]]:
    """Return the parameter overrides recorded in ``custom_data`` (empty if none)."""
    text = meta.custom_data.get(OVERRIDES_KEY, '')
    try:
        data = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        return {}
    if not isinstance(data, dict):
        return {}
    return {str(s): dict(v) for s, v in data.items() if isinstance(v, dict)}


def bag_scenario(meta: BagMetadata, params_file: Optional[PathLike] = None
                 ) -> Optional[BagScenario]:
    """
    Return the scenario of a bag: ``params_file`` if given, else the one stored in it.

    Recorded overrides apply to the stored scenario only (a given file is taken as is).
    Returns None when no file is given and the bag stores none (a bag not written by
    ``lie-regulator demo``).

    :raises ValueError: if the file (given or stored) is not a valid scenario.
    """
    if params_file is not None:
        path = Path(params_file)
        return BagScenario(path=path, scenario=config.load_scenario(path), source=str(path))
    text = meta.custom_data.get(SCENARIO_KEY)
    if not text:
        return None
    original = Path(meta.custom_data.get(SCENARIO_FILE_KEY) or 'scenario.yaml')
    tmp = tempfile.TemporaryDirectory(prefix='lie_regulator_bag_scenario_')
    path = Path(tmp.name) / (original.stem + '.yaml')
    path.write_text(text)
    overrides = stored_overrides(meta)
    try:
        scenario = config.load_scenario(path)
        for section, values in overrides.items():
            scenario = config.scenario_with(scenario, section, **values)
    except ValueError:
        tmp.cleanup()
        raise
    return BagScenario(path=path, scenario=scenario, overrides=overrides, _tmp=tmp,
                       source=f'bag custom_data ({original.name})')


def find_topic(topics: Iterable[str], name: str, namespace: Optional[str] = None
               ) -> Optional[str]:
    """
    Return the recorded topic of the loop's relative topic ``name`` (e.g. ``'imu'``).

    With ``namespace`` (e.g. ``'/vehicle1'``) exactly ``<namespace>/<name>``; otherwise
    ``/<name>`` if recorded, else the only recorded topic ending in ``/<name>``.

    :raises BagError: if several namespaces hold the topic and none was chosen.
    """
    topics = list(topics)
    if namespace is not None:
        full = namespace.rstrip('/') + '/' + name
        return full if full in topics else None
    if '/' + name in topics:
        return '/' + name
    matches = sorted(t for t in topics if t.endswith('/' + name))
    if len(matches) > 1:
        raise BagError(f'several loops in the bag ({", ".join(matches)}); choose one with '
                       '--namespace')
    return matches[0] if matches else None


def namespace_of(topic: str, name: str) -> str:
    """Return the namespace of ``topic`` = ``<namespace>/<name>`` (``'/'`` for none)."""
    return topic[:-len(name)].rstrip('/') or '/'


def decode(message: BagMessage) -> Any:
    """
    Deserialise a recorded message with its Python class (rclpy).

    :raises BagError: if the type has no Python bindings.
    """
    # rclpy only here: the storage layer imports without ROS
    from rclpy.serialization import deserialize_message
    cls = import_message_type(message.type)
    if cls is None:
        raise BagError(f"cannot decode '{message.topic}': type '{message.type}' has no "
                       'Python bindings')
    return deserialize_message(message.data, cls)


def stamp_ns(msg: Any) -> int:
    """Return ``msg.header.stamp`` in integer nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
