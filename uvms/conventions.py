"""Frames, units and kinematic transforms (stated once for the whole project).

Conventions
-----------
* Earth frame {n}: NED (x north, y east, z **down**). Body frame {b}: FRD (x forward,
  y starboard, z down), origin at the vehicle centre of gravity (CG).
* Units: SI and radians everywhere in code; degrees only in plots and CLI text.
* Generalised coordinates of an N = 6 + n DOF system:
  ``eta = [x, y, z, phi, theta, psi, q1..qn]`` (NED position of the CG, ZYX Euler angles,
  joint angles).
* Generalised speeds: ``zeta = [u, v, w, p, q, r, dq1..dqn]`` (body-frame linear and angular
  velocity of the vehicle, joint rates).
* Inputs: ``tau = [X, Y, Z, K, M, N, tau_q1..tau_qn]`` (body-frame forces and moments on the
  vehicle, joint torques).
* Spatial vectors (motions and forces) are ordered ``[linear; angular]`` (Fossen), expressed
  in the body's own frame about its origin.
* Kinematics [Fossen 2021, ch. 2]: ``eta_dot = J(eta) zeta`` with
  ``J = blockdiag(R(Theta), T(Theta), I_n)``, ``R = Rz(psi) Ry(theta) Rx(phi)``.
  ``T`` is singular at theta = +-90 deg: the project integrates Euler angles and refuses
  (``AttitudeSingularityError``) any attitude with ``|cos theta| < COS_THETA_MIN``.
"""

from __future__ import annotations

import math

import numpy as np

#: Smallest accepted |cos(theta)|. 1e-2 keeps theta at least ~0.57 deg away from +-90 deg,
#: where T(Theta) has entries up to 100 (assumed margin: large enough that RK4 steps of a
#: few ms cannot jump across the singularity at the angular rates of these vehicles).
#: the default communication step (s): a scenario's base step and the FMUs'
#: DefaultExperiment stepSize
DEFAULT_STEP = 1e-3
COS_THETA_MIN = 1e-2


class AttitudeSingularityError(ValueError):
    """Raised when an attitude is within the margin of the Euler-angle singularity."""


def wrap_angle(a):
    """Wrap angle(s) to (-pi, pi]. Works on floats and arrays."""
    a = np.asarray(a, dtype=float)
    w = np.mod(np.atleast_1d(a) + np.pi, 2.0 * np.pi)
    w -= np.pi
    w[w == -np.pi] = np.pi
    return float(w[0]) if a.ndim == 0 else w


def Rzyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation matrix body -> NED, R = Rz(psi) Ry(theta) Rx(phi). Shape (3, 3)."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    return np.array([
        [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
        [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
        [-sth, cth * sphi, cth * cphi],
    ])


def check_attitude(theta: float) -> None:
    """Raise ``AttitudeSingularityError`` when |cos(theta)| < COS_THETA_MIN."""
    if abs(math.cos(theta)) < COS_THETA_MIN:
        raise AttitudeSingularityError(
            f"attitude theta = {theta!r} rad ({math.degrees(theta):.3f} deg) is within the "
            f"margin of the Euler-angle singularity: |cos(theta)| must be >= {COS_THETA_MIN}"
        )


def Tzyx(phi: float, theta: float) -> np.ndarray:
    """Euler-rate transform: [phi_dot, theta_dot, psi_dot] = T @ [p, q, r]. Shape (3, 3).

    Raises ``AttitudeSingularityError`` near theta = +-90 deg.
    """
    check_attitude(theta)
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return np.array([
        [1.0, sphi * tth, cphi * tth],
        [0.0, cphi, -sphi],
        [0.0, sphi / cth, cphi / cth],
    ])


def J_matrix(eta: np.ndarray) -> np.ndarray:
    """J(eta) = blockdiag(R, T, I_n), so that eta_dot = J zeta. Shape (N, N)."""
    n = eta.shape[0]
    J = np.eye(n)
    J[0:3, 0:3] = Rzyx(eta[3], eta[4], eta[5])
    J[3:6, 3:6] = Tzyx(eta[3], eta[4])
    return J


def skew(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix S(a) with S(a) b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
