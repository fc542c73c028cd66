"""Float64 by default: jaxgrasp warns once where it would compute in float32
unasked (JAX's x64 mode off), and not where a float32 solver was asked for."""

import importlib
import warnings

import jax
import numpy as np
import pytest

import jaxgrasp
from jaxgrasp.io.case import load_case

solve_lib = importlib.import_module("jaxgrasp.solve")  # (jaxgrasp.solve is the function)

CASE = "configs/cases/table2_fpc_uncertain.json"


@pytest.fixture
def fresh(monkeypatch):
    monkeypatch.setitem(solve_lib._precision, "warned", False)


def test_float32_unasked_warns_once_and_still_solves(fresh):
    reference = jaxgrasp.solve(load_case(CASE))  # x64 on (conftest): no warning
    assert not solve_lib._precision["warned"]
    with jax.enable_x64(False):
        problem = jax.tree_util.tree_map(
            lambda a: np.asarray(a, np.float32) if np.asarray(a).dtype == np.float64 else a,
            load_case(CASE))
        with pytest.warns(RuntimeWarning, match="float32 because JAX's x64 mode is off"):
            first = jaxgrasp.solve(problem)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            second = jaxgrasp.solve(problem)  # once per process
    assert first.statuses == second.statuses == reference.statuses
    assert float(first.rho) == pytest.approx(float(reference.rho), rel=1e-5)


def test_a_float32_solver_asked_for_does_not_warn(fresh):
    with jax.enable_x64(False), warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not solve_lib.warn_if_float32(jaxgrasp.PDHG(dtype="float32"))
        assert not solve_lib.warn_if_float32(jaxgrasp.IPM(dtype="float32"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not solve_lib.warn_if_float32(jaxgrasp.HiGHS())  # x64 on
    with jax.enable_x64(False), pytest.warns(RuntimeWarning):
        assert solve_lib.warn_if_float32(jaxgrasp.HiGHS())
