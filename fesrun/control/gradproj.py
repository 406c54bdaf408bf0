r"""Gradient-projection solver of an input-constrained optimal control problem (section 4.2, GRAMPC).

The problem (eq. 4.7, 4.8) on a horizon of ``T`` s:

.. math::

    \min_{u \in [u^-, u^+]} J = \Delta x(T)^\top P\,\Delta x(T)
        + \int_0^T \Delta x^\top Q\,\Delta x + \Delta u^\top R\,\Delta u \; dt,
    \qquad \dot x = f(x, u, p),\ x(0) = x_0

is *discretised first*: ``N + 1`` grid points ``t_k = k h``, the input given at the grid points,
the state by Heun's method (the source's choice, section 4.3), the integral by the trapezoid rule.
Each iteration of the algorithm of section 4.2.2 then

1. integrates the state forward (Heun),
2. integrates the costates backward -- the exact adjoint of the Heun step, so the gradient is the
   exact gradient of the discretised cost (the tests hold it to finite differences),
3. takes the search direction :math:`s = -\partial J/\partial u` (per unit time, i.e. :math:`-H_u`),
4. chooses a step size by an *adaptive* three-point parabolic line search or an *explicit*
   Barzilai-Borwein step (no extra integrations),
5. projects onto the input box (eq. 4.11) and integrates forward again.

A fixed iteration budget per sample keeps it real time; the solution is kept as the warm start of
the next sample, shifted by one sample interval.

The model is any pair of numba-compiled functions ``f(x, u, p, dx)`` and ``jac(x, u, p, A, B)``
writing into their last arguments (``p`` a float64 parameter vector), so the knee NMPC (3 or 4
states, one input) and the hybrid DCA (4 states, two inputs) share this code. The solver's loops
are compiled with numba (the first use of a model compiles them, a few seconds); written as plain
loops so they read like the algorithm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np

ADAPTIVE, EXPLICIT = "adaptive", "explicit"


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
        if not (self.horizon_s > 0 and self.n_grid >= 2 and self.max_iterations >= 1):
            raise ValueError("horizon_s > 0, n_grid >= 2 and max_iterations >= 1 are needed")
        if not (0 < self.step_min <= self.step_initial <= self.step_max and self.step_spread > 1):
            raise ValueError("need 0 < step_min <= step_initial <= step_max and step_spread > 1")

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


def _compile(f, jac):
    """Return the solver's numba functions for the model ``f``, ``jac`` (closures: numba inlines them)."""

    @nb.njit(cache=False, fastmath=False)
    def forward(x0, U, p, h, X, XT, k1, k2):
        """Heun's method on the grid: X[k+1] from X[k], U[k], U[k+1]; XT holds the predictors."""
        n, nx = U.shape[0], x0.shape[0]
        X[0, :] = x0
        for k in range(n - 1):
            f(X[k], U[k], p, k1)
            for i in range(nx):
                XT[k, i] = X[k, i] + h * k1[i]
            f(XT[k], U[k + 1], p, k2)
            for i in range(nx):
                X[k + 1, i] = X[k, i] + 0.5 * h * (k1[i] + k2[i])

    @nb.njit(cache=False)
    def cost(X, U, Xd, Ud, Q, R, P, h):
        """Trapezoid rule of the quadratic integrand (eq. 4.8) plus the terminal cost."""
        n, nx, nu = U.shape[0], X.shape[1], U.shape[1]
        total = 0.0
        for k in range(n):
            lk = 0.0
            for i in range(nx):
                di = X[k, i] - Xd[k, i]
                for j in range(nx):
                    lk += di * Q[i, j] * (X[k, j] - Xd[k, j])
            for i in range(nu):
                di = U[k, i] - Ud[k, i]
                for j in range(nu):
                    lk += di * R[i, j] * (U[k, j] - Ud[k, j])
            w = 0.5 if (k == 0 or k == n - 1) else 1.0
            total += h * w * lk
        for i in range(nx):
            di = X[n - 1, i] - Xd[n - 1, i]
            for j in range(nx):
                total += di * P[i, j] * (X[n - 1, j] - Xd[n - 1, j])
        return total

    @nb.njit(cache=False)
    def gradient(X, XT, U, p, Xd, Ud, Q, R, P, h, G, lam, A, B, v, m):
        """Exact gradient dJ/dU of the discretised cost by the adjoint of Heun's step (backward costates)."""
        n, nx, nu = U.shape[0], X.shape[1], U.shape[1]
        for k in range(n):                       # the integrand's own term, h w_k l_u
            w = 0.5 if (k == 0 or k == n - 1) else 1.0
            for i in range(nu):
                s = 0.0
                for j in range(nu):
                    s += 2.0 * R[i, j] * (U[k, j] - Ud[k, j])
                G[k, i] = h * w * s
        for i in range(nx):                      # lambda_N = V_x + h w_N l_x
            s = 0.0
            for j in range(nx):
                s += 2.0 * (P[i, j] + 0.5 * h * Q[i, j]) * (X[n - 1, j] - Xd[n - 1, j])
            lam[i] = s
        for k in range(n - 2, -1, -1):
            # predictor stage: m = A2^T lambda_{k+1}; U[k+1] gets (h/2) B2^T lambda_{k+1}
            jac(XT[k], U[k + 1], p, A, B)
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
            # corrector stage at X[k]: U[k] gets (h/2) B1^T v; lambda_k = h w l_x + lambda + (h/2)(m + A1^T v)
            jac(X[k], U[k], p, A, B)
            for i in range(nu):
                s = 0.0
                for j in range(nx):
                    s += B[j, i] * v[j]
                G[k, i] += 0.5 * h * s
            w = 0.5 if k == 0 else 1.0
            for i in range(nx):
                s = 0.0
                for j in range(nx):
                    s += A[j, i] * v[j]
                lx = 0.0
                for j in range(nx):
                    lx += 2.0 * Q[i, j] * (X[k, j] - Xd[k, j])
                m[i] = lam[i] + 0.5 * h * (m[i] + s) + h * w * lx
            for i in range(nx):
                lam[i] = m[i]

    @nb.njit(cache=False)
    def trial(U, S, alpha, umin, umax, Ut):
        """Ut = projection of U + alpha S onto the input box (eq. 4.11)."""
        n, nu = U.shape
        for k in range(n):
            for i in range(nu):
                value = U[k, i] + alpha * S[k, i]
                if value < umin[i]:
                    value = umin[i]
                elif value > umax[i]:
                    value = umax[i]
                Ut[k, i] = value

    @nb.njit(cache=False)
    def solve(x0, U, p, Xd, Ud, Q, R, P, h, umin, umax, max_iter, adaptive, step, ls, tol,
              X, XT, Xt, XTt, Ut, G, Gprev, Uprev, S, work, A, B):
        """Run up to ``max_iter`` projected-gradient iterations on U in place.

        ``step`` (length 1) carries the line search's step size from call to call; ``ls`` holds
        (step_min, step_max, spread). Returns (cost, iterations, converged).
        """
        n, nu = U.shape
        k1, k2, lam, v, m = work[0], work[1], work[2], work[3], work[4]
        step_min, step_max, spread = ls[0], ls[1], ls[2]
        forward(x0, U, p, h, X, XT, k1, k2)
        J = cost(X, U, Xd, Ud, Q, R, P, h)
        converged = False
        it = 0
        while it < max_iter:
            it += 1
            gradient(X, XT, U, p, Xd, Ud, Q, R, P, h, G, lam, A, B, v, m)
            for k in range(n):
                for i in range(nu):
                    S[k, i] = -G[k, i] / h       # -H_u: the continuous gradient's scale
            alpha = step[0]
            if adaptive:
                # three trial steps alpha/spread, alpha, alpha*spread; vertex of the parabola in alpha
                a1, a2, a3 = alpha / spread, alpha, alpha * spread
                trial(U, S, a1, umin, umax, Ut)
                forward(x0, Ut, p, h, Xt, XTt, k1, k2)
                J1 = cost(Xt, Ut, Xd, Ud, Q, R, P, h)
                trial(U, S, a2, umin, umax, Ut)
                forward(x0, Ut, p, h, Xt, XTt, k1, k2)
                J2 = cost(Xt, Ut, Xd, Ud, Q, R, P, h)
                trial(U, S, a3, umin, umax, Ut)
                forward(x0, Ut, p, h, Xt, XTt, k1, k2)
                J3 = cost(Xt, Ut, Xd, Ud, Q, R, P, h)
                den = (a1 - a2) * (a1 - a3) * (a2 - a3)
                ca = (a3 * (J2 - J1) + a2 * (J1 - J3) + a1 * (J3 - J2)) / den
                cb = (a3 * a3 * (J1 - J2) + a2 * a2 * (J3 - J1) + a1 * a1 * (J2 - J3)) / den
                if ca > 0.0:
                    alpha = -cb / (2.0 * ca)
                    alpha = min(max(alpha, a1), a3)
                elif J1 <= J2 and J1 <= J3:
                    alpha = a1
                elif J2 <= J3:
                    alpha = a2
                else:
                    alpha = a3
            else:
                # Barzilai-Borwein from the last iteration of this solve (or the carried step)
                if it > 1:
                    num = 0.0
                    den2 = 0.0
                    for k in range(n):
                        for i in range(nu):
                            du = U[k, i] - Uprev[k, i]
                            dg = S[k, i] - Gprev[k, i]
                            num -= du * dg
                            den2 += dg * dg
                    if num > 0.0 and den2 > 0.0:
                        alpha = num / den2
                for k in range(n):
                    for i in range(nu):
                        Uprev[k, i] = U[k, i]
                        Gprev[k, i] = S[k, i]
            alpha = min(max(alpha, step_min), step_max)
            trial(U, S, alpha, umin, umax, Ut)
            forward(x0, Ut, p, h, Xt, XTt, k1, k2)
            Jn = cost(Xt, Ut, Xd, Ud, Q, R, P, h)
            if adaptive and Jn > J:
                # no descent along the projected arc at this step: keep U, try smaller steps next time
                step[0] = max(alpha / (spread * spread), step_min)
                continue
            step[0] = alpha
            for k in range(n):
                for i in range(nu):
                    U[k, i] = Ut[k, i]
            X[:, :] = Xt
            XT[:, :] = XTt
            change = abs(J - Jn)
            J = Jn
            if change <= tol * max(1.0, abs(J)):
                converged = True
                break
        return J, it, converged

    return forward, cost, gradient, solve


