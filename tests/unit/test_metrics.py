"""Metrics (CONTROL.md §5) against hand-computed values, and their independence of the
chunking of the stream."""

import math

import numpy as np
import pytest

from orchestrator.metrics import Metrics

H = 1e-3


def _feed(m, t, eta, eta_d, tau, tau_unsat, chunk):
    for a in range(0, len(t), chunk):
        b = a + chunk
        m.update(t[a:b], eta[a:b].copy(), eta_d[a:b], tau[a:b], tau_unsat[a:b])


def _case(n=2000, ndof=9):
    t = np.arange(1, n + 1) * H
    eta = np.zeros((n, ndof))
    eta_d = np.zeros((n, ndof))
    eta[:, 0] = 0.3                    # constant 0.3 m north error
    eta[:, 1] = 0.4                    # and 0.4 m east: position norm 0.5 m
    eta[:, 5] = math.pi - 0.1          # yaw pi - 0.1 against -pi + 0.1: error -0.2 wrapped
    eta_d[:, 5] = -math.pi + 0.1
    eta[:, 6] = np.where(t > 1.0, 0.0, 1.0)   # joint 1: 1 rad until t = 1 s
    tau = np.zeros((n, ndof))
    tau[:, 2] = np.where(np.arange(n) % 2, 2.0, -2.0)   # chattering +-2 N every step
    tau_unsat = tau.copy()
    tau_unsat[: n // 4, 3] = 50.0      # a quarter of the time over tau_max = 10
    return t, eta, eta_d, tau, tau_unsat


@pytest.mark.parametrize("chunk", [7, 1024, 5000])
def test_known_values(chunk):
    t, eta, eta_d, tau, tau_unsat = _case()
    m = Metrics(9, H, settling_time=1.0, tau_max=[10.0] * 9, l1=False)
    _feed(m, t, eta, eta_d, tau, tau_unsat, chunk)
    r = m.result(wall_time=0.5)
    w, s = r["error"]["whole_run"], r["error"]["after_settling"]
    T = 2.0
    # exact up to float summation of 2000 terms (relative 1e-12)
    np.testing.assert_allclose(w["per_dof"]["rms"][:2], [0.3, 0.4], rtol=1e-12)
    np.testing.assert_allclose(w["per_dof"]["iae"][0], 0.3 * T, rtol=1e-12)
    np.testing.assert_allclose(w["per_dof"]["max_abs"][5], 0.2, rtol=1e-9)   # wrapped
    np.testing.assert_allclose(w["grouped"]["position"]["rms"], 0.5, rtol=1e-12)
    np.testing.assert_allclose(w["grouped"]["position"]["iae"], 0.5 * T, rtol=1e-12)
    np.testing.assert_allclose(w["per_dof"]["rms"][6], math.sqrt(0.5), rtol=1e-12)
    assert s["per_dof"]["max_abs"][6] == 0.0 and s["samples"] == 1000
    assert w["per_dof"]["max_abs"][6] == 1.0
    c = r["command"]
    np.testing.assert_allclose(c["effort"][2], 4.0 * T, rtol=1e-12)
    assert c["peak"][2] == 2.0
    np.testing.assert_allclose(c["tv_per_s"][2], 4.0 * 1999 / T, rtol=1e-12)
    np.testing.assert_allclose(c["saturated_fraction"][3], 0.25, rtol=0)
    assert r["simulated_time"] == pytest.approx(T, rel=1e-12)
    assert r["wall_per_sim_s"] == pytest.approx(0.25)


def test_mares_has_no_joint_group():
    m = Metrics(6, H, 0.0, [1.0] * 6, l1=True)
    m.update(np.array([H]), np.ones((1, 6)), np.zeros((1, 6)), np.zeros((1, 6)),
             np.zeros((1, 6)), np.array([[0.7]]))
    r = m.result()
    assert set(r["error"]["whole_run"]["grouped"]) == {"position", "attitude"}
    assert r["l1"]["x_tilde_inf"] == 0.7


def test_headline_numbers_of_a_run():
    """The table row of a run (grids and campaigns): after-settling grouped errors, NaN for
    what a run does not have (x_tilde without L1, anything without samples)."""
    from orchestrator.metrics import HEADLINE, headline
    t, eta, eta_d, tau, tau_unsat = _case()
    tau[:, 4] = 7.0                                  # a moment larger than every force
    m = Metrics(9, H, settling_time=1.0, tau_max=[10.0] * 9, l1=False)
    m.update(t, eta.copy(), eta_d, tau, tau_unsat)
    h = headline(m.result())
    assert set(h) == set(HEADLINE)
    assert h["rms_position"] == pytest.approx(0.5, rel=1e-12)
    assert h["peak_tau"] == 7.0 and h["peak_force"] == 2.0
    assert h["saturated"] == 0.25
    assert h["max_joints"] == 0.0 and math.isnan(h["x_tilde_inf"])
    assert all(math.isnan(v) for v in headline({}).values())
