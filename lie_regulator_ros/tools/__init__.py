"""
Tools on top of the ROS nodes: bag replay, open-loop regulator replay, figures from a bag.

:mod:`.replay` republishes a bag (:class:`~.replay.BagPlayer`), :mod:`.open_loop` feeds a
bag's measurements to a fresh regulator node, :mod:`.bag_plot` draws the paper's figures
from a bag, :mod:`.bag_cli` holds their ``lie-regulator`` subcommands. Every module but
:mod:`.bag_cli` imports rclpy; importing the package itself does not. See
docs/architecture.md for the layers.
"""
