"""The control laws work, not just run (spec/CONTROL.md §1-3): closed loops of core
components (tests/closed_loop.py) with the plant model as the truth and the controllers'
nominal models."""

import math

import numpy as np
import pytest
from closed_loop import run_loop
from oracles import l1_baseline, l1_projection, l1_pwc, project, saturate

from uvms import Model
from uvms.components import ControllerFBL, ControllerL1, ControllerSMC
from uvms.control import l1
from uvms.control.shared import Inputs, default_gains
from uvms.conventions import wrap_angle
from uvms.kinds import LAWS


def test_fbl_exact_model_error_obeys_the_linear_ode():
    """Exact model (plant = nominal), hold reference, initial error e0, e_dot0 = 0: every
    DOF must follow the critically damped solution e(t) = e0 (1 + w t) exp(-w t) of
    e'' + K_d e' + K_p e = 0 (w = 0.5 rad/s vehicle, 2 rad/s joints). The only departure is
    the zero-order hold of the 1 ms sampled command: O(Ts w) ~ 1e-3 relative; bound 2e-3 of
    |e0| per DOF. No command saturates (checked), else the ODE would not apply."""
    eta0 = np.array([0.5, -0.3, 0.2, 0.05, -0.05, 0.1, 0.1, -0.1, 0.1])
    r = run_loop("jason_puma", "controller_fbl", T=10.0, plant={"eta0": eta0.tolist()},
                 reference={"vehicle_path": "hold", "joint_path": "hold",
                            "q0": [0.0, 0.0, 0.0]})
    wn = np.array([0.5] * 6 + [2.0] * 3)
    t = r["t"][:, None]
    analytic = eta0 * (1 + wn * t) * np.exp(-wn * t)
    err = np.abs(r["e"] - analytic).max(axis=0)
    print(f"\n[fbl] max |e - e_analytic| per DOF over 10 s: {np.array2string(err, precision=2)}")
    np.testing.assert_array_less(err, 2e-3 * np.abs(eta0))
    np.testing.assert_array_equal(r["tau"], r["tau_unsat"])      # never saturated
    assert np.abs(r["e"][-1]).max() < 0.2 * np.abs(eta0).max()   # and it converged


@pytest.fixture(scope="module")
def smc_runs():
    """MARES on the helix with the thesis's FBL/SMC uncertainty (plant inertia x1.25,
    density x1.10), boundary layer and pure sgn."""
    runs = {}
    for sw in (0, 1):
        runs[sw] = run_loop("mares", "controller_smc", T=20.0,
                            uncertainty={"delta_M": 0.25, "delta_rho": 0.10},
                            controller={"switching": sw})
    return runs


def test_smc_boundary_layer_holds_after_reaching(smc_runs):
    """|s_i| <= Phi_i (0.05) once reached (after 8 s), with a 10 % allowance for the 1 ms
    sampling of the switching term; s from the recorded eta, eta_dot and reference."""
    r = smc_runs[0]
    lam = np.sqrt(default_gains(6)[0])
    s = r["e_dot"] + lam * r["e"]
    tail = r["t"] > 8.0
    s_max = np.abs(s[tail]).max(axis=0)
    print(f"\n[smc] max |s| after reaching: {np.array2string(s_max, precision=4)} (Phi 0.05)")
    np.testing.assert_array_less(s_max, 1.1 * 0.05)


def test_smc_sign_option_chatters(smc_runs):
    """Total variation of the command per second: pure sgn at least 50x the boundary layer
    on the surge force (measured ~1000x)."""
    tv = {sw: np.abs(np.diff(r["tau"], axis=0)).sum(axis=0) / 20.0 for sw, r in smc_runs.items()}
    print(f"\n[smc] TV(tau)/s: sat {np.array2string(tv[0], precision=2)}, "
          f"sgn {np.array2string(tv[1], precision=2)}")
    assert tv[1][0] > 50 * tv[0][0]
    assert tv[1].sum() > 50 * tv[0].sum()


