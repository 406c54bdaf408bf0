"""The gradient-projection solver's numba kernels: a template, loaded once per model by :mod:`.gradproj`.

Each model gets its own copy of this module with ``f``, ``jac`` and the dimensions ``NX``, ``NU``
bound, so numba inlines the model into the loops and unrolls the loops over states and inputs. The
copy is a file whose name carries a hash of this file, ``gradproj.py`` and the model's sources, so
numba caches it on disk (it cannot cache closures) and any change compiles afresh; where no file
can be written, this file is loaded under a fresh name and compiled in memory. The problem and the
algorithm are described in :mod:`.gradproj` (eq. 4.7-4.11, section 4.2.2).

``prob`` = (p, Xd, Ud, Q, R, P) is the problem data. Xd and Ud have one row (a constant target)
or one row per grid point. Loops, not slice assignments: numba compiles those slowly, and calls
between kernels are not inlined, so each kernel is a whole pass over the trajectory.
"""

import numba as nb

from fesrun.control.gradproj import (_ADAPTIVE, _EXPLICIT, _H, _MODE, _SPREAD, _STEP, _STEP_LATER, _STEP_MAX,
                                     _STEP_MIN, _TOL)

# The model this copy is for: f(x, u, p, dx) writes dx/dt into dx; jac(x, u, p, A, B) writes df/dx
# into A (NX x NX) and df/du into B (NX x NU); CACHE is True for a copy on disk. Handed over by
# gradproj._load_kernels in the module's spec.
if __spec__ is None or __spec__.loader_state is None:
    raise ImportError("a template: fesrun.control.gradproj.compiled() loads it per model; it is not imported")
f, jac, NX, NU, CACHE = __spec__.loader_state


@nb.njit(cache=CACHE)
def forward(x0, U, p, h, X, XT, k1, k2):
    """Heun's method on the grid: X[k+1] from X[k], U[k], U[k+1]; XT holds the predictors."""
    for i in range(NX):
        X[0, i] = x0[i]
    for k in range(U.shape[0] - 1):
        f(X[k], U[k], p, k1)
        for i in range(NX):
            XT[k, i] = X[k, i] + h * k1[i]
        f(XT[k], U[k + 1], p, k2)
        for i in range(NX):
            X[k + 1, i] = X[k, i] + 0.5 * h * (k1[i] + k2[i])


@nb.njit(cache=CACHE)
def cost_of(X, U, prob, h):
    """The discretised cost of eq. 4.8: trapezoid rule of the integrand plus the terminal cost."""
    Xd, Ud, Q, R, P = prob[1], prob[2], prob[3], prob[4], prob[5]
    n = U.shape[0]
    rx = 1 if Xd.shape[0] > 1 else 0             # a one-row target is constant
    ru = 1 if Ud.shape[0] > 1 else 0
    total = 0.0
    for k in range(n):
        lk = 0.0
        for i in range(NX):
            di = X[k, i] - Xd[k * rx, i]
            for j in range(NX):
                lk += di * Q[i, j] * (X[k, j] - Xd[k * rx, j])
        for i in range(NU):
            di = U[k, i] - Ud[k * ru, i]
            for j in range(NU):
                lk += di * R[i, j] * (U[k, j] - Ud[k * ru, j])
        total += (0.5 if (k == 0 or k == n - 1) else 1.0) * h * lk
    for i in range(NX):
        di = X[n - 1, i] - Xd[(n - 1) * rx, i]
        for j in range(NX):
            total += di * P[i, j] * (X[n - 1, j] - Xd[(n - 1) * rx, j])
    return total


