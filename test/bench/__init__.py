"""Tests that the benchmark baselines (bench/) compute what the package computes."""