def _abstract_l1(law, omega, sigma, T, wn=0.5, **kw):
    """Drive the L1 update with a known per-DOF error system:
    e'' = omega (u_n + u_ad) + sigma - eta_d'' (6 DOFs), excited by a two-tone eta_d''.
    Returns the time series of the estimates and of the true lumped uncertainty."""
    m = Model.from_preset("mares")
    kp, kd = default_gains(6, wn_vehicle=wn)
    p = l1.L1Params(m, kp, kd, law=law, **kw)
    Ts, n = p.Ts, 6
    x = np.zeros((n, 2))
    out = {k: [] for k in ("omega_hat", "sigma_hat", "lumped", "x_tilde", "x")}
    st = None
    for k in range(int(round(T / Ts))):
        t = k * Ts
        acc_d = np.sin(0.5 * t) + np.sin(1.35 * t + 1.0)
        u = Inputs(eta=x[:, 0].copy(), eta_dot=x[:, 1].copy(), eta_d=np.zeros(n),
                   eta_d_dot=np.zeros(n), eta_d_ddot=np.full(n, acc_d))
        st = l1.initial_state(u, p) if st is None else st
        st = l1.update(t, st, u, p)
        u_n = u.eta_d_ddot - kp * x[:, 0] - kd * x[:, 1]
        acc = omega * (u_n + st.u_ad) + sigma - u.eta_d_ddot
        x = x + Ts * np.column_stack([x[:, 1] + 0.5 * Ts * acc, acc])   # exact, ZOH
        out["omega_hat"].append(st.omega_hat.copy())
        out["sigma_hat"].append(st.sigma_hat.copy())
        out["lumped"].append((omega - 1.0) * (u_n + st.u_ad) + sigma)
        out["x_tilde"].append(st.x_tilde_norm)
        out["x"].append(np.abs(x).max())
    return {k: np.array(v) for k, v in out.items()}


SIGMA = np.array([0.2, -0.1, 0.05, 0.3, 0.0, -0.2])


def test_l1_pwc_estimate_tracks_the_lumped_uncertainty():
    """Piecewise-constant law (default): sigma_hat moves from 0 and tracks the true lumped
    uncertainty (omega - 1)(u_n + u_ad) + sigma (omega = 0.5: 100 % inertia error, and a
    constant disturbance). After 5 s the estimate is within 0.03 m/s^2 of it (measured 0.023:
    the law reproduces e^{-a Ts} = 0.990 of the lumped value, |lumped| up to ~2.5, one sample
    late); the prediction error stays below 5e-3
    and the tracking error below 0.1 (C(s) at 20 rad/s against a 1.35 rad/s excitation)."""
    r = _abstract_l1("pwc", 0.5, SIGMA, 20.0)
    tail = slice(5000, None)
    assert np.abs(r["sigma_hat"][0]).max() == 0.0 and np.abs(r["sigma_hat"][-1]).max() > 0.1
    gap = np.abs(r["sigma_hat"][tail] - r["lumped"][tail]).max()
    print(f"\n[l1 pwc] max |sigma_hat - lumped| after 5 s = {gap:.2e}, "
          f"max x_tilde = {r['x_tilde'].max():.2e}, max |x| = {r['x'][tail].max():.3f}")
    assert gap < 0.03
    assert r["x_tilde"].max() < 5e-3
    assert r["x"][tail].max() < 0.1


def test_l1_projection_law_estimates_converge_to_the_true_values():
    """Projection (gradient) law, known constant input-gain error omega = 0.5 (100 % inertia
    error) and constant disturbance sigma per DOF, a two-tone excitation (persistent) and a
    3 rad/s reference model (the adaptation converges at a rate set by A_m): omega_hat and
    sigma_hat leave their initial values (1 and 0) and, after 20 s, are within 0.01 of the
    true values in every DOF (measured ~1e-3); the prediction error falls below 1e-3.
    theta_hat is held near 0 (theta_max = 1e-6): with it free, theta_hat ||x|| and
    sigma_hat are nearly collinear and the split between them is not identifiable."""
    r = _abstract_l1("projection", 0.5, SIGMA, 25.0, wn=3.0, gamma=100.0, theta_max=1e-6)
    tail = slice(20000, None)
    w_err = np.abs(r["omega_hat"][tail] - 0.5).max()
    s_err = np.abs(r["sigma_hat"][tail] - SIGMA).max()
    print(f"\n[l1 projection] after 20 s: max |omega_hat - 0.5| = {w_err:.1e}, "
          f"max |sigma_hat - sigma| = {s_err:.1e}, final x_tilde = {r['x_tilde'][-1]:.1e}")
    assert np.abs(r["omega_hat"][1000] - 1.0).max() > 0.05     # it moved early on
    assert w_err < 0.01 and s_err < 0.01
    assert r["x_tilde"][tail].max() < 1e-3