@nb.njit(cache=CACHE)
def gradient_into(X, XT, U, prob, h, G, lam, v, m, A, B):
    """G = dJ/dU of the discretised cost at U (its states X, XT): the adjoint of Heun's step, backward.

    G starts as the integrand's own term h w_k l_u, lam as lambda_N = V_x + h w_N l_x. With A1, B1
    the Jacobians at (x_k, u_k) and A2, B2 at the predictor (x~_k, u_{k+1}): m = A2^T lam_{k+1},
    v = lam_{k+1} + h m; u_{k+1} gets (h/2) B2^T lam_{k+1}, u_k gets (h/2) B1^T v, and
    lam_k = h w_k l_x + lam_{k+1} + (h/2)(m + A1^T v).
    """
    p, Xd, Ud, Q, R, P = prob
    n = U.shape[0]
    rx = 1 if Xd.shape[0] > 1 else 0
    ru = 1 if Ud.shape[0] > 1 else 0
    for k in range(n):
        w = 0.5 if (k == 0 or k == n - 1) else 1.0
        for i in range(NU):
            s = 0.0
            for j in range(NU):
                s += 2.0 * R[i, j] * (U[k, j] - Ud[k * ru, j])
            G[k, i] = h * w * s
    for i in range(NX):
        s = 0.0
        for j in range(NX):
            s += 2.0 * (P[i, j] + 0.5 * h * Q[i, j]) * (X[n - 1, j] - Xd[(n - 1) * rx, j])
        lam[i] = s
    for k in range(n - 2, -1, -1):
        jac(XT[k], U[k + 1], p, A, B)            # predictor stage
        for i in range(NX):
            s = 0.0
            for j in range(NX):
                s += A[j, i] * lam[j]
            m[i] = s
        for i in range(NU):
            s = 0.0
            for j in range(NX):
                s += B[j, i] * lam[j]
            G[k + 1, i] += 0.5 * h * s
        for i in range(NX):
            v[i] = lam[i] + h * m[i]
        jac(X[k], U[k], p, A, B)                 # corrector stage at x_k
        for i in range(NU):
            s = 0.0
            for j in range(NX):
                s += B[j, i] * v[j]
            G[k, i] += 0.5 * h * s
        w = 0.5 if k == 0 else 1.0
        for i in range(NX):
            s = 0.0
            lx = 0.0
            for j in range(NX):
                s += A[j, i] * v[j]
                lx += 2.0 * Q[i, j] * (X[k, j] - Xd[k * rx, j])
            m[i] = lam[i] + 0.5 * h * (m[i] + s) + h * w * lx
        for i in range(NX):
            lam[i] = m[i]


@nb.njit(cache=CACHE)
def trial(alpha, x0, U, S, prob, h, umin, umax, Ut, Xt, XTt, k1, k2):
    """Ut = psi(U + alpha S), the projection onto the input box (eq. 4.11); integrate it, return its cost."""
    for k in range(U.shape[0]):
        for i in range(NU):
            Ut[k, i] = min(max(U[k, i] + alpha * S[k, i], umin[i]), umax[i])
    forward(x0, Ut, prob[0], h, Xt, XTt, k1, k2)
    return cost_of(Xt, Ut, prob, h)


@nb.njit(cache=CACHE)
def slope(U, S, G, umin, umax):
    """The cost's derivative along the projected arc psi(U + a S) at a = 0+: the sum of G * S where S moves U.

    Where an input sits on a bound that S pushes it past, the arc doesn't move it: that part of S
    counts nothing. With S = -G / h it is never positive (a descent direction).
    """
    total = 0.0
    for k in range(U.shape[0]):
        for i in range(NU):
            s = S[k, i]
            if (s < 0.0 and U[k, i] <= umin[i]) or (s > 0.0 and U[k, i] >= umax[i]):
                continue
            total += G[k, i] * s
    return total


@nb.njit(cache=CACHE)
def adaptive_step(alpha, J0, g0, x0, U, S, prob, h, umin, umax, opts, Xs, XTs, Us, k1, k2):
    """Adaptive line search: try the carried step, and move to the vertex of the parabola it makes.

    ``J0`` is the cost at step 0 and ``g0`` its slope along the projected arc (:func:`slope`: the
    exact gradient's, no integration). One trial at the carried step ``alpha`` (slot 0) gives the
    parabola :math:`J(a) = J_0 + g_0 a + c a^2`; its vertex is kept within
    [alpha / spread, alpha * spread] and [step_min, step_max] (alpha * spread where the parabola
    has no minimum). A vertex within a tenth of ``alpha`` is taken as the trial (its trajectory
    is at hand); a farther one is integrated into slot 3 and taken unless it is worse than the
    trial. The step carried on is the vertex.

    Returns (the step to carry on, the cost of the step taken, the slot holding its trajectory).
    """
    spread = opts[_SPREAD]
    J1 = trial(alpha, x0, U, S, prob, h, umin, umax, Us[0], Xs[0], XTs[0], k1, k2)
    curvature = (J1 - J0 - g0 * alpha) / (alpha * alpha)
    step = min(max(-g0 / (2.0 * curvature), alpha / spread), alpha * spread) if curvature > 0.0 else alpha * spread
    step = min(max(step, opts[_STEP_MIN]), opts[_STEP_MAX])
    if abs(step - alpha) <= 0.1 * alpha:
        return step, J1, 0
    Jn = trial(step, x0, U, S, prob, h, umin, umax, Us[3], Xs[3], XTs[3], k1, k2)
    if Jn > J1:
        return alpha, J1, 0
    return step, Jn, 3


