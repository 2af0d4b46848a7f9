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


BRAX_PMAP_AXIS = "i"


def device_put_replicated(x, devices):
    """Every leaf of `x` stacked len(devices) times along a new axis 0, slice i on device i, as `jax.pmap`
    expects its inputs and brax reads them back (one slice per device: `addressable_shards[0]`).

    The copies are made by a `pmap` over those devices with brax's axis name ("i", `ppo.train`'s
    `_PMAP_AXIS_NAME`), so they carry the sharding brax's own pmapped programs give: a sharding of another
    axis name would carry a mesh that those programs refuse to mix with theirs.
    """
    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated needs at least one device")
    copies = jax.pmap(lambda tree, _: tree, axis_name=BRAX_PMAP_AXIS, in_axes=(None, 0), devices=devices)
    return copies(x, jnp.arange(len(devices)))


def install() -> None:
    """Make `jax.device_put_replicated` available to brax (idempotent)."""
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = device_put_replicated
