"""Host data to device arrays without compiling anything.

On JAX 0.10, ``jnp.asarray`` of a numpy array binds ``lax.stage`` (``convert_element_type``
when a dtype is given) and so compiles a small XLA program for every new shape and dtype; a
library that builds meshes, rigs and solver layouts of many sizes pays one per array per size.
``device_array`` converts on the host with numpy and transfers with ``jax.device_put``, which
compiles none; the result is the same array (dtype canonicalised as ``jnp.asarray`` does,
uncommitted).
"""

from __future__ import annotations

import jax
import numpy as np
from jaxtyping import Array

__all__ = ["device_array"]


def device_array(a, dtype=None) -> Array:
    """``jnp.asarray(a, dtype)`` for host data (numpy arrays, nested lists), with no compilation."""
    return jax.device_put(np.asarray(a, None if dtype is None else np.dtype(dtype)))
