"""Lane compaction: a few lanes of a batch solved as a small padded sub-batch.

A vmapped while loop runs until its slowest lane stops. When only some lanes
still need work (capped solver lanes, the grasps that need phase 1, the
lanes a polish rejected), they are gathered into a sub-batch whose size is a
power of two, so that few distinct shapes (compilations) occur, solved, and
their results written back:

  picked, padded = pick(lanes)       # lane indices; padded repeats them to a bucket
  sub = solve(take(tree, padded))    # rows beyond picked.size are repeats: drop them
  full = full.at[picked].set(sub[:picked.size])
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import devices


def bucket(n: int, multiple: int = 1) -> int:
    """The power of two at or above n, rounded up to a multiple of `multiple`
    (the number of devices a batch is sharded over)."""
    return devices.round_up(1 << max(0, int(np.ceil(np.log2(max(n, 1))))), multiple)


def take(tree, idx):
    """Rows idx of every leaf of a batched pytree (on the device)."""
    idx = jnp.asarray(idx)
    return jax.tree_util.tree_map(lambda a: jnp.take(jnp.asarray(a), idx, axis=0), tree)


def pick(lanes):
    """(picked, padded): the indices of the True lanes, and those indices
    repeated cyclically up to their bucket size."""
    picked = np.flatnonzero(np.asarray(lanes))
    return picked, np.resize(picked, bucket(picked.size))
