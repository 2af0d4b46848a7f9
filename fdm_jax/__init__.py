"""fdm_jax: learned perceptive forward dynamics models for safe, platform-aware navigation."""

import os as _os

# XLA's concurrency-optimised CPU scheduler (jaxlib 0.10.2) deadlocks on MJX programs over >= 128 envs: the
# run never finishes, every XLA worker parked idle. Set before jax creates its CPU client; a user's own
# XLA_FLAGS setting of the option wins.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
if _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = f"{_os.environ.get('XLA_FLAGS', '')} {_FLAG}=false".strip()

import jax as _jax  # noqa: E402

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
    "load_exported": "fdm_jax.exported",
    "load_model": "fdm_jax.models.runs",
    "make_planner": "fdm_jax.plan",
    "open_dataset": "fdm_jax.data",
}


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'fdm_jax' has no attribute {name!r}")


__all__ = sorted(_API)
