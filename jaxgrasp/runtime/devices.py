"""Spreading a batch over the local JAX devices: a 1-D mesh on the batch axis.

Every batched kernel of jaxgrasp is written for one instance and vmapped, so a
lane never reads another lane's data: a batch can be split across devices with
`jax.sharding.NamedSharding(mesh, P("batch"))` and each device computes its
share. `jax.jit` then compiles a partitioned program (GSPMD); per-lane
arithmetic is unchanged, so results equal a one-device run (tests/test_devices.py
forces 4 CPU devices and checks this).

  mesh = batch_mesh()            # None when JAX sees one device: nothing to do
  tree, n = pad_batch(tree, multiple(mesh))
  tree = shard(tree, mesh)       # leading axis split over the devices
  model = replicate(model, mesh) # shared inputs (a Hand, an object) on every device
  ... jitted, vmapped work ...
  out = unpad(out, n)

Multi-process runs (`jaxgrasp launch`, runtime/distributed.py) split chunks
between processes, each of which shards its own chunks over its local devices.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"


def batch_mesh(devices=None) -> Mesh | None:
    """A 1-D mesh over `devices` (default: all local devices); None for one device."""
    devices = jax.local_devices() if devices is None else list(devices)
    if len(devices) <= 1:
        return None
    return Mesh(np.asarray(devices), (AXIS,))


def local_device():
    """This process's first device: where MJX must put models and data. (MJX's
    put_model and make_data default to jax.devices()[0], which in a
    multi-process run is process 0's device, unreachable from the others.)"""
    return jax.local_devices()[0]


def multiple(mesh: Mesh | None) -> int:
    """The batch size must be a multiple of this to be sharded over `mesh`."""
    return 1 if mesh is None else mesh.size


def round_up(n: int, k: int) -> int:
    """The smallest multiple of k at or above n (n >= 1)."""
    return -(-max(n, 1) // k) * k


def pad_batch(tree, k: int):
    """(tree padded along the leading axis to a multiple of k by repeating lane 0,
    the original batch size)."""
    n = jax.tree_util.tree_leaves(tree)[0].shape[0]
    size = round_up(n, k)
    if size == n:
        return tree, n
    idx = np.concatenate([np.arange(n), np.zeros(size - n, int)])
    return jax.tree_util.tree_map(lambda a: a[idx], tree), n


def unpad(tree, n: int):
    """The first n lanes of every leaf."""
    return jax.tree_util.tree_map(lambda a: a[:n], tree)


def take(tree, index):
    """The lanes `index` (integers along the leading axis) of every leaf."""
    index = np.asarray(index, int)
    return jax.tree_util.tree_map(lambda a: a[index], tree)


def shard(tree, mesh: Mesh | None):
    """Place every leaf with its leading axis split over `mesh` (rank-0 leaves
    replicated); identity when mesh is None."""
    if mesh is None:
        return tree
    split, whole = NamedSharding(mesh, PartitionSpec(AXIS)), NamedSharding(mesh, PartitionSpec())

    def place(a):
        return jax.device_put(a, split if np.ndim(a) else whole)

    return jax.tree_util.tree_map(place, tree)


def replicate(tree, mesh: Mesh | None):
    """Place every jax.Array leaf on all devices of `mesh` (for inputs shared by
    all lanes, e.g. a Hand); numpy leaves (static model data) stay as they are."""
    if mesh is None:
        return tree
    whole = NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(
        lambda a: jax.device_put(a, whole) if isinstance(a, jax.Array) else a, tree)
