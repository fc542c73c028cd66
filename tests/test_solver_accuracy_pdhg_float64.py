"""PDHG in float64 against HiGHS on every eighth LP of the 500-LP accuracy
set (solver_accuracy.py, 63 LPs of every group's shape; the float32 module
takes another 62):
HiGHS's status on every case, rho* within 1e-7. A module of its own, so that
make test runs it beside the other long ones."""

from jaxgrasp.lp import PDHG

from solver_accuracy import compare


def test_pdhg_float64_matches_highs():
    compare(PDHG(), rtol=1e-7, fraction=1.0, stride=8)
