"""
Control laws of the paper: exosystem, measurements, Theorem 1, Propositions 2 and 3.

No ROS imports: pure functions over numpy arrays plus small frozen dataclasses.
"""
