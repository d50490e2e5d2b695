"""The L1 norm of a stable continuous-time LTI system, with a certified bracket
(spec/CONTROL.md §4; after Rutland & Lane 1995, Systems & Control Letters 26(3):211-221).

For ``G(s) = C (sI - A)^-1 B + D`` the (induced infinity-to-infinity) L1 norm is
``max_i sum_j (int_0^inf |g_ij(t)| dt + |d_ij|)`` with ``g(t) = C e^{At} B``.
python-control has no L1 norm (``system_norm(G, 1)`` is not supported) and its impulse
response drops the ``D delta(t)`` term, so it is computed here:

* the states ``x_k = e^{A t_k} b_j`` are exact on a uniform grid t_k = k h on [0, T];
* lower bound: ``sum_k |int_{t_k}^{t_k+1} g| + |int_T^inf g|``, each integral exact
  (``c A^-1 (x_{k+1} - x_k)``, tail ``-c A^-1 x_T``);
* upper bound: Cauchy-Schwarz per interval, ``int |g| <= sqrt(h x_k^T W(h) x_k)`` with
  ``W(h) = int_0^h e^{A^T s} c^T c e^{A s} ds`` (Van Loan), and a Lyapunov tail bound
  ``int_T^inf |g| <= sqrt(x_T^T W_a x_T / a)``, ``(A + a/2 I)^T W_a + W_a (A + a/2 I) =
  -c^T c``, a = the stability margin;
* h is halved until the relative gap ``(upper - lower) / upper`` is below ``rtol``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

import control


def _as_state_space(sys):
    try:
        ss = control.ss(sys)
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"l1_norm: {sys!r} is not an LTI system python-control can convert "
                         f"to state space ({exc})") from None
    if ss.dt not in (0, None):
        raise ValueError(f"l1_norm: the system is discrete-time (dt = {ss.dt}); only "
                         "continuous-time systems are supported")
    A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (ss.A, ss.B, ss.C, ss.D))
    if A.size and np.max(np.linalg.eigvals(A).real) >= 0:
        raise ValueError(f"l1_norm: the system is not stable (eigenvalue real parts up to "
                         f"{np.max(np.linalg.eigvals(A).real):.3g} >= 0); the L1 norm is "
                         "infinite")
    return A, B, C, D


def _brackets(A, B, C, h, T):
    """Lower and upper bounds of int_0^inf |g_ij| for every (i, j), grid step h on [0, T]."""
    n = A.shape[0]
    K = int(math.ceil(T / h))
    E = expm(A * h)
    Ainv = np.linalg.inv(A)
    margin = -np.max(np.linalg.eigvals(A).real)
    a = margin                                  # weight e^{a t} with a < 2 * margin
    p, m = C.shape[0], B.shape[1]
    lower, upper = np.zeros((p, m)), np.zeros((p, m))
    # states of every input at every grid point: X[k] = e^{A t_k} B, (K+1, n, m)
    X = np.empty((K + 1, n, m))
    X[0] = B
    for k in range(K):
        X[k + 1] = E @ X[k]
    for i in range(p):
        c = C[i:i + 1, :]
        # Van Loan: W(h) = int_0^h e^{A^T s} c^T c e^{A s} ds
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n], M[:n, n:], M[n:, n:] = -A.T, c.T @ c, A
        F = expm(M * h)
        W = F[n:, n:].T @ F[:n, n:]
        W = 0.5 * (W + W.T)
        Wa = solve_continuous_lyapunov((A + 0.5 * a * np.eye(n)).T, -(c.T @ c))
        cA = c @ Ainv
        for j in range(m):
            xs = X[:, :, j]                                         # (K+1, n)
            seg = (cA @ (xs[1:] - xs[:-1]).T).ravel()              # exact interval integrals
            tail = float(-(cA @ xs[-1])[0])
            lower[i, j] = np.abs(seg).sum() + abs(tail)
            quad = np.einsum("ki,ij,kj->k", xs[:-1], W, xs[:-1])
            tail_up = math.sqrt(max(float(xs[-1] @ Wa @ xs[-1]), 0.0) / a)
            upper[i, j] = np.sqrt(np.maximum(h * quad, 0.0)).sum() + tail_up
    return lower, upper


def l1_norm(sys, rtol: float = 1e-4, max_points: int = 2_000_000):
    """L1 norm of a stable continuous-time system (SISO or MIMO, with feedthrough).

    Returns
    -------
    (estimate, lower, upper): certified ``lower <= ||G||_L1 <= upper`` with
    ``(upper - lower) / upper <= rtol``; ``estimate`` is the midpoint.
    Raises ``ValueError`` for discrete-time or unstable systems.
    """
    if not (0 < rtol < 1):
        raise ValueError(f"rtol = {rtol!r} is not allowed: 0 < rtol < 1")
    A, B, C, D = _as_state_space(sys)
    absD = np.abs(D)
    if A.size == 0:                                     # static gain
        v = float(absD.sum(axis=1).max())
        return v, v, v
    margin = -np.max(np.linalg.eigvals(A).real)
    T = 40.0 / margin                                   # e^{-40}: the tail is negligible
    fastest = np.max(np.abs(np.linalg.eigvals(A)))
    h = min(T / 64, 0.5 / fastest)
    while True:
        lo, up = _brackets(A, B, C, h, T)
        lower = float((lo + absD).sum(axis=1).max())
        upper = float((up + absD).sum(axis=1).max())
        if (upper - lower) <= rtol * upper or T / h > max_points:
            break
        h *= 0.5
    if (upper - lower) > rtol * upper:
        raise RuntimeError(f"l1_norm: gap {(upper - lower) / upper:.2e} after "
                           f"{int(T / h)} points; raise max_points")
    return 0.5 * (lower + upper), lower, upper
