"""Independent oracle: Kane's method (sympy.physics.mechanics.KanesMethod) for the rigid 9-DOF
``jason_puma`` system, compared against ``uvms.Model`` with rho = 0.

Reference: spec/MODEL.md sections 1 (conventions), 3 (preset ``jason_puma``) and 5 (verification).
The derivation below uses only those numbers and conventions; it does not import or mirror any
code from ``uvms`` except the public API under test (``Model.from_preset``, ``mass_matrix``,
``bias``).

System (rho = 0: no added mass, no buoyancy, no drag; rigid bodies + gravity only):

- NED earth frame N, vehicle body frame B (FRD) at the vehicle CG, orientation ZYX Euler,
  R = Rz(psi) Ry(theta) Rx(phi) (body -> NED).
- Generalised coordinates eta = [x, y, z, phi, theta, psi, q1, q2, q3].
- Generalised speeds (Kane's u1..u9) are the quasi-velocities
  zeta = [u, v, w, p, q, r, dq1, dq2, dq3]: body-frame linear velocity of the CG, body-frame
  angular velocity, joint rates. Kinematic differential equations:
  [xdot, ydot, zdot] = R [u, v, w], [phidot, thetadot, psidot] = T(Theta) [p, q, r],
  qdot_i = dq_i.
- Arm: base at c00 = [1.1, 0, 0.6] m in B, joint 1 axis = B.z, standard DH
  frame_i = frame_{i-1} Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i); link mass, COM and inertia about
  the COM given in DH frame i.
- Gravity 9.81 m/s^2 along +N.z (down).

Kane gives fr + fr* = 0, i.e. ``kane.mass_matrix @ zeta_dot = kane.forcing`` with zero applied
loads other than gravity, so the project's bias vector (``M zeta_dot + n = tau``) must equal
``n = -kane.forcing``. Only M and n are compared, never C (C is not unique).
"""

import time

import numpy as np
import pytest

sp = pytest.importorskip("sympy")
from sympy.physics.mechanics import (  # noqa: E402
    KanesMethod,
    Point,
    ReferenceFrame,
    RigidBody,
    dynamicsymbols,
    inertia,
)

# --- parameters, copied from spec/MODEL.md section 3 (preset jason_puma) --------------------
G_ACC = 9.81  # m/s^2, along +z of NED
M_VEHICLE = 1200.0  # kg
I_VEHICLE = (265.0, 628.0, 605.0)  # kg m^2, about the CG, body axes, products 0
C00 = (1.1, 0.0, 0.6)  # m, arm base in the body frame (FRD)
# standard DH rows (d, a, alpha)
DH = [(0.0, 0.0, -sp.pi / 2), (0.0, 0.4318, 0), (0.1505, 0.0, sp.pi / 2)]
LINK_MASS = (12.96, 22.37, 5.01)  # kg
LINK_INERTIA = (  # kg m^2, about the link COM, DH link frame axes
    (1.0981, 0.1774, 1.1112),
    (0.4036, 0.9684, 0.9664),
    (0.0746, 0.0755, 0.0075),
)
LINK_COM = ((0.0, 0.3088, 0.0), (-0.3289, 0.0, 0.2038), (0.0, 0.0, 0.0))  # m, DH link frame

N_STATES = 4  # random states compared against the project


def _fossen_R_T(phi, th, psi):
    """R(Theta) and T(Theta) exactly as printed in spec/MODEL.md section 1."""
    c, s = sp.cos, sp.sin
    R = sp.Matrix(
        [
            [
                c(psi) * c(th),
                -s(psi) * c(phi) + c(psi) * s(th) * s(phi),
                s(psi) * s(phi) + c(psi) * c(phi) * s(th),
            ],
            [
                s(psi) * c(th),
                c(psi) * c(phi) + s(phi) * s(th) * s(psi),
                -c(psi) * s(phi) + s(th) * s(psi) * c(phi),
            ],
            [-s(th), c(th) * s(phi), c(th) * c(phi)],
        ]
    )
    T = sp.Matrix(
        [
            [1, s(phi) * sp.tan(th), c(phi) * sp.tan(th)],
            [0, c(phi), -s(phi)],
            [0, s(phi) / c(th), c(phi) / c(th)],
        ]
    )
    return R, T


