"""The 500-LP accuracy set of the test_solver_accuracy*.py modules: a batched
solver against HiGHS on 500 random grasp LPs (FPC and soft, 3-5 contacts,
random P_max, loads, CM boxes, friction): the same status on every case, and
rho* to 1e-7 relative (float64, on every case) or 1e-4 (float32, on 99 % of
the 500 cases, and no case off by more than 1e-2)."""

import fcntl
import functools
import hashlib
import types
from pathlib import Path

import jax
import numpy as np

from jaxgrasp.core.types import Status
from jaxgrasp.io import sweep
from jaxgrasp.solve import solve

from conftest import random_grasp_batch

GROUPS = [("fpc", 3, 100), ("fpc", 4, 100), ("fpc", 5, 100), ("soft", 3, 100), ("soft", 4, 80),
          ("soft", 5, 20)]
# The HiGHS references are computed once for the suite's processes: the
# first process that needs a group solves it, under the group's file lock, and leaves
# its status, rho* and violation in .pytest_cache, keyed by the package's
# source and these files (a changed solver or test set is solved again).
_STORE = Path(__file__).resolve().parents[1] / ".pytest_cache" / "accuracy_reference"
_FIELDS = ("status", "rho", "violation")
_BATCH = {}


@functools.lru_cache(maxsize=1)
def _key():
    here = Path(__file__).resolve().parent
    tests = b"".join((here / name).read_bytes() for name in ("solver_accuracy.py", "conftest.py"))
    return hashlib.sha256(sweep.code_fingerprint().encode() + tests).hexdigest()[:16]


def reference(model, nc, count):
    """The group's batch and its HiGHS solution (status, rho, violation)."""
    key = (model, nc, count)
    if key not in _BATCH:
        _BATCH[key] = random_grasp_batch(model, nc, count,
                                         10000 * nc + (0 if model == "fpc" else 5000))
    batch = _BATCH[key]
    _STORE.mkdir(parents=True, exist_ok=True)
    path = _STORE / f"{_key()}-{model}-{nc}-{count}.npz"
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not path.exists():
                out = solve(batch)
                tmp = path.with_suffix(".tmp.npz")
                np.savez(tmp, **{f: np.asarray(getattr(out, f)) for f in _FIELDS})
                tmp.replace(path)
            with np.load(path) as saved:
                ref = types.SimpleNamespace(**{f: saved[f] for f in _FIELDS})
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return batch, ref


def compare(solver, rtol, fraction, reverse=False, groups=None, stride=1, offset=0):
    """Asserts the statuses, rho* and violations of every group (or of
    `groups`, a part of them); returns each group's largest relative rho*
    error and its LP shape. reverse: the groups in the other order (the two
    PDHG modules run at once, each solving the references the other has not
    yet solved). stride: every stride-th LP of each group (the set's status
    mix is then asserted in proportion), starting at the offset-th."""
    counts = np.zeros(len(Status), int)
    errors, every_error = {}, []
    chosen = GROUPS if groups is None else groups
    for group in chosen[::-1] if reverse else chosen:
        batch, ref = reference(*group)
        if stride > 1:
            batch = jax.tree_util.tree_map(lambda a: a[offset::stride], batch)
            ref = types.SimpleNamespace(**{f: getattr(ref, f)[offset::stride] for f in _FIELDS})
        out = solve(batch, solver=solver)
        status, ref_status = np.asarray(out.status), np.asarray(ref.status)
        np.testing.assert_array_equal(status, ref_status, err_msg=f"{group}")
        solved = np.isin(ref_status, [Status.GRASPABLE, Status.CANNOT_GRASP])
        rho, ref_rho = np.asarray(out.rho)[solved], np.asarray(ref.rho)[solved]
        err = np.abs(rho - ref_rho) / np.maximum(1.0, np.abs(ref_rho))
        if fraction == 1.0:
            assert np.all(err <= rtol), (group, err.max())
        assert np.all(err <= 100 * rtol), (group, err.max())
        every_error.append(err)
        errors[group] = (err.max(), np.shape(out.lp.x)[-1], out.num_rows[0])
        infeasible = ref_status == Status.FRICTION_INFEASIBLE
        lp_infeasible = infeasible & ~np.isnan(np.asarray(ref.violation))
        np.testing.assert_allclose(np.asarray(out.violation)[lp_infeasible],
                                   np.asarray(ref.violation)[lp_infeasible], rtol=max(rtol, 1e-6))
        counts += np.bincount(ref_status, minlength=len(Status))
    if groups is not None:  # a part of the set: its mix of statuses is not asserted
        return errors
    assert counts.sum() >= 500 // stride - len(chosen)
    # The fraction is of all the solved cases: a group of 20 to 100 would
    # otherwise allow no case at all beyond rtol, where a float32 solve's
    # rounding (which changes with the CPU's instruction set) can put one.
    every_error = np.concatenate(every_error)
    assert np.mean(every_error <= rtol) >= fraction, np.sort(every_error)[-5:]
    least = 50 // stride
    assert counts[Status.FRICTION_INFEASIBLE] >= least and counts[Status.CANNOT_GRASP] >= least
    assert counts[Status.GRASPABLE] >= least
    return errors
