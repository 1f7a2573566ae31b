"""Warp set-up: device choice (with a CPU fallback) and the kernel cache location."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import warp as wp

__all__ = ["configure", "default_cache_dir", "init"]

log = logging.getLogger("gfem")


def default_cache_dir() -> str:
    """Where compiled kernels are kept: $GFEM_KERNEL_CACHE, else `.cache/warp` of a source checkout
    (so `make test` never recompiles what it compiled before), else Warp's own default."""
    if os.environ.get("GFEM_KERNEL_CACHE"):
        return os.environ["GFEM_KERNEL_CACHE"]
    root = Path(__file__).resolve().parent.parent
    if (root / "setup.py").is_file() and os.access(root, os.W_OK):
        return str(root / ".cache" / "warp")
    return ""


def configure() -> None:
    """Point Warp at the project's kernel cache and keep its log to warnings.

    Runs when gfem_sim is imported, before any kernel is declared: Warp reads these settings
    once, at its first initialisation, which module-level kernel declarations may trigger.
    `prepare_kernels` reports compile progress itself; GFEM_WARP_VERBOSE=1 restores Warp's
    own banner and per-module load messages.
    """
    cache = default_cache_dir()
    if cache and not wp.config.kernel_cache_dir:
        wp.config.kernel_cache_dir = cache
    if os.environ.get("GFEM_WARP_VERBOSE") != "1":
        wp.config.log_level = wp.LOG_WARNING


def init(device: str | None = None) -> wp.context.Device:
    """Initialise Warp (once) and return the device to use.

    device: "cpu", "cuda", "cuda:N" or None (cuda if present, else cpu). A CUDA device that is
    missing or fails to start falls back to cpu with a warning instead of stopping the program.
    """
    wp.init()
    if device is None:
        device = "cuda" if wp.is_cuda_available() else "cpu"
    if str(device).startswith("cuda") and not wp.is_cuda_available():
        log.warning("device %r requested but no CUDA device is available; using cpu", device)
        device = "cpu"
    try:
        return wp.get_device(device)
    except Exception as exc:  # noqa: BLE001 - any CUDA start-up failure
        log.warning("device %r failed to start (%s); using cpu", device, exc)
        return wp.get_device("cpu")
