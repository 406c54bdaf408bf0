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
3. chooses a step size by a line search, one of
   * *adaptive* (default): the carried step is tried -- one integration -- and the parabola through
     the current cost, its slope along the projected direction (exact, from the gradient) and the
     trial's cost points to its vertex, which is taken (integrated only if it lies more than a
     tenth from the trial) and carried on. A step is carried for each sample's first iteration
     and one for its later ones. GRAMPC's adaptive search samples three steps each iteration for
     its parabola; the slope is free here, so one sample does, and with the warm start from
     sample to sample the carried step is usually within a tenth of the vertex: about one
     integration per iteration instead of three or four (``benchmarks/nmpc_speed.py``);
   * *three_point*: GRAMPC's -- the cost at three trial steps, then their parabola's vertex (or the
     best trial if the vertex is worse or the parabola concave); fesrun 0.1's default;
   * *explicit*: a Barzilai-Borwein step from the last two iterates (one integration),
4. projects onto the input box (eq. 4.11) and integrates forward again (a step the line search
   already integrated is not integrated again); with the adaptive and three-point searches a step
   that raises the cost is refused (U kept, smaller steps next time).

A fixed iteration budget per sample keeps it real time; the solution is kept as the warm start of
the next sample, shifted by one sample interval.

The model is any pair of numba-compiled functions ``f(x, u, p, dx)`` and ``jac(x, u, p, A, B)``
writing into their last arguments (``p`` a float64 parameter vector), so the knee NMPC (3 or 4
states, one input) and the hybrid DCA (4 states, two inputs) share this code.

The numba kernels are in :mod:`._gradproj_kernels`, written as plain loops so they read like the
algorithm. Each model gets its own copy of that module with ``f``, ``jac`` and its dimensions bound
(:func:`compiled`): numba inlines the model into the loops and unrolls the loops over states, and
because the copy is a file named by a hash of the sources, numba caches it on disk. The first use
of a model compiles for a few seconds once per machine; later processes load it in milliseconds.
(Closures over the model cannot be cached by numba, and passing the model as a first-class function
costs ~40 ns per call with array arguments: twice the solve time.)
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import re
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import NamedTuple

import numba as nb
import numpy as np
from numba import __version__ as numba_version

ADAPTIVE, THREE_POINT, EXPLICIT = "adaptive", "three_point", "explicit"
LINE_SEARCHES = (ADAPTIVE, THREE_POINT, EXPLICIT)

# the packed settings vector handed to the kernel (one array instead of six arguments)
_H, _TOL, _STEP_MIN, _STEP_MAX, _SPREAD, _MODE = range(6)
_EXPLICIT, _ADAPTIVE, _THREE_POINT = 0.0, 1.0, 2.0      # opts[_MODE]: the line search
_STEP, _STEP_LATER = 0, 1      # work[...]: the line search's step sizes, carried from call to call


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
    inputs : tuple of str
        What each input drives (actuator names, :mod:`fesrun.actuators`), for a controller built on it.
    u_min, u_max : tuple of float
        The input box a controller solves it within (one bound per input).
    """

    nx: int
    nu: int
    f: object
    jac: object
    name: str = "model"
    inputs: tuple = ()
    u_min: tuple = ()
    u_max: tuple = ()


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
        ``"adaptive"`` (one trial per iteration, the parabola's vertex carried on), ``"three_point"``
        (GRAMPC's three trials and their parabola's vertex) or ``"explicit"`` (Barzilai-Borwein);
        see the module docstring.
    step_initial, step_min, step_max : float
        Step sizes of the line search (per unit of :math:`-H_u`).
    step_spread : float
        How far one iteration may change the step (adaptive: within [step / spread, step * spread]);
        the three-point search's ratio between its trial steps.
    tolerance : float
        Relative change of the cost below which the iterations stop early (converged; GRAMPC's
        default relative tolerance; fesrun 0.1 used 1e-8).
    """

    horizon_s: float = 0.5
    n_grid: int = 51
    max_iterations: int = 2
    line_search: str = ADAPTIVE
    step_initial: float = 0.05
    step_min: float = 1e-6
    step_max: float = 100.0
    step_spread: float = 2.0
    tolerance: float = 1e-6

    def __post_init__(self):
        if self.line_search not in LINE_SEARCHES:
            raise ValueError(f"line_search must be one of {', '.join(LINE_SEARCHES)}, not {self.line_search!r}")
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


def _work_size(n: int, nx: int, nu: int) -> int:
    """Length of the flat workspace the kernels carve (``_gradproj_kernels.views``: keep the two in step)."""
    return 2 + 4 * n * nx + 5 * (n - 1) * nx + 8 * n * nu + 5 * nx + nx * nx + nx * nu


