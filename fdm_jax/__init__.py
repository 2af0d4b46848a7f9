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
