"""Test configuration: float64 on (importing jamjax does it), Agg backend for figures."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

import jamjax  # noqa: E402,F401  (turns on jax_enable_x64)

assert jax.config.read("jax_enable_x64"), "jamjax must turn on float64"
