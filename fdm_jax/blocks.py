"""Row-blocked evaluation of batch functions.

On XLA:CPU an elementwise pass over a large batch streams every intermediate through memory; running the
same function over blocks of rows in a `lax.map` keeps each block's intermediates in the core's cache.
"""

import jax
import jax.numpy as jnp


def map_in_chunks(fn, x: jnp.ndarray, chunk: int) -> jnp.ndarray:
    """fn over blocks of `chunk` rows of x [N, ...] (the last block zero-padded); returns the rows of fn's
    outputs [N, ...]. fn must treat rows independently. Under differentiation each block's forward is
    recomputed in the backward pass instead of stored (storing it would stream it through memory again);
    with chunk >= N, or a symbolic N (a program exported for any batch size), this is fn(x) itself."""
    n = x.shape[0]
    if jax.export.is_symbolic_dim(n) or chunk >= n:
        return fn(x)
    blocks = -(-n // chunk)
    padded = jnp.pad(x, [(0, blocks * chunk - n)] + [(0, 0)] * (x.ndim - 1))
    out = jax.lax.map(jax.checkpoint(fn), padded.reshape((blocks, chunk) + x.shape[1:]))
    return out.reshape((blocks * chunk,) + out.shape[2:])[:n]