def test_l1_projection_keeps_estimates_in_their_sets():
    """A disturbance far beyond sigma_max and an input gain outside [omega_l, omega_u]:
    with a large adaptation gain the estimates press against their bounds but never leave
    them."""
    r = _abstract_l1("projection", 0.2, np.full(6, 40.0), 5.0, gamma=1e4, sigma_max=5.0,
                     omega_bounds=(0.4, 2.0), theta_max=1.0)
    assert r["sigma_hat"].max() <= 5.0 and r["sigma_hat"].min() >= -5.0
    assert r["omega_hat"].min() >= 0.4 and r["omega_hat"].max() <= 2.0
    assert r["sigma_hat"].max() > 4.0          # it did press against the bound


def test_projection_operator_property():
    """(theta - theta*)(Proj(theta, y) - y) <= 0 for every theta* in the inner set
    {f <= 0} = {|theta| <= w / sqrt(1 + eps)} (Lavretsky & Gibson; CONTROL.md §3.1), for
    theta anywhere; the compiled scalar operator the law runs (l1._proj1) is the array
    form (tests/oracles.py) bit for bit (the same f, computed in the same order)."""
    rng = np.random.default_rng(0)
    theta = rng.uniform(-1.5, 1.5, 1000)
    y = rng.normal(size=1000)
    star = rng.uniform(-1.0, 1.0, 1000) / math.sqrt(1.1)
    pr = project(theta, y, np.zeros(1000), np.ones(1000), 0.1)
    assert np.all((theta - star) * (pr - y) <= 1e-15)
    inside = np.abs(theta) < 1.0 / math.sqrt(1.1)     # f <= 0: untouched
    np.testing.assert_array_equal(pr[inside], y[inside])
    compiled = np.array([l1._proj1(a, b, 0.0, 1.0, 0.1) for a, b in zip(theta, y)])
    np.testing.assert_array_equal(compiled, pr)
    assert not np.array_equal(pr, y)                  # the operator acted somewhere


def test_l1_with_zero_uncertainty_is_close_to_the_baseline():
    """Exact model, no disturbance: L1 (default pwc law) adds almost nothing to FBL with the
    same baseline gains; the tracking errors differ by < 2 % of the FBL error (what remains
    is the predictor's response to the 1 ms sampling)."""
    eta0 = np.array([0.3, -0.2, 0.1, 0.05, -0.05, 0.1])
    kw = dict(T=6.0, plant={"eta0": eta0.tolist()}, reference={"vehicle_path": "hold"})
    fbl = run_loop("mares", "controller_fbl", **kw)
    l1r = run_loop("mares", "controller_l1", **kw)
    diff = np.abs(l1r["e"] - fbl["e"]).max()
    print(f"\n[l1 vs fbl, no uncertainty] max |e_L1 - e_FBL| = {diff:.2e}")
    assert diff < 0.02 * np.abs(fbl["e"]).max()


def test_controllers_reject_bad_parameters():
    c = ControllerL1("mares")
    c.parameters["omega_lower"] = 1.5
    with pytest.raises(ValueError, match=r"parameters omega_lower = 1\.5, omega_upper = "
                                         r"2\.0 are not allowed: 0 < lower < 1 < upper"):
        c.initialize(0.0)
    c = ControllerSMC("mares")
    c.parameters["Phi"][:] = 0.0
    with pytest.raises(ValueError, match=r"Phi = .* values > 0 are required"):
        c.initialize(0.0)
    c = ControllerFBL("mares")
    c.parameters["Ts"] = 0.01
    c.initialize(0.0)
    with pytest.raises(ValueError, match=r"Ts must be a whole multiple of h"):
        c.do_step(0.0, 0.003)


def test_wrap_is_in_half_open_interval():
    a = wrap_angle(np.array([math.pi, -math.pi, 3 * math.pi, 0.1]))
    np.testing.assert_allclose(a, [math.pi, math.pi, math.pi, 0.1])


def _random_inputs(rng, n, scale):
    return Inputs(*(rng.uniform(-scale, scale, n) for _ in range(5)))