def _derive():
    """Kane's equations of the rigid system; returns a dict of sympy objects and numpy callables."""
    t0 = time.perf_counter()
    qs = dynamicsymbols("x y z phi theta psi q1 q2 q3")
    us = dynamicsymbols("u v w p q r dq1 dq2 dq3")
    x, y, z, phi, th, psi, q1, q2, q3 = qs
    u, v, w, p, q, r, dq1, dq2, dq3 = us

    N = ReferenceFrame("N")
    O = Point("O")
    O.set_vel(N, 0)
    B = N.orientnew("B", "Body", [psi, th, phi], "ZYX")
    # quasi-velocities: body-frame angular velocity and CG velocity set explicitly
    B.set_ang_vel(N, p * B.x + q * B.y + r * B.z)
    G = O.locatenew("G", x * N.x + y * N.y + z * N.z)
    G.set_vel(N, u * B.x + v * B.y + w * B.z)

    R, T = _fossen_R_T(phi, th, psi)
    kd_eqs = (
        list(sp.Matrix([x.diff(), y.diff(), z.diff()]) - R * sp.Matrix([u, v, w]))
        + list(sp.Matrix([phi.diff(), th.diff(), psi.diff()]) - T * sp.Matrix([p, q, r]))
        + [q1.diff() - dq1, q2.diff() - dq2, q3.diff() - dq3]
    )

    bodies = [RigidBody("vehicle", G, B, M_VEHICLE, (inertia(B, *I_VEHICLE), G))]
    loads = [(G, M_VEHICLE * G_ACC * N.z)]

    prev = B  # frame_{i-1}; frame_0 = body axes translated to c00
    P = G.locatenew("P0", C00[0] * B.x + C00[1] * B.y + C00[2] * B.z)
    P.v2pt_theory(G, N, B)
    coms = []
    for i, ((d, a, alpha), m_i, I_i, c_i) in enumerate(zip(DH, LINK_MASS, LINK_INERTIA, LINK_COM)):
        qi, dqi = (q1, q2, q3)[i], (dq1, dq2, dq3)[i]
        A = prev.orientnew(f"A{i + 1}", "Axis", [qi, prev.z])  # Rz(q_i)
        A.set_ang_vel(prev, dqi * prev.z)  # in the generalised speed, not qdot
        L = A.orientnew(f"L{i + 1}", "Axis", [alpha, A.x])  # Rx(alpha_i)
        L.set_ang_vel(A, 0)
        P_new = P.locatenew(f"P{i + 1}", d * prev.z + a * A.x)  # Tz(d_i) Tx(a_i)
        P_new.v2pt_theory(P, N, A)
        C = P_new.locatenew(f"C{i + 1}", c_i[0] * L.x + c_i[1] * L.y + c_i[2] * L.z)
        C.v2pt_theory(P_new, N, L)
        bodies.append(RigidBody(f"link{i + 1}", C, L, m_i, (inertia(L, *I_i), C)))
        loads.append((C, m_i * G_ACC * N.z))
        coms.append(C)
        prev, P = L, P_new

    kane = KanesMethod(N, q_ind=qs, u_ind=us, kd_eqs=kd_eqs)
    kane.kanes_equations(bodies, loads)
    MM, forcing = kane.mass_matrix, kane.forcing
    num = sp.lambdify([qs, us], [MM, forcing], cse=True, modules="numpy")
    return {
        "N": N, "B": B, "G": G, "coms": coms, "qs": qs, "us": us, "R": R,
        "num": num, "seconds": time.perf_counter() - t0,
    }


def _evaluate(oracle, eta, zeta):
    """Kane oracle at a state: (M, n) with M zeta_dot + n = tau, n = -forcing."""
    M, F = oracle["num"](np.asarray(eta, float), np.asarray(zeta, float))
    return np.array(M, dtype=float), -np.array(F, dtype=float).reshape(-1)


@pytest.fixture(scope="module")
def oracle():
    o = _derive()
    print(f"\n[kane oracle] derivation + lambdify: {o['seconds']:.2f} s")
    return o


def _random_states(n=N_STATES, seed=20240601):
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(n):
        eta = np.concatenate(
            [
                # x, y, z (irrelevant for a rigid body + uniform gravity)
                rng.uniform(-1.0, 1.0, 3),
                rng.uniform(-1.0, 1.0, 3),  # phi, theta, psi in +-1 rad (|theta| < pi/2)
                rng.uniform(-np.pi, np.pi, 3),  # joints
            ]
        )
        zeta = rng.uniform(-1.0, 1.0, 9)
        states.append((eta, zeta))
    return states


# --- (1) known values of the derivation itself -----------------------------------------------


def test_kane_frame_orientation_matches_fossen_R(oracle):
    """B's DCM (body -> NED) is Fossen's R = Rz(psi) Ry(theta) Rx(phi) (docs/model.md)."""
    diff = (oracle["N"].dcm(oracle["B"]) - oracle["R"]).applyfunc(sp.simplify)
    assert diff == sp.zeros(3, 3)


