"""Hydrodynamic coefficient formulas (pure functions, evaluated once per model).

Added mass of a prolate spheroid [Imlay 1961; Fossen 2021 §8.4.2] and of a cylinder
[DNV-RP-C205, C_a = 1], spatial transforms of 6x6 inertias [Fossen's H matrix], and the
Gauss-Legendre strip-theory quadrature for link drag [Antonelli, Underwater Robots, ch. 2].
The velocity-dependent evaluation (restoring, drag, Kirchhoff terms) is in
:mod:`uvms.dynamics`.
"""

from __future__ import annotations

import math

import numpy as np

from .conventions import skew

#: Gauss-Legendre points per link for strip-theory drag (docs/model.md).
N_QUAD = 8


def spheroid_added_mass(a: float, b: float, rho: float) -> np.ndarray:
    """Added-mass matrix of a prolate spheroid, semi-axes ``a`` (along x) > ``b``. (6, 6).

    Parameters
    ----------
    a, b : float
        Semi-axes, m (a along the body x axis).
    rho : float
        Water density, kg/m^3.
    """
    if not (a > b > 0):
        raise ValueError(f"spheroid semi-axes a = {a!r}, b = {b!r}: a > b > 0 is required")
    e = math.sqrt(1.0 - (b / a) ** 2)  # the eccentricity: the thesis drops the square root
    lg = math.log((1.0 + e) / (1.0 - e))
    alpha0 = 2.0 * (1.0 - e**2) / e**3 * (0.5 * lg - e)
    beta0 = 1.0 / e**2 - (1.0 - e**2) / (2.0 * e**3) * lg
    m_f = 4.0 / 3.0 * math.pi * rho * a * b**2
    A11 = alpha0 / (2.0 - alpha0) * m_f
    A22 = beta0 / (2.0 - beta0) * m_f
    A55 = (0.2 * (b**2 - a**2) ** 2 * (alpha0 - beta0)
           / (2.0 * (b**2 - a**2) + (b**2 + a**2) * (beta0 - alpha0)) * m_f)
    return np.diag([A11, A22, A22, 0.0, A55, A55])


def H_matrix(r: np.ndarray) -> np.ndarray:
    """Fossen's H(r): [v_P; w] = H(r) [v_O; w] for a point P at r from O. (6, 6)."""
    H = np.eye(6)
    H[0:3, 3:6] = skew(r).T
    return H


def move_inertia(I_P: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Express a 6x6 inertia given about point P (at r from O, same axes) about O."""
    H = H_matrix(r)
    return H.T @ I_P @ H


def rotate_inertia(I6: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotate a 6x6 inertia from axes A to axes B, where R maps A-coordinates to B."""
    X = np.zeros((6, 6))
    X[0:3, 0:3] = R
    X[3:6, 3:6] = R
    return X @ I6 @ X.T


def rigid_inertia(mass: float, com: np.ndarray, I_com: np.ndarray) -> np.ndarray:
    """6x6 rigid-body inertia about the frame origin, for a COM at ``com``. (6, 6)."""
    I_c = np.zeros((6, 6))
    I_c[0:3, 0:3] = mass * np.eye(3)
    I_c[3:6, 3:6] = I_com
    return move_inertia(I_c, np.asarray(com, dtype=float))


def _perpendicular_frame(axis: np.ndarray) -> np.ndarray:
    """Rotation whose first column is ``axis`` (cylinder axes -> link axes)."""
    axis = axis / np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e2 = np.cross(axis, helper)
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(axis, e2)
    return np.column_stack([axis, e2, e3])


def cylinder_added_mass(radius: float, length: float, axis: np.ndarray,
                        centre: np.ndarray, rho: float, C_a: float = 1.0) -> np.ndarray:
    """Added mass of a slender cylinder about the link-frame origin, link axes. (6, 6).

    ``k = C_a rho pi r^2 L``; about the centre in cylinder axes (axis first)
    ``diag(0, k, k, 0, k L^2/12, k L^2/12)`` [DNV-RP-C205; the thesis's constants corrected:
    docs/thesis.md, errata].
    """
    k = C_a * rho * math.pi * radius**2 * length
    M_c = np.diag([0.0, k, k, 0.0, k * length**2 / 12.0, k * length**2 / 12.0])
    M_link_axes = rotate_inertia(M_c, _perpendicular_frame(np.asarray(axis, dtype=float)))
    return move_inertia(M_link_axes, np.asarray(centre, dtype=float))


def strip_quadrature(length: float, axis: np.ndarray, centre: np.ndarray,
                     n: int = N_QUAD) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre stations along a link cylinder.

    Returns
    -------
    points : (n, 3) positions of the stations in the link frame, m
    weights : (n,) integration weights along the cylinder, m (they sum to ``length``)
    """
    x, w = np.polynomial.legendre.leggauss(n)
    s = 0.5 * length * x
    points = np.asarray(centre, float)[None, :] + s[:, None] * np.asarray(axis, float)[None, :]
    return points, 0.5 * length * w
