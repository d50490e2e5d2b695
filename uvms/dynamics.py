"""Compiled multibody kernels: kinematics, Kirchhoff-Newton-Euler bias, mass matrix, solve.

Method (MODEL.md §2). Every body j (vehicle j = 0, links j = 1..n) has a 6x6 generalised
inertia ``I_j = I_RB,j + M_A,j`` about its frame origin, in its own axes, spatial vectors
ordered [linear; angular]. Kirchhoff's equations have the rigid-body spatial form

    f_j = I_RB a_j + v_j x* (I_RB v_j) + M_A a_r,j + v_r,j x* (M_A v_r,j) - w_restoring - w_drag

with ``v x* h = [w x h_lin ; w x h_ang + v_lin x h_lin]`` and, for a uniform constant current
v_c (NED), ``v_r = v - [R_j^T v_c; 0]`` and ``a_r = a + [w x R_j^T v_c; 0]``. One forward pass
gives the body velocities, the velocity-product accelerations and the body Jacobians J_j
(columns = partial velocities, as in Kane's method); then

    M = sum_j J_j^T I_j J_j,     n(q, zeta) = sum_j J_j^T f_j(zeta_dot = 0)

so ``M zeta_dot + n = tau + tau_ext`` (n = C zeta + D zeta_r + g). The kernels are numba
functions over one packed parameter array ``P`` (layout below, written by
:func:`uvms.model.pack_parameters`) and a preallocated workspace: they allocate nothing
and return an integer status (``STATUS_*``) instead of raising.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

# ---- packed parameter layout -------------------------------------------------------------
H_NB = 0        # number of bodies
H_CUR = 1       # current, NED (3)
H_DRAG = 4      # 1.0 if drag is evaluated
HDR = 8

O_IRB = 0       # rigid-body inertia about the body origin (36, row-major)
O_IMA = 36      # added-mass inertia about the body origin (36)
O_RFIX = 72     # joint frame axes in the parent frame (9)
O_PFIX = 81     # joint frame origin in the parent frame (3)
O_RLINK = 84    # body frame axes in the (rotated) joint frame, Rx(alpha) (9)
O_PLINK = 93    # body frame origin in the (rotated) joint frame, [a, 0, d] (3)
O_S = 96        # joint motion subspace in body coordinates (6)
O_W = 102       # weight, N
O_B = 103       # buoyancy, N
O_RG = 104      # centre of gravity, body frame (3)
O_RB = 107      # centre of buoyancy, body frame (3)
O_DLIN = 110    # linear damping on [v_r; w] (6)
O_DQUAD = 116   # quadratic damping (6)
O_AXIS = 122    # strip-theory cylinder axis, body frame (3)
O_NQ = 125      # number of strip-theory stations
O_QUAD = 126    # stations: x, y, z, coefficient (1/2 rho C_D 2r * weight) (4 per station)
MAX_QUAD = 8
O_ITOT = O_QUAD + 4 * MAX_QUAD  # I_RB + M_A (36)
BLK = O_ITOT + 36

# workspace per body: Rn (9), pn (3), Rpc (9), ppc (3), v (6), a (6), f (6), Jac (6 N)
W_RN, W_PN, W_RPC, W_PPC, W_V, W_A, W_F, W_JAC = 0, 9, 12, 21, 24, 30, 36, 42

STATUS_OK = 0
STATUS_BAD_ETA = 1
STATUS_BAD_ZETA = 2
STATUS_BAD_TAU = 3
STATUS_BAD_TAU_EXT = 4
STATUS_SINGULAR_ATTITUDE = 5
STATUS_NOT_SPD = 6
STATUS_NONFINITE_RESULT = 7
STATUS_BAD_STEP = 8

#: |cos(theta)| below this is refused (same value as conventions.COS_THETA_MIN).
from .conventions import COS_THETA_MIN  # noqa: E402


def workspace_size(nb: int, ndof: int) -> int:
    """Length of the float64 workspace the kernels need."""
    # bodies | mass-matrix scratch (6N) | M (N*N) | n (N) | spare (N*N + 5N) | RK4 (8N)
    return nb * (W_JAC + 6 * ndof) + 2 * ndof * ndof + 14 * ndof


@njit
def _all_finite(x):
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@njit
def _check_state(eta, zeta):
    """STATUS_OK, or which of the two state vectors has a non-finite entry."""
    if not _all_finite(eta):
        return STATUS_BAD_ETA
    if not _all_finite(zeta):
        return STATUS_BAD_ZETA
    return STATUS_OK


@njit
def _rotation(eta):
    """R = Rz(psi) Ry(theta) Rx(phi), body -> NED (conventions.Rzyx), row-major as a
    9-tuple, from the Euler angles eta[3:6]. The one place the kernels write it out."""
    cf, sf = math.cos(eta[3]), math.sin(eta[3])
    ct, st = math.cos(eta[4]), math.sin(eta[4])
    cp, sp = math.cos(eta[5]), math.sin(eta[5])
    return (cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st,
            sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf,
            -st, ct * sf, ct * cf)


@njit
def _forward_pass(P, eta, zeta, ws, N):
    """Kinematics, velocities, velocity-product accelerations and Jacobians of all bodies."""
    nb = int(P[H_NB])
    stride = W_JAC + 6 * N
    # vehicle: rotation body -> NED
    b = ws[0:stride]
    Rn = b[W_RN:W_RN + 9]
    R = _rotation(eta)
    for k in range(9):
        Rn[k] = R[k]
    for k in range(3):
        b[W_PN + k] = eta[k]
    for k in range(6):
        b[W_V + k] = zeta[k]
        b[W_A + k] = 0.0
    jac = b[W_JAC:W_JAC + 6 * N]
    for k in range(6 * N):
        jac[k] = 0.0
    for k in range(6):
        jac[k * N + k] = 1.0

    for j in range(1, nb):
        o = HDR + j * BLK
        p = ws[(j - 1) * stride:j * stride]
        c = ws[j * stride:(j + 1) * stride]
        qj = eta[5 + j]
        cq, sq = math.cos(qj), math.sin(qj)
        # Rj = RFIX Rz(q) ; child axes in parent: Rpc = Rj RLINK ; origin ppc = PFIX + Rj PLINK
        Rj = c[W_F:W_F + 9]  # scratch (W_F and the first 3 Jacobian entries, rewritten below)
        for r in range(3):
            a0 = P[o + O_RFIX + 3 * r]
            a1 = P[o + O_RFIX + 3 * r + 1]
            Rj[3 * r] = a0 * cq + a1 * sq
            Rj[3 * r + 1] = -a0 * sq + a1 * cq
            Rj[3 * r + 2] = P[o + O_RFIX + 3 * r + 2]
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Rj[3 * r + k] * P[o + O_RLINK + 3 * k + s]
                c[W_RPC + 3 * r + s] = acc
            acc = P[o + O_PFIX + r]
            for k in range(3):
                acc += Rj[3 * r + k] * P[o + O_PLINK + k]
            c[W_PPC + r] = acc
        # NED orientation and position
        for r in range(3):
            for s in range(3):
                acc = 0.0
                for k in range(3):
                    acc += p[W_RN + 3 * r + k] * c[W_RPC + 3 * k + s]
                c[W_RN + 3 * r + s] = acc
            acc = p[W_PN + r]
            for k in range(3):
                acc += p[W_RN + 3 * r + k] * c[W_PPC + k]
            c[W_PN + r] = acc
        # motion transform parent -> child: w_c = R^T w_p ; v_c = R^T (v_p + w_p x ppc)
        px, py, pz = c[W_PPC], c[W_PPC + 1], c[W_PPC + 2]
        qd = zeta[5 + j]
        _transform_motion(c, W_RPC, px, py, pz, p, W_V, c, W_V)
        _transform_motion(c, W_RPC, px, py, pz, p, W_A, c, W_A)
        for col in range(N):   # the parent's Jacobian has nonzero columns 0 .. 4+j only
            if col < 5 + j:
                _transform_motion_col(c, W_RPC, px, py, pz, p, W_JAC, c, W_JAC, col, N)
            else:
                for r in range(6):
                    c[W_JAC + r * N + col] = 0.0
        # add the joint: v += S qd ; a += v x (S qd) ; Jac[:, 5+j] += S
        sl0, sl1, sl2 = P[o + O_S] * qd, P[o + O_S + 1] * qd, P[o + O_S + 2] * qd
        sa0, sa1, sa2 = P[o + O_S + 3] * qd, P[o + O_S + 4] * qd, P[o + O_S + 5] * qd
        for k in range(6):
            c[W_V + k] += P[o + O_S + k] * qd
            c[W_JAC + k * N + 5 + j] += P[o + O_S + k]
        vl0, vl1, vl2 = c[W_V], c[W_V + 1], c[W_V + 2]
        w0, w1, w2 = c[W_V + 3], c[W_V + 4], c[W_V + 5]
        # motion cross product v x m = [w x m_lin + v_lin x m_ang ; w x m_ang]
        c[W_A] += (w1 * sl2 - w2 * sl1) + (vl1 * sa2 - vl2 * sa1)
        c[W_A + 1] += (w2 * sl0 - w0 * sl2) + (vl2 * sa0 - vl0 * sa2)
        c[W_A + 2] += (w0 * sl1 - w1 * sl0) + (vl0 * sa1 - vl1 * sa0)
        c[W_A + 3] += w1 * sa2 - w2 * sa1
        c[W_A + 4] += w2 * sa0 - w0 * sa2
        c[W_A + 5] += w0 * sa1 - w1 * sa0


@njit
def _transform_motion(R, oR, px, py, pz, src, os_, dst, od):
    """dst[od:od+6] = X src[os_:os_+6] for the parent->child transform (R child->parent)."""
    vl0, vl1, vl2 = src[os_], src[os_ + 1], src[os_ + 2]
    w0, w1, w2 = src[os_ + 3], src[os_ + 4], src[os_ + 5]
    t0 = vl0 + (w1 * pz - w2 * py)
    t1 = vl1 + (w2 * px - w0 * pz)
    t2 = vl2 + (w0 * py - w1 * px)
    for s in range(3):
        dst[od + s] = R[oR + s] * t0 + R[oR + 3 + s] * t1 + R[oR + 6 + s] * t2
        dst[od + 3 + s] = R[oR + s] * w0 + R[oR + 3 + s] * w1 + R[oR + 6 + s] * w2


@njit
def _transform_motion_col(R, oR, px, py, pz, src, os_, dst, od, col, N):
    """Column ``col`` of a (6, N) row-major block: dst = X src."""
    vl0, vl1, vl2 = src[os_ + col], src[os_ + N + col], src[os_ + 2 * N + col]
    w0, w1, w2 = src[os_ + 3 * N + col], src[os_ + 4 * N + col], src[os_ + 5 * N + col]
    t0 = vl0 + (w1 * pz - w2 * py)
    t1 = vl1 + (w2 * px - w0 * pz)
    t2 = vl2 + (w0 * py - w1 * px)
    for s in range(3):
        dst[od + s * N + col] = R[oR + s] * t0 + R[oR + 3 + s] * t1 + R[oR + 6 + s] * t2
        dst[od + (3 + s) * N + col] = R[oR + s] * w0 + R[oR + 3 + s] * w1 + R[oR + 6 + s] * w2


@njit
def _cross_star(v, h, out, sign):
    """out += sign * (v x* h), v x* h = [w x h_lin ; w x h_ang + v_lin x h_lin]."""
    vl0, vl1, vl2, w0, w1, w2 = v[0], v[1], v[2], v[3], v[4], v[5]
    hl0, hl1, hl2, ha0, ha1, ha2 = h[0], h[1], h[2], h[3], h[4], h[5]
    out[0] += sign * (w1 * hl2 - w2 * hl1)
    out[1] += sign * (w2 * hl0 - w0 * hl2)
    out[2] += sign * (w0 * hl1 - w1 * hl0)
    out[3] += sign * ((w1 * ha2 - w2 * ha1) + (vl1 * hl2 - vl2 * hl1))
    out[4] += sign * ((w2 * ha0 - w0 * ha2) + (vl2 * hl0 - vl0 * hl2))
    out[5] += sign * ((w0 * ha1 - w1 * ha0) + (vl0 * hl1 - vl1 * hl0))


@njit
def _body_forces(P, ws, N, drag_only):
    """Body wrenches f_j at zeta_dot = 0 (into W_F). With ``drag_only`` only -w_drag."""
    nb = int(P[H_NB])
    stride = W_JAC + 6 * N
    use_drag = P[H_DRAG] != 0.0
    h = np.empty(6)
    vr = np.empty(6)
    for j in range(nb):
        o = HDR + j * BLK
        c = ws[j * stride:(j + 1) * stride]
        v = c[W_V:W_V + 6]
        a = c[W_A:W_A + 6]
        f = c[W_F:W_F + 6]
        # current in body coordinates: R^T v_c (R = Rn, body -> NED)
        vc0 = c[W_RN] * P[H_CUR] + c[W_RN + 3] * P[H_CUR + 1] + c[W_RN + 6] * P[H_CUR + 2]
        vc1 = c[W_RN + 1] * P[H_CUR] + c[W_RN + 4] * P[H_CUR + 1] + c[W_RN + 7] * P[H_CUR + 2]
        vc2 = c[W_RN + 2] * P[H_CUR] + c[W_RN + 5] * P[H_CUR + 1] + c[W_RN + 8] * P[H_CUR + 2]
        for k in range(6):
            vr[k] = v[k]
        vr[0] -= vc0
        vr[1] -= vc1
        vr[2] -= vc2
        for k in range(6):
            f[k] = 0.0
        if not drag_only:
            # rigid body: I_RB a + v x* (I_RB v)
            for r in range(6):
                acc_a = 0.0
                acc_v = 0.0
                for s in range(6):
                    acc_a += P[o + O_IRB + 6 * r + s] * a[s]
                    acc_v += P[o + O_IRB + 6 * r + s] * v[s]
                f[r] += acc_a
                h[r] = acc_v
            _cross_star(v, h, f, 1.0)
            # added mass: M_A a_r + v_r x* (M_A v_r), a_r = a + [w x v_c ; 0]
            w0, w1, w2 = v[3], v[4], v[5]
            ar0 = a[0] + (w1 * vc2 - w2 * vc1)
            ar1 = a[1] + (w2 * vc0 - w0 * vc2)
            ar2 = a[2] + (w0 * vc1 - w1 * vc0)
            for r in range(6):
                ma = P[o + O_IMA + 6 * r] * ar0 + P[o + O_IMA + 6 * r + 1] * ar1 \
                    + P[o + O_IMA + 6 * r + 2] * ar2
                acc_v = 0.0
                for s in range(3, 6):
                    ma += P[o + O_IMA + 6 * r + s] * a[s]
                for s in range(6):
                    acc_v += P[o + O_IMA + 6 * r + s] * vr[s]
                f[r] += ma
                h[r] = acc_v
            _cross_star(vr, h, f, 1.0)
            # restoring: weight W at r_g, buoyancy B at r_b, along NED +z: k = R^T e3
            k0, k1, k2 = c[W_RN + 6], c[W_RN + 7], c[W_RN + 8]
            W, B = P[o + O_W], P[o + O_B]
            f[0] -= (W - B) * k0
            f[1] -= (W - B) * k1
            f[2] -= (W - B) * k2
            g0, g1, g2 = P[o + O_RG], P[o + O_RG + 1], P[o + O_RG + 2]
            b0, b1, b2 = P[o + O_RB], P[o + O_RB + 1], P[o + O_RB + 2]
            f[3] -= W * (g1 * k2 - g2 * k1) - B * (b1 * k2 - b2 * k1)
            f[4] -= W * (g2 * k0 - g0 * k2) - B * (b2 * k0 - b0 * k2)
            f[5] -= W * (g0 * k1 - g1 * k0) - B * (b0 * k1 - b1 * k0)
        if use_drag:
            # vehicle-type drag on [v_r; w]: (D_lin + diag(d_quad |v_r|)) v_r
            for k in range(6):
                f[k] += (P[o + O_DLIN + k] + P[o + O_DQUAD + k] * abs(vr[k])) * vr[k]
            # strip theory along the cylinder: dF = -c |v_perp| v_perp, dM = p x dF
            nq = int(P[o + O_NQ])
            e0, e1, e2 = P[o + O_AXIS], P[o + O_AXIS + 1], P[o + O_AXIS + 2]
            w0, w1, w2 = vr[3], vr[4], vr[5]
            for iq in range(nq):
                oq = o + O_QUAD + 4 * iq
                x, y, z, coef = P[oq], P[oq + 1], P[oq + 2], P[oq + 3]
                u0 = vr[0] + (w1 * z - w2 * y)
                u1 = vr[1] + (w2 * x - w0 * z)
                u2 = vr[2] + (w0 * y - w1 * x)
                ax = u0 * e0 + u1 * e1 + u2 * e2
                n0, n1, n2 = u0 - ax * e0, u1 - ax * e1, u2 - ax * e2
                sc = coef * math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                F0, F1, F2 = -sc * n0, -sc * n1, -sc * n2
                f[0] -= F0
                f[1] -= F1
                f[2] -= F2
                f[3] -= y * F2 - z * F1
                f[4] -= z * F0 - x * F2
                f[5] -= x * F1 - y * F0


@njit
def _project_forces(P, ws, N, n_out):
    """n_out = sum_j J_j^T f_j."""
    nb = int(P[H_NB])
    stride = W_JAC + 6 * N
    for i in range(N):
        n_out[i] = 0.0
    for j in range(nb):
        c = ws[j * stride:(j + 1) * stride]
        for r in range(6):
            fr = c[W_F + r]
            for i in range(6 + j):   # nonzero Jacobian columns of body j
                n_out[i] += c[W_JAC + r * N + i] * fr
    return


@njit
def _mass_matrix(P, ws, N, M_out):
    """M_out = sum_j J_j^T (I_RB + M_A) J_j (N x N, row-major flat)."""
    nb = int(P[H_NB])
    stride = W_JAC + 6 * N
    tmp = ws[nb * stride:nb * stride + 6 * N]
    for i in range(N * N):
        M_out[i] = 0.0
    # vehicle: J_0 = [I_6 0], its block is I_0 itself
    for r in range(6):
        for s in range(6):
            M_out[r * N + s] = P[HDR + O_ITOT + 6 * r + s]
    for j in range(1, nb):
        o = HDR + j * BLK + O_ITOT
        jac = ws[j * stride + W_JAC:(j + 1) * stride]
        ncol = 6 + j   # nonzero columns of J_j in a chain: 0 .. 5+j
        for r in range(6):
            for col in range(ncol):
                tmp[r * N + col] = 0.0
            for s in range(6):
                Irs = P[o + 6 * r + s]
                for col in range(ncol):
                    tmp[r * N + col] += Irs * jac[s * N + col]
        for r in range(6):
            for i in range(ncol):
                Jri = jac[r * N + i]
                for k in range(i, ncol):
                    M_out[i * N + k] += Jri * tmp[r * N + k]
    for i in range(N):
        for k in range(i + 1, N):
            M_out[k * N + i] = M_out[i * N + k]


@njit
def _cholesky_solve(A, b, N):
    """Solve A x = b in place (A: N x N flat SPD, overwritten by its Cholesky factor; b -> x).

    Returns False if A is not numerically positive definite.
    """
    for j in range(N):
        d = A[j * N + j]
        for k in range(j):
            d -= A[j * N + k] * A[j * N + k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        A[j * N + j] = d
        for i in range(j + 1, N):
            s = A[i * N + j]
            for k in range(j):
                s -= A[i * N + k] * A[j * N + k]
            A[i * N + j] = s / d
    for i in range(N):
        s = b[i]
        for k in range(i):
            s -= A[i * N + k] * b[k]
        b[i] = s / A[i * N + i]
    for i in range(N - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, N):
            s -= A[k * N + i] * b[k]
        b[i] = s / A[i * N + i]
    return True


@njit
def mass_and_bias(P, eta, zeta, ws, M_out, n_out):
    """Fill M (flat N*N) and n (N) at (eta, zeta). Returns a status."""
    N = eta.shape[0]
    st = _check_state(eta, zeta)
    if st != STATUS_OK:
        return st
    _forward_pass(P, eta, zeta, ws, N)
    _body_forces(P, ws, N, False)
    _project_forces(P, ws, N, n_out)
    _mass_matrix(P, ws, N, M_out)
    return STATUS_OK


@njit
def drag_force(P, eta, zeta, ws, n_out):
    """The drag part d(zeta_r) of the bias vector (generalised forces). Returns a status."""
    N = eta.shape[0]
    st = _check_state(eta, zeta)
    if st != STATUS_OK:
        return st
    _forward_pass(P, eta, zeta, ws, N)
    _body_forces(P, ws, N, True)
    _project_forces(P, ws, N, n_out)
    return STATUS_OK


@njit
def _accel(P, eta, zeta, tau, tau_ext, ws, out):
    """zeta_dot into ``out`` (no input checks)."""
    N = eta.shape[0]
    nb = int(P[H_NB])
    o = nb * (W_JAC + 6 * N) + 6 * N
    M = ws[o:o + N * N]
    n = ws[o + N * N:o + N * N + N]
    _forward_pass(P, eta, zeta, ws, N)
    _body_forces(P, ws, N, False)
    _project_forces(P, ws, N, n)
    _mass_matrix(P, ws, N, M)
    for i in range(N):
        out[i] = tau[i] + tau_ext[i] - n[i]
    if not _cholesky_solve(M, out, N):
        return STATUS_NOT_SPD
    return STATUS_OK


@njit
def forward_dynamics(P, eta, zeta, tau, tau_ext, ws, out):
    """zeta_dot = M^-1 (tau + tau_ext - n) into ``out``. Returns a status."""
    st = _check_state(eta, zeta)
    if st != STATUS_OK:
        return st
    if not _all_finite(tau):
        return STATUS_BAD_TAU
    if not _all_finite(tau_ext):
        return STATUS_BAD_TAU_EXT
    st = _accel(P, eta, zeta, tau, tau_ext, ws, out)
    if st != STATUS_OK:
        return st
    if not _all_finite(out):
        return STATUS_NONFINITE_RESULT
    return STATUS_OK


@njit
def _kinematics(eta, zeta, out):
    """eta_dot = blockdiag(R, T, I) zeta into ``out``. Returns a status (singular attitude)."""
    cf, sf = math.cos(eta[3]), math.sin(eta[3])
    ct, st = math.cos(eta[4]), math.sin(eta[4])
    if abs(ct) < COS_THETA_MIN:
        return STATUS_SINGULAR_ATTITUDE
    R = _rotation(eta)
    u, v, w, p, q, r = zeta[0], zeta[1], zeta[2], zeta[3], zeta[4], zeta[5]
    out[0] = R[0] * u + R[1] * v + R[2] * w
    out[1] = R[3] * u + R[4] * v + R[5] * w
    out[2] = R[6] * u + R[7] * v + R[8] * w
    out[3] = p + (sf * q + cf * r) * st / ct
    out[4] = cf * q - sf * r
    out[5] = (sf * q + cf * r) / ct
    for i in range(6, eta.shape[0]):
        out[i] = zeta[i]
    return STATUS_OK


@njit
def kinematics(eta, zeta, out):
    """Checked eta_dot. Returns a status."""
    st = _check_state(eta, zeta)
    if st != STATUS_OK:
        return st
    return _kinematics(eta, zeta, out)


@njit
def wrap_pi(a):
    """One angle wrapped to (-pi, pi]: the arithmetic of ``conventions.wrap_angle``
    (floored modulo, -pi mapped to pi), so the same bits."""
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


@njit
def tracking_error(eta, eta_dot, eta_d, eta_d_dot, e, e_dot):
    """e = eta - eta_d with the angular entries (index >= 3) wrapped to (-pi, pi], and
    e_dot = eta_dot - eta_d_dot, into ``e`` and ``e_dot``."""
    for i in range(eta.shape[0]):
        d = eta[i] - eta_d[i]
        e[i] = wrap_pi(d) if i >= 3 else d
        e_dot[i] = eta_dot[i] - eta_d_dot[i]


@njit
def body_command(eta, tau_e, tau_max, tau_unsat, tau):
    """tau_unsat = J(eta)^T tau_e (J = blockdiag(R, T, I), MODEL.md §1) and tau = tau_unsat
    clipped to [-tau_max, tau_max] (a NaN stays NaN). Returns a status (singular
    attitude)."""
    cf, sf = math.cos(eta[3]), math.sin(eta[3])
    ct = math.cos(eta[4])
    if abs(ct) < COS_THETA_MIN:
        return STATUS_SINGULAR_ATTITUDE
    tt = math.tan(eta[4])
    R = _rotation(eta)
    x, y, z = tau_e[0], tau_e[1], tau_e[2]
    tau_unsat[0] = R[0] * x + R[3] * y + R[6] * z           # R^T [x, y, z]
    tau_unsat[1] = R[1] * x + R[4] * y + R[7] * z
    tau_unsat[2] = R[2] * x + R[5] * y + R[8] * z
    # T^T [a, b, c] with T the Euler-rate transform (conventions.Tzyx)
    a, b, c = tau_e[3], tau_e[4], tau_e[5]
    tau_unsat[3] = a
    tau_unsat[4] = sf * tt * a + cf * b + sf / ct * c
    tau_unsat[5] = cf * tt * a - sf * b + cf / ct * c
    for i in range(6, eta.shape[0]):
        tau_unsat[i] = tau_e[i]
    for i in range(eta.shape[0]):
        v, m = tau_unsat[i], tau_max[i]
        tau[i] = v if v != v else min(max(v, -m), m)
    return STATUS_OK


@njit
def rk4_steps(P, eta, zeta, tau, tau_ext, h, nsteps, ws, eta_out, zeta_out):
    """Advance (eta, zeta) by ``nsteps`` classical RK4 steps of size h, inputs held constant.

    Writes the result into eta_out, zeta_out (may alias eta, zeta). Returns a status; on a
    non-OK status the outputs hold the last good state.
    """
    N = eta.shape[0]
    st = _check_state(eta, zeta)
    if st != STATUS_OK:
        return st
    if not _all_finite(tau):
        return STATUS_BAD_TAU
    if not _all_finite(tau_ext):
        return STATUS_BAD_TAU_EXT
    if not (h > 0.0 and math.isfinite(h)):
        return STATUS_BAD_STEP
    nb = int(P[H_NB])
    o = nb * (W_JAC + 6 * N) + 2 * N * N + 6 * N
    buf = ws[o:o + 8 * N]
    ke = buf[0:N]
    kz = buf[N:2 * N]
    se = buf[2 * N:3 * N]
    sz = buf[3 * N:4 * N]
    xe = buf[4 * N:5 * N]
    xz = buf[5 * N:6 * N]
    for i in range(N):
        eta_out[i] = eta[i]
        zeta_out[i] = zeta[i]
    for _ in range(nsteps):
        for i in range(N):
            se[i] = 0.0
            sz[i] = 0.0
            xe[i] = eta_out[i]
            xz[i] = zeta_out[i]
        for stage in range(4):
            if stage > 0 and not (_all_finite(xe) and _all_finite(xz)):
                return STATUS_NONFINITE_RESULT
            st = _kinematics(xe, xz, ke)
            if st != STATUS_OK:
                return st
            st = _accel(P, xe, xz, tau, tau_ext, ws, kz)
            if st != STATUS_OK:
                return st
            wgt = 1.0 if (stage == 0 or stage == 3) else 2.0
            for i in range(N):
                se[i] += wgt * ke[i]
                sz[i] += wgt * kz[i]
            if stage < 3:
                c = 0.5 * h if stage < 2 else h
                for i in range(N):
                    xe[i] = eta_out[i] + c * ke[i]
                    xz[i] = zeta_out[i] + c * kz[i]
        for i in range(N):
            xe[i] = eta_out[i] + h / 6.0 * se[i]
            xz[i] = zeta_out[i] + h / 6.0 * sz[i]
        if not (_all_finite(xe) and _all_finite(xz)):
            return STATUS_NONFINITE_RESULT
        if abs(math.cos(xe[4])) < COS_THETA_MIN:
            return STATUS_SINGULAR_ATTITUDE
        for i in range(N):
            eta_out[i] = xe[i]
            zeta_out[i] = xz[i]
    return STATUS_OK


@njit
def forward_kinematics(P, eta, zeta, ws):
    """Run the forward pass only (body poses, velocities, Jacobians into ``ws``)."""
    N = eta.shape[0]
    st = _check_state(eta, zeta)
    if st != STATUS_OK:
        return st
    _forward_pass(P, eta, zeta, ws, N)
    return STATUS_OK


@njit
def potential_energy(P, eta, ws):
    """sum_j (-W_j z_CG,j + B_j z_CB,j), NED z down. Needs _forward_pass done."""
    nb = int(P[H_NB])
    N = eta.shape[0]
    stride = W_JAC + 6 * N
    U = 0.0
    for j in range(nb):
        o = HDR + j * BLK
        c = ws[j * stride:(j + 1) * stride]
        zg = c[W_PN + 2]
        zb = c[W_PN + 2]
        for k in range(3):
            zg += c[W_RN + 6 + k] * P[o + O_RG + k]
            zb += c[W_RN + 6 + k] * P[o + O_RB + k]
        U += -P[o + O_W] * zg + P[o + O_B] * zb
    return U


@njit
def energy(P, eta, zeta, ws):
    """Total energy 1/2 zeta^T M zeta + potential. NaN on non-finite input."""
    N = eta.shape[0]
    if not (_all_finite(eta) and _all_finite(zeta)):
        return np.nan
    nb = int(P[H_NB])
    o = nb * (W_JAC + 6 * N) + 6 * N
    M = ws[o:o + N * N]
    _forward_pass(P, eta, zeta, ws, N)
    _mass_matrix(P, ws, N, M)
    T = 0.0
    for i in range(N):
        for k in range(N):
            T += zeta[i] * M[i * N + k] * zeta[k]
    return 0.5 * T + potential_energy(P, eta, ws)


@njit
def earth_frame(P, eta, eta_dot, ws, Me_out, ne_out):
    """M_e = J^-T M J^-1 and n_e = J^-T (n(eta, zeta) - M J^-1 J_dot zeta), zeta =
    J^-1 eta_dot (flat N*N and N outputs). Returns a status."""
    N = eta.shape[0]
    st = _check_state(eta, eta_dot)
    if st != STATUS_OK:
        return st
    cf, sf = math.cos(eta[3]), math.sin(eta[3])
    ct, st = math.cos(eta[4]), math.sin(eta[4])
    if abs(ct) < COS_THETA_MIN:
        return STATUS_SINGULAR_ATTITUDE
    nb = int(P[H_NB])
    o = nb * (W_JAC + 6 * N) + 6 * N
    M = ws[o:o + N * N]
    n = ws[o + N * N:o + N * N + N]
    spare = ws[o + N * N + N:o + 2 * N * N + 6 * N]
    Ji = spare[0:N * N]                       # J^-1 = blockdiag(R^T, T^-1, I)
    zeta = spare[N * N:N * N + N]
    tmp = spare[N * N + N:N * N + 2 * N]
    for k in range(N * N):
        Ji[k] = 0.0
    R = _rotation(eta)
    for r in range(3):
        for c in range(3):
            Ji[r * N + c] = R[3 * c + r]
    Ti = (1.0, 0.0, -st, 0.0, cf, ct * sf, 0.0, -sf, ct * cf)
    for r in range(3):
        for c in range(3):
            Ji[(3 + r) * N + 3 + c] = Ti[3 * r + c]
    for k in range(6, N):
        Ji[k * N + k] = 1.0
    for r in range(N):
        acc = 0.0
        for c in range(N):
            acc += Ji[r * N + c] * eta_dot[c]
        zeta[r] = acc
    _forward_pass(P, eta, zeta, ws, N)
    _body_forces(P, ws, N, False)
    _project_forces(P, ws, N, n)
    _mass_matrix(P, ws, N, M)
    # J_dot zeta = [R (w x v) ; T_dot w ; 0]
    v0, v1, v2, w0, w1, w2 = zeta[0], zeta[1], zeta[2], zeta[3], zeta[4], zeta[5]
    c0, c1, c2 = w1 * v2 - w2 * v1, w2 * v0 - w0 * v2, w0 * v1 - w1 * v0
    for k in range(N):
        tmp[k] = 0.0
    for r in range(3):
        tmp[r] = R[3 * r] * c0 + R[3 * r + 1] * c1 + R[3 * r + 2] * c2
    phid, thd = eta_dot[3], eta_dot[4]
    tt = st / ct
    ct2 = ct * ct
    # T_dot = dT/dphi phid + dT/dtheta thd
    tmp[3] = (cf * tt * w1 - sf * tt * w2) * phid + (sf / ct2 * w1 + cf / ct2 * w2) * thd
    tmp[4] = (-sf * w1 - cf * w2) * phid
    tmp[5] = (cf / ct * w1 - sf / ct * w2) * phid + (sf * st / ct2 * w1 + cf * st / ct2 * w2) * thd
    # q = J^-1 (J_dot zeta) (into zeta's slot, zeta no longer needed), then n - M q
    for r in range(N):
        acc = 0.0
        for c in range(N):
            acc += Ji[r * N + c] * tmp[c]
        zeta[r] = acc
    for r in range(N):
        acc = n[r]
        for c in range(N):
            acc -= M[r * N + c] * zeta[c]
        tmp[r] = acc
    # n_e = J^-T tmp ; M_e = J^-T M J^-1
    for r in range(N):
        acc = 0.0
        for c in range(N):
            acc += Ji[c * N + r] * tmp[c]
        ne_out[r] = acc
    for r in range(N):               # MJ = M J^-1 into spare rows? use Me_out as scratch
        for c in range(N):
            acc = 0.0
            for k in range(N):
                acc += M[r * N + k] * Ji[k * N + c]
            Me_out[r * N + c] = acc
    for c in range(N):
        for r in range(N):
            tmp[r] = Me_out[r * N + c]
        for r in range(N):
            acc = 0.0
            for k in range(N):
                acc += Ji[k * N + r] * tmp[k]
            M[r * N + c] = acc
    for r in range(N):
        for c in range(N):
            Me_out[r * N + c] = 0.5 * (M[r * N + c] + M[c * N + r])
    return STATUS_OK