def test_kane_link1_com_known_values(oracle):
    """MODEL.md section 3 check values (thesis 5.75, E8): at q = 0 the link-1 COM is at
    [1.1, 0, 0.2912] m in {b}, with velocity [u + 0.2912 q, v - 0.2912 p + 1.1 r, w - 1.1 q]."""
    B, G, N, qs, us = oracle["B"], oracle["G"], oracle["N"], oracle["qs"], oracle["us"]
    at_zero = {qj: 0 for qj in qs[6:]}
    C1 = oracle["coms"][0]

    pos = C1.pos_from(G).to_matrix(B).subs(at_zero)
    np.testing.assert_allclose(
        np.array(pos, dtype=float).ravel(), [1.1, 0.0, 0.2912], rtol=0, atol=1e-12
    )

    vel = C1.vel(N).to_matrix(B).subs(at_zero)  # body-frame components, linear in zeta
    jac = np.array(vel.jacobian(sp.Matrix(us)), dtype=float)
    expected = np.zeros((3, 9))
    #                u  v  w   p       q      r
    expected[0, :6] = [1, 0, 0, 0.0, 0.2912, 0.0]
    expected[1, :6] = [0, 1, 0, -0.2912, 0.0, 1.1]
    expected[2, :6] = [0, 0, 1, 0.0, -1.1, 0.0]
    # joint columns are zero: the COM lies on the joint-1 axis, links 2-3 do not move link 1
    np.testing.assert_allclose(jac, expected, rtol=0, atol=1e-12)


def test_kane_oracle_sanity(oracle):
    """M symmetric positive definite and independent of the vehicle pose; at rest the bias is
    the weight, with the sign of M zeta_dot + n = tau (n[:3] = -R^T [0, 0, W_total])."""
    w_total = (M_VEHICLE + sum(LINK_MASS)) * G_ACC
    for eta, zeta in _random_states():
        M, _ = _evaluate(oracle, eta, zeta)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12 * np.abs(M).max())
        assert np.linalg.eigvalsh(M).min() > 0.0
        eta2 = eta.copy()
        eta2[:6] = 0.3, -0.7, 2.0, -0.4, 0.2, 1.3
        np.testing.assert_allclose(
            _evaluate(oracle, eta2, zeta)[0], M, rtol=0, atol=1e-12 * np.abs(M).max()
        )

        _, n0 = _evaluate(oracle, eta, np.zeros(9))
        phi, th, psi = eta[3:6]
        R = np.array(oracle["R"].subs(dict(zip(oracle["qs"][3:6], (phi, th, psi)))), dtype=float)
        np.testing.assert_allclose(n0[:3], -R.T @ [0.0, 0.0, w_total], rtol=1e-12, atol=1e-9)


# --- (2) the project's rigid model against the Kane oracle -----------------------------------


def test_model_rigid_matches_kane(oracle):
    """uvms.Model('jason_puma', rho=0): M(eta) and bias(eta, zeta) equal the Kane result.

    Tolerance: both sides are double-precision evaluations of the same physics by two different
    routes (symbolic Kane expressions vs the project's numeric algorithm); round-off is ~1e-12
    relative to the largest entry (entries span 1e-3 .. 1e3 in M, up to ~1e4 N in n). So
    rtol = 1e-9 plus atol = 1e-9 * max|.| (per quantity) leaves three orders of margin for
    round-off, while any modelling error (a wrong offset, inertia, sign, frame) shows up at
    >= 1e-4 relative.
    """
    from uvms import Model

    model = Model.from_preset("jason_puma", rho=0.0)
    assert model.ndof == 9

    rows, failures = [], []
    for k, (eta, zeta) in enumerate(_random_states()):
        M_ref, n_ref = _evaluate(oracle, eta, zeta)
        M = np.asarray(model.mass_matrix(eta.copy()), dtype=float)
        n = np.asarray(model.bias(eta.copy(), zeta.copy()), dtype=float)
        assert M.shape == (9, 9) and n.shape == (9,)
        errM = np.abs(M - M_ref).max() / np.abs(M_ref).max()
        errn = np.abs(n - n_ref).max() / np.abs(n_ref).max()
        rows.append((k, errM, errn))
        for name, got, ref in (("M", M, M_ref), ("bias", n, n_ref)):
            try:
                np.testing.assert_allclose(
                    got, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max(), err_msg=f"{name}, state {k}"
                )
            except AssertionError as exc:
                failures.append(str(exc))

    print("\n[kane oracle] max |error| / max |reference| per state:")
    for k, errM, errn in rows:
        print(f"  state {k}: M {errM:.3e}   bias {errn:.3e}")
    print(f"  overall: M {max(r[1] for r in rows):.3e}   bias {max(r[2] for r in rows):.3e}")
    assert not failures, "\n".join(failures)
