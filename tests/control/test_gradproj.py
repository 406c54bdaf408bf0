"""The gradient-projection solver (fesrun.control.gradproj) against independent references.

* its gradient against central finite differences of its own cost (knee models of chapter 4 and a
  two-input hybrid-knee model defined here: the solver is generic);
* its cost against a plain-numpy discretisation written here from the module docstring
  (Heun on the grid, trapezoid rule, terminal cost);
* its converged input against scipy's L-BFGS-B on that numpy cost, with the box active;
* eq. 4.20 (the Riccati terminal weight) from the printed eq. 4.18/4.19 (ERRATA: the Riccati step
  is tested on the printed matrices, not on a model tuned to them);
* the warm start shift, the input box, monotone descent of the adaptive line search, the checks
  on options and weights.
"""

from __future__ import annotations

import math
from pathlib import Path

import numba as nb
import numpy as np
import pytest
from scipy.optimize import minimize

from fesrun.control import gradproj
from fesrun.control.gradproj import (ADAPTIVE, EXPLICIT, THREE_POINT, GradientProjectionSolver, OcpModel,
                                     SolverOptions)
from fesrun.models import core
from fesrun.control.knee_ocp import (KNEE3, KNEE4, closed_loop_poles, equilibrium, jacobians_at,
                                     parameter_vector, terminal_weight)
from fesrun.io.subjects import load_subject

ROOT = Path(__file__).resolve().parents[2]
P1 = load_subject(ROOT / "subjects" / "virtual" / "P1.yaml")
LINE_SEARCHES = [ADAPTIVE, THREE_POINT, EXPLICIT]


# -- a two-input model: the hybrid knee of chapter 6 (motor torque and stimulation), simplified -------
# x = [theta, theta_dot, a, mu], u = [motor torque (normalised, -1..1), stimulation (0..1)]
# p = [beta, damping, muscle gain, motor gain, Ta, mu_min, T_f, T_r]

@nb.njit
def hybrid_f(x, u, p, dx):
    dx[0] = x[1]
    dx[1] = -p[0] * math.sin(x[0]) - p[1] * x[1] + p[2] * x[2] * x[3] * (1.0 + 0.3 * math.cos(x[0])) + p[3] * u[0]
    dx[2] = (u[1] - x[2]) / p[4]
    dx[3] = (p[5] - x[3]) * x[2] / p[6] + (1.0 - x[3]) * (1.0 - x[2]) / p[7]


@nb.njit
def hybrid_jac(x, u, p, A, B):
    for i in range(4):
        for j in range(4):
            A[i, j] = 0.0
        B[i, 0] = 0.0
        B[i, 1] = 0.0
    shape = 1.0 + 0.3 * math.cos(x[0])
    A[0, 1] = 1.0
    A[1, 0] = -p[0] * math.cos(x[0]) - p[2] * x[2] * x[3] * 0.3 * math.sin(x[0])
    A[1, 1] = -p[1]
    A[1, 2] = p[2] * x[3] * shape
    A[1, 3] = p[2] * x[2] * shape
    A[2, 2] = -1.0 / p[4]
    A[3, 2] = (p[5] - x[3]) / p[6] - (1.0 - x[3]) / p[7]
    A[3, 3] = -x[2] / p[6] - (1.0 - x[2]) / p[7]
    B[1, 0] = p[3]
    B[2, 1] = 1.0 / p[4]


HYBRID = OcpModel(nx=4, nu=2, f=hybrid_f, jac=hybrid_jac, name="hybrid knee (test)")
HYBRID_P = np.array([64.1, 3.0, 40.0, 25.0, 0.1, 0.2, 40.0, 70.0])
HYBRID_BOX = (np.array([-1.0, 0.0]), np.array([1.0, 1.0]))


