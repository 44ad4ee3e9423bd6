"""Kept for scripts: scenes are :mod:`protocols.framework.scene` (public names only)."""

from protocols.framework.scene import *  # noqa: F403
