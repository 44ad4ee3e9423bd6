"""Kept for scripts: the analysis is :mod:`protocols.analysis.analyze` (public names only)."""

from protocols.analysis.analyze import *  # noqa: F403
