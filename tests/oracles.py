"""Readable array forms of the core's compiled kernels: the oracles the tests compare the
kernels with. Each restates its algorithm with numpy array operations from the
equations of its docstring (spec/CONTROL.md), independently of the kernel it checks: none
calls back into the compiled code it is compared with (the filter's and the L1 law's
coefficients are computed by the core, the recursions here).

Importable from any test as ``from oracles import ...`` (tests/ is on the path, as for
tests/closed_loop.py)."""

from __future__ import annotations

import math

import numpy as np

from uvms.conventions import wrap_angle
from uvms.disturbance import butterworth2_state_space, stationary_covariance


def saturate(tau: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Elementwise clip to [-tau_max, tau_max] (what ``dynamics.body_command`` does after
    J^T)."""
    return np.clip(tau, -tau_max, tau_max)


def project(theta: np.ndarray, y: np.ndarray, centre: np.ndarray, half_width: np.ndarray,
            eps: float) -> np.ndarray:
    """Elementwise projection operator [Lavretsky & Gibson, arXiv:1112.4232; Hovakimyan &
    Cao 2010, App. B] for scalar parameters in [centre - half_width, centre + half_width]:
    with ``f = ((eps + 1) d^2 - w^2) / (eps w^2)``, ``d = theta - centre``,
    ``Proj = y (1 - min(f, 1))`` where f > 0 and y d > 0, else y (``l1._proj1`` is the
    compiled scalar form)."""
    d = theta - centre
    w2 = half_width * half_width
    f = ((eps + 1.0) * d * d - w2) / (eps * w2)
    out = y.copy()
    mask = (f > 0.0) & (y * d > 0.0)
    out[mask] = y[mask] * (1.0 - np.minimum(f[mask], 1.0))
    return out


def l1_baseline(u, p) -> tuple[np.ndarray, np.ndarray]:
    """L1's baseline (``l1.baseline``): x = [e, e_dot] per DOF (angles wrapped) and
    u_n = eta_d_ddot - K_p e - K_d e_dot."""
    e = u.eta - u.eta_d
    e[3:] = wrap_angle(e[3:])
    e_dot = u.eta_dot - u.eta_d_dot
    return np.column_stack([e, e_dot]), u.eta_d_ddot - p.Kp * e - p.Kd * e_dot


def l1_pwc(s, xs, p):
    """The piecewise-constant law over one sample (``l1._pwc_update``), on the state ``s``
    (an ``l1.L1State``, changed and returned)."""
    d = p.derived
    x_tilde = s.x_hat - xs
    s.x_tilde_norm = float(np.abs(x_tilde).max())
    sig = -d["mu"] * x_tilde                            # (n, 2): [unmatched, matched]
    sig[:, 1] = np.clip(sig[:, 1], -p.sigma_max, p.sigma_max)
    s.sigma_um, s.sigma_hat = sig[:, 0].copy(), sig[:, 1].copy()
    s.u_ad = d["filt"] * s.u_ad - (1.0 - d["filt"]) * s.sigma_hat
    F = np.einsum("nij,nj->ni", d["Am"], xs) + sig
    F[:, 1] += s.u_ad
    s.x_hat = xs + d["eT"] * x_tilde + (1.0 - d["eT"]) / p.a_s * F
    return s


def l1_projection(s, xs, u_n, p):
    """The projection laws over one sample (``l1._projection_steps``), on the state
    ``s`` (an ``l1.L1State``, changed and returned)."""
    d = p.derived
    Ad, Bd = d["Ad"], d["Bd"]
    G, Pb, h = p.gamma, d["Pb"], d["h"]
    norm_x = float(np.abs(xs).max())
    lo, hi = p.omega_bounds
    c_w, w_w = 0.5 * (lo + hi), 0.5 * (hi - lo)
    zeros = np.zeros_like(s.theta_hat)
    for _ in range(p.substeps):
        x_tilde = s.x_hat - xs
        xPb = np.einsum("ni,ni->n", x_tilde, Pb)
        reg = u_n + s.u_ad
        y_w = -xPb * reg
        if p.scalar_omega:
            y_w = np.full_like(y_w, y_w.sum())
        s.omega_hat = np.clip(s.omega_hat + h * G * project(s.omega_hat, y_w, c_w + zeros,
                                                            w_w + zeros, p.eps), lo, hi)
        s.theta_hat = np.clip(s.theta_hat + h * G * project(
            s.theta_hat, -xPb * norm_x, zeros, p.theta_max + zeros, p.eps),
            -p.theta_max, p.theta_max)
        s.sigma_hat = np.clip(s.sigma_hat + h * G * project(
            s.sigma_hat, -xPb, zeros, p.sigma_max + zeros, p.eps), -p.sigma_max, p.sigma_max)
        eta_hat_rest = s.theta_hat * norm_x + s.sigma_hat + (s.omega_hat - 1.0) * u_n
        rate = p.k * s.omega_hat
        a = np.exp(-rate * h)
        s.u_ad = a * s.u_ad + (1.0 - a) * (-eta_hat_rest / s.omega_hat)
        drive = s.omega_hat * (u_n + s.u_ad) - u_n + s.theta_hat * norm_x + s.sigma_hat
        s.x_hat = np.einsum("nij,nj->ni", Ad, s.x_hat) + Bd * drive[:, None]
    return s


def disturbance_filtered_sample(gen, x: np.ndarray, e: np.ndarray):
    """One sample of the filtered disturbance (``steps.disturbance_advance``, mode
    filtered) of the generator ``gen``: w = C x + D e, x' = A x + B e (x: (2, N), e: the
    sample's unit normals (N,)), C and D scaled to a unit stationary variance. Returns
    (w, x')."""
    A, B, C, D = butterworth2_state_space(gen.p.cutoff, gen.p.sample_rate)
    P = stationary_covariance(A, B)
    var = float(C @ P @ C + D * D)
    C, D = C / math.sqrt(var), D / math.sqrt(var)
    return C @ x + D * e, A @ x + np.outer(B, e)