# -- the kernels: the template module _gradproj_kernels, loaded once per model ---------------------------

class CompiledModel(NamedTuple):
    """The solver's numba kernels for one model (``_gradproj_kernels``): ``solve`` and ``shift_one``
    compiled or loaded from numba's disk cache by :func:`compiled`, ``cost`` and ``gradient`` at first use."""

    solve: object
    cost: object
    gradient: object
    shift_one: object


_TEMPLATE = Path(__file__).with_name("_gradproj_kernels.py")
_VECTOR, _MATRIX = nb.float64[::1], nb.float64[:, ::1]
# solve(x0, p, Xd, Ud, Q, R, P, umin, umax, opts, max_iter, U, X, work), as GradientProjectionSolver.solve calls it
_SOLVE_ARGS = (_VECTOR, _VECTOR, _MATRIX, _MATRIX, _MATRIX, _MATRIX, _MATRIX, _VECTOR, _VECTOR, _VECTOR, nb.int64,
               _MATRIX, _MATRIX, _VECTOR)


def _kernel_dir() -> Path:
    """Where the models' copies of the template (and numba's caches of them) live."""
    if os.environ.get("FESRUN_KERNEL_CACHE"):
        return Path(os.environ["FESRUN_KERNEL_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fesrun" / "gradproj"


def _source_files(functions: Iterable[object]) -> list[str] | None:
    """Source files of the model functions and of the jitted functions they call, all of which are
    inlined into the kernels (so a change to any must compile afresh); None if one has no file.

    (Numba also freezes the global constants a function reads: those defined in another module
    than the function's are not followed.)
    """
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
        names = py.__code__.co_names
        for value in (py.__globals__.get(name) for name in names):
            # `core.shank_accel` reads the module `core`, then its attribute: follow both
            todo += [getattr(value, name, None) for name in names] if isinstance(value, ModuleType) else [value]
    return sorted(files)


def _load_kernels(model: OcpModel) -> ModuleType:
    """Load the template with the model bound: from a copy on disk that numba can cache, if possible."""
    label = re.sub(r"\W", "_", f"{model.f.py_func.__module__}_{model.f.__name__}_{model.jac.__name__}")
    label = f"{label}_{model.nx}x{model.nu}"
    path, cache = _TEMPLATE, False
    sources = _source_files((model.f, model.jac))
    if sources is not None:
        digest = hashlib.sha256(numba_version.encode())
        for source in [str(_TEMPLATE), __file__] + sources:
            digest.update(Path(source).read_bytes())
        try:
            path, cache = _write_copy(_kernel_dir(), f"{label}_{digest.hexdigest()[:16]}", label), True
        except OSError:                       # no writable cache: compile in memory (every process)
            pass
    # registered under its name: numba finds a cached kernel's globals by importing that name
    name = f"_fesrun_gradproj_{path.stem}" if cache else f"_fesrun_gradproj_{label}_{id(model.f)}"
    spec = importlib.util.spec_from_file_location(name, path)
    spec.loader_state = (model.f, model.jac, model.nx, model.nu, cache)      # the template reads it
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _write_copy(directory: Path, name: str, label: str) -> Path:
    """Write the template to ``directory/name.py`` unless it is there; drop the model's copies of other
    versions not written for a day (another checkout may still be using a recent one)."""
    path = directory / f"{name}.py"
    if not path.exists():
        directory.mkdir(parents=True, exist_ok=True)
        tmp = directory / f".{name}.{os.getpid()}.tmp"
        tmp.write_bytes(_TEMPLATE.read_bytes())
        os.replace(tmp, path)                 # atomic: a concurrent process sees all of it or nothing
        for old in [*directory.glob(f"{label}_*.py"), *directory.glob(f"__pycache__/{label}_*")]:
            if not old.name.startswith(name) and time.time() - old.stat().st_mtime > 86400:
                old.unlink(missing_ok=True)
    return path


_COMPILED: dict[tuple, CompiledModel] = {}


def compiled(model: OcpModel) -> CompiledModel:
    """Return (and keep for the process) the solver's kernels for ``model``."""
    key = (model.f, model.jac, model.nx, model.nu)
    if key not in _COMPILED:
        m = _load_kernels(model)
        # compile (or load from disk) the per-sample kernels now, not in a trial's first sample
        m.solve.compile(_SOLVE_ARGS)
        m.shift_one.compile((_MATRIX,))
        # the compiled entry points themselves: the dispatcher's type resolution costs ~1 us a call
        # (a twentieth of a solve); GradientProjectionSolver hands them the exact types they take
        solve = m.solve.overloads[m.solve.signatures[0]].entry_point
        shift_one = m.shift_one.overloads[m.shift_one.signatures[0]].entry_point
        _COMPILED[key] = CompiledModel(solve, m.cost, m.gradient, shift_one)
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

    def __setattr__(self, name: str, value) -> None:
        # the kernels take C-contiguous float64 arrays of fixed shapes: check on every assignment
        if name in ("Q", "P"):
            value = _weight(value, self.model.nx, name)
        elif name == "R":
            value = _weight(value, self.model.nu, name)
        elif name in ("u_min", "u_max"):
            value = np.array(value, dtype=float).reshape(self.model.nu)
            if np.isnan(value).any():
                raise ValueError(f"{name} must not be NaN")
        elif name in ("U", "X"):
            # the compiled entry point checks no types: a trajectory replaced must be one it can take
            value = np.ascontiguousarray(value, dtype=np.float64)
            width = self.model.nu if name == "U" else self.model.nx
            if value.shape != (self.options.n_grid, width):
                raise ValueError(f"{name} must be {self.options.n_grid} x {width}, not {value.shape}")
        object.__setattr__(self, name, value)
        if "_args" in self.__dict__ and name in ("Q", "R", "P", "u_min", "u_max", "U", "X"):
            self._gather_args()

    def _gather_args(self) -> None:
        """Gather the kernel's arguments that change only on assignment, so that a solve need not look them up."""
        object.__setattr__(self, "_args", (self.Q, self.R, self.P, self.u_min, self.u_max, self._opts, self.U,
                                           self.X, self._work))

    def __post_init__(self):
        m, o, n = self.model, self.options, self.options.n_grid
        if np.any(self.u_min > self.u_max):
            raise ValueError("u_min must not exceed u_max")
        self._fns = compiled(m)
        self._solve = self._fns.solve
        self.U = np.zeros((n, m.nu))
        self.X = np.zeros((n, m.nx))
        self._work = np.zeros(_work_size(n, m.nx, m.nu))
        mode = {ADAPTIVE: _ADAPTIVE, THREE_POINT: _THREE_POINT, EXPLICIT: _EXPLICIT}[o.line_search]
        self._opts = np.array([o.h_s, o.tolerance, o.step_min, o.step_max, o.step_spread, mode])
        # desired trajectories: a constant fills one row, a per-grid-point one the full buffer
        self._Xd1, self._Xd = np.zeros((1, m.nx)), np.zeros((n, m.nx))
        self._Ud1, self._Ud = np.zeros((1, m.nu)), np.zeros((n, m.nu))
        self._grid_t = np.arange(n) * o.h_s
        self._max_iterations = o.max_iterations
        self._gather_args()
        self.reset()

    def reset(self, u: np.ndarray | float | None = None) -> None:
        """Set the input trajectory to ``u`` (default: the lower bound) and the step size to its initial value."""
        start = self.u_min if u is None else np.broadcast_to(np.asarray(u, dtype=float), (self.model.nu,))
        self.U[:] = np.clip(start, self.u_min, self.u_max)
        self._work[_STEP] = self._work[_STEP_LATER] = self.options.step_initial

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
        iters = self._max_iterations if max_iterations is None else int(max_iterations)
        Q, R, P, u_min, u_max, opts, U, X, work = self._args
        J, it, conv = self._solve(_vector(x0), _vector(p), _desired(x_des, self._Xd1, self._Xd),
                                  _desired(u_des, self._Ud1, self._Ud), Q, R, P, u_min, u_max, opts, iters, U, X, work)
        return SolveStats(J, it, conv)

    def shift(self, dt_s: float) -> None:
        """Move the warm start forward by ``dt_s`` (the last input is held at the end)."""
        if abs(dt_s - self.options.h_s) < 1e-12:      # the usual case: one grid step
            self._fns.shift_one(self.U)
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
        if value.flags.c_contiguous and (value.shape == row.shape or value.shape == full.shape):
            return value                   # already as the kernels take it (the NMPC's own buffer): no copy
        full[:] = value
        return full
    row[0] = value
    return row


def _weight(W, n: int, name: str) -> np.ndarray:
    """``W`` as a checked weight of eq. 4.8: n x n, finite, symmetric positive semi-definite (a C-contiguous copy)."""
    W = np.array(np.atleast_2d(np.asarray(W, dtype=float)))
    if W.shape != (n, n):
        raise ValueError(f"{name} must be {n} x {n}, got {W.shape}")
    if not np.all(np.isfinite(W)) or not np.allclose(W, W.T) or np.linalg.eigvalsh(W).min() < -1e-12:
        raise ValueError(f"{name} must be finite, symmetric positive semi-definite")
    return W
