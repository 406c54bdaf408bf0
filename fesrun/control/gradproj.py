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

from dataclasses import dataclass, field
from typing import NamedTuple

import numba as nb
import numpy as np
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


# -- the kernels (model-independent, cached on disk) ----------------------------------------------
# ``prob`` = (p, Xd, Ud, Q, R, P): the problem data every stage needs. Xd, Ud have one row (a constant
# target) or one row per grid point.

@nb.njit(cache=True, inline="always")
def _row(D, k):
    """Row of the desired trajectory ``D`` at grid point ``k`` (a single row is constant)."""
    return k if D.shape[0] > 1 else 0


@nb.njit(cache=True, inline="always")
def _quad(W, Y, k, Yd, kd):
    """(Y[k] - Yd[kd])^T W (Y[k] - Yd[kd]): one term of eq. 4.8."""
    s = 0.0
    for i in range(Y.shape[1]):
        di = Y[k, i] - Yd[kd, i]
        for j in range(Y.shape[1]):
            s += di * W[i, j] * (Y[k, j] - Yd[kd, j])
    return s


@nb.njit(cache=True, inline="always")
def _stage(X, U, k, prob):
    """The integrand l(x_k, u_k) of eq. 4.8."""
    p, Xd, Ud, Q, R, P = prob
    return _quad(Q, X, k, Xd, _row(Xd, k)) + _quad(R, U, k, Ud, _row(Ud, k))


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


# -- the model's kernels ----------------------------------------------------------------------------

class CompiledModel(NamedTuple):
    """The solver's kernels for one model (each compiled by numba at its first call)."""

    solve: object
    cost: object
    gradient: object


