"""Logging for the entry points: the library logs to the "gfem" logger and never configures it;
each command (`gfem`, `gfem_node`, `gfem_teleop`) calls `configure` once, so progress goes to stderr."""

from __future__ import annotations

import logging
import sys

__all__ = ["configure"]


def configure(level: int = logging.INFO) -> None:
    """Send the "gfem" logger's records to stderr as `[gfem] message`."""
    logger = logging.getLogger("gfem")
    if not any(getattr(h, "_gfem", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("[gfem] %(message)s"))
        handler._gfem = True
        logger.addHandler(handler)
    logger.setLevel(level)
