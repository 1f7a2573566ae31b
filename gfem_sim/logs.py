"""Logging for the entry points: the library logs to the "gfem" logger and never configures it;
each command (`gfem`, `gfem_node`, `gfem_teleop`) calls `configure` once, so progress goes to stderr."""

from __future__ import annotations

import logging
import sys

__all__ = ["configure"]


class _Stderr(logging.StreamHandler):
    """Writes to whatever sys.stderr is at the time (a redirect or a test's capture sees it too)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # StreamHandler.__init__ assigns it; the property decides
        pass


def configure(level: int = logging.INFO) -> None:
    """Send the "gfem" logger's records to stderr as `[gfem] message`."""
    logger = logging.getLogger("gfem")
    if not any(isinstance(h, _Stderr) for h in logger.handlers):
        handler = _Stderr()
        handler.setFormatter(logging.Formatter("[gfem] %(message)s"))
        logger.addHandler(handler)
    logger.setLevel(level)
