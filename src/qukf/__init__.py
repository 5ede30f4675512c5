"""qukf: quaternion-based unscented Kalman filtering of the state and the human wrench of an
aerial payload-transport system (Naser, Hashim, Ahmadi, Signal Processing 245, 2026)."""

__version__ = "0.1.0"
