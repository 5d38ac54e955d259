"""
The loop nodes' ROS parameters, declared from the simulator's parameter table.

Every node declares the shared section '/**' plus its own section of
:data:`lie_regulator_ros.config.PARAMETERS`, each with a ParameterDescriptor, and resolves
them through :func:`lie_regulator_ros.config.resolve` (the simulator's validation), so a node
and the simulator reject the same bad value with the same message.  Run-time changes go
through :func:`runtime_parameter_check`.
"""

import array
import math
import sys
from typing import Any, Callable, Optional, Sequence

from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .. import config

#: Parameters that may change at run time (validated by the set-parameters callback).
RUNTIME_PARAMETERS = frozenset({'k_p', 'k_i', 'k_d', 'diagnostics_period', 'torque_limit',
                                'rate_limit', 'anti_windup', 'input_timeout',
                                'normalize_tolerance', 'max_rate', 'lockstep_deadline',
                                'k_gamma', 'disturbance_limit', 'estimator_gain'})
_DBL_MAX = sys.float_info.max


class NodeConfigError(ValueError):
    """A node parameter is invalid; the message names the parameter and the allowed values."""


def descriptor(item: config.ParamSpec, read_only: bool) -> ParameterDescriptor:
    """
    Build the ParameterDescriptor of one table entry.

    The type is given in the description and enforced by :func:`config.check_value`
    (dynamic typing, so that '2' is accepted for a double as the simulator does and empty
    arrays can be given); the range and choices go into the description and
    additional_constraints.  A read-only parameter also gets its range as
    FloatingPointRange/IntegerRange; a run-time one does not, so that rclpy's descriptor
    check lets every change through to the set-parameters callback
    (:func:`runtime_parameter_check`), whose refusal names '<section>.<name>' and the
    allowed values, open bounds included.
    """
    kind = {'double_array': 'double[]', 'names': 'string[]'}.get(item.kind, item.kind)
    text = f'{item.description} [{kind}; {item.range_text()}; default {item.default!r}]'
    desc = ParameterDescriptor(name=item.name, description=text, read_only=read_only,
                               dynamic_typing=True, additional_constraints=item.range_text())
    if not read_only:
        return desc
    if item.kind == 'double' and (item.low > -math.inf or item.high < math.inf):
        desc.floating_point_range = [FloatingPointRange(
            from_value=max(item.low, -_DBL_MAX), to_value=min(item.high, _DBL_MAX), step=0.0)]
    if item.kind == 'integer':
        desc.integer_range = [IntegerRange(
            from_value=int(max(item.low, -2**63)), to_value=int(min(item.high, 2**63 - 1)),
            step=0)]
    return desc


#: ParameterType of each kind of a plain (non-table) parameter, e.g. the recorder's.
PARAMETER_TYPES = {'string': ParameterType.PARAMETER_STRING,
                   'string_array': ParameterType.PARAMETER_STRING_ARRAY,
                   'double': ParameterType.PARAMETER_DOUBLE,
                   'integer': ParameterType.PARAMETER_INTEGER,
                   'bool': ParameterType.PARAMETER_BOOL}


def read_only_descriptor(kind: str, description: str, low: Optional[float] = None,
                         high: Optional[float] = None,
                         choices: Sequence[str] = ()) -> ParameterDescriptor:
    """
    Return a read-only, statically typed ParameterDescriptor (`kind` a PARAMETER_TYPES key).

    A double or integer gets [low, high] as its range, a string its `choices` as the
    additional constraints; rclpy then refuses a wrong type or an out-of-range value.
    """
    desc = ParameterDescriptor(description=description, type=PARAMETER_TYPES[kind],
                               read_only=True)
    if kind == 'double' and low is not None:
        desc.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                        to_value=float(high))]
    elif kind == 'integer' and low is not None:
        desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
    elif choices:
        desc.additional_constraints = 'one of: ' + ', '.join(choices)
    return desc


