"""brax 0.14.2 against jax 0.10: the one compatibility shim, installed by `install()`.

brax 0.14.2 (its latest release) replicates its training state with `jax.device_put_replicated`, which
jax 0.10 removed; brax's own fix came after that release. Pinning an older jax would hold back MJX and the
rest of the stack, so `install()` adds the function back, with jax's documented semantics: a new leading
axis of length len(devices), one slice per device, as `jax.pmap` expects its inputs. It is a no-op where
jax still has the function.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def device_put_replicated(x, devices):
    """Every leaf of `x` stacked len(devices) times along a new axis 0, as `jax.pmap` expects its inputs.

    The stack is left uncommitted on the default device: `pmap` moves slice i to device i itself, whereas an
    explicit sharding here would carry a mesh of its own that pmap's programs then refuse to mix with theirs.
    """
    n = len(list(devices))
    if not n:
        raise ValueError("device_put_replicated needs at least one device")
    return jax.tree.map(lambda leaf: jnp.broadcast_to(jnp.asarray(leaf)[None], (n,) + jnp.shape(leaf)), x)


def install() -> None:
    """Make `jax.device_put_replicated` available to brax (idempotent)."""
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = device_put_replicated