def test_compiled_tracking_error_is_the_array_formula_bit_for_bit():
    """shared.tracking_error (one compiled call) against the array formula it replaced:
    e = eta - eta_d with wrap_angle on index >= 3, e_dot = eta_dot - eta_d_dot. The same
    floored modulo, so exactly equal: 2000 random 9-DOF cases with angles up to +-20 rad,
    plus the edges where the wrap lands on -pi or pi (both must give +pi)."""
    from uvms.control.shared import tracking_error
    rng = np.random.default_rng(7)
    cases = [_random_inputs(rng, 9, 20.0) for _ in range(2000)]
    for eta_d3 in (math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0):
        u = _random_inputs(rng, 9, 1.0)
        u.eta[3:], u.eta_d[3:] = 0.0, -eta_d3
        cases.append(u)
    for u in cases:
        e, e_dot = tracking_error(u)
        ref = u.eta - u.eta_d
        ref[3:] = wrap_angle(ref[3:])
        np.testing.assert_array_equal(e, ref)
        np.testing.assert_array_equal(e_dot, u.eta_dot - u.eta_d_dot)
    assert tracking_error(cases[-2])[0][3] == math.pi


def test_compiled_body_command_matches_J_transpose_and_saturates():
    """The body-frame command every law ends with (dynamics.body_command, which
    shared.body_command runs on a controller's work array) against saturate(J(eta)^T
    tau_e, tau_max) with J from conventions.J_matrix: 2000 random attitudes (|theta| <
    1.4 rad) and commands up to 3x the limits. Equal to round-off: the products are the
    same, only the summation order may differ (bound 1e-13 of the largest |tau_e|, i.e. a
    few ulp of sums of 3 terms of up to ~1/cos(1.4) = 6 times it). Saturation is exact, a
    NaN command stays NaN (never becomes a limit), and a singular attitude is refused:
    the kernel returns its status, a law's output raises AttitudeSingularityError."""
    from uvms import dynamics as dyn
    from uvms.control import fbl
    from uvms.conventions import AttitudeSingularityError, J_matrix
    m = Model.from_preset("jason_puma")
    rng = np.random.default_rng(8)
    worst = 0.0

    def body(eta, tau_e):
        tau_unsat, tau = np.empty(9), np.empty(9)
        status = dyn.body_command(eta, tau_e, m.tau_max, tau_unsat, tau)
        return status, tau_unsat, tau

    for _ in range(2000):
        eta = rng.uniform(-3.0, 3.0, 9)
        eta[4] = rng.uniform(-1.4, 1.4)
        tau_e = rng.uniform(-3.0, 3.0, 9) * m.tau_max
        status, tau_unsat, tau = body(eta, tau_e)
        assert status == dyn.STATUS_OK
        ref = J_matrix(eta).T @ tau_e
        worst = max(worst, float(np.abs(tau_unsat - ref).max() / np.abs(tau_e).max()))
        np.testing.assert_array_equal(tau, saturate(tau_unsat, m.tau_max))
    print(f"\n[body_command] max |compiled - J^T tau_e| / max|tau_e| = {worst:.1e}")
    assert worst < 1e-13
    tau_e = np.zeros(9)
    tau_e[6] = np.nan
    _, tau_unsat, tau = body(np.zeros(9), tau_e)
    assert np.isnan(tau[6]) and np.isnan(tau_unsat[6])
    eta = np.zeros(9)
    eta[4] = math.pi / 2
    assert body(eta, np.ones(9))[0] == dyn.STATUS_SINGULAR_ATTITUDE
    p = fbl.FBLParams(m, *default_gains(9))
    with pytest.raises(AttitudeSingularityError, match="theta"):
        fbl.output(0.0, None, Inputs(eta, *(np.zeros(9) for _ in range(4))), p)


@pytest.mark.parametrize("preset,scalar", [("mares", 1), ("jason_puma", 0),
                                           ("jason_puma", 1)])
