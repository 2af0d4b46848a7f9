"""fdm_jax: learned perceptive forward dynamics models for safe, platform-aware navigation."""

import os as _os

import jax as _jax

# Compiling an MJX rollout takes tens of seconds on a CPU; a persistent cache makes every later run,
# test and CLI call reuse it. A user's own setting wins.
if not _jax.config.jax_compilation_cache_dir:
    _jax.config.update(
        "jax_compilation_cache_dir",
        _os.environ.get("FDM_JAX_CACHE", _os.path.expanduser("~/.cache/fdm_jax/jax")),
    )
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# The public API, imported on first use so that `import fdm_jax` stays cheap for the CLI.
_API = {
    "load_model": "fdm_jax.train.checkpoint",
    "make_planner": "fdm_jax.plan",
    "open_dataset": "fdm_jax.data",
}


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'fdm_jax' has no attribute {name!r}")


__all__ = sorted(_API)
