"""Rigidity analysis of disk packings: contacts, rattlers, (k, l) pebble game, percolation.

NumPy arrays in, NumPy arrays out; no JAX. See docs/rigidity.md.
"""
from ._checks import NotComputedError, RigidityError, box_matrix
from .pebble import PebbleGame

__all__ = ["NotComputedError", "RigidityError", "box_matrix", "PebbleGame"]