def problem(name: str, rng: np.random.Generator) -> dict:
    """A random problem for model ``name``: parameters, a state, a per-grid-point target, weights."""
    n = 51
    if name == "hybrid":
        model, p, (umin, umax) = HYBRID, HYBRID_P, HYBRID_BOX
        x0 = np.array([rng.uniform(-0.3, 1.0), rng.uniform(-2, 2), rng.uniform(0, 1), rng.uniform(0.3, 1)])
    else:
        model = KNEE3 if name == "knee3" else KNEE4
        p, umin, umax = parameter_vector(P1), np.zeros(1), np.ones(1)
        x0 = np.array([rng.uniform(-0.3, 0.9), rng.uniform(-2, 2), rng.uniform(0, 1), rng.uniform(0.3, 1)])[:model.nx]
    x_des = np.zeros((n, model.nx))
    x_des[:, 0] = np.linspace(rng.uniform(0, 0.8), rng.uniform(0, 0.8), n)
    x_des[:, 2] = 0.3
    if model.nx == 4:
        x_des[:, 3] = 0.8
    u_des = rng.uniform(umin, umax, size=(n, model.nu))
    return {"model": model, "p": p, "x0": x0, "x_des": x_des, "u_des": u_des, "umin": umin, "umax": umax,
            "Q": spd(model.nx, rng), "R": spd(model.nu, rng), "P": spd(model.nx, rng)}


