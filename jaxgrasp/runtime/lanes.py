"""Lane compaction: a few lanes of a batch solved as a small padded sub-batch.

A vmapped while loop runs until its slowest lane stops. When only some lanes
still need work (capped solver lanes, the grasps that need phase 1, the
lanes a polish rejected), they are gathered into a sub-batch whose size is a
power of two, so that few distinct shapes (compilations) occur, solved, and
their results written back:

  picked, padded = pick(lanes)       # lane indices; padded repeats them to a bucket
  sub = solve(take(tree, padded))    # rows beyond picked.size are repeats
  full = put(full, sub, picked)      # writes sub's first picked.size rows back

A solver that runs in rounds shrinks its sub-batch with `next_size`. `take` and
`put` are jitted on the bucket's shape, so that the number of running lanes
(which changes every round) never causes a compilation.

Sub-batches are at least `MIN_SUB_BATCH` lanes, and a batch of fewer than
twice that many runs its sub-batches at its own size (`sub_batch_size`).
Without that floor, every chunk of a large run met small sizes of its own (a phase 1 of 3 lanes in one chunk, of 9 in the next), and each new
size compiled the solver's graphs again: in the second of four chunks of
1000 FPC postures, 10 compilations and 5.3-5.7 s on a 2-core CPU; with the
floor none, 0.07-0.14 s (`experiments/bench_compaction.py`). A floor of 8 or
16 left 6. A lane costs little on a GPU, and on that CPU the IPM's warm pass
over the four chunks took the same time with every floor (0.19-0.20 s). The
PDHG's tail (a few lanes running for thousands of iterations) now runs 128
lanes wide, not 16 or 2: on that CPU its warm pass took 3.1-3.6 s against
2.3 s (its second chunk compiled 6 graphs, 6.2 s, against 25, 26 s).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.runtime import devices, programs


def bucket(n: int, multiple: int = 1) -> int:
    """The power of two at or above n, rounded up to a multiple of `multiple`
    (the number of devices a batch is sharded over)."""
    return devices.round_up(1 << max(0, int(np.ceil(np.log2(max(n, 1))))), multiple)


MIN_SUB_BATCH = 64
"""The fewest lanes a sub-batch has (fewer only when the whole batch is)."""


def sub_batch_size(count: int, total: int, multiple: int = 1) -> int:
    """The sub-batch size for `count` lanes of a batch of `total`: their
    bucket, and at least the bucket of min(MIN_SUB_BATCH, total); `total`
    itself where that would exceed half of it (a small batch): such a
    sub-batch costs about what the batch does, and the batch's own shape
    runs the programs the batch compiled, where another size compiles them
    all again (the phase 1, the polish retries and the PDHG rounds of a
    batch of 100 grasps)."""
    size = max(bucket(count, multiple), bucket(min(MIN_SUB_BATCH, total), multiple))
    return total if 2 * size > total and total % multiple == 0 else size


def batch_size(n: int, multiple: int = 1, smallest: int = MIN_SUB_BATCH) -> int:
    """The size a batch of n lanes is padded to before a compiled program runs
    it (candidates, posture searches): its bucket, and at least `smallest`, so
    that batches of 3, 20 or 64 candidates run one program, not three."""
    return max(bucket(n, multiple), devices.round_up(smallest, multiple))


def next_size(running: int, size: int, multiple: int = 1) -> int:
    """The sub-batch size for `running` lanes after one of `size`: smaller by
    steps of 8 once they fit a bucket 8 times smaller, else unchanged (each
    size is a compilation, so sizes are few: size, size / 8, size / 64, ...),
    and never below MIN_SUB_BATCH."""
    while size >= 8 * bucket(running, multiple):
        smaller = devices.round_up(bucket(size) // 8, multiple)
        if smaller < MIN_SUB_BATCH:
            break
        size = smaller
    return size


@programs.cached("lanes_take")
def take(tree, idx):
    """Rows idx of every leaf of a batched pytree (on the device)."""
    return jax.tree_util.tree_map(lambda a: jnp.take(a, idx, axis=0), tree)


def put(full, part, picked):
    """`full` with rows picked set to the first picked.size rows of `part`
    (pytrees of equal structure; part's leaves cast to full's dtypes)."""
    rows = jax.tree_util.tree_leaves(part)[0].shape[0]
    length = jax.tree_util.tree_leaves(full)[0].shape[0]
    idx = np.full(rows, length)  # out of range: dropped
    idx[:len(picked)] = picked
    return _put(full, part, jnp.asarray(idx))


@programs.cached("lanes_put")
def _put(full, part, idx):
    return jax.tree_util.tree_map(
        lambda f, p: f.at[idx].set(p.astype(f.dtype), mode="drop"), full, part)


def pick(lanes):
    """(picked, padded): the indices of the True lanes, and those indices
    repeated cyclically up to their sub-batch size (`sub_batch_size`)."""
    lanes = np.asarray(lanes)
    picked = np.flatnonzero(lanes)
    return picked, np.resize(picked, sub_batch_size(picked.size, lanes.size))
