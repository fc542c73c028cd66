"""PDHG in float32 against HiGHS on every eighth LP of the 500-LP accuracy
set from the fifth (solver_accuracy.py, 62 LPs of every group's shape, none
of the float64 module's):
HiGHS's status on every case, rho* within 1e-4 on 99 % of them. A module of
its own, so that make test runs it beside the other long ones."""

from jaxgrasp.lp import PDHG

from solver_accuracy import compare


def test_pdhg_float32_matches_highs():
    compare(PDHG(dtype="float32"), rtol=1e-4, fraction=0.99, reverse=True, stride=8, offset=4)