def spd(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random symmetric positive definite n x n matrix (off-diagonal terms included)."""
    M = rng.normal(size=(n, n))
    return M @ M.T + 0.5 * np.eye(n)


def solver_for(pb: dict, **options) -> GradientProjectionSolver:
    return GradientProjectionSolver(pb["model"], SolverOptions(**options), pb["umin"], pb["umax"], pb["Q"], pb["R"], pb["P"])


def numpy_states(pb: dict, U: np.ndarray, horizon_s: float = 0.5) -> np.ndarray:
    """Heun's method on the grid, in plain numpy with the model's f:
    x~_k = x_k + h f(x_k, u_k), x_{k+1} = x_k + h/2 (f(x_k, u_k) + f(x~_k, u_{k+1}))."""
    model, p = pb["model"], pb["p"]
    n = len(U)
    h = horizon_s / (n - 1)

    def f(x, u):
        dx = np.zeros(model.nx)
        model.f(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(u, dtype=float), p, dx)
        return dx

    U = np.asarray(U, dtype=float).reshape(n, model.nu)
    X = np.zeros((n, model.nx))
    X[0] = pb["x0"]
    for k in range(n - 1):
        k1 = f(X[k], U[k])
        k2 = f(X[k] + h * k1, U[k + 1])
        X[k + 1] = X[k] + 0.5 * h * (k1 + k2)
    return X


def numpy_cost(pb: dict, U: np.ndarray, horizon_s: float = 0.5) -> float:
    """The discretised cost of gradproj's docstring, in plain numpy (nothing of the solver):
    J = dx_N' P dx_N + h sum_k w_k (dx_k' Q dx_k + du_k' R du_k), w_0 = w_N = 1/2."""
    n = len(U)
    h = horizon_s / (n - 1)
    U = np.asarray(U, dtype=float).reshape(n, pb["model"].nu)
    X = numpy_states(pb, U, horizon_s)
    dX = X - np.broadcast_to(pb["x_des"], X.shape)
    dU = U - np.broadcast_to(pb["u_des"], U.shape)
    stage = np.einsum("ki,ij,kj->k", dX, pb["Q"], dX) + np.einsum("ki,ij,kj->k", dU, pb["R"], dU)
    w = np.ones(n)
    w[0] = w[-1] = 0.5
    return float(h * np.sum(w * stage) + dX[-1] @ pb["P"] @ dX[-1])


# -- the gradient, the cost ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["knee3", "knee4", "hybrid"])
def test_gradient_matches_central_differences_of_the_cost(name):
    rng = np.random.default_rng({"knee3": 1, "knee4": 2, "hybrid": 3}[name])
    for _ in range(3):
        pb = problem(name, rng)
        s = solver_for(pb)
        U = rng.uniform(pb["umin"], pb["umax"], size=(51, pb["model"].nu))
        args = (pb["p"], pb["x_des"], pb["u_des"])
        G = s.gradient(pb["x0"], U, *args)
        eps = 1e-6
        G_fd = np.zeros_like(U)
        for idx in np.ndindex(U.shape):
            Up, Um = U.copy(), U.copy()
            Up[idx] += eps
            Um[idx] -= eps
            G_fd[idx] = (s.cost(pb["x0"], Up, *args) - s.cost(pb["x0"], Um, *args)) / (2 * eps)
        scale = np.abs(G).max()
        assert scale > 1e-3                                   # a gradient worth comparing
        np.testing.assert_allclose(G, G_fd, rtol=1e-5, atol=1e-6 * scale)


@pytest.mark.parametrize("name", ["knee3", "knee4", "hybrid"])
def test_cost_equals_an_independent_numpy_discretisation(name):
    rng = np.random.default_rng(10)
    for constant_target in (False, True):
        pb = problem(name, rng)
        if constant_target:                                   # the one-row path of the kernels
            pb["x_des"], pb["u_des"] = pb["x_des"][0].copy(), pb["u_des"][0].copy()
        s = solver_for(pb)
        U = rng.uniform(pb["umin"], pb["umax"], size=(51, pb["model"].nu))
        expected = numpy_cost(pb, U)
        assert s.cost(pb["x0"], U, pb["p"], pb["x_des"], pb["u_des"]) == pytest.approx(expected, rel=1e-12)


def test_solve_reports_the_cost_and_states_of_its_input():
    # the kernels reuse the line search's trial trajectories: U, X and the cost must still belong together
    rng = np.random.default_rng(4)
    for name in ("knee3", "knee4", "hybrid"):
        for ls in LINE_SEARCHES:
            pb = problem(name, rng)
            s = solver_for(pb, line_search=ls, max_iterations=3)
            for _ in range(5):
                stats = s.solve(pb["x0"], pb["p"], pb["x_des"], pb["u_des"])
                assert stats.cost == pytest.approx(numpy_cost(pb, s.U), rel=1e-12), (name, ls)
                np.testing.assert_allclose(s.X, numpy_states(pb, s.U), rtol=1e-13, atol=1e-13)


# -- convergence to the optimum -----------------------------------------------------------------------

def knee_step_problem(model: OcpModel, x0: np.ndarray, theta_ref_deg: float) -> dict:
    """Chapter 4's regulation problem (eq. 4.17, 4.18) on P1's exact model: the equilibrium target, Riccati P."""
    p = parameter_vector(P1)
    theta = math.radians(theta_ref_deg)
    eq = equilibrium(P1.knee, theta)
    x_des = np.array([theta, 0.0, eq.activation, 1.0][:model.nx])
    Q, R = np.diag([10.0, 5.0, 1.0, 1.0][:model.nx]), np.array([[1.0]])
    A, B = jacobians_at(model, x_des, eq.u, p)
    P = terminal_weight(A, B, Q, R) if model is KNEE3 else np.diag([1.0, 0.1, 0.5, 0.5])
    return {"model": model, "p": p, "x0": x0, "x_des": x_des, "u_des": np.array([eq.u]), "umin": np.zeros(1),
            "umax": np.ones(1), "Q": Q, "R": R, "P": P}


CONVERGENCE_CASES = {
    "knee3 rest to 40 deg (upper bound active)": (KNEE3, np.array([0.0, 0.0, 0.0]), 40.0),
    "knee4 60 deg to 20 deg (lower bound active)": (KNEE4, np.array([math.radians(60), 0.0, 0.5, 0.9]), 20.0),
}


@pytest.mark.parametrize("case", list(CONVERGENCE_CASES))
def test_many_iterations_reach_the_lbfgsb_optimum_of_the_numpy_cost(case):
    pb = knee_step_problem(*CONVERGENCE_CASES[case])
    reference = minimize(lambda u: numpy_cost(pb, u), np.zeros(51), method="L-BFGS-B", bounds=[(0.0, 1.0)] * 51,
                         options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 2000, "maxfun": 200000})
    u_ref = reference.x
    assert np.sum(u_ref <= 1e-9) + np.sum(u_ref >= 1 - 1e-9) >= 3, "the box must be active somewhere"
    assert np.sum((u_ref > 1e-3) & (u_ref < 1 - 1e-3)) >= 10, "and free elsewhere"
    for ls in LINE_SEARCHES:
        s = solver_for(pb, line_search=ls, tolerance=0.0)
        stats = s.solve(pb["x0"], pb["p"], pb["x_des"], pb["u_des"], max_iterations=3000)
        # L-BFGS-B's finite-difference gradient limits its own accuracy to a few 1e-6
        np.testing.assert_allclose(s.U[:, 0], u_ref, atol=5e-5, err_msg=ls)
        assert stats.cost <= reference.fun * (1 + 1e-9), ls
        assert stats.cost == pytest.approx(reference.fun, rel=1e-8), ls


