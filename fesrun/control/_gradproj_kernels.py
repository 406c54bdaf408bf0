"""The solver's model-dependent kernels (a template: :func:`fesrun.control.gradproj.compiled` loads it per model).

Each model gets its own copy of this module with ``f`` and ``jac`` bound to the model's functions,
so numba inlines the model into the loops. A copy is a file named by a hash of this file,
``gradproj.py`` and the model's sources, so numba can cache it on disk (it cannot cache closures)
and a change to any of them compiles afresh; where no file can be written, this file itself is
loaded under a fresh name and compiled in memory. The model-independent pieces come from
``gradproj`` (cached there). Equation numbers: see ``gradproj``.
"""

import numba as nb

from fesrun.control.gradproj import (_ADAPTIVE, _H, _SPREAD, _STEP, _STEP_MAX, _STEP_MIN, _TOL, _bb_step, _copy,
                                     _cost, _input_gradient, _parabola_step, _project, _terminal_costate, _views)

# Bound by the loader before this module runs (annotations only: nothing is assigned here).
f: object        # f(x, u, p, dx): writes dx/dt into dx
jac: object      # jac(x, u, p, A, B): writes df/dx into A and df/du into B
CACHE: bool      # True for a copy on disk (numba caches next to it)


@nb.njit(cache=CACHE)
def forward(x0, U, p, h, X, XT, k1, k2):
    """Heun's method on the grid: X[k+1] from X[k], U[k], U[k+1]; XT holds the predictors."""
    n, nx = U.shape[0], X.shape[1]
    for i in range(nx):
        X[0, i] = x0[i]
    for k in range(n - 1):
        f(X[k], U[k], p, k1)
        for i in range(nx):
            XT[k, i] = X[k, i] + h * k1[i]
        f(XT[k], U[k + 1], p, k2)
        for i in range(nx):
            X[k + 1, i] = X[k, i] + 0.5 * h * (k1[i] + k2[i])


@nb.njit(cache=CACHE)
def costates(X, XT, U, prob, h, G, lam, v, m, A, B):
    """Add the states' part of dJ/dU to G: the adjoint of Heun's step, backward from lambda_N (in lam).

    With A1, B1 the Jacobians at (x_k, u_k) and A2, B2 at the predictor (x~_k, u_{k+1}):
    m = A2^T lam_{k+1}, v = lam_{k+1} + h m; u_{k+1} gets (h/2) B2^T lam_{k+1}, u_k gets
    (h/2) B1^T v, and lam_k = h w_k l_x + lam_{k+1} + (h/2)(m + A1^T v).
    """
    p, Xd, Q = prob[0], prob[1], prob[3]
    n, nx, nu = U.shape[0], X.shape[1], U.shape[1]
    rd = 1 if Xd.shape[0] > 1 else 0             # a one-row target is constant
    for k in range(n - 2, -1, -1):
        jac(XT[k], U[k + 1], p, A, B)            # predictor stage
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
        jac(X[k], U[k], p, A, B)                 # corrector stage at x_k
        for i in range(nu):
            s = 0.0
            for j in range(nx):
                s += B[j, i] * v[j]
            G[k, i] += 0.5 * h * s
        w = 0.5 if k == 0 else 1.0
        for i in range(nx):
            s = 0.0
            lx = 0.0
            for j in range(nx):
                s += A[j, i] * v[j]
                lx += 2.0 * Q[i, j] * (X[k, j] - Xd[k * rd, j])
            m[i] = lam[i] + 0.5 * h * (m[i] + s) + h * w * lx
        for i in range(nx):
            lam[i] = m[i]


@nb.njit(cache=CACHE)
def trial(alpha, x0, U, S, prob, h, umin, umax, Ut, Xt, XTt, k1, k2):
    """Ut = psi(U + alpha S) (eq. 4.11), its states Xt, XTt; return its cost."""
    _project(U, S, alpha, umin, umax, Ut)
    forward(x0, Ut, prob[0], h, Xt, XTt, k1, k2)
    return _cost(Xt, Ut, prob, h)


