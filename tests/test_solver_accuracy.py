"""The IPM and the fused IPM kernel against HiGHS on the 500-LP accuracy set
(solver_accuracy.py), and its phase-1 violations; PDHG's runs are
test_solver_accuracy_pdhg_float64.py and _float32.py."""

import numpy as np
import pytest

from jaxgrasp.core.types import Status
from jaxgrasp.lp import IPM
from jaxgrasp.lp.fused import FusedIPM, fits

from solver_accuracy import GROUPS, compare, reference


def test_ipm_float64_matches_highs():
    compare(IPM(), rtol=1e-7, fraction=1.0)


def test_fused_ipm_float64_matches_highs():
    """The fused IPM, its kernels interpreted (lp/fused.py), on the groups
    whose LPs run in them (FPC with 3 and 4 contacts: the whole-solve kernel;
    soft with 3: the iteration kernel): HiGHS's status on every case, rho*
    within 1e-9. (The larger groups run the IPM's rounds, the test above.)"""
    groups = [("fpc", 3, 100), ("fpc", 4, 100), ("soft", 3, 100)]
    errors = compare(FusedIPM(), rtol=1e-9, fraction=1.0, groups=groups)
    assert set(errors) == set(groups)
    assert all(fits(m, n) for _, n, m in errors.values())


@pytest.mark.parametrize("group", GROUPS[:1])
def test_phase_one_violation_is_zero_when_feasible(group):
    batch, ref = reference(*group)
    feasible = np.isin(np.asarray(ref.status), [Status.GRASPABLE, Status.CANNOT_GRASP])
    np.testing.assert_array_equal(np.asarray(ref.violation)[feasible], 0.0)
    assert np.all(np.asarray(ref.violation)[np.asarray(ref.status) == Status.FRICTION_INFEASIBLE]
                  [~np.isnan(np.asarray(ref.violation)[np.asarray(ref.status)
                                                        == Status.FRICTION_INFEASIBLE])] > 0)
