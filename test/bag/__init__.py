"""Tests of lie_regulator_ros.bag."""
