"""SPOT reproduction suite: one data and evaluation harness for offline RL on D4RL-style data."""

__version__ = "0.1.0"
