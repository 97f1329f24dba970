"""The device mesh and the shardings every stage uses: one run on several accelerators.

Rules (``docs/architecture.md``, "Sharding"):

- A run uses a one-axis ``Mesh`` of local devices, axis ``DATA_AXIS``; ``make_mesh(devices)`` builds
  it from the ``devices`` option (0 or None: every local device of the default backend; N: the
  first N; or a sequence of ``jax.Device``).
- Batch axes are split across it (``batch_sharding``): the knob axis of an enhancement grid, the
  micro-batches of a DreamBooth step, the rays of a NeRF step. Everything else (network
  parameters, optimizer state, conditioning, images) is replicated (``replicated``).
- A batch whose size is not a multiple of the device count is padded with copies of its last
  element (``pad_batch``) and the padding is dropped from the result (``unpad_batch``).
- On one device the mesh holds that device and every sharding is the single-device one: the same
  code runs, and gives the same result.
"""

from __future__ import annotations

from typing import Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from sculptjax.errors import ConfigError, InputError

__all__ = ["DATA_AXIS", "DeviceSpec", "select_devices", "make_mesh", "device_count", "replicated", "batch_sharding",
           "padded_size", "pad_batch", "unpad_batch", "replicate", "shard_batch", "constrain_batch"]

DATA_AXIS = "data"
"""The name of the mesh's one axis, along which batch axes are split."""

DeviceSpec = Union[None, int, Sequence[jax.Device], Mesh]
"""What a ``devices`` option may be: None or 0 (all local devices), N (the first N), devices, a Mesh."""


def select_devices(devices: DeviceSpec = None) -> list:
    """The local devices of the default backend that ``devices`` names (see ``DeviceSpec``)."""
    if isinstance(devices, Mesh):
        return list(devices.devices.flat)
    local = jax.local_devices()
    if devices is None or (isinstance(devices, (int, np.integer)) and int(devices) == 0):
        return local
    if isinstance(devices, (int, np.integer)):
        n = int(devices)
        if n < 0 or n > len(local):
            raise ConfigError(f"devices={n}: this machine has {len(local)} local {jax.default_backend()} device(s); "
                              f"use 0 (all) or a number from 1 to {len(local)}")
        return local[:n]
    devs = list(devices)
    if not devs:
        raise ConfigError("devices: an empty list of devices; use 0 for all local devices")
    return devs


def make_mesh(devices: DeviceSpec = None) -> Mesh:
    """A one-axis mesh (axis ``DATA_AXIS``) over ``devices``; a Mesh passes through unchanged."""
    if isinstance(devices, Mesh):
        if devices.axis_names != (DATA_AXIS,):
            raise ConfigError(f"a mesh with axes {devices.axis_names} was given; sculptjax shards along one axis "
                              f"named {DATA_AXIS!r} (build it with sculptjax.sharding.make_mesh)")
        return devices
    return Mesh(np.array(select_devices(devices)), (DATA_AXIS,))


def device_count(mesh: Mesh) -> int:
    """The number of devices a batch axis is split over."""
    return int(mesh.devices.size)


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array (parameters, optimizer state, conditioning, images)."""
    return NamedSharding(mesh, PartitionSpec())


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """The leading (batch) axis is split across the devices; the other axes are whole."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def padded_size(n: int, mesh: Mesh) -> int:
    """The smallest multiple of the device count that is >= n."""
    d = device_count(mesh)
    return -(-int(n) // d) * d


def pad_batch(tree, n: int):
    """Each leaf's leading axis (the same size b, 1 <= b <= n) padded to n with copies of its last
    element. Raises InputError for an empty batch, leaves of different batch sizes, a leaf without
    a batch axis or a batch larger than n (nothing to pad it with, or no room)."""
    leaves = jax.tree_util.tree_leaves(tree)
    sizes = {int(np.shape(a)[0]) if np.ndim(a) else None for a in leaves}
    if None in sizes:
        raise InputError("pad_batch: every leaf needs a leading batch axis; a scalar leaf has none")
    if len(sizes) > 1:
        raise InputError(f"pad_batch: the leaves' batch sizes differ ({sorted(sizes)}); they must agree")
    b = sizes.pop() if sizes else 0
    if b == 0:
        raise InputError(f"pad_batch: the batch is empty; it needs at least one element to pad to {n}")
    if b > n:
        raise InputError(f"pad_batch: the batch of {b} is larger than the padded size {n}; pad to "
                         "padded_size(b, mesh), a multiple of the device count not below b")

    def pad(a):
        return a if b == n else jnp.concatenate([a, jnp.repeat(a[-1:], n - b, axis=0)], axis=0)
    return jax.tree_util.tree_map(pad, tree)


def unpad_batch(tree, n: int):
    """The first n entries of each leaf's leading axis (drops what ``pad_batch`` added)."""
    return jax.tree_util.tree_map(lambda a: a[:n], tree)


def replicate(tree, mesh: Mesh):
    """``tree`` placed whole on every device of ``mesh`` (host side, outside jit)."""
    return jax.device_put(tree, replicated(mesh))


def shard_batch(tree, mesh: Mesh):
    """``tree``'s leading axes split across ``mesh`` (host side; sizes must be multiples of the count)."""
    return jax.device_put(tree, batch_sharding(mesh))


def constrain_batch(tree, mesh: Optional[Mesh]):
    """Inside jit: ask the compiler to split each leaf's leading axis across ``mesh``; identity for
    None. Uneven sizes are allowed (XLA pads internally), so random draws and chunking are those of
    one device."""
    if mesh is None:
        return tree
    return jax.lax.with_sharding_constraint(tree, batch_sharding(mesh))
