"""PRNG keys at the library's public functions: a plain int or raw key data is refused with the fix, where JAX
would raise a TypeError about key data from deep inside."""

import jax
import jax.numpy as jnp
import numpy as np


def check_key(key, name: str = "key") -> jax.Array:
    """`key` where it is a typed PRNG key (`jax.random.key(seed)`, any shape, traced too); else a ValueError
    saying what to pass instead."""
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jnp.issubdtype(dtype, jax.dtypes.prng_key):
        return key
    if dtype == np.uint32:
        raise ValueError(f"{name} is raw key data (uint32, shape {jnp.shape(key)}); pass a typed key: "
                         "jax.random.key(seed), or jax.random.wrap_key_data(data) for data you already have")
    raise ValueError(f"{name} must be a PRNG key, got {type(key).__name__}; pass jax.random.key(seed)")
