"""Simulation: structure-preserving integrators, plants, closed loops, scenarios, CLI."""
