"""fdm_jax: learned perceptive forward dynamics models for safe, platform-aware navigation."""

import os as _os

# The public API, imported on first use so that `import fdm_jax` stays cheap for the CLI.
_API = {
    "load_exported": "fdm_jax.exported",
    "load_model": "fdm_jax.models.runs",
    "make_planner": "fdm_jax.plan",
    "open_dataset": "fdm_jax.data",
}

_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"


def configure_runtime() -> None:
    """Sets what JAX needs for fdm_jax's programs; call it before the first JAX computation (the command line
    does so first thing). Importing fdm_jax changes nothing: the settings are the process's, not the library's.

    - XLA's concurrency-optimised CPU scheduler (jaxlib 0.10.2) deadlocks on MJX programs over >= 128 envs:
      the run never finishes, every XLA worker parked idle. It is switched off in `XLA_FLAGS`, which jax
      reads when it creates its CPU client; a setting of the option already in `XLA_FLAGS` wins.
    - Compiling an MJX rollout takes tens of seconds on a CPU: a persistent compilation cache in
      `$FDM_JAX_CACHE` (default ~/.cache/fdm_jax/jax) makes every later run reuse it. A cache directory
      already configured in jax wins.

    Calling it again changes nothing.
    """
    flags = _os.environ.get("XLA_FLAGS", "")
    if _SCHEDULER_FLAG not in flags:
        _os.environ["XLA_FLAGS"] = f"{flags} {_SCHEDULER_FLAG}=false".strip()

    import jax

    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir",
                          _os.environ.get("FDM_JAX_CACHE", _os.path.expanduser("~/.cache/fdm_jax/jax")))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'fdm_jax' has no attribute {name!r}")


__all__ = sorted([*_API, "configure_runtime"])
