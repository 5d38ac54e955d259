"""The base class of the loop nodes (exosystem, plant, regulator, direction sensor)."""

from typing import Optional

from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from .parameters import declare_table_parameters
from .parameters import NodeConfigError
from .timing import StepClock


class LoopNode(Node):
    """
    Base of the loop nodes: parameters from the table, SO(3) check, timing and step clock.

    Subclasses set SECTION (their params-file section, also their default node name) and
    implement :meth:`setup` (all publishers, subscriptions and timers).  A bad parameter
    raises NodeConfigError from the constructor, after destroying the half-built node.
    Lockstep nodes take their time from the message stamps (the plant owns /clock) and do
    not read the ROS clock, so use_sim_time is left as given (default false): rclpy's
    TimeSource would add a /clock subscription and a callback per step to every node
    (docs/nodes.md).
    """

    SECTION = ''

    def __init__(self, node_name: Optional[str] = None, *, context: Optional[Context] = None,
                 namespace: Optional[str] = None, cli_args: Optional[list[str]] = None,
                 parameter_overrides: Optional[list[Parameter]] = None) -> None:
        """Create the node, declare and validate its parameters, then call setup()."""
        super().__init__(node_name or self.SECTION, context=context, namespace=namespace,
                         cli_args=cli_args, parameter_overrides=parameter_overrides)
        try:
            self.values = declare_table_parameters(self, self.SECTION)
            group = self.values['group']
            if group != 'SO3':
                raise NodeConfigError(
                    f"{self.SECTION}.group: the ROS nodes support group SO3 only, got "
                    f"'{group}' (SE2, SE3, SL3 run in the simulator: lie-regulator simulate)")
            self.timing = self.values['timing']
            self.steps = StepClock(self.values['start_time'], self.values['control_period'])
            self.setup()
        except NodeConfigError:
            super().destroy_node()
            raise
        except ValueError as err:   # builders: 'section.name: ...'
            super().destroy_node()
            raise NodeConfigError(str(err)) from None
        except BaseException:
            super().destroy_node()
            raise

    def setup(self) -> None:
        """Create publishers, subscriptions and timers (subclasses)."""
        raise NotImplementedError
