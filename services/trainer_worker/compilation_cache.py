"""The persistent JAX compilation cache every trainer process shares (identical programs compile once).

Light on purpose: the pool reads the default directory without importing JAX.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_DIR_ENV = "D2C_JAX_CACHE_DIR"


def default_cache_dir() -> Path:
    """$D2C_JAX_CACHE_DIR, else ~/.cache/d2c/jax-compilation."""
    return Path(os.environ.get(CACHE_DIR_ENV) or Path.home() / ".cache" / "d2c" / "jax-compilation")


def configure_compilation_cache(path: str | os.PathLike | None = None) -> str:
    """Point this process's JAX at a persistent compilation cache; returns the directory in use.

    Sets `path` (default: `default_cache_dir()`) unless the process already uses a cache directory,
    which is kept (JAX reads the setting before its first compilation only).
    """
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    directory = Path(path) if path is not None else default_cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    return str(directory)
