r"""Gradient-projection solver of an input-constrained optimal control problem (section 4.2, GRAMPC).

The problem (eq. 4.7, 4.8) on a horizon of ``T`` s:

.. math::

    \min_{u \in [u^-, u^+]} J = \Delta x(T)^\top P\,\Delta x(T)
        + \int_0^T \Delta x^\top Q\,\Delta x + \Delta u^\top R\,\Delta u \; dt,
    \qquad \dot x = f(x, u, p),\ x(0) = x_0

is *discretised first*: ``N + 1`` grid points ``t_k = k h``, the input given at the grid points,
the state by Heun's method (the source's choice, section 4.3), the integral by the trapezoid rule:

.. math::

    \tilde x_k = x_k + h f(x_k, u_k),\quad
    x_{k+1} = x_k + \tfrac h2 \left(f(x_k, u_k) + f(\tilde x_k, u_{k+1})\right),\quad
    J = \Delta x_N^\top P \Delta x_N + h \sum_{k=0}^{N} w_k\, l(x_k, u_k),
    \ w_0 = w_N = \tfrac12,\ w_k = 1 \text{ otherwise.}

Each iteration of the algorithm of section 4.2.2 then

1. integrates the costates backward -- the exact adjoint of the Heun step, so the gradient is the
   exact gradient of the discretised cost (the tests hold it to finite differences),
2. takes the search direction :math:`s = -\partial J/\partial u` (per unit time, i.e. :math:`-H_u`),
3. chooses a step size by an *adaptive* three-point parabolic line search or an *explicit*
   Barzilai-Borwein step (no extra integrations),
4. projects onto the input box (eq. 4.11) and integrates forward again (the adaptive search keeps
   the trajectories of its trial steps, so a step it already integrated is not integrated again).

A fixed iteration budget per sample keeps it real time; the solution is kept as the warm start of
the next sample, shifted by one sample interval.

The model is any pair of numba-compiled functions ``f(x, u, p, dx)`` and ``jac(x, u, p, A, B)``
writing into their last arguments (``p`` a float64 parameter vector), so the knee NMPC (3 or 4
states, one input) and the hybrid DCA (4 states, two inputs) share this code. The kernels that call
the model are compiled with numba as closures over it, so the model is inlined into the loops (the
first use of a model in a process compiles them); the model-independent helpers are cached on disk.
Written as plain loops so they read like the algorithm.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import NamedTuple

import numba as nb
import numpy as np
from numba import __version__ as numba_version
from numba import types

ADAPTIVE, EXPLICIT = "adaptive", "explicit"

_M = types.float64[:, ::1]

# the packed settings vector handed to the kernel (one array instead of six arguments)
_H, _TOL, _STEP_MIN, _STEP_MAX, _SPREAD, _ADAPTIVE = range(6)
_STEP = 0          # work[_STEP]: the line search's step size, carried from call to call


@dataclass(frozen=True)
class OcpModel:
    """The dynamics of an optimal control problem.

    Attributes
    ----------
    nx, nu : int
        Number of states and inputs.
    f : numba function
        ``f(x, u, p, dx)`` writes :math:`\\dot x` into ``dx``.
    jac : numba function
        ``jac(x, u, p, A, B)`` writes :math:`\\partial f/\\partial x` (nx x nx) into ``A`` and
        :math:`\\partial f/\\partial u` (nx x nu) into ``B``.
    name : str
    """

    nx: int
    nu: int
    f: object
    jac: object
    name: str = "model"


@dataclass(frozen=True)
class SolverOptions:
    """Settings of the gradient-projection solver (GRAMPC's names where there is one).

    Attributes
    ----------
    horizon_s : float
        Prediction horizon ``T`` in s (source: 0.5 s).
    n_grid : int
        Grid points on the horizon, ends included (``N + 1``; 51 gives ``h`` = 10 ms at 0.5 s).
    max_iterations : int
        Gradient iterations per sample (the real-time budget).
    line_search : str
        ``"adaptive"`` (three-point parabolic fit, the source's choice) or ``"explicit"``
        (Barzilai-Borwein step).
    step_initial, step_min, step_max : float
        Step sizes of the line search (per unit of :math:`-H_u`).
    step_spread : float
        Ratio between the adaptive line search's three trial steps.
    tolerance : float
        Relative change of the cost below which the iterations stop early (converged).
    """

    horizon_s: float = 0.5
    n_grid: int = 51
    max_iterations: int = 2
    line_search: str = ADAPTIVE
    step_initial: float = 0.05
    step_min: float = 1e-6
    step_max: float = 100.0
    step_spread: float = 2.0
    tolerance: float = 1e-8

    def __post_init__(self):
        if self.line_search not in (ADAPTIVE, EXPLICIT):
            raise ValueError(f"line_search must be {ADAPTIVE!r} or {EXPLICIT!r}, not {self.line_search!r}")
        if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                   for v in (self.n_grid, self.max_iterations)):
            raise ValueError("n_grid and max_iterations must be integers")
        if not (0 < self.horizon_s < np.inf and self.n_grid >= 2 and self.max_iterations >= 1):
            raise ValueError("0 < horizon_s < inf, n_grid >= 2 and max_iterations >= 1 are needed")
        if not (0 < self.step_min <= self.step_initial <= self.step_max < np.inf and self.step_spread > 1):
            raise ValueError("need 0 < step_min <= step_initial <= step_max < inf and step_spread > 1")
        if not self.tolerance >= 0:
            raise ValueError("tolerance must be >= 0")

    @property
    def h_s(self) -> float:
        """Grid spacing in s."""
        return self.horizon_s / (self.n_grid - 1)


@dataclass
class SolveStats:
    """What one call of :meth:`GradientProjectionSolver.solve` did."""

    cost: float
    iterations: int
    converged: bool


# -- model-independent pieces of the kernels (cached on disk) -------------------------------------------
# ``prob`` = (p, Xd, Ud, Q, R, P): the problem data. Xd, Ud have one row (a constant target) or one
# row per grid point. Loops, not slices: numba compiles slice assignment slowly and calls between
# functions are not inlined, so each piece here is a whole pass over the trajectory.

@nb.njit(cache=True)
def _cost(X, U, prob, h):
    """The discretised cost of eq. 4.8: trapezoid rule of the integrand plus the terminal cost."""
    Xd, Ud, Q, R, P = prob[1], prob[2], prob[3], prob[4], prob[5]
    n, nx, nu = U.shape[0], X.shape[1], U.shape[1]
    rx = 1 if Xd.shape[0] > 1 else 0
    ru = 1 if Ud.shape[0] > 1 else 0
    total = 0.0
    for k in range(n):
        lk = 0.0
        for i in range(nx):
            di = X[k, i] - Xd[k * rx, i]
            for j in range(nx):
                lk += di * Q[i, j] * (X[k, j] - Xd[k * rx, j])
        for i in range(nu):
            di = U[k, i] - Ud[k * ru, i]
            for j in range(nu):
                lk += di * R[i, j] * (U[k, j] - Ud[k * ru, j])
        total += (0.5 if (k == 0 or k == n - 1) else 1.0) * h * lk
    for i in range(nx):
        di = X[n - 1, i] - Xd[(n - 1) * rx, i]
        for j in range(nx):
            total += di * P[i, j] * (X[n - 1, j] - Xd[(n - 1) * rx, j])
    return total


@nb.njit(cache=True)
def _input_gradient(U, prob, h, G):
    """G = the integrand's own part of dJ/dU, h w_k l_u = 2 h w_k R (u_k - u_des)."""
    Ud, R = prob[2], prob[4]
    n, nu = U.shape
    ru = 1 if Ud.shape[0] > 1 else 0
    for k in range(n):
        w = 0.5 if (k == 0 or k == n - 1) else 1.0
        for i in range(nu):
            s = 0.0
            for j in range(nu):
                s += 2.0 * R[i, j] * (U[k, j] - Ud[k * ru, j])
            G[k, i] = h * w * s


@nb.njit(cache=True)
def _terminal_costate(X, prob, h, lam):
    """lam = lambda_N = V_x + h w_N l_x = 2 (P + h/2 Q) (x_N - x_des)."""
    Xd, Q, P = prob[1], prob[3], prob[5]
    n, nx = X.shape
    kd = n - 1 if Xd.shape[0] > 1 else 0
    for i in range(nx):
        s = 0.0
        for j in range(nx):
            s += 2.0 * (P[i, j] + 0.5 * h * Q[i, j]) * (X[n - 1, j] - Xd[kd, j])
        lam[i] = s


@nb.njit(cache=True)
def _project(U, S, alpha, umin, umax, Ut):
    """Ut = psi(U + alpha S), the projection onto the input box (eq. 4.11)."""
    n, nu = U.shape
    for k in range(n):
        for i in range(nu):
            Ut[k, i] = min(max(U[k, i] + alpha * S[k, i], umin[i]), umax[i])


@nb.njit(cache=True)
def _views(work, n, nx, nu):
    """Carve the scratch arrays out of the flat workspace (see :func:`_work_size`).

    Slots 0-2 of the trial arrays hold the adaptive line search's three steps, slot 3 the chosen
    step; XTs[4] holds the predictors of the current trajectory.
    """
    o = 1                                    # work[_STEP] is the carried step size
    Xs = work[o:o + 4 * n * nx].reshape((4, n, nx))
    o += 4 * n * nx
    XTs = work[o:o + 5 * (n - 1) * nx].reshape((5, n - 1, nx))
    o += 5 * (n - 1) * nx
    Us = work[o:o + 4 * n * nu].reshape((4, n, nu))
    o += 4 * n * nu
    GS = work[o:o + 4 * n * nu].reshape((4, n, nu))      # gradient, direction, previous U and S
    o += 4 * n * nu
    vec = work[o:o + 5 * nx].reshape((5, nx))
    o += 5 * nx
    A = work[o:o + nx * nx].reshape((nx, nx))
    o += nx * nx
    B = work[o:o + nx * nu].reshape((nx, nu))
    return Xs, XTs, Us, GS, vec, A, B


def _work_size(n: int, nx: int, nu: int) -> int:
    """Length of the workspace :func:`_views` carves (keep the two in step)."""
    return 1 + 4 * n * nx + 5 * (n - 1) * nx + 8 * n * nu + 5 * nx + nx * nx + nx * nu


@nb.njit(cache=True)
def _parabola_step(a1, a2, a3, J1, J2, J3, step_min, step_max):
    """The adaptive line search's choice from its three trial steps (GRAMPC's parabolic fit).

    Returns (step, slot of the best trial, its cost): the vertex of the parabola through the three
    points, clipped to their interval and to [step_min, step_max]; the best trial if the parabola
    is not convex.
    """
    if J1 <= J2 and J1 <= J3:
        best, J_best, a_best = 0, J1, a1
    elif J2 <= J3:
        best, J_best, a_best = 1, J2, a2
    else:
        best, J_best, a_best = 2, J3, a3
    den = (a1 - a2) * (a1 - a3) * (a2 - a3)
    ca = (a3 * (J2 - J1) + a2 * (J1 - J3) + a1 * (J3 - J2)) / den
    cb = (a3 * a3 * (J1 - J2) + a2 * a2 * (J3 - J1) + a1 * a1 * (J2 - J3)) / den
    alpha = min(max(-cb / (2.0 * ca), a1), a3) if ca > 0.0 else a_best
    return min(max(alpha, step_min), step_max), best, J_best


@nb.njit(cache=True)
def _bb_step(alpha, first, U, S, Uprev, Sprev):
    """Barzilai-Borwein step (BB2) from the last iteration; the carried ``alpha`` on the first."""
    if not first:
        num = 0.0
        den = 0.0
        for k in range(U.shape[0]):
            for i in range(U.shape[1]):
                dS = S[k, i] - Sprev[k, i]
                num -= (U[k, i] - Uprev[k, i]) * dS
                den += dS * dS
        if num > 0.0 and den > 0.0:
            alpha = num / den
    _copy(U, Uprev)
    _copy(S, Sprev)
    return alpha


@nb.njit(cache=True)
def _copy(src, dst):
    """dst[:] = src for 2-D arrays (a loop: numba compiles slice assignment slowly)."""
    for k in range(src.shape[0]):
        for i in range(src.shape[1]):
            dst[k, i] = src[k, i]


@nb.njit(types.void(_M), cache=True)
def _shift_one(U):
    """U[k] = U[k + 1], the last input held (a numba call costs less than the numpy slice copy)."""
    for k in range(U.shape[0] - 1):
        for i in range(U.shape[1]):
            U[k, i] = U[k + 1, i]


# -- per model: a copy of the kernel template with the model bound ---------------------------------------

class CompiledModel(NamedTuple):
    """The solver's kernels for one model (``_gradproj_kernels``, compiled at their first call)."""

    solve: object
    cost: object
    gradient: object


_TEMPLATE = Path(__file__).with_name("_gradproj_kernels.py")


def _kernel_dir() -> Path:
    """Where the models' kernel copies (and numba's caches of them) live: $FESRUN_KERNEL_CACHE or the user cache."""
    if os.environ.get("FESRUN_KERNEL_CACHE"):
        return Path(os.environ["FESRUN_KERNEL_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fesrun" / "gradproj"


def _source_files(functions) -> list[str] | None:
    """Source files of the model's functions and of the jitted functions they call (all inlined into
    the kernels, so a change to any must compile afresh); None if one has no file."""
    files, seen, todo = set(), set(), list(functions)
    while todo:
        py = getattr(todo.pop(), "py_func", None)
        if py is None or py in seen:
            continue
        seen.add(py)
        path = inspect.getsourcefile(py)
        if path is None or not os.path.exists(path):
            return None
        files.add(path)
        todo += [py.__globals__.get(name) for name in py.__code__.co_names]
    return sorted(files)


def _load_kernels(f, jac) -> ModuleType:
    """Load the kernel template with ``f`` and ``jac`` bound: from a cacheable copy on disk if possible."""
    label = re.sub(r"\W", "_", f"{f.py_func.__module__}_{f.__name__}_{jac.__name__}")
    sources = _source_files((f, jac))
    path, cache = _TEMPLATE, False
    if sources is not None:
        digest = hashlib.sha256(numba_version.encode())
        for p in [str(_TEMPLATE), __file__] + sources:
            digest.update(Path(p).read_bytes())
        name = f"{label}_{digest.hexdigest()[:16]}"
        try:
            path, cache = _write_copy(_kernel_dir(), name, label), True
        except OSError:                       # no writable cache: compile in memory, every process
            pass
    # registered under its name: numba finds a cached kernel's globals by importing its module's name
    module_name = f"_fesrun_gradproj_{path.stem}" if cache else f"_fesrun_gradproj_{label}_{id(f)}_{id(jac)}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    module.f, module.jac, module.CACHE = f, jac, cache
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def _write_copy(directory: Path, name: str, label: str) -> Path:
    """Write the template to ``directory/name.py`` unless there; drop the model's older copies."""
    path = directory / f"{name}.py"
    if not path.exists():
        directory.mkdir(parents=True, exist_ok=True)
        tmp = directory / f".{name}.{os.getpid()}.tmp"
        tmp.write_bytes(_TEMPLATE.read_bytes())
        os.replace(tmp, path)                 # atomic: a concurrent process sees all of it or nothing
        for old in list(directory.glob(f"{label}_*.py")) + list(directory.glob(f"__pycache__/{label}_*")):
            if not old.name.startswith(name):
                old.unlink(missing_ok=True)
    return path


def _compile(f, jac) -> CompiledModel:
    """Return the solver's kernels for the model ``f``, ``jac``."""
    module = _load_kernels(f, jac)
    return CompiledModel(module.solve, module.cost, module.gradient)


_COMPILED: dict = {}


def compiled(model: OcpModel) -> CompiledModel:
    """Return (and cache per process) the solver's entry points for ``model``."""
    key = (model.f, model.jac)
    if key not in _COMPILED:
        _COMPILED[key] = _compile(model.f, model.jac)
    return _COMPILED[key]


@dataclass
class GradientProjectionSolver:
    """A warm-started gradient-projection solver for one :class:`OcpModel`.

    Parameters
    ----------
    model : OcpModel
    options : SolverOptions
    u_min, u_max : array_like, shape (nu,)
        The input box (normalised stimulation: [0, 1]).
    Q, R, P : ndarray
        Weights of eq. 4.8 (nx x nx, nu x nu, nx x nx), symmetric positive semi-definite; checked
        whenever they are assigned (the NMPC replaces P when its set point moves).

    Attributes
    ----------
    U : ndarray, shape (n_grid, nu)
        The current input trajectory on the grid (the warm start of the next call).
    X : ndarray, shape (n_grid, nx)
        The states it predicts.
    """

    model: OcpModel
    options: SolverOptions
    u_min: np.ndarray
    u_max: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    U: np.ndarray = field(init=False)
    X: np.ndarray = field(init=False)

    def __setattr__(self, name, value):
        # the kernels take C-contiguous float64 arrays of fixed shapes: check on every assignment
        if name in ("Q", "P"):
            value = _weight(value, self.model.nx, name)
        elif name == "R":
            value = _weight(value, self.model.nu, name)
        elif name in ("u_min", "u_max"):
            value = np.array(value, dtype=float).reshape(self.model.nu)
        object.__setattr__(self, name, value)

    def __post_init__(self):
        m, o, n = self.model, self.options, self.options.n_grid
        if np.any(self.u_min > self.u_max):
            raise ValueError("u_min must not exceed u_max")
        self._fns = compiled(m)
        self.U = np.zeros((n, m.nu))
        self.X = np.zeros((n, m.nx))
        self._work = np.zeros(_work_size(n, m.nx, m.nu))
        self._opts = np.array([o.h_s, o.tolerance, o.step_min, o.step_max, o.step_spread,
                               1.0 if o.line_search == ADAPTIVE else 0.0])
        # desired trajectories: a constant fills one row, a per-grid-point one the full buffer
        self._Xd1, self._Xd = np.zeros((1, m.nx)), np.zeros((n, m.nx))
        self._Ud1, self._Ud = np.zeros((1, m.nu)), np.zeros((n, m.nu))
        self._grid_t = np.arange(n) * o.h_s
        self.reset()

    def reset(self, u: np.ndarray | float | None = None) -> None:
        """Set the input trajectory to ``u`` (default: the lower bound) and the step size to its initial value."""
        start = self.u_min if u is None else np.broadcast_to(np.asarray(u, dtype=float), (self.model.nu,))
        self.U[:] = np.clip(start, self.u_min, self.u_max)
        self._work[_STEP] = self.options.step_initial

    def solve(self, x0: np.ndarray, p: np.ndarray, x_des: np.ndarray, u_des: np.ndarray,
              max_iterations: int | None = None) -> SolveStats:
        """Improve the input trajectory from state ``x0``; return what was done.

        Parameters
        ----------
        x0 : ndarray, shape (nx,)
            State at the start of the horizon.
        p : ndarray
            Model parameters (float64).
        x_des : ndarray, shape (nx,) or (n_grid, nx)
            Desired state, constant or per grid point.
        u_des : ndarray, shape (nu,) or (n_grid, nu)
            Desired input.
        max_iterations : int, optional
            Override the options' iteration budget for this call.
        """
        iters = self.options.max_iterations if max_iterations is None else int(max_iterations)
        J, it, conv = self._fns.solve(
            _vector(x0), _vector(p), _desired(x_des, self._Xd1, self._Xd), _desired(u_des, self._Ud1, self._Ud),
            self.Q, self.R, self.P, self.u_min, self.u_max, self._opts, iters, self.U, self.X, self._work)
        return SolveStats(J, it, conv)

    def shift(self, dt_s: float) -> None:
        """Move the warm start forward by ``dt_s`` (the last input is held at the end)."""
        if abs(dt_s - self.options.h_s) < 1e-12:      # the usual case: one grid step
            _shift_one(self.U)
            return
        t = self._grid_t
        for i in range(self.model.nu):
            self.U[:, i] = np.interp(t + dt_s, t, self.U[:, i])

    # -- for tests and `controller show` --------------------------------------------------------
    def cost(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray, x_des, u_des) -> float:
        """Return the discretised cost of input trajectory ``U`` from ``x0`` (does not touch the warm start)."""
        n, nx = self.options.n_grid, self.model.nx
        scratch = np.zeros((n, nx)), np.zeros((n - 1, nx)), np.zeros((2, nx))
        return self._fns.cost(*self._problem(x0, p, x_des, u_des), self._trajectory(U), *scratch)

    def gradient(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray, x_des, u_des) -> np.ndarray:
        """Return the exact gradient dJ/dU (n_grid x nu) of :meth:`cost` at ``U``."""
        n, nx, nu = self.options.n_grid, self.model.nx, self.model.nu
        G = np.zeros((n, nu))
        scratch = np.zeros((n, nx)), np.zeros((n - 1, nx)), np.zeros((5, nx)), np.zeros((nx, nx)), np.zeros((nx, nu))
        self._fns.gradient(*self._problem(x0, p, x_des, u_des), self._trajectory(U), G, *scratch)
        return G

    def _problem(self, x0, p, x_des, u_des) -> tuple:
        n, m = self.options.n_grid, self.model
        Xd = np.array(np.broadcast_to(x_des, (n, m.nx)), dtype=float)
        Ud = np.array(np.broadcast_to(u_des, (n, m.nu)), dtype=float)
        return _vector(x0).copy(), _vector(p).copy(), Xd, Ud, self.Q, self.R, self.P, self.options.h_s

    def _trajectory(self, U) -> np.ndarray:
        return np.array(U, dtype=float).reshape(self.options.n_grid, self.model.nu)


def _vector(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 vector (the same array when it already is one)."""
    v = np.ascontiguousarray(a, dtype=np.float64)
    return v if v.ndim == 1 else v.reshape(-1)


def _desired(value, row: np.ndarray, full: np.ndarray) -> np.ndarray:
    """The desired state or input as the kernels take it: one row if constant, else one per grid point."""
    if isinstance(value, float):             # the NMPC's u_des: the cheapest path
        row.fill(value)
        return row
    value = np.asarray(value, dtype=np.float64)
    if value.ndim == 2:
        full[:] = value
        return full
    row[0] = value
    return row


def _weight(W, n: int, name: str) -> np.ndarray:
    W = np.array(np.atleast_2d(np.asarray(W, dtype=float)))
    if W.shape != (n, n):
        raise ValueError(f"{name} must be {n} x {n}, got {W.shape}")
    if not np.all(np.isfinite(W)) or not np.allclose(W, W.T) or np.linalg.eigvalsh(W).min() < -1e-12:
        raise ValueError(f"{name} must be finite, symmetric positive semi-definite")
    return W
