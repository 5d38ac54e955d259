"""Tests of lie_regulator_ros.sim."""
