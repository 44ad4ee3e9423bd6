"""Kept for scripts: the runner is :mod:`protocols.framework.runner` (public names only)."""

from protocols.framework.runner import *  # noqa: F403