# -- eq. 4.20 -------------------------------------------------------------------------------------------

def test_terminal_weight_reproduces_eq_4_20_from_the_printed_matrices():
    A = np.array([[0.0, 1.0, 0.0], [-41.95, -32.04, -121.46], [0.0, 0.0, -6.25]])     # eq. 4.19
    B = np.array([[0.0], [0.0], [6.25]])
    Q, R = np.diag([10.0, 5.0, 1.0]), np.array([[1.0]])                               # eq. 4.18
    printed = np.array([[7.22, 0.102, -0.193], [0.102, 0.0710, -0.129], [-0.193, -0.129, 0.765]])   # eq. 4.20
    P = terminal_weight(A, B, Q, R)
    rounded = np.vectorize(lambda v: float(f"{v:.3g}"))(P)
    np.testing.assert_array_equal(rounded, printed)
    assert np.linalg.eigvalsh(P).min() > 0
    residual = P @ A + A.T @ P - P @ B @ np.linalg.solve(R, B.T @ P) + Q                # eq. 4.12
    assert np.abs(residual).max() < 1e-9
    assert np.all(closed_loop_poles(A, B, R, P).real < 0)


# -- warm start, box, descent, options -------------------------------------------------------------------

def test_shift_moves_the_warm_start_by_one_sample_and_holds_the_last_input():
    pb = problem("hybrid", np.random.default_rng(5))
    s = solver_for(pb)
    s.solve(pb["x0"], pb["p"], pb["x_des"], pb["u_des"])
    before = s.U.copy()
    s.shift(s.options.h_s)
    np.testing.assert_array_equal(s.U[:-1], before[1:])
    np.testing.assert_array_equal(s.U[-1], before[-1])
    s.U[:] = before
    s.shift(0.25 * s.options.h_s)                            # off the grid: linear interpolation
    t = np.arange(51) * s.options.h_s
    for i in range(2):
        np.testing.assert_allclose(s.U[:, i], np.interp(t + 0.25 * s.options.h_s, t, before[:, i]))
    assert s.U[-1].tolist() == before[-1].tolist()


@pytest.mark.parametrize("ls", LINE_SEARCHES)
def test_no_input_ever_leaves_the_box(ls):
    rng = np.random.default_rng(6)
    boxes = {"knee3": (np.array([0.2]), np.array([0.7])), "knee4": (np.zeros(1), np.ones(1)), "hybrid": HYBRID_BOX}
    for name, (umin, umax) in boxes.items():
        pb = problem(name, rng)
        pb["umin"], pb["umax"] = umin, umax
        pb["u_des"] = rng.uniform(umin - 0.5, umax + 0.5, size=pb["u_des"].shape)     # targets outside the box
        s = solver_for(pb, line_search=ls, max_iterations=4, step_initial=1.0, step_max=1e3)
        s.reset(umax)
        for k in range(60):                                   # a closed loop's worth of solves and shifts
            x0 = pb["x0"] + rng.normal(scale=0.05, size=pb["x0"].shape)
            s.solve(x0, pb["p"], pb["x_des"], pb["u_des"])
            assert np.all(s.U >= umin) and np.all(s.U <= umax), (name, k)
            s.shift(s.options.h_s)


@pytest.mark.parametrize("line_search", [ADAPTIVE, THREE_POINT])
def test_adaptive_line_searches_never_increase_the_cost(line_search):
    rng = np.random.default_rng(7)
    for name in ("knee3", "knee4", "hybrid"):
        pb = problem(name, rng)
        s = solver_for(pb, line_search=line_search, step_initial=5.0, tolerance=0.0)
        costs = [s.solve(pb["x0"], pb["p"], pb["x_des"], pb["u_des"], max_iterations=1).cost for _ in range(80)]
        assert np.all(np.diff(costs) <= 1e-12 * costs[0]), name
        assert costs[-1] < 0.9 * costs[0], name              # and it does descend


