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
* h is halved until the relative gap ``(upper - lower) / upper`` is below ``rtol``;
* structurally independent parts of a MIMO system (e.g. one loop per DOF) are bracketed
  separately, each on its own time scale.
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


# ---- the L1 design check (CONTROL.md §4) ---------------------------------------------------
def error_dynamics(kp: float, kd: float):
    """H(s) = (sI - A_m)^-1 b, A_m = [[0, 1], [-kp, -kd]], b = [0, 1]: outputs e, e_dot."""
    Am = np.array([[0.0, 1.0], [-kp, -kd]])
    return control.ss(Am, np.array([[0.0], [1.0]]), np.eye(2), np.zeros((2, 1)))


def lowpass(bandwidth: float):
    """C(s) = w / (s + w)."""
    return control.tf([bandwidth], [1.0, bandwidth])


def design_G(kp: float, kd: float, bandwidth: float):
    """G(s) = H(s) (I - C(s)) of one DOF (CONTROL.md §4, errata 6.44: H(s)(I - C(s)))."""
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


def uncertainty(plant, nominal, eta, eta_dot) -> np.ndarray:
    """f(eta, eta_dot) = M_e^-1 (n_e_hat - n_e): the acceleration error the nominal
    inversion leaves (the part not proportional to the command; the inertia mismatch is the
    input gain omega of the L1 design)."""
    M_e, n_e = plant.earth_frame(eta, eta_dot)
    _, n_hat = nominal.earth_frame(eta, eta_dot)
    return np.linalg.solve(M_e, n_hat - n_e)


def estimate_L(plant, nominal, eta_lo, eta_hi, eta_dot_lo, eta_dot_hi, *, samples: int = 200,
               seed: int = 0, step: float = 1e-6) -> dict:
    """Lipschitz bound L of the uncertainty f over a box of states, from sampled Jacobians.

    At ``samples`` points drawn uniformly (seeded) in the box, the Jacobian of f with
    respect to x = (eta, eta_dot) is taken by central differences (relative step ``step``);
    its induced infinity norm (largest row sum, the regressor being ||x||_inf over all DOFs)
    is the local Lipschitz constant; L is the largest sample. An estimate, not a bound: the
    report says how many samples and where the maximum was.
    """
    rng = np.random.default_rng(seed)
    n = plant.ndof
    lo = np.concatenate([eta_lo, eta_dot_lo])
    hi = np.concatenate([eta_hi, eta_dot_hi])
    best, where = 0.0, None
    for _ in range(samples):
        x = rng.uniform(lo, hi)
        J = np.empty((n, 2 * n))
        for k in range(2 * n):
            dx = step * max(1.0, abs(x[k]))
            xp, xm = x.copy(), x.copy()
            xp[k] += dx
            xm[k] -= dx
            J[:, k] = (uncertainty(plant, nominal, xp[:n], xp[n:])
                       - uncertainty(plant, nominal, xm[:n], xm[n:])) / (2 * dx)
        local = float(np.abs(J).sum(axis=1).max())
        if local > best:
            best, where = local, x
    return {"L": best, "samples": samples, "seed": seed, "argmax": where,
            "method": "max over samples of the inf-norm of central-difference Jacobians "
                      "of f = M_e^-1 (n_e_hat - n_e) over the given box"}


def design_check(params, L: float) -> dict:
    """The L1-norm condition for an L1 controller's parameters (uvms.control.l1.L1Params).

    The filter bandwidth at the smallest input gain of the omega_hat set counts (omega_l k
    for the projection law; omega_c for the piecewise-constant law, whose estimate carries
    the input-gain error as part of sigma). Reports lambda = L ||G||_L1 (certified upper
    bound), the verdict, the smallest bandwidth that satisfies the condition for the worst
    DOF, and the time-delay margin (theta box +-L/2 per component, i.e. |theta|_1 <= L).
    """
    kp, kd = np.asarray(params.Kp), np.asarray(params.Kd)
    lo_w, hi_w = params.omega_bounds
    bandwidth = design_bandwidth(params)
    if params.law == "projection":
        k, omegas = params.k, (lo_w, hi_w)
    else:                       # C/(1 - C) = w_c / s: the loop of omega k = w_c, omega = 1
        k, omegas = params.omega_c, (1.0, 1.0)
    norms = [l1_norm(design_G(float(p), float(d), bandwidth)) for p, d in zip(kp, kd)]
    worst = int(np.argmax([u for _, _, u in norms]))
    lam_up, lam_lo = L * norms[worst][2], L * max(lo for _, lo, _ in norms)
    try:
        w_min = min_bandwidth(lambda w: design_G(float(kp[worst]), float(kd[worst]), w), L)
    except ValueError:
        w_min = math.inf
    tdm = time_delay_margin(float(kp[worst]), float(kd[worst]), k, 0.5 * L, omegas)
    return {"lambda": lam_up, "lambda_lower": lam_lo, "holds": lam_up < 1.0,
            "bandwidth": bandwidth, "min_bandwidth": w_min, "margin": 1.0 - lam_up,
            "time_delay_margin": tdm, "worst_dof": worst, "L": L}


# ---- the check of a scenario ---------------------------------------------------------------
#: margins added around the reference's range to make the state box of a scenario (assumed:
#: tracking errors of the order seen in the closed-loop runs): position m, angles rad,
#: joints rad; linear velocity m/s, angular and joint rates rad/s
BOX_MARGIN = {"position": 1.0, "angle": 0.2, "joint": 0.2, "velocity": 0.2, "rate": 0.2}


