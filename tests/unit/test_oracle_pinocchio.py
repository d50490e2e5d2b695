"""Rigid-body oracle: with rho = 0 (no added mass, buoyancy or drag) the mass matrix and the
bias vector of both presets match an independent Pinocchio model (docs/model.md,
"Verification").

The Pinocchio model is built here from the preset *data* only (masses, COMs, inertias, DH
rows), never from the core's kernels: free-flyer root + one revolute-z joint per DH row placed
at the previous DH frame (the first at the arm base), each link's inertia carried into the
joint frame by Tz(d) Tx(a) Rx(alpha), gravity +9.81 along NED z. Pinocchio's free-flyer
velocity is the body-frame [nu_1; nu_2], so it equals zeta exactly.
"""

import math

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")  # `pin` is a test dependency (pyproject [test])

from uvms import Model, get_preset  # noqa: E402
from uvms.conventions import Rzyx  # noqa: E402

N_STATES = 20  # >= 20 random states per preset (docs/model.md, "Verification")


def _rx(alpha):
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def build_pinocchio(preset_name):
    preset = get_preset(preset_name)
    veh = preset.vehicle
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, preset.environment.g])  # NED: down is +z
    base = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "vehicle")
    model.appendBodyToJoint(
        base, pin.Inertia(veh.mass, np.array(veh.r_g), np.array(veh.inertia)),
        pin.SE3.Identity())
    if preset.arm is not None:
        parent = base
        placement = pin.SE3(np.eye(3), np.array(preset.arm.base))
        for i, link in enumerate(preset.arm.links, start=1):
            jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"q{i}")
            dh = pin.SE3(_rx(link.alpha), np.array([link.a, 0.0, link.d]))
            inertia = pin.Inertia(link.mass, np.array(link.com), np.array(link.inertia))
            model.appendBodyToJoint(jid, dh.act(inertia), pin.SE3.Identity())
            parent, placement = jid, dh
    return model, model.createData()


def pin_configuration(eta):
    quat = pin.Quaternion(Rzyx(eta[3], eta[4], eta[5]))
    return np.concatenate([eta[0:3], quat.coeffs(), eta[6:]])  # coeffs = [x, y, z, w]


def random_state(rng, n):
    eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-1.2, 1.2, 3),
                          rng.uniform(-math.pi, math.pi, n - 6)])
    zeta = rng.uniform(-1.0, 1.0, n)
    return eta, zeta


@pytest.mark.parametrize("preset_name", ["mares", "jason_puma"])
def test_rigid_model_matches_pinocchio(preset_name):
    model, data = build_pinocchio(preset_name)
    m = Model.from_preset(preset_name, rho=0.0)
    rng = np.random.default_rng(20261213)
    err_M = err_n = 0.0
    for _ in range(N_STATES):
        eta, zeta = random_state(rng, m.ndof)
        q = pin_configuration(eta)
        M_ref = pin.crba(model, data, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T  # crba fills the upper triangle only
        n_ref = pin.nonLinearEffects(model, data, q, zeta)
        M, n = m.mass_and_bias(eta, zeta)
        # Tolerance 1e-9 relative (issue #2); the two routes are exact formulations of the
        # same rigid-body mechanics in float64, so they should agree to ~1e-13 (round-off of
        # sums of ~1e3-sized terms); atol is scaled by the largest entry for near-zero entries.
        np.testing.assert_allclose(M, M_ref, rtol=1e-9, atol=1e-9 * np.abs(M_ref).max())
        np.testing.assert_allclose(n, n_ref, rtol=1e-9, atol=1e-9 * np.abs(n_ref).max())
        err_M = max(err_M, np.abs(M - M_ref).max() / np.abs(M_ref).max())
        err_n = max(err_n, np.abs(n - n_ref).max() / np.abs(n_ref).max())
    print(f"\n[pinocchio oracle] {preset_name}: {N_STATES} states, "
          f"max rel error M {err_M:.2e}, bias {err_n:.2e}")


def test_forward_dynamics_matches_pinocchio_aba():
    """The full forward-dynamics path (solve included) against Pinocchio's ABA."""
    model, data = build_pinocchio("jason_puma")
    m = Model.from_preset("jason_puma", rho=0.0)
    rng = np.random.default_rng(7)
    for _ in range(N_STATES):
        eta, zeta = random_state(rng, 9)
        tau = rng.uniform(-100, 100, 9)
        ref = pin.aba(model, data, pin_configuration(eta), zeta, tau)
        # cond(M) ~ 1e3-1e4 amplifies round-off of the solve: 1e-9 relative to |ref|max
        np.testing.assert_allclose(m.forward_dynamics(eta, zeta, tau), ref,
                                   rtol=1e-9, atol=1e-9 * np.abs(ref).max())