@nb.njit(cache=CACHE)
def adaptive_step(alpha, x0, U, S, prob, h, umin, umax, opts, Xs, XTs, Us, k1, k2):
    """Adaptive line search: J at alpha/spread, alpha, alpha*spread (slots 0-2), then the parabola's vertex.

    Returns (step, its cost, slot holding its trajectory). A vertex on a trial step reuses that
    trial's trajectory; a vertex worse than the best trial (the parabola misled) gives way to it.
    """
    spread = opts[_SPREAD]
    a1, a2, a3 = alpha / spread, alpha, alpha * spread
    J1 = trial(a1, x0, U, S, prob, h, umin, umax, Us[0], Xs[0], XTs[0], k1, k2)
    J2 = trial(a2, x0, U, S, prob, h, umin, umax, Us[1], Xs[1], XTs[1], k1, k2)
    J3 = trial(a3, x0, U, S, prob, h, umin, umax, Us[2], Xs[2], XTs[2], k1, k2)
    alpha, best, J_best = _parabola_step(a1, a2, a3, J1, J2, J3, opts[_STEP_MIN], opts[_STEP_MAX])
    if alpha == a1:
        return alpha, J1, 0
    if alpha == a2:
        return alpha, J2, 1
    if alpha == a3:
        return alpha, J3, 2
    Jn = trial(alpha, x0, U, S, prob, h, umin, umax, Us[3], Xs[3], XTs[3], k1, k2)
    if Jn > J_best:
        return (a1, a2, a3)[best], J_best, best
    return alpha, Jn, 3


@nb.njit(cache=CACHE)
def gradient_into(X, XT, U, prob, h, G, lam, v, m, A, B):
    """G = dJ/dU of the discretised cost at U (its states X, XT): the exact discrete adjoint."""
    _input_gradient(U, prob, h, G)
    _terminal_costate(X, prob, h, lam)
    costates(X, XT, U, prob, h, G, lam, v, m, A, B)


@nb.njit(cache=CACHE)
def solve(x0, p, Xd, Ud, Q, R, P, umin, umax, opts, max_iter, U, X, work):
    """Run up to ``max_iter`` projected-gradient iterations (section 4.2.2) on U and its states X in place.

    ``opts`` = (h, tolerance, step_min, step_max, spread, adaptive); ``work`` the workspace
    (``gradproj._views``). Returns (cost, iterations, converged).
    """
    n, nx, nu = U.shape[0], X.shape[1], U.shape[1]
    h, tol, adaptive = opts[_H], opts[_TOL], opts[_ADAPTIVE] != 0.0
    prob = (p, Xd, Ud, Q, R, P)
    Xs, XTs, Us, GS, vec, A, B = _views(work, n, nx, nu)
    XT, G, S, Uprev, Sprev = XTs[4], GS[0], GS[1], GS[2], GS[3]
    k1, k2, lam, v, m = vec[0], vec[1], vec[2], vec[3], vec[4]
    forward(x0, U, p, h, X, XT, k1, k2)
    J = _cost(X, U, prob, h)
    converged = False
    stale = True                                 # U moved: its gradient must be computed
    it = 0
    while it < max_iter:
        it += 1
        if stale:
            gradient_into(X, XT, U, prob, h, G, lam, v, m, A, B)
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
            alpha = min(max(_bb_step(alpha, it == 1, U, S, Uprev, Sprev), opts[_STEP_MIN]), opts[_STEP_MAX])
            j = 3
            Jn = trial(alpha, x0, U, S, prob, h, umin, umax, Us[3], Xs[3], XTs[3], k1, k2)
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


@nb.njit(cache=CACHE)
def cost(x0, p, Xd, Ud, Q, R, P, h, U, X, XT, vec):
    """The discretised cost of U from x0 (its states into X, XT)."""
    forward(x0, U, p, h, X, XT, vec[0], vec[1])
    return _cost(X, U, (p, Xd, Ud, Q, R, P), h)


@nb.njit(cache=CACHE)
def gradient(x0, p, Xd, Ud, Q, R, P, h, U, G, X, XT, vec, A, B):
    """G = dJ/dU of :func:`cost` at U."""
    forward(x0, U, p, h, X, XT, vec[0], vec[1])
    gradient_into(X, XT, U, (p, Xd, Ud, Q, R, P), h, G, vec[2], vec[3], vec[4], A, B)
