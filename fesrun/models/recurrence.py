"""Vectorised solution of the first-order linear recurrences that exact ODE discretisations give."""

from __future__ import annotations

import numpy as np

_MAX_LOG_GROWTH = 600.0   # keep exp(-L) below e^600 (doubles reach e^709): fewer, longer chunks
_WINDOW = 8192            # look ahead this far for a chunk's end, so that the work stays linear


def solve_linear_recurrence(log_decay: np.ndarray, forcing: np.ndarray, x0: float) -> tuple[np.ndarray, float]:
    r"""Return :math:`x_k` for :math:`x_{k+1} = e^{g_k} x_k + b_k`, :math:`x_0` given, and the final state.

    Written as :math:`x_k = e^{L_k}(x_0 + \sum_{j<k} b_j e^{-L_{j+1}})` with
    :math:`L_k = \sum_{j<k} g_j`, and evaluated in chunks short enough that :math:`e^{-L}`
    stays representable. All terms are non-negative for the models here, so rounding errors stay
    relative to the state.

    Parameters
    ----------
    log_decay : ndarray, shape (n,)
        :math:`g_k \le 0`.
    forcing : ndarray, shape (n,)
        :math:`b_k`.
    x0 : float
        State at k = 0.

    Returns
    -------
    x : ndarray, shape (n,)
        State at k = 0 .. n-1.
    x_end : float
        State at k = n.
    """
    g = np.maximum(np.asarray(log_decay, dtype=float), -_MAX_LOG_GROWTH)
    b = np.asarray(forcing, dtype=float)
    n = g.size
    x = np.empty(n)
    x_k = float(x0)
    start = 0
    while start < n:
        growth = -np.cumsum(g[start:start + _WINDOW])
        stop = start + int(np.searchsorted(growth, _MAX_LOG_GROWTH, side="right"))
        stop = min(n, max(stop, start + 1))
        L = np.concatenate(([0.0], np.cumsum(g[start:stop])))
        S = np.concatenate(([0.0], np.cumsum(b[start:stop] * np.exp(-L[1:]))))
        seg = np.exp(L) * (x_k + S)
        x[start:stop] = seg[:-1]
        x_k = float(seg[-1])
        start = stop
    return x, x_k
