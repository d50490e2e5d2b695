"""Invariants of the full hydrodynamic model (docs/model.md, "Verification"): SPD inertia
independent of the vehicle pose, energy conservation without drag, the power balance with
drag, integrator agreement, and the earth-frame form."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from uvms import Model
from uvms.conventions import J_matrix

PRESETS = ["mares", "jason_puma"]


def random_state(rng, n, speed=0.5):
    eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-0.8, 0.8, 3),
                          rng.uniform(-math.pi, math.pi, n - 6)])
    return eta, rng.uniform(-speed, speed, n)


@pytest.mark.parametrize("name", PRESETS)
def test_mass_matrix_spd_and_pose_independent(name):
    m = Model.from_preset(name)
    rng = np.random.default_rng(11)
    for _ in range(20):
        eta, _ = random_state(rng, m.ndof)
        M = m.mass_matrix(eta)
        np.testing.assert_array_equal(M, M.T)          # symmetrised by construction
        assert np.linalg.eigvalsh(M).min() > 0.0
        moved = eta.copy()
        moved[0:6] = np.concatenate([rng.uniform(-50, 50, 3), rng.uniform(-1.2, 1.2, 3)])
        # same joint angles, other vehicle pose: the same numbers up to round-off
        np.testing.assert_allclose(m.mass_matrix(moved), M, rtol=0,
                                   atol=1e-12 * np.abs(M).max())


@pytest.mark.parametrize("name", PRESETS)
def test_energy_conserved_without_drag(name):
    """Drag off, tau = 0, added mass and buoyancy on: total energy conserved. RK4 at 1 ms over
    3 s; the drift is RK4's truncation error (O(h^4)), about 1e-11 here; bound 1e-8 relative
    to the initial kinetic energy (the quantity being exchanged; stricter than |E0|)."""
    m = Model.from_preset(name, drag=False)
    rng = np.random.default_rng(5)
    eta, zeta = random_state(rng, m.ndof, speed=0.5)
    E0 = m.energy(eta, zeta)
    T0 = 0.5 * zeta @ m.mass_matrix(eta) @ zeta
    tau = np.zeros(m.ndof)
    drift = 0.0
    for _ in range(30):                       # 30 x 100 steps of 1 ms = 3 s
        eta, zeta = m.step(eta, zeta, tau, 1e-3, nsteps=100)
        drift = max(drift, abs(m.energy(eta, zeta) - E0) / T0)
    print(f"\n[energy] {name}: max relative drift over 3 s = {drift:.2e} (T0 = {T0:.3g} J)")
    assert drift <= 1e-8
    # and the motion was not trivial: the state moved and energy was exchanged
    assert abs(0.5 * zeta @ m.mass_matrix(eta) @ zeta - T0) > 1e-4 * T0


@pytest.mark.parametrize("name", PRESETS)
def test_power_balance_with_drag(name):
    """Drag on, no current: dE/dt = zeta^T (tau - d(zeta)). dE/dt by a central difference
    along the flow (eta_dot, zeta_dot), error O(eps^2) ~ 1e-9 relative; bound 1e-6."""
    m = Model.from_preset(name, drag=True)
    rng = np.random.default_rng(9)
    for _ in range(10):
        eta, zeta = random_state(rng, m.ndof, speed=1.0)
        tau = rng.uniform(-20, 20, m.ndof)
        eta_dot = m.kinematics(eta, zeta)
        zeta_dot = m.forward_dynamics(eta, zeta, tau)
        eps = 1e-5
        dE = (m.energy(eta + eps * eta_dot, zeta + eps * zeta_dot)
              - m.energy(eta - eps * eta_dot, zeta - eps * zeta_dot)) / (2 * eps)
        power = zeta @ (tau - m.drag(eta, zeta))
        scale = abs(zeta @ tau) + abs(zeta @ m.drag(eta, zeta))
        assert abs(dE - power) <= 1e-6 * scale
        assert zeta @ m.drag(eta, zeta) > 0.0   # drag dissipates


def test_drag_with_current_uses_relative_velocity():
    """A body moving with a uniform current feels no drag: zeta_r = 0."""
    current = np.array([0.3, -0.2, 0.1])
    m = Model.from_preset("jason_puma", current=current)
    eta = np.array([0, 0, 0, 0.2, -0.3, 1.0, 0.4, -0.5, 0.9])
    R, _, _ = m.body_frames(eta)
    zeta = np.concatenate([R[0].T @ current, np.zeros(6)])
    np.testing.assert_allclose(m.drag(eta, zeta), 0.0, atol=1e-12)
    assert np.abs(m.drag(eta, np.zeros(9))).max() > 1.0


@pytest.mark.parametrize("drag", [False, True])
@pytest.mark.parametrize("name", PRESETS)
def test_rk4_agrees_with_dop853(name, drag):
    """Added mass, buoyancy and current on, a constant input: fixed-step RK4 against scipy's
    DOP853 (rtol = atol = 1e-12) over 2 s.

    Drag off (smooth dynamics): RK4 must show its fourth order, halving h cuts the error
    by ~16 (asserted >= 8x), and at h = 1 ms the error is 4e-8 (MARES) / 1e-9 (9 DOF):
    bound 1e-7. Drag on: |v|v is only C^1, so both integrators lose order where a velocity
    component crosses zero and the reference itself is uncertain at ~5e-9 (it moves by that
    much between DOP853 tolerances 1e-12 and 1e-13): bound 2e-8 at h = 1 ms.
    """
    m = Model.from_preset(name, current=(0.2, 0.1, 0.0), drag=drag)
    rng = np.random.default_rng(2)
    eta0, zeta0 = random_state(rng, m.ndof, speed=0.3)
    tau = rng.uniform(-10, 10, m.ndof)
    N = m.ndof

    def f(t, x):
        return np.concatenate([m.kinematics(x[:N], x[N:]), m.forward_dynamics(x[:N], x[N:], tau)])

    ref = solve_ivp(f, (0.0, 2.0), np.concatenate([eta0, zeta0]), method="DOP853",
                    rtol=1e-12, atol=1e-12).y[:, -1]
    errors = {}
    for h in (2e-3, 1e-3):
        eta, zeta = m.step(eta0, zeta0, tau, h, nsteps=int(round(2.0 / h)))
        errors[h] = np.abs(np.concatenate([eta, zeta]) - ref).max()
    print(f"\n[rk4 vs dop853] {name}, drag {drag}: max |difference| after 2 s = "
          f"{errors[2e-3]:.2e} (h = 2 ms), {errors[1e-3]:.2e} (h = 1 ms)")
    if drag:
        assert errors[1e-3] <= 2e-8
    else:
        assert errors[1e-3] <= 1e-7
        assert errors[1e-3] <= errors[2e-3] / 8


@pytest.mark.parametrize("name", PRESETS)
def test_earth_frame_form(name):
    """M_e eta_ddot + n_e = J^-T tau, with eta_ddot = J zeta_dot + J_dot zeta obtained by
    differentiating eta_dot = J(eta) zeta along the flow (central difference, O(eps^2))."""
    m = Model.from_preset(name, current=(0.1, 0.0, 0.05))
    rng = np.random.default_rng(4)
    for _ in range(5):
        eta, zeta = random_state(rng, m.ndof, speed=0.5)
        tau = rng.uniform(-20, 20, m.ndof)
        zeta_dot = m.forward_dynamics(eta, zeta, tau)
        eta_dot = m.kinematics(eta, zeta)
        eps = 1e-6
        eta_ddot = (m.kinematics(eta + eps * eta_dot, zeta + eps * zeta_dot)
                    - m.kinematics(eta - eps * eta_dot, zeta - eps * zeta_dot)) / (2 * eps)
        M_e, n_e = m.earth_frame(eta, eta_dot)
        J = J_matrix(eta)
        lhs = M_e @ eta_ddot + n_e
        rhs = np.linalg.solve(J.T, tau)
        # FD error ~ eps^2 |eta''''| ~ 1e-11 times |M_e| ~ 1e3: bound 1e-6 relative
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-6 * np.abs(rhs).max())
        np.testing.assert_allclose(M_e, M_e.T, atol=1e-12 * np.abs(M_e).max())
        assert np.linalg.eigvalsh(M_e).min() > 0


def test_scaled_model_multiplies_inertia_only():
    """mass scale multiplies M (rigid + added) and nothing else; rho scale multiplies the
    hydrodynamic part (added mass, buoyancy, drag)."""
    m = Model.from_preset("jason_puma")
    eta = np.array([0, 0, 0, 0.1, 0.2, 0.3, 0.4, -0.5, 0.6])
    s = m.scaled(mass=1.25)
    M = m.mass_matrix(eta)
    # round-off only: entries are sums of terms up to |M|max with cancellation, so the
    # tolerance is relative to |M|max (1e-14), not to each entry
    np.testing.assert_allclose(s.mass_matrix(eta), 1.25 * M, rtol=0, atol=1e-14 * np.abs(M).max())
    g = m.bias(eta, np.zeros(9))
    np.testing.assert_allclose(s.bias(eta, np.zeros(9)), g, rtol=0, atol=1e-14 * np.abs(g).max())
    rigid = Model.from_preset("jason_puma", rho=0.0)
    r = m.scaled(rho=1.1)
    np.testing.assert_allclose(r.mass_matrix(eta) - rigid.mass_matrix(eta),
                               1.1 * (m.mass_matrix(eta) - rigid.mass_matrix(eta)),
                               rtol=1e-12, atol=1e-9)
    zeta = np.linspace(-0.3, 0.3, 9)
    np.testing.assert_allclose(m.scaled(drag=2.0).drag(eta, zeta), 2.0 * m.drag(eta, zeta),
                               rtol=1e-13, atol=1e-12)