@nb.njit(cache=CACHE)
def parabola_step(a1, a2, a3, J1, J2, J3, step_min, step_max):
    """The adaptive line search's step from three trials (GRAMPC's parabolic fit).

    Returns (step, slot of the best trial, its cost): the vertex of the parabola through the three
    points, clipped to their interval and to [step_min, step_max]; the best trial's step if the
    parabola is not convex.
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


@nb.njit(cache=CACHE)
def three_point_step(alpha, x0, U, S, prob, h, umin, umax, opts, Xs, XTs, Us, k1, k2):
    """Three-point line search: J at alpha/spread, alpha, alpha*spread (slots 0-2), then the parabola's vertex.

    Returns (step, its cost, slot holding its trajectory). A vertex on a trial step reuses that
    trial's trajectory (no fourth integration); a vertex worse than the best trial (the parabola
    misled) gives way to that trial.
    """
    spread = opts[_SPREAD]
    a1, a2, a3 = alpha / spread, alpha, alpha * spread
    J1 = trial(a1, x0, U, S, prob, h, umin, umax, Us[0], Xs[0], XTs[0], k1, k2)
    J2 = trial(a2, x0, U, S, prob, h, umin, umax, Us[1], Xs[1], XTs[1], k1, k2)
    J3 = trial(a3, x0, U, S, prob, h, umin, umax, Us[2], Xs[2], XTs[2], k1, k2)
    alpha, best, J_best = parabola_step(a1, a2, a3, J1, J2, J3, opts[_STEP_MIN], opts[_STEP_MAX])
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
def bb_step(alpha, first, U, S, Uprev, Sprev):
    """Barzilai-Borwein step (BB2) from the last iteration (the carried ``alpha`` on the first); keeps U, S."""
    if not first:
        num = 0.0
        den = 0.0
        for k in range(U.shape[0]):
            for i in range(NU):
                dS = S[k, i] - Sprev[k, i]
                num -= (U[k, i] - Uprev[k, i]) * dS
                den += dS * dS
        if num > 0.0 and den > 0.0:
            alpha = num / den
    copy(U, Uprev)
    copy(S, Sprev)
    return alpha


@nb.njit(cache=CACHE)
def copy(src, dst):
    """dst[:] = src (2-D)."""
    for k in range(src.shape[0]):
        for i in range(src.shape[1]):
            dst[k, i] = src[k, i]


@nb.njit(cache=CACHE)
def views(work, n):
    """Carve the scratch arrays out of the flat workspace (``gradproj._work_size`` is its length).

    Slots 0-2 of the trial arrays hold the adaptive line search's three steps, slot 3 the chosen
    step; XTs[4] holds the predictors of the current trajectory. work[_STEP] and work[_STEP_LATER] are the
    carried steps (of a call's first iteration and of the later ones).
    """
    o = 2                                        # after the carried steps
    Xs = work[o:o + 4 * n * NX].reshape((4, n, NX))
    o += 4 * n * NX
    XTs = work[o:o + 5 * (n - 1) * NX].reshape((5, n - 1, NX))
    o += 5 * (n - 1) * NX
    Us = work[o:o + 4 * n * NU].reshape((4, n, NU))
    o += 4 * n * NU
    GS = work[o:o + 4 * n * NU].reshape((4, n, NU))      # gradient, direction, previous U and S
    o += 4 * n * NU
    vec = work[o:o + 5 * NX].reshape((5, NX))
    o += 5 * NX
    A = work[o:o + NX * NX].reshape((NX, NX))
    o += NX * NX
    B = work[o:o + NX * NU].reshape((NX, NU))
    return Xs, XTs, Us, GS, vec, A, B


@nb.njit(cache=CACHE)
def solve(x0, p, Xd, Ud, Q, R, P, umin, umax, opts, max_iter, U, X, work):
    """Run up to ``max_iter`` projected-gradient iterations (section 4.2.2) on U and its states X in place.

    ``opts`` = (h, tolerance, step_min, step_max, spread, line search: _EXPLICIT, _ADAPTIVE or _THREE_POINT).
    Returns (cost, iterations, converged).
    """
    n = U.shape[0]
    h, tol, mode = opts[_H], opts[_TOL], opts[_MODE]
    prob = (p, Xd, Ud, Q, R, P)
    Xs, XTs, Us, GS, vec, A, B = views(work, n)
    XT, G, S, Uprev, Sprev = XTs[4], GS[0], GS[1], GS[2], GS[3]
    k1, k2, lam, v, m = vec[0], vec[1], vec[2], vec[3], vec[4]
    forward(x0, U, p, h, X, XT, k1, k2)
    J = cost_of(X, U, prob, h)
    converged = False
    stale = True                                 # U moved: its gradient must be computed
    it = 0
    while it < max_iter:
        it += 1
        if stale:
            gradient_into(X, XT, U, prob, h, G, lam, v, m, A, B)
            for k in range(n):
                for i in range(NU):
                    S[k, i] = -G[k, i] / h       # -H_u: the continuous gradient's scale
        # the adaptive search carries a step for a sample's first iteration and one for the later ones:
        # the first starts from a new state, the later ones from a trajectory already improved
        slot = _STEP_LATER if mode == _ADAPTIVE and it > 1 else _STEP
        alpha = work[slot]
        if mode != _EXPLICIT:
            if mode == _ADAPTIVE:
                alpha, Jn, j = adaptive_step(alpha, J, slope(U, S, G, umin, umax), x0, U, S, prob, h, umin, umax,
                                             opts, Xs, XTs, Us, k1, k2)
            else:
                alpha, Jn, j = three_point_step(alpha, x0, U, S, prob, h, umin, umax, opts, Xs, XTs, Us, k1, k2)
            if Jn > J:
                # no descent along the projected arc at these steps: keep U, smaller steps next time
                work[slot] = max(alpha / (opts[_SPREAD] * opts[_SPREAD]), opts[_STEP_MIN])
                stale = False
                continue
        else:
            alpha = min(max(bb_step(alpha, it == 1, U, S, Uprev, Sprev), opts[_STEP_MIN]), opts[_STEP_MAX])
            j = 3
            Jn = trial(alpha, x0, U, S, prob, h, umin, umax, Us[3], Xs[3], XTs[3], k1, k2)
        work[slot] = alpha
        copy(Us[j], U)
        copy(Xs[j], X)
        copy(XTs[j], XT)
        stale = True
        change = abs(J - Jn)
        J = Jn
        if change <= tol * max(1.0, abs(J)):
            converged = True
            break
    return J, it, converged


@nb.njit(cache=CACHE)
def cost(x0, p, Xd, Ud, Q, R, P, h, U, X, XT, vec):
    """The discretised cost of U from x0 (its states go to X, XT)."""
    forward(x0, U, p, h, X, XT, vec[0], vec[1])
    return cost_of(X, U, (p, Xd, Ud, Q, R, P), h)


@nb.njit(cache=CACHE)
def gradient(x0, p, Xd, Ud, Q, R, P, h, U, G, X, XT, vec, A, B):
    """G = dJ/dU of :func:`cost` at U."""
    forward(x0, U, p, h, X, XT, vec[0], vec[1])
    gradient_into(X, XT, U, (p, Xd, Ud, Q, R, P), h, G, vec[2], vec[3], vec[4], A, B)


@nb.njit(cache=CACHE)
def shift_one(U):
    """U[k] = U[k + 1], the last input held: the warm start moved by one grid step."""
    for k in range(U.shape[0] - 1):
        for i in range(NU):
            U[k, i] = U[k + 1, i]