def declare_read_only(node: Node, options: Sequence[Any],
                      error: type = NodeConfigError) -> dict[str, Any]:
    """
    Declare read-only parameters on `node`; return {name: value} (overrides applied).

    Each option has name, default, kind (a PARAMETER_TYPES key), description, low, high
    and choices (e.g. :data:`lie_regulator_ros.bag.recording.OPTIONS`).  A value rclpy
    refuses (type or range) raises `error` "parameter '<name>': <reason> (allowed: ...)";
    an unset string array is the option's default.
    """
    values: dict[str, Any] = {}
    for option in options:
        desc = read_only_descriptor(option.kind, option.description, option.low, option.high,
                                    option.choices)
        default = Parameter.Type.STRING_ARRAY if option.kind == 'string_array' \
            else option.default
        try:
            value = node.declare_parameter(option.name, default, desc).value
        except (ParameterException, TypeError, ValueError) as err:
            raise error(f"parameter '{option.name}': {err} "
                        f'(allowed: {option.description})') from None
        values[option.name] = list(option.default) if value is None else value
    return values


def declare_table_parameters(node: Node, section: str) -> dict[str, Any]:
    """
    Declare the '/**' and `section` parameters on `node`; return the resolved values.

    Each value (parameter override or table default) is validated by config.check_value
    and the whole set by config.resolve; the parameter is then declared with its full
    descriptor (ranges, read_only) and the normalised value.  Raises NodeConfigError
    ('section.name: must be ..., got ...') for a bad value.
    """
    given: dict[str, Any] = {}
    items = config.node_parameters(section)
    for item in items:
        # Pass 1: read the override (dynamic typing, no range, so nothing is refused here).
        probe = ParameterDescriptor(name=item.name, dynamic_typing=True)
        try:
            value = node.declare_parameter(item.name, None, probe).value
            node.undeclare_parameter(item.name)
        except ParameterException as err:
            raise NodeConfigError(f'{section}.{item.name}: {err}') from None
        if value is not None:
            given[item.name] = _plain(value)
    try:
        values = config.resolve(section, given)
    except ValueError as err:
        raise NodeConfigError(str(err)) from None
    for item in items:
        # Pass 2: the validated value with the full descriptor (overrides already applied).
        desc = descriptor(item, read_only=item.name not in RUNTIME_PARAMETERS)
        try:
            node.declare_parameter(item.name, _ros_value(item, values[item.name]), desc,
                                   ignore_override=True)
        except ParameterException as err:
            raise NodeConfigError(f'{section}.{item.name}: {err}') from None
    return values


def _ros_value(item: config.ParamSpec, value: Any) -> Any:
    """Return a value rclpy can store for `item` (None for an empty array: not set)."""
    if item.kind == 'double_array':
        return [float(v) for v in value] or None
    if item.kind == 'names':
        return [str(v) for v in value] or None
    return value


def _plain(value: Any) -> Any:
    """Return a parameter value with arrays (array.array, tuple) as lists."""
    if isinstance(value, (list, tuple, array.array)):
        return list(value)
    return value


def runtime_parameter_check(section: str, accept: Callable[[dict[str, Any]], None]
                            ) -> Callable[[list[Parameter]], SetParametersResult]:
    """
    Return an on-set-parameters callback validating changes through config.check_value.

    `accept(changes)` is called with the normalised values of a valid change; it may raise
    ValueError to refuse it (e.g. when a builder rejects the combination).
    """
    def callback(params: list[Parameter]) -> SetParametersResult:
        try:
            changes = check_parameter_changes(section, params)
            if changes:
                accept(changes)
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    return callback


def check_parameter_changes(section: str, params: list[Parameter]) -> dict[str, Any]:
    """
    Validate a run-time change of table parameters; return {name: normalised value}.

    Raises ValueError '<section>.<name>: read-only at run time' or the table's message
    ('<section>.<name>: must be ..., got ...'); parameters outside the table (use_sim_time)
    are skipped.
    """
    specs = {item.name: item for item in config.node_parameters(section)}
    changes = {}
    for param in params:
        item = specs.get(param.name)
        if item is None:
            continue  # use_sim_time and other rclpy parameters
        if param.name not in RUNTIME_PARAMETERS:
            raise ValueError(f'{section}.{param.name}: read-only at run time')
        changes[param.name] = config.check_value(section, item, _plain(param.value))
    return changes


def parameter_help(sections: Sequence[str]) -> str:
    """Return the text listing the ROS parameters of `sections` for --help."""
    lines = ['ROS parameters (params-file sections /** and the node name, or -p name:=value):']
    for section in sections:
        for item in config.PARAMETERS[section]:
            lines.append(f'  {item.name} ({section}; {item.range_text()}; default '
                         f'{item.default!r}): {item.description}')
    return '\n'.join(lines)