def scenario_box(scenario, dt: float = 0.1):
    """(eta_lo, eta_hi, eta_dot_lo, eta_dot_hi): the range of the scenario's reference over
    its duration (sampled every ``dt``) and the plant's initial state, widened by
    ``BOX_MARGIN``."""
    from uvms.components import Plant, Reference
    ref = Reference(scenario.preset)
    ref.set_parameters(scenario.instance("reference").parameters)
    ref.initialize(0.0)
    pts, vel = [], []
    for t in np.arange(0.0, scenario.duration + 0.5 * dt, dt):
        ref.time = float(t)
        ref._update_outputs()
        pts.append(ref.outputs["eta_d"].copy())
        vel.append(ref.outputs["eta_d_dot"].copy())
    plant = Plant(scenario.preset)
    plant.set_parameters(scenario.instance("plant").parameters)
    pts.append(np.asarray(plant.parameters["eta0"], dtype=float))
    pts, vel = np.array(pts), np.array(vel)
    n = pts.shape[1]
    m_eta = np.r_[[BOX_MARGIN["position"]] * 3, [BOX_MARGIN["angle"]] * 3,
                  [BOX_MARGIN["joint"]] * (n - 6)]
    m_vel = np.r_[[BOX_MARGIN["velocity"]] * 3, [BOX_MARGIN["rate"]] * (n - 3)]
    return (pts.min(0) - m_eta, pts.max(0) + m_eta, vel.min(0) - m_vel, vel.max(0) + m_vel)


def scenario_l1_params(scenario):
    """The L1Params the scenario's controller (component or FMU) would use."""
    from uvms.components import ControllerL1
    if scenario.controller_law != "l1":
        raise ValueError(f"scenario {scenario.name!r} has controller.type = "
                         f"{scenario.controller_law!r}; l1-check needs 'l1'")
    ctrl = ControllerL1(scenario.preset)
    ctrl.set_parameters(scenario.instance("controller").parameters)
    ctrl.initialize(0.0)
    return ctrl.law_params


def _scenario_L(scenario, samples: int, seed: int):
    """(L1Params, the L estimate, the box) of a scenario's L1 controller."""
    from uvms.model import Model
    params = scenario_l1_params(scenario)
    pp = scenario.instance("plant").parameters
    plant = Model.from_preset(scenario.preset, rho=pp["rho_true"], g=pp.get("g", 9.81),
                              mass_scale=pp["mass_scale_true"],
                              drag_scale=pp.get("drag_scale", 1.0))
    current = scenario.instance("plant").inputs.get("current")
    if current is not None:
        plant.set_current(current)
    box = scenario_box(scenario)
    return params, estimate_L(plant, params.model, *box, samples=samples, seed=seed), box


def design_bandwidth(params) -> float:
    """The filter bandwidth that counts for the condition (see design_check)."""
    return (params.omega_bounds[0] * params.k if params.law == "projection"
            else params.omega_c)


def scenario_lambda(scenario, *, samples: int = 50, seed: int = 0) -> dict:
    """lambda = L ||G||_L1 of a scenario's L1 design alone (no bandwidth search, no margin:
    about 0.5 s), for a run's metrics."""
    params, est, _ = _scenario_L(scenario, samples, seed)
    lam, lam_lower = condition(params.Kp, params.Kd, design_bandwidth(params), est["L"])
    return {"lambda": lam, "lambda_lower": lam_lower, "holds": lam < 1.0, "L": est["L"],
            "L_samples": samples, "bandwidth": design_bandwidth(params)}


def scenario_check(scenario, *, samples: int = 200, seed: int = 0) -> dict:
    """The L1-norm condition of a scenario's L1 controller: L estimated from the scenario's
    true (plant) and nominal (controller) models over ``scenario_box``, then
    ``design_check``. Raises ValueError for a scenario without an L1 controller."""
    params, est, box = _scenario_L(scenario, samples, seed)
    out = design_check(params, est["L"])
    out.update(scenario=scenario.name, law=params.law, samples=samples, seed=seed,
               L_method=est["method"], box={"eta_lo": box[0].tolist(),
                                             "eta_hi": box[1].tolist(),
                                             "eta_dot_lo": box[2].tolist(),
                                             "eta_dot_hi": box[3].tolist()},
               box_margin=BOX_MARGIN)
    return out


def lambda_curve(params, L: float, bandwidths, rtol: float = 1e-3) -> np.ndarray:
    """lambda(w) = L max_i ||G_i||_L1 (certified upper bound, relative gap ``rtol``: enough
    for a figure) for each filter bandwidth w of ``bandwidths``, over the DOFs of an L1
    design (each distinct gain pair once)."""
    pairs = sorted({(float(p), float(d)) for p, d in zip(params.Kp, params.Kd)})
    return np.array([L * max(l1_norm(design_G(p, d, float(w)), rtol=rtol)[2]
                             for p, d in pairs) for w in bandwidths])


def lambda_figure(reports: list[dict], curves: list[np.ndarray], bandwidths, path) -> None:
    """Plot lambda against filter bandwidth for several checked designs (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .results import atomic_write
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for k, (r, lam) in enumerate(zip(reports, curves)):
        line, = ax.loglog(bandwidths, lam, lw=1.5,
                          label=f"{r['scenario']} (L = {r['L']:.3g})")
        ax.plot([r["bandwidth"]], [r["lambda"]], "o", color=line.get_color())
    ax.axhline(1.0, color="k", ls="--", lw=1)
    ax.text(bandwidths[0], 1.08, "lambda = 1", fontsize=8)
    ax.set_xlabel("filter bandwidth (rad/s): omega_c (pwc) or omega_l k (projection)")
    ax.set_ylabel("lambda = L ||G||_L1 (upper bound)")
    ax.set_title("L1-norm condition: lambda < 1 needed (dots: the designs)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