def _compile(f, jac) -> CompiledModel:
    """Return the solver's kernels for the model ``f``, ``jac``.

    Closures, so numba inlines the model into the loops (a first-class function argument would
    let numba cache these to disk, but costs ~40 ns per call with array arguments: twice the
    solve time); the model-independent helpers above are cached.
    """

    @nb.njit
    def forward(x0, U, prob, h, X, XT, k1, k2):
        """Heun's method on the grid (XT holds the predictors); return the discretised cost J.

        The trapezoid sum is accumulated as the states appear: no second pass over the trajectory.
        """
        p, Xd, Ud, Q, R, P = prob
        n, nx = U.shape[0], X.shape[1]
        for i in range(nx):
            X[0, i] = x0[i]
        J = 0.5 * h * _stage(X, U, 0, prob)
        for k in range(n - 1):
            f(X[k], U[k], p, k1)
            for i in range(nx):
                XT[k, i] = X[k, i] + h * k1[i]
            f(XT[k], U[k + 1], p, k2)
            for i in range(nx):
                X[k + 1, i] = X[k, i] + 0.5 * h * (k1[i] + k2[i])
            J += (0.5 if k + 1 == n - 1 else 1.0) * h * _stage(X, U, k + 1, prob)
        return J + _quad(P, X, n - 1, Xd, _row(Xd, n - 1))

    @nb.njit
    def gradient(X, XT, U, prob, h, G, lam, v, m, A, B):
        """Exact gradient G = dJ/dU of the discretised cost: the adjoint of Heun's step, backward.

        With A1, B1 the Jacobians at (x_k, u_k) and A2, B2 at the predictor (x~_k, u_{k+1}):
        m = A2^T lam_{k+1}, v = lam_{k+1} + h m; u_{k+1} gets (h/2) B2^T lam_{k+1}, u_k gets
        (h/2) B1^T v, and lam_k = h w_k l_x + lam_{k+1} + (h/2)(m + A1^T v).
        """
        p, Xd, Ud, Q, R, P = prob
        n, nx, nu = U.shape[0], X.shape[1], U.shape[1]
        for k in range(n):                       # the integrand's own term, h w_k l_u
            w = 0.5 if (k == 0 or k == n - 1) else 1.0
            kd = _row(Ud, k)
            for i in range(nu):
                s = 0.0
                for j in range(nu):
                    s += 2.0 * R[i, j] * (U[k, j] - Ud[kd, j])
                G[k, i] = h * w * s
        kd = _row(Xd, n - 1)
        for i in range(nx):                      # lambda_N = V_x + h w_N l_x
            s = 0.0
            for j in range(nx):
                s += 2.0 * (P[i, j] + 0.5 * h * Q[i, j]) * (X[n - 1, j] - Xd[kd, j])
            lam[i] = s
        for k in range(n - 2, -1, -1):
            jac(XT[k], U[k + 1], p, A, B)        # predictor stage
            for i in range(nx):
                s = 0.0
                for j in range(nx):
                    s += A[j, i] * lam[j]
                m[i] = s
            for i in range(nu):
                s = 0.0
                for j in range(nx):
                    s += B[j, i] * lam[j]
                G[k + 1, i] += 0.5 * h * s
            for i in range(nx):
                v[i] = lam[i] + h * m[i]
            jac(X[k], U[k], p, A, B)             # corrector stage at x_k
            for i in range(nu):
                s = 0.0
                for j in range(nx):
                    s += B[j, i] * v[j]
                G[k, i] += 0.5 * h * s
            w = 0.5 if k == 0 else 1.0
            kd = _row(Xd, k)
            for i in range(nx):
                s = 0.0
                lx = 0.0
                for j in range(nx):
                    s += A[j, i] * v[j]
                    lx += 2.0 * Q[i, j] * (X[k, j] - Xd[kd, j])
                m[i] = lam[i] + 0.5 * h * (m[i] + s) + h * w * lx
            for i in range(nx):
                lam[i] = m[i]

    @nb.njit
    def trial(j, alpha, x0, U, S, prob, h, umin, umax, Xs, XTs, Us, k1, k2):
        """Project the step ``alpha`` into slot ``j``, integrate it, return its cost."""
        _project(U, S, alpha, umin, umax, Us[j])
        return forward(x0, Us[j], prob, h, Xs[j], XTs[j], k1, k2)

    @nb.njit
    def adaptive_step(alpha, x0, U, S, prob, h, umin, umax, opts, Xs, XTs, Us, k1, k2):
        """Adaptive line search: J at alpha/spread, alpha, alpha*spread, then the parabola's vertex.

        Returns (step, its cost, slot holding its trajectory). A vertex on a trial step reuses
        that trial's trajectory; a vertex worse than the best trial (the parabola misled) gives
        way to that trial.
        """
        spread = opts[_SPREAD]
        a1, a2, a3 = alpha / spread, alpha, alpha * spread
        J1 = trial(0, a1, x0, U, S, prob, h, umin, umax, Xs, XTs, Us, k1, k2)
        J2 = trial(1, a2, x0, U, S, prob, h, umin, umax, Xs, XTs, Us, k1, k2)
        J3 = trial(2, a3, x0, U, S, prob, h, umin, umax, Xs, XTs, Us, k1, k2)
        alpha, best, J_best = _parabola_step(a1, a2, a3, J1, J2, J3, opts[_STEP_MIN], opts[_STEP_MAX])
        if alpha == a1 or alpha == a2 or alpha == a3:
            j = 0 if alpha == a1 else (1 if alpha == a2 else 2)
            return alpha, (J1, J2, J3)[j], j
        Jn = trial(3, alpha, x0, U, S, prob, h, umin, umax, Xs, XTs, Us, k1, k2)
        if Jn > J_best:
            return (a1, a2, a3)[best], J_best, best
        return alpha, Jn, 3

    @nb.njit
    def solve(x0, p, Xd, Ud, Q, R, P, umin, umax, opts, max_iter, U, X, work):
        """Run up to ``max_iter`` projected-gradient iterations on U (and its states X) in place.

        ``opts`` = (h, tolerance, step_min, step_max, spread, adaptive); ``work`` the workspace.
        Returns (cost, iterations, converged).
        """
        n, nx, nu = U.shape[0], X.shape[1], U.shape[1]
        h, tol, adaptive = opts[_H], opts[_TOL], opts[_ADAPTIVE] != 0.0
        prob = (p, Xd, Ud, Q, R, P)
        Xs, XTs, Us, GS, vec, A, B = _views(work, n, nx, nu)
        XT, G, S, Uprev, Sprev = XTs[4], GS[0], GS[1], GS[2], GS[3]
        k1, k2, lam, v, m = vec[0], vec[1], vec[2], vec[3], vec[4]
        J = forward(x0, U, prob, h, X, XT, k1, k2)
        converged = False
        stale = True                             # U moved: its gradient must be computed
        it = 0
        while it < max_iter:
            it += 1
            if stale:
                gradient(X, XT, U, prob, h, G, lam, v, m, A, B)
                for k in range(n):
                    for i in range(nu):
                        S[k, i] = -G[k, i] / h       # -H_u: the continuous gradient's scale
            alpha = work[_STEP]
            if adaptive:
                alpha, Jn, j = adaptive_step(alpha, x0, U, S, prob, h, umin, umax, opts, Xs, XTs, Us, k1, k2)
                if Jn > J:
                    # no descent along the projected arc at these steps: keep U, smaller steps next time
                    work[_STEP] = max(alpha / (opts[_SPREAD] * opts[_SPREAD]), opts[_STEP_MIN])
                    stale = False
                    continue
            else:
                alpha = _bb_step(alpha, it == 1, U, S, Uprev, Sprev)
                alpha = min(max(alpha, opts[_STEP_MIN]), opts[_STEP_MAX])
                j = 3
                Jn = trial(j, alpha, x0, U, S, prob, h, umin, umax, Xs, XTs, Us, k1, k2)
            work[_STEP] = alpha
            _copy(Us[j], U)
            _copy(Xs[j], X)
            _copy(XTs[j], XT)
            stale = True
            change = abs(J - Jn)
            J = Jn
            if change <= tol * max(1.0, abs(J)):
                converged = True
                break
        return J, it, converged

    @nb.njit
    def cost(x0, p, Xd, Ud, Q, R, P, h, U):
        """The discretised cost of ``U`` from ``x0`` (scratch allocated: for tests, not the loop)."""
        n, nx = U.shape[0], x0.shape[0]
        X, XT, vec = np.empty((n, nx)), np.empty((n - 1, nx)), np.empty((2, nx))
        return forward(x0, U, (p, Xd, Ud, Q, R, P), h, X, XT, vec[0], vec[1])

    @nb.njit
    def gradient_of(x0, p, Xd, Ud, Q, R, P, h, U, G):
        """G = dJ/dU of :func:`cost` at ``U`` (scratch allocated: for tests, not the loop)."""
        n, nx, nu = U.shape[0], x0.shape[0], U.shape[1]
        X, XT, vec = np.empty((n, nx)), np.empty((n - 1, nx)), np.empty((5, nx))
        A, B = np.empty((nx, nx)), np.empty((nx, nu))
        prob = (p, Xd, Ud, Q, R, P)
        forward(x0, U, prob, h, X, XT, vec[0], vec[1])
        gradient(X, XT, U, prob, h, G, vec[2], vec[3], vec[4], A, B)

    return CompiledModel(solve, cost, gradient_of)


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
        return self._fns.cost(*self._problem(x0, p, x_des, u_des), self._trajectory(U))

    def gradient(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray, x_des, u_des) -> np.ndarray:
        """Return the exact gradient dJ/dU (n_grid x nu) of :meth:`cost` at ``U``."""
        G = np.zeros((self.options.n_grid, self.model.nu))
        self._fns.gradient(*self._problem(x0, p, x_des, u_des), self._trajectory(U), G)
        return G

    def _problem(self, x0, p, x_des, u_des) -> tuple:
        n, m = self.options.n_grid, self.model
        Xd = np.array(np.broadcast_to(x_des, (n, m.nx)), dtype=float)
        Ud = np.array(np.broadcast_to(u_des, (n, m.nu)), dtype=float)
        return _vector(x0).copy(), _vector(p).copy(), Xd, Ud, self.Q, self.R, self.P, self.options.h_s

    def _trajectory(self, U) -> np.ndarray:
        return np.array(U, dtype=float).reshape(self.options.n_grid, self.model.nu)


def _vector(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 vector (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=float).reshape(-1)


def _desired(value, row: np.ndarray, full: np.ndarray) -> np.ndarray:
    """The desired state or input as the kernels take it: one row if constant, else one per grid point."""
    if np.ndim(value) == 2:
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
