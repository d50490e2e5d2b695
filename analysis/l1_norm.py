"""The L1 norm of a stable continuous-time LTI system, with a certified bracket, and the
LTI pieces of the L1 design condition (the reference system G of one DOF, the smallest
filter bandwidth, the time-delay margin)
(docs/l1-analysis.md; after Rutland & Lane 1995, Systems & Control Letters 26(3):211-221).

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
* h is halved until the relative gap ``(upper - lower) / upper`` is below ``rtol``;
* structurally independent parts of a MIMO system (e.g. one loop per DOF) are bracketed
  separately, each on its own time scale.
"""

from __future__ import annotations

import math

import control
import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov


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
    blk = 256                                   # E^1..E^blk, then one product per block
    powers = np.empty((blk, n, n))
    powers[0] = E
    for j in range(1, blk):
        powers[j] = E @ powers[j - 1]
    for k0 in range(0, K, blk):
        cnt = min(blk, K - k0)
        X[k0 + 1:k0 + 1 + cnt] = powers[:cnt] @ X[k0]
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
    lo_all, up_all = np.zeros_like(absD), np.zeros_like(absD)
    for states, ins, outs in _decoupled_parts(A, B, C):
        lo, up = _refined(A[np.ix_(states, states)], B[np.ix_(states, ins)],
                          C[np.ix_(outs, states)], absD[np.ix_(outs, ins)], rtol, max_points)
        lo_all[np.ix_(outs, ins)] = lo
        up_all[np.ix_(outs, ins)] = up
    lower = float((lo_all + absD).sum(axis=1).max())
    upper = float((up_all + absD).sum(axis=1).max())
    return 0.5 * (lower + upper), lower, upper


def _decoupled_parts(A, B, C):
    """Independent subsystems: the connected components of the graph whose nodes are the
    states and whose edges are the nonzeros of A (either direction); each with the inputs
    that drive its states and the outputs that read them. Exact (structural zeros only):
    g_ij = 0 for an input and an output of different parts. A block-diagonal MIMO design
    (one loop per DOF) then costs one small problem per DOF instead of one large one."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components
    n = A.shape[0]
    if n == 0:
        return []
    adj = csr_matrix((np.abs(A) + np.abs(A).T) > 0)
    count, label = connected_components(adj, directed=False)
    parts = []
    for c in range(count):
        states = np.flatnonzero(label == c)
        ins = np.flatnonzero(np.any(B[states] != 0, axis=0))
        outs = np.flatnonzero(np.any(C[:, states] != 0, axis=1))
        if ins.size and outs.size:
            parts.append((states, ins, outs))
    return parts


def _refined(A, B, C, absD, rtol, max_points):
    """Per-pair brackets of one part, the grid halved until its rows' gap <= rtol."""
    margin = -np.max(np.linalg.eigvals(A).real)
    T = 40.0 / margin                                   # e^{-40}: the tail is negligible
    fastest = np.max(np.abs(np.linalg.eigvals(A)))
    h = min(T / 64, 0.5 / fastest)
    while True:
        lo, up = _brackets(A, B, C, h, T)
        rows_lo = (lo + absD).sum(axis=1)
        rows_up = (up + absD).sum(axis=1)
        gap = float(np.max((rows_up - rows_lo) / np.maximum(rows_up, 1e-300)))
        if gap <= rtol:
            return lo, up
        if T / h > max_points:
            raise RuntimeError(f"l1_norm: gap {gap:.2e} after {int(T / h)} points; raise "
                               "max_points")
        h *= 0.5


# ---- the L1 design check (docs/l1-analysis.md) ---------------------------------------------
def error_dynamics(kp: float, kd: float):
    """H(s) = (sI - A_m)^-1 b, A_m = [[0, 1], [-kp, -kd]], b = [0, 1]: outputs e, e_dot."""
    Am = np.array([[0.0, 1.0], [-kp, -kd]])
    return control.ss(Am, np.array([[0.0], [1.0]]), np.eye(2), np.zeros((2, 1)))


def lowpass(bandwidth: float):
    """C(s) = w / (s + w)."""
    return control.tf([bandwidth], [1.0, bandwidth])


def design_G(kp: float, kd: float, bandwidth: float):
    """G(s) = H(s) (I - C(s)) of one DOF (docs/l1-analysis.md; the thesis's eq. 6.44
    corrected to H(s)(I - C(s)): docs/thesis.md, errata)."""
    return error_dynamics(kp, kd) * (1 - lowpass(bandwidth))


def condition(kp, kd, bandwidth, L) -> tuple[float, float]:
    """(lambda_upper, lambda_lower) = L ||G||_L1 with certified bounds, for per-DOF gains
    (vectors or scalars): the worst DOF counts."""
    kp, kd = np.atleast_1d(kp), np.atleast_1d(kd)
    lo = up = 0.0
    for p, d in zip(np.broadcast_to(kp, kp.shape), np.broadcast_to(kd, kp.shape)):
        _, l, u = l1_norm(design_G(float(p), float(d), bandwidth))
        lo, up = max(lo, l), max(up, u)
    return L * up, L * lo


def min_bandwidth(G_of_bandwidth, L: float, lo: float = 1e-2, hi: float = 1e4,
                  points: int = 60, rtol: float = 1e-3) -> float:
    """Smallest filter bandwidth w with L ||G_w||_L1 < 1, certified with the upper bound:
    scan a log grid, then bisect in the first bracket where the condition starts to hold.
    ``G_of_bandwidth(w)`` returns the system G for bandwidth w."""
    def holds(w):
        return L * l1_norm(G_of_bandwidth(w))[2] < 1.0

    grid = np.logspace(math.log10(lo), math.log10(hi), points)
    prev = None
    for w in grid:
        if holds(w):
            break
        prev = w
    else:
        raise ValueError(f"min_bandwidth: the L1 condition does not hold for any bandwidth "
                         f"up to {hi:g} rad/s with L = {L:g}")
    if prev is None:
        return float(w)
    a, b = prev, w
    while (b - a) > rtol * b:
        mid = math.sqrt(a * b)
        if holds(mid):
            b = mid
        else:
            a = mid
    return float(b)


def time_delay_margin(kp: float, kd: float, k: float, theta_bound: float,
                      omega_bounds=(0.5, 2.0)) -> float:
    """Time-delay margin of the L1 loop [Cao & Hovakimyan, IEEE TAC 2010]: the loop at the
    plant input ``L_o(s) = (C / (1 - C)) (1 + theta^T Hbar(s))``, ``C = w k / (s + w k)`` (so
    C/(1-C) = w k / s), ``Hbar = (sI - A_m - b theta^T)^-1 b``; margin = min over the
    corners of the theta box and the omega bounds of (phase margin / crossover frequency).
    0 when the loop has no positive phase margin at some corner (no delay is tolerated)."""
    Am = np.array([[0.0, 1.0], [-kp, -kd]])
    b = np.array([[0.0], [1.0]])
    best = math.inf
    for t1 in (-theta_bound, theta_bound):
        for t2 in (-theta_bound, theta_bound):
            theta = np.array([[t1, t2]])
            Hbar = control.ss(Am + b @ theta, b, theta, np.zeros((1, 1)))
            for w in omega_bounds:
                Lo = control.tf([w * k], [1.0, 0.0]) * (1 + Hbar)
                gm, pm, wcg, wcp = control.margin(Lo)
                if not (np.isfinite(pm) and np.isfinite(wcp) and wcp > 0):
                    continue
                best = min(best, math.radians(pm) / wcp)
    return max(best, 0.0)
