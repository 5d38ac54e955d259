"""Output regulation on matrix Lie groups (attitude regulator), ROS 2 package."""