_COMPILED: dict = {}


def compiled(model: OcpModel):
    """Return (and cache per process) the solver functions compiled for ``model``."""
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
        Weights of eq. 4.8 (nx x nx, nu x nu, nx x nx), positive semi-definite.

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

    def __post_init__(self):
        m, n = self.model, self.options.n_grid
        self.u_min = np.ascontiguousarray(self.u_min, dtype=float).reshape(m.nu)
        self.u_max = np.ascontiguousarray(self.u_max, dtype=float).reshape(m.nu)
        if np.any(self.u_min > self.u_max):
            raise ValueError("u_min must not exceed u_max")
        self.Q = _weight(self.Q, m.nx, "Q")
        self.R = _weight(self.R, m.nu, "R")
        self.P = _weight(self.P, m.nx, "P")
        self._fns = compiled(m)
        self.U = np.zeros((n, m.nu))
        self.X = np.zeros((n, m.nx))
        self._XT = np.zeros((n - 1, m.nx))
        self._Xt, self._XTt = np.zeros((n, m.nx)), np.zeros((n - 1, m.nx))
        self._Ut, self._G, self._Gprev, self._Uprev, self._S = (np.zeros((n, m.nu)) for _ in range(5))
        self._work = np.zeros((5, m.nx))
        self._Xd, self._Ud = np.zeros((n, m.nx)), np.zeros((n, m.nu))
        self._A, self._B = np.zeros((m.nx, m.nx)), np.zeros((m.nx, m.nu))
        self._step = np.array([self.options.step_initial])
        o = self.options
        self._ls = np.array([o.step_min, o.step_max, o.step_spread])
        self._grid_t = np.arange(n) * o.h_s
        self.reset()

    def reset(self, u: np.ndarray | float | None = None) -> None:
        """Set the input trajectory to ``u`` (default: the lower bound) and the step size to its initial value."""
        start = self.u_min if u is None else np.broadcast_to(np.asarray(u, dtype=float), (self.model.nu,))
        self.U[:] = np.clip(start, self.u_min, self.u_max)
        self._step[0] = self.options.step_initial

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
        o = self.options
        Xd, Ud = self._Xd, self._Ud
        Xd[:] = x_des                      # broadcast into preallocated buffers: no allocation per sample
        Ud[:] = u_des
        iters = o.max_iterations if max_iterations is None else int(max_iterations)
        J, it, conv = self._fns[3](
            np.ascontiguousarray(x0, dtype=float), self.U, p, Xd, Ud, self.Q, self.R, self.P, o.h_s,
            self.u_min, self.u_max, iters, o.line_search == ADAPTIVE, self._step, self._ls, o.tolerance,
            self.X, self._XT, self._Xt, self._XTt, self._Ut, self._G, self._Gprev, self._Uprev, self._S,
            self._work, self._A, self._B)
        return SolveStats(float(J), int(it), bool(conv))

    def shift(self, dt_s: float) -> None:
        """Move the warm start forward by ``dt_s`` (the last input is held at the end)."""
        if abs(dt_s - self.options.h_s) < 1e-12:      # the usual case: one grid step
            self.U[:-1] = self.U[1:]
            return
        t = self._grid_t
        for i in range(self.model.nu):
            self.U[:, i] = np.interp(t + dt_s, t, self.U[:, i])

    # -- for tests and `controller show` --------------------------------------------------------
    def cost(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray, x_des, u_des) -> float:
        """Return the discretised cost of input trajectory ``U`` from ``x0`` (does not touch the warm start)."""
        o, m = self.options, self.model
        n = o.n_grid
        X, XT = np.zeros((n, m.nx)), np.zeros((n - 1, m.nx))
        U = np.ascontiguousarray(U, dtype=float).reshape(n, m.nu)
        self._fns[0](np.ascontiguousarray(x0, dtype=float), U, p, o.h_s, X, XT, np.zeros(m.nx), np.zeros(m.nx))
        Xd = np.ascontiguousarray(np.broadcast_to(x_des, (n, m.nx)), dtype=float)
        Ud = np.ascontiguousarray(np.broadcast_to(u_des, (n, m.nu)), dtype=float)
        return float(self._fns[1](X, U, Xd, Ud, self.Q, self.R, self.P, o.h_s))

    def gradient(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray, x_des, u_des) -> np.ndarray:
        """Return the exact gradient dJ/dU (n_grid x nu) of :meth:`cost` at ``U``."""
        o, m = self.options, self.model
        n = o.n_grid
        X, XT = np.zeros((n, m.nx)), np.zeros((n - 1, m.nx))
        U = np.ascontiguousarray(U, dtype=float).reshape(n, m.nu)
        self._fns[0](np.ascontiguousarray(x0, dtype=float), U, p, o.h_s, X, XT, np.zeros(m.nx), np.zeros(m.nx))
        Xd = np.ascontiguousarray(np.broadcast_to(x_des, (n, m.nx)), dtype=float)
        Ud = np.ascontiguousarray(np.broadcast_to(u_des, (n, m.nu)), dtype=float)
        G = np.zeros((n, m.nu))
        self._fns[2](X, XT, U, p, Xd, Ud, self.Q, self.R, self.P, o.h_s, G, np.zeros(m.nx),
                     np.zeros((m.nx, m.nx)), np.zeros((m.nx, m.nu)), np.zeros(m.nx), np.zeros(m.nx))
        return G


def _weight(W, n: int, name: str) -> np.ndarray:
    W = np.atleast_2d(np.asarray(W, dtype=float))
    if W.shape != (n, n):
        raise ValueError(f"{name} must be {n} x {n}, got {W.shape}")
    if not np.allclose(W, W.T) or np.linalg.eigvalsh(W).min() < -1e-12:
        raise ValueError(f"{name} must be symmetric positive semi-definite")
    return np.ascontiguousarray(W)
