"""`vslib.ode.Radau`: scipy's Radau with direct LAPACK calls gives scipy's bits."""

import importlib

import numpy as np
import pytest
import scipy.integrate
from scipy.integrate import solve_ivp
from scipy.linalg import LinAlgWarning, lu_factor, lu_solve

import vslib.ode
from vslib.experiments import build_point_system
from vslib.ode import Radau
from vslib.simulate import SimulationResult, simulate

#: the module, which the top level's `vslib.simulate` function hides
simulation = importlib.import_module("vslib.simulate")


def van_der_pol(_t, y, mu=1000.0):
    return [y[1], mu * (1.0 - y[0] ** 2) * y[1] - y[0]]


def van_der_pol_jac(_t, y, mu=1000.0):
    return [[0.0, 1.0], [-2.0 * mu * y[0] * y[1] - 1.0, mu * (1.0 - y[0] ** 2)]]


@pytest.mark.parametrize("jac", [None, van_der_pol_jac], ids=["finite-difference", "exact"])
def test_bitwise_the_steps_of_scipys_radau(jac):
    options = dict(t_span=(0.0, 3000.0), y0=[2.0, 0.0], rtol=1e-8, atol=1e-10, jac=jac)
    ours = solve_ivp(van_der_pol, method=Radau, **options)
    theirs = solve_ivp(van_der_pol, method="Radau", **options)
    assert ours.status == theirs.status == 0
    assert ours.nlu > 100  # a stiff problem: its relaxation jumps need many factorizations
    np.testing.assert_array_equal(ours.t, theirs.t)
    np.testing.assert_array_equal(ours.y, theirs.y)
    assert (ours.nfev, ours.njev, ours.nlu) == (theirs.nfev, theirs.njev, theirs.nlu)


def test_the_lapack_calls_are_the_ones_used(monkeypatch):
    calls = {"getrf": 0, "getrs": 0}

    def counted(functions):
        getrf, getrs = functions

        def counting_getrf(*args, **kwargs):
            calls["getrf"] += 1
            return getrf(*args, **kwargs)

        def counting_getrs(*args, **kwargs):
            calls["getrs"] += 1
            return getrs(*args, **kwargs)

        return counting_getrf, counting_getrs

    monkeypatch.setattr(vslib.ode, "_REAL", counted(vslib.ode._REAL))
    monkeypatch.setattr(vslib.ode, "_COMPLEX", counted(vslib.ode._COMPLEX))
    solution = solve_ivp(van_der_pol, (0.0, 10.0), [2.0, 0.0], method=Radau, rtol=1e-6)
    assert calls["getrf"] == solution.nlu > 0
    assert calls["getrs"] > calls["getrf"]


def test_a_non_finite_jacobian_raises_as_scipy_does():
    def bad_jac(_t, _y):
        return [[np.nan, 1.0], [0.0, 1.0]]

    for method in (Radau, "Radau"):
        with pytest.raises(ValueError, match="infs or NaNs"):
            solve_ivp(van_der_pol, (0.0, 1.0), [2.0, 0.0], method=method, jac=bad_jac)


def test_a_singular_matrix_warns_and_solves_as_scipy_does():
    """scipy warns and returns LAPACK's non-finite solution (Radau then retries with a
    smaller step); so must we, not raise."""
    solver = Radau(van_der_pol, 0.0, [2.0, 0.0], 1.0)
    singular, b = np.array([[1.0, 2.0], [2.0, 4.0]]), np.array([1.0, 1.0])
    with pytest.warns(LinAlgWarning, match="Singular matrix") as ours:
        factors = solver.lu(singular.copy())
    with pytest.warns(LinAlgWarning, match="Singular matrix") as theirs:
        reference = lu_factor(singular.copy(), overwrite_a=True)
    assert str(ours[0].message) == str(theirs[0].message)
    np.testing.assert_array_equal(factors[0], reference[0])
    with np.errstate(all="ignore"):
        x = solver.solve_lu(factors, b.copy())
        expected = lu_solve(reference, b.copy(), overwrite_b=True)
    assert not np.all(np.isfinite(x))
    np.testing.assert_array_equal(x, expected)
    # and a non-finite right-hand side raises as lu_solve does
    with pytest.raises(ValueError, match="infs or NaNs"):
        solver.solve_lu(factors, np.array([np.nan, 1.0]))


def test_a_solver_without_the_dense_attributes_keeps_scipys_lu():
    class Older(scipy.integrate.Radau):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            del self.solve_lu  # as if scipy had renamed it

    class Ours(Radau, Older):
        pass

    solver = Ours(van_der_pol, 0.0, [2.0, 0.0], 1.0)
    assert not hasattr(solver, "solve_lu")  # left alone, no AttributeError


def test_a_sparse_jacobian_keeps_scipys_sparse_lu():
    options = dict(t_span=(0.0, 50.0), y0=[2.0, 0.0], jac_sparsity=np.ones((2, 2)))
    ours = solve_ivp(van_der_pol, method=Radau, **options)
    theirs = solve_ivp(van_der_pol, method="Radau", **options)
    np.testing.assert_array_equal(ours.y, theirs.y)


def test_a_continuous_run_is_bitwise_the_run_with_scipys_radau(monkeypatch):
    system = build_point_system("data/experiments/one_point.yaml")
    ours = simulate(system, mode="continuous", duration=0.5)
    monkeypatch.setattr(simulation, "Radau", scipy.integrate.Radau)
    theirs = simulate(system, mode="continuous", duration=0.5)
    assert ours.status == theirs.status == "completed"
    for name in SimulationResult.ARRAYS:
        np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name), err_msg=name)
