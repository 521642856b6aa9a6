"""A persistent XLA compilation cache, on by default.

Compiling the docking program takes tens of seconds on a CPU; with the cache a new process
loads it from disk instead. ``MOTOJAX_CACHE_DIR`` moves the cache; set it to ``off`` (or ``0``,
or the empty string) to disable it. A cache directory the user configured in JAX is kept.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import jax

log = logging.getLogger("motojax")

_OFF = {"", "0", "off", "false", "no"}


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/motojax/jax`` (``~/.cache/motojax/jax`` when XDG_CACHE_HOME is unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "motojax" / "jax"


def enable_persistent_cache() -> str | None:
    """Point JAX's compilation cache at motojax's directory; returns it (None when disabled)."""
    setting = os.environ.get("MOTOJAX_CACHE_DIR")
    if setting is not None and setting.strip().lower() in _OFF:
        return None
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = Path(setting) if setting else default_cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a read-only home must not stop the solver
        log.warning("compilation cache disabled: cannot create %s (%s)", path, err)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return str(path)


CACHE_DIR = enable_persistent_cache()
