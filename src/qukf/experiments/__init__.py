"""Experiments: the only layer that wires simulation, control and estimators together."""