def test_compiled_projection_laws_match_the_array_reference(preset, scalar):
    """The compiled projection substeps (uvms.control.l1._projection_steps) against the
    readable array version (tests/oracles.py), thesis gains (Gamma = 1e4, k = 1000,
    10 substeps), 300 samples of random inputs: the same arithmetic in the same order,
    so equal to round-off (measured 0.0; 1e-12 relative allows a different summation
    order of the scalar omega's regressor)."""
    from uvms.control import l1
    c = ControllerL1(preset)
    c.parameters.update(law=1, gamma=1e4, k=1000.0, substeps=10, scalar_omega=scalar)
    c.initialize(0.0)
    p, u, x = c.law_params, c._inputs(), c.state
    rng = np.random.default_rng(1)
    n = p.model.ndof
    for k in range(300):
        for a in (u.eta, u.eta_dot, u.eta_d, u.eta_d_dot, u.eta_d_ddot):
            a[:] = 0.05 * rng.standard_normal(n)
        fast = l1.update(k * 1e-3, x, u, p)
        xs, u_n = l1.baseline(u, p)
        ref = l1_projection(
            l1.L1State(**{f: (v.copy() if isinstance(v, np.ndarray) else v)
                          for f, v in vars(x).items()}), xs, u_n, p)
        for f in ("x_hat", "omega_hat", "theta_hat", "sigma_hat", "u_ad"):
            np.testing.assert_allclose(getattr(fast, f), getattr(ref, f), rtol=1e-12,
                                       atol=1e-14 * (1 + np.abs(getattr(ref, f)).max()))
        x = fast
    assert np.ptp(x.omega_hat) > 0 or scalar    # the estimates moved
    assert np.abs(x.sigma_hat).max() > 0


@pytest.mark.parametrize("preset", ["mares", "jason_puma"])
def test_compiled_pwc_law_and_baseline_are_the_array_forms_bit_for_bit(preset):
    """The compiled piecewise-constant law (l1._pwc_update via l1.update) and baseline
    (l1._baseline) against their array forms (tests/oracles.py), project
    defaults, 300 samples of random inputs with angles beyond +-pi: elementwise arithmetic
    in the same order, so exactly equal (no tolerance); sigma_max is made small enough
    that the clip acts."""
    c = ControllerL1(preset)
    c.parameters.update(law=0, sigma_max=0.5)
    c.initialize(0.0)
    p, u, x = c.law_params, c._inputs(), c.state
    rng = np.random.default_rng(2)
    n = p.model.ndof
    clipped = 0
    for k in range(300):
        for a in (u.eta, u.eta_dot, u.eta_d, u.eta_d_dot, u.eta_d_ddot):
            a[:] = rng.uniform(-5.0, 5.0, n)
        xs, u_n = l1.baseline(u, p)
        xs_ref, u_n_ref = l1_baseline(u, p)
        np.testing.assert_array_equal(xs, xs_ref)
        np.testing.assert_array_equal(u_n, u_n_ref)
        fast = l1.update(k * 1e-3, x, u, p)
        ref = l1_pwc(
            l1.L1State(**{f: (v.copy() if isinstance(v, np.ndarray) else v)
                          for f, v in vars(x).items()}), xs, p)
        for f in ("x_hat", "sigma_um", "sigma_hat", "u_ad", "x_tilde_norm"):
            np.testing.assert_array_equal(getattr(fast, f), getattr(ref, f))
        clipped += int(np.sum(np.abs(fast.sigma_hat) == 0.5))
        x = fast
    assert clipped > 0 and np.abs(x.u_ad).max() > 0


def test_controllers_sample_every_communication_step_unless_ts_is_given():
    """Ts = 0 (the default): the controller samples at every communication step, whatever
    its size (the first step's size becomes Ts); an explicit Ts must be a whole multiple
    of the step."""
    from uvms.components import COMPONENTS
    for kind in LAWS.values():
        c = COMPONENTS[kind]("mares")
        assert c.parameters["Ts"] == 0.0
        c.initialize(0.0)
        c.do_step(0.0, 4e-3)                 # any step works
        assert c.Ts == 4e-3 and c.next_sample == pytest.approx(4e-3, abs=1e-15)
        c.do_step(4e-3, 4e-3)
        c = COMPONENTS[kind]("mares")
        c.parameters["Ts"] = 2.5e-3
        c.initialize(0.0)
        with pytest.raises(ValueError, match="Ts must be a whole multiple of h"):
            c.do_step(0.0, 1e-3)


# ---- the PID with gravity-and-buoyancy compensation (uvms.control.pid) -------------------
def _pid_hold(preset, T, controller=None, disturbance=None, eta0=None):
    """The PID holding the reference's start pose (vehicle path and joints "hold")."""
    return run_loop(preset, "controller_pid", T=T, h=1e-2,
                    controller={"Ts": 1e-2, **(controller or {})},
                    reference={"vehicle_path": "hold", "joint_path": "hold"},
                    plant={"eta0": eta0} if eta0 is not None else None,
                    disturbance=disturbance)