BAD_OPTIONS = [{"line_search": "newton"}, {"horizon_s": 0.0}, {"horizon_s": -0.5}, {"horizon_s": math.inf},
               {"n_grid": 1}, {"n_grid": 51.0}, {"max_iterations": 0}, {"max_iterations": 2.5},
               {"step_min": 0.0}, {"step_initial": 200.0}, {"step_min": 0.1, "step_initial": 0.05},
               {"step_spread": 1.0}, {"tolerance": -1e-9}, {"tolerance": math.nan}]


@pytest.mark.parametrize("bad", BAD_OPTIONS, ids=[",".join(f"{k}={v}" for k, v in b.items()) for b in BAD_OPTIONS])
def test_bad_options_raise_value_error(bad):
    with pytest.raises(ValueError):
        SolverOptions(**bad)


def test_bad_box_and_weights_raise_value_error():
    pb = problem("knee3", np.random.default_rng(8))
    good = {"umin": pb["umin"], "umax": pb["umax"], "Q": pb["Q"], "R": pb["R"], "P": pb["P"]}
    bad = [{"umin": np.ones(1), "umax": np.zeros(1)}, {"umin": np.zeros(2)}, {"Q": np.eye(2)},
           {"Q": np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])}, {"R": -np.eye(1)},
           {"P": np.full((3, 3), np.nan)}, {"umin": np.array([np.nan])}]
    for change in bad:
        kw = {**good, **change}
        with pytest.raises(ValueError):
            GradientProjectionSolver(KNEE3, SolverOptions(), kw["umin"], kw["umax"], kw["Q"], kw["R"], kw["P"])
    s = solver_for(pb)
    with pytest.raises(ValueError):                          # a weight assigned later is checked too
        s.P = -np.eye(3)


# -- the kernels' disk cache ----------------------------------------------------------------------------

def test_kernel_copies_are_named_by_every_source_they_inline():
    files = gradproj._source_files((KNEE3.f, KNEE3.jac))
    # knee_ocp.py (f, jac) and the model's one definition they inline, fesrun/models/core.py
    assert files == sorted([str(Path(KNEE3.f.py_func.__code__.co_filename)), str(Path(core.__file__))])
    assert gradproj._source_files((HYBRID.f, HYBRID.jac)) == [str(Path(__file__))]


def test_without_a_writable_cache_the_kernels_compile_in_memory_and_agree(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    monkeypatch.setenv("FESRUN_KERNEL_CACHE", str(blocker / "kernels"))
    module = gradproj._load_kernels(HYBRID)
    assert module.CACHE is False and module.__file__ == str(gradproj._TEMPLATE)
    pb = problem("hybrid", np.random.default_rng(9))
    U = np.random.default_rng(9).uniform(*HYBRID_BOX, size=(51, 2))
    s = solver_for(pb)
    n, nx = 51, 4
    cost = module.cost(pb["x0"].copy(), pb["p"], pb["x_des"].copy(), pb["u_des"].copy(), s.Q, s.R, s.P,
                       s.options.h_s, U, np.zeros((n, nx)), np.zeros((n - 1, nx)), np.zeros((2, nx)))
    assert cost == s.cost(pb["x0"], U, pb["p"], pb["x_des"], pb["u_des"])


def test_a_replaced_trajectory_is_checked_and_used():
    """The solver calls its compiled entry point, which checks no types: U and X may be replaced only by
    arrays of their shape, and the next solve works on the new ones."""
    pb = problem("knee3", np.random.default_rng(11))
    s = solver_for(pb)
    n = s.options.n_grid
    with pytest.raises(ValueError, match="U must be"):
        s.U = np.zeros((n + 1, 1))
    with pytest.raises(ValueError, match="X must be"):
        s.X = np.zeros((n, 2))
    s.U = np.full((n, 1), 0.3)
    replaced = s.U
    start_cost = s.cost(pb["x0"], replaced.copy(), pb["p"], pb["x_des"], pb["u_des"])
    stats = s.solve(pb["x0"], pb["p"], pb["x_des"], pb["u_des"], max_iterations=20)
    assert s.U is replaced and not np.all(replaced == 0.3)      # the solve moved the new trajectory
    assert stats.cost < start_cost
    np.testing.assert_allclose(s.X, numpy_states(pb, replaced), rtol=1e-10, atol=1e-12)   # and predicted its states
