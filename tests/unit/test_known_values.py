"""Known values from spec/MODEL.md, table-driven."""

import math

import numpy as np
import pytest

from uvms import Model, get_preset
from uvms.conventions import Rzyx, Tzyx, wrap_angle
from uvms.hydro import cylinder_added_mass, spheroid_added_mass, strip_quadrature


# MODEL.md §2 check: a = 1.1 m, b = 0.504 m, rho = 1025 gives m_f ~ 1200 kg, A11 ~ 225 kg,
# A22 ~ 873 kg, A55 ~ 101 kg m^2. The spec quotes 3 significant figures: rtol 5e-3.
@pytest.mark.parametrize("index, expected", [(0, 225.0), (1, 873.0), (2, 873.0),
                                             (3, 0.0), (4, 101.0), (5, 101.0)])
def test_spheroid_added_mass(index, expected):
    A = spheroid_added_mass(1.1, 0.504, 1025.0)
    assert A[index, index] == pytest.approx(expected, rel=5e-3, abs=1e-12)


def test_spheroid_displaced_mass_and_limits():
    a, b, rho = 1.1, 0.504, 1025.0
    assert 4.0 / 3.0 * math.pi * rho * a * b**2 == pytest.approx(1200.0, rel=5e-3)
    # a sphere is the limit b -> a: A11 = A22 = m_f / 2 (classical), A55 -> 0
    A = spheroid_added_mass(1.0, 0.999999, 1000.0)
    m_f = 4.0 / 3.0 * math.pi * 1000.0
    # the e -> 0 limit loses digits in alpha0, beta0 (cancellation ~1/e^3): rtol 1e-3
    assert A[0, 0] == pytest.approx(m_f / 2, rel=1e-3)
    assert A[1, 1] == pytest.approx(m_f / 2, rel=1e-3)
    assert abs(A[4, 4]) < 1e-3 * m_f


def test_link1_com_position_and_velocity():
    """MODEL.md §3: at q = 0 the link-1 COM is at [1.1, 0, 0.2912] m in {b}, and its
    velocity is [u + 0.2912 q, v - 0.2912 p + 1.1 r, w - 1.1 q] (thesis eq. 5.75)."""
    m = Model.from_preset("jason_puma")
    link1 = get_preset("jason_puma").arm.links[0]
    rng = np.random.default_rng(3)
    eta = np.concatenate([rng.uniform(-1, 1, 6), np.zeros(3)])
    zeta = np.concatenate([rng.uniform(-1, 1, 6), np.zeros(3)])
    R, p, v = m.body_frames(eta, zeta)
    R_b1 = R[0].T @ R[1]                                  # link-1 axes -> body axes
    com_b = R[0].T @ (p[1] + R[1] @ np.array(link1.com) - p[0])
    np.testing.assert_allclose(com_b, [1.1, 0.0, 0.2912], atol=1e-12)  # exact arithmetic
    v_com_b = R_b1 @ (v[1, 0:3] + np.cross(v[1, 3:6], np.array(link1.com)))
    u, vv, w, pp, q, r = zeta[:6]
    np.testing.assert_allclose(
        v_com_b, [u + 0.2912 * q, vv - 0.2912 * pp + 1.1 * r, w - 1.1 * q], atol=1e-12)


def test_cylinder_added_mass_on_axis():
    """A cylinder along x centred at the origin: no axial added mass, k = rho pi r^2 L
    across, k L^2 / 12 in pitch and yaw (DNV-RP-C205, C_a = 1)."""
    r, L, rho = 0.1, 2.0, 1000.0
    A = cylinder_added_mass(r, L, np.array([1.0, 0, 0]), np.zeros(3), rho)
    k = rho * math.pi * r**2 * L
    np.testing.assert_allclose(np.diag(A), [0, k, k, 0, k * L**2 / 12, k * L**2 / 12],
                               rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(A, A.T, atol=1e-12)


def test_gauss_legendre_integrates_cubic_exactly():
    pts, w = strip_quadrature(0.62, np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.3088, 0.0]))
    assert w.sum() == pytest.approx(0.62, rel=1e-14)
    s = pts[:, 1] - 0.3088
    assert np.sum(w * s**2) == pytest.approx(0.62**3 / 12, rel=1e-12)


def test_rotation_and_euler_rate_known_values():
    np.testing.assert_allclose(Rzyx(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(Rzyx(0, math.pi / 2 - 0.3, 0) @ [0, 0, 1],
                               [math.cos(0.3), 0, math.sin(0.3)], atol=1e-15)
    R = Rzyx(0.3, -0.4, 2.0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(Tzyx(0.0, 0.0), np.eye(3), atol=0)
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_mares_restoring_matches_fossen_gvect():
    """Vehicle alone: the restoring part of the bias equals Fossen's gvect(W, B, theta,
    phi, r_g, r_b) (MODEL.md §2). Evaluated at zeta = 0 with drag off."""
    m = Model.from_preset("mares", drag=False)
    W = 32.0 * 9.81
    B = W
    r_b = np.array([0.0, 0.0, -0.0044])
    for phi, theta in [(0.1, 0.2), (-0.5, 0.3), (0.9, -1.0)]:
        sth, cth, sphi, cphi = math.sin(theta), math.cos(theta), math.sin(phi), math.cos(phi)
        g_ref = np.array([
            (W - B) * sth, -(W - B) * cth * sphi, -(W - B) * cth * cphi,
            r_b[1] * B * cth * cphi - r_b[2] * B * cth * sphi,   # r_g = 0
            -r_b[2] * B * sth - r_b[0] * B * cth * cphi,
            r_b[0] * B * cth * sphi + r_b[1] * B * sth])
        n = m.bias(np.array([1.0, 2.0, 3.0, phi, theta, 0.7]), np.zeros(6))
        np.testing.assert_allclose(n, g_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["mares", "jason_puma"])
def test_every_parameter_has_unit_and_provenance(name):
    """Parameters are data with provenance: every numeric field of the vehicle and the links
    has a unit in its metadata and a provenance entry tagged [S] (sourced) or [A]
    (assumed)."""
    import dataclasses
    preset = get_preset(name)
    bodies = [preset.vehicle] + (list(preset.arm.links) if preset.arm else [])
    for body in bodies:
        for f in dataclasses.fields(body):
            if f.name == "provenance":
                continue
            assert f.metadata.get("unit"), f"{type(body).__name__}.{f.name}: no unit"
            tag = body.provenance.get(f.name, "")
            assert tag[:3] in ("[S]", "[A]"), f"{type(body).__name__}.{f.name}: {tag!r}"