def test_pid_integral_removes_a_constant_force_that_a_pd_holds_off_by_d_over_m0_kp():
    """MARES holding its pose against a constant 1 N surge force (disturbance mode
    constant, surge channel only). With T_i = 1e6 s (no integral action to speak of) the
    PD part settles at the closed-form offset e = d / (M0 K_p) (M0 = diag M_e_hat(0), the
    gain scaling; the restoring forces are compensated exactly, the model being exact):
    0.1185 m, to 0.5 % (the integral's 1e6 s still acts a little over 100 s). With the
    default T_i = 10 s the integral removes it: |e| < 1 % of that after 400 s (the
    integral's pole is at about -0.05 rad/s: e^-20 of the offset would be left; 1 %
    allows for the slower tail of the third-order error dynamics)."""
    from uvms.components import COMPONENTS
    d = {"mode": "constant", "mean": 1.0, "gain": [1.0, 0, 0, 0, 0, 0]}
    c = COMPONENTS["controller_pid"]("mares")
    c.initialize(0.0)
    offset = 1.0 / (c.law_params.M0[0] * c.parameters["Kp"][0])
    pd = _pid_hold("mares", 100.0, {"Ti": 1e6}, d)
    assert pd["e"][-1, 0] == pytest.approx(offset, rel=5e-3)
    pid = _pid_hold("mares", 400.0, None, d)
    print(f"\n[pid] surge offset: PD {pd['e'][-1, 0]:.4f} m (closed form {offset:.4f}), "
          f"PID after 400 s {pid['e'][-1, 0]:.2e} m")
    assert abs(pid["e"][-1, 0]) < 0.01 * offset


def test_pid_gravity_and_buoyancy_compensation_holds_the_arm_still():
    """Jason + PUMA at the reference's start pose with the joints raised (q0 = 0.5, -0.4,
    0.3 rad, where weight and buoyancy of the links give torques of several N m): with
    zero error the PID's command is the restoring force itself, so the plant stays where
    it is (drift < 1e-9 over 5 s: rounding of the RK4 steps). Without the compensation
    the PD part would hold the joints off by g / (M0 K_p), more than 0.01 rad: the
    test distinguishes the two."""
    from uvms import Model
    from uvms.components import COMPONENTS
    q0 = [0.5, -0.4, 0.3]
    eta0 = [0.0] * 6 + q0
    r = run_loop("jason_puma", "controller_pid", T=5.0, h=1e-2, controller={"Ts": 1e-2},
                 reference={"vehicle_path": "hold", "joint_path": "hold", "q0": q0},
                 plant={"eta0": eta0})
    drift = np.abs(r["eta"] - np.array(eta0)).max()
    c = COMPONENTS["controller_pid"]("jason_puma")
    c.initialize(0.0)
    _, g_e = Model.from_preset("jason_puma").earth_frame(np.array(eta0), np.zeros(9))
    sag = np.abs(g_e[6:] / (c.law_params.M0[6:] * c.parameters["Kp"][6:])).max()
    print(f"\n[pid] Jason + PUMA held at q0: drift {drift:.1e}, uncompensated sag {sag:.3f} rad")
    assert drift < 1e-9
    assert sag > 0.01


def test_pid_integral_is_held_while_the_command_saturates():
    """Conditional integration: with limits far below the command the integral stays 0
    (every command since the first is saturated); with the default limits it is
    T_s times the sum of the errors at the samples (the backward rectangle rule)."""
    from uvms.components import COMPONENTS
    rng = np.random.default_rng(9)
    for tau_max, held in ((1e-6, True), (None, False)):
        c = COMPONENTS["controller_pid"]("mares")
        c.set_parameters({"Ts": 1e-2, **({"tau_max": [tau_max] * 6} if tau_max else {})})
        for a in c.inputs.values():
            a[:] = rng.normal(0.0, 0.05, a.size)
        c.initialize(0.0)
        e_sum = np.zeros(6)
        for k in range(20):
            e, _ = shared_tracking_error(c)
            e_sum += e
            c.do_step(k * 1e-2, 1e-2)
        if held:
            assert np.all(c.outputs["tau"] != c.outputs["tau_unsat"])
            np.testing.assert_array_equal(c.state, 0.0)
        else:
            np.testing.assert_array_equal(c.outputs["tau"], c.outputs["tau_unsat"])
            np.testing.assert_allclose(c.state, 1e-2 * e_sum, rtol=1e-12, atol=0)


def shared_tracking_error(c):
    from uvms.control.shared import tracking_error
    return tracking_error(c._inputs())
