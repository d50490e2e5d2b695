"""``Model``: the public API over the parameters, the hydrodynamics and the compiled kernels.

    >>> from uvms import Model
    >>> m = Model.from_preset("mares", rho=1025.0, drag=True, current=(0.2, 0.0, 0.0))
    >>> zeta_dot = m.forward_dynamics(eta, zeta, tau)

All methods take and return numpy float64 vectors of length ``m.ndof`` (N) in the units and
frames of :mod:`uvms.conventions`. Bad input raises ``ValueError`` naming the argument, the
value and what is allowed; an attitude within the margin of theta = +-90 deg raises
``AttitudeSingularityError`` where the Euler-rate transform is needed (kinematics,
earth-frame form, integration).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import types

from . import dynamics as dyn
from .checks import check_scalar
from .conventions import COS_THETA_MIN, AttitudeSingularityError
from .hydro import cylinder_added_mass, rigid_inertia, strip_quadrature
from .physical import Environment, Preset, Scaling
from .presets import get_preset

_F64 = np.dtype(np.float64)


def _rx(alpha: float) -> np.ndarray:
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def pack_parameters(preset: Preset, env: Environment, scale: Scaling) -> np.ndarray:
    """Write the packed parameter array read by :mod:`uvms.dynamics` (layout there).

    Hydrodynamic quantities are evaluated at the effective density ``rho = env.rho *
    scale.rho``: the vehicle's tabulated coefficients (given at ``rho_ref``) scale linearly
    with it, the links' follow from their formulas; drag is further multiplied by
    ``scale.drag`` and inertias (rigid and added) by ``scale.mass``.
    """
    links = preset.arm.links if preset.arm is not None else ()
    nb = 1 + len(links)
    P = np.zeros(dyn.HDR + nb * dyn.BLK)
    P[dyn.H_NB] = nb
    P[dyn.H_CUR:dyn.H_CUR + 3] = env.current
    P[dyn.H_DRAG] = 1.0 if env.drag else 0.0
    rho = env.rho * scale.rho
    blocks = P[dyn.HDR:].reshape(nb, dyn.BLK)
    _pack_vehicle(blocks[0], preset.vehicle, env.g, rho, scale)
    for j, link in enumerate(links, start=1):
        base = np.array(preset.arm.base) if j == 1 else np.zeros(3)
        _pack_link(blocks[j], link, base, env.g, rho, preset.vehicle.rho_ref, scale)
    for b in blocks:
        b[dyn.O_ITOT:dyn.O_ITOT + 36] = b[dyn.O_IRB:dyn.O_IRB + 36] + b[dyn.O_IMA:dyn.O_IMA + 36]
    return P


def _pack_vehicle(b: np.ndarray, veh, g: float, rho: float, scale: Scaling) -> None:
    hydro = rho / veh.rho_ref   # tabulated coefficients hold at rho_ref
    b[dyn.O_IRB:dyn.O_IRB + 36] = scale.mass * rigid_inertia(
        veh.mass, np.array(veh.r_g), np.array(veh.inertia)).ravel()
    b[dyn.O_IMA:dyn.O_IMA + 36] = scale.mass * hydro * np.array(veh.added_mass).ravel()
    b[dyn.O_W] = veh.mass * g
    b[dyn.O_B] = rho * (veh.buoyancy_ratio * veh.mass / veh.rho_ref) * g
    b[dyn.O_RG:dyn.O_RG + 3] = veh.r_g
    b[dyn.O_RB:dyn.O_RB + 3] = veh.r_b
    b[dyn.O_DLIN:dyn.O_DLIN + 6] = hydro * scale.drag * np.array(veh.D_lin)
    b[dyn.O_DQUAD:dyn.O_DQUAD + 6] = hydro * scale.drag * np.array(veh.d_quad)


def _pack_link(b: np.ndarray, link, p_fix: np.ndarray, g: float, rho: float,
               rho_ref: float, scale: Scaling) -> None:
    """One link. Its joint rotates about z of the parent's frame (DH frame j-1; for link 1,
    DH frame 0 = body axes at the arm base ``p_fix``)."""
    com = np.array(link.com)
    axis = np.array(link.cyl_axis)
    b[dyn.O_IRB:dyn.O_IRB + 36] = scale.mass * rigid_inertia(
        link.mass, com, np.array(link.inertia)).ravel()
    b[dyn.O_IMA:dyn.O_IMA + 36] = scale.mass * cylinder_added_mass(
        link.cyl_radius, link.cyl_length, axis, com, rho, link.C_a).ravel()
    R_link = _rx(link.alpha)
    p_link = np.array([link.a, 0.0, link.d])
    b[dyn.O_RFIX:dyn.O_RFIX + 9] = np.eye(3).ravel()
    b[dyn.O_PFIX:dyn.O_PFIX + 3] = p_fix
    b[dyn.O_RLINK:dyn.O_RLINK + 9] = R_link.ravel()
    b[dyn.O_PLINK:dyn.O_PLINK + 3] = p_link
    # joint axis (z of the joint frame) in body coordinates; the joint origin sits at
    # -R_link^T p_link in the body frame, so the body origin moves with w x (R_link^T p_link)
    z_b = R_link.T @ np.array([0.0, 0.0, 1.0])
    b[dyn.O_S:dyn.O_S + 3] = np.cross(z_b, R_link.T @ p_link)
    b[dyn.O_S + 3:dyn.O_S + 6] = z_b
    b[dyn.O_W] = link.mass * g
    b[dyn.O_B] = rho * (link.buoyancy_ratio * link.mass / rho_ref) * g
    b[dyn.O_RG:dyn.O_RG + 3] = com
    b[dyn.O_RB:dyn.O_RB + 3] = com
    pts, wts = strip_quadrature(link.cyl_length, axis, com)
    b[dyn.O_AXIS:dyn.O_AXIS + 3] = axis
    b[dyn.O_NQ] = len(wts)
    coef = 0.5 * rho * link.C_D * (2.0 * link.cyl_radius) * scale.drag * wts
    b[dyn.O_QUAD:dyn.O_QUAD + 4 * len(wts)] = np.column_stack([pts, coef]).ravel()


# Model.forward_dynamics's entry points (dynamics.fd_packed*), compiled for one signature
# only (contiguous float64 vectors) and then sealed: any other argument type raises
# TypeError at the call instead of compiling a specialisation, and the call falls back to
# the checked path. Until the first checked call compiles one (from the disk cache when
# there is one) it is a stub that always takes that path.
def _not_compiled_yet(*args):
    raise TypeError("the packed kernel is compiled on the first checked call")


_FD = _FD_EXT = _not_compiled_yet


def _sealed_kernel(with_ext: bool):
    global _FD, _FD_EXT
    kernel = dyn.fd_packed_ext if with_ext else dyn.fd_packed
    if not kernel.signatures:
        kernel.compile((types.float64[::1],) * (6 if with_ext else 5))
        kernel.disable_compile()
    if with_ext:
        _FD_EXT = kernel
    else:
        _FD = kernel
    return kernel


def _plain(a: np.ndarray) -> np.ndarray:
    """``a`` if C-contiguous and writeable, else a copy that is."""
    return a if a.flags.c_contiguous and a.flags.writeable else a.copy()


_STATUS_TEXT = {
    dyn.STATUS_NOT_SPD: "the mass matrix is not positive definite (a parameter is unphysical)",
    dyn.STATUS_NONFINITE_RESULT: "the result is not finite (the state diverged)",
}


class Model:
    """A vehicle(-manipulator) model: one parameter set evaluated by the compiled kernels.

    Build with :meth:`from_preset`; derive the "true" plant of an uncertainty study with
    :meth:`scaled`. Instances are immutable in their parameters; each owns a small
    workspace, so one instance must not be used from several threads at once.
    """

    def __init__(self, preset: Preset, environment: Environment | None = None,
                 scaling: Scaling | None = None):
        self.preset = preset
        self.environment = environment if environment is not None else preset.environment
        self.scaling = scaling if scaling is not None else Scaling()
        self.ndof = preset.ndof
        self.nbodies = 1 + (len(preset.arm.links) if preset.arm is not None else 0)
        P = pack_parameters(preset, self.environment, self.scaling)
        # parameters and workspace in one array (the packed kernels take it as one
        # argument); _P and _ws are views of it
        self._buf = np.zeros(P.size + dyn.workspace_size(self.nbodies, self.ndof))
        self._buf[:P.size] = P
        self._P = self._buf[:P.size]
        self._ws = self._buf[P.size:]
        self._zeros = np.zeros(self.ndof)
        self._zeros.setflags(write=False)
        self._shape = (self.ndof,)
        self.tau_max = np.array(preset.tau_max)
        self.tau_max.setflags(write=False)

    # ---- construction ------------------------------------------------------------------
    @classmethod
    def from_preset(cls, name: str, *, rho: float | None = None, g: float | None = None,
                    drag: bool | None = None, current=None, mass_scale: float = 1.0,
                    rho_scale: float = 1.0, drag_scale: float = 1.0) -> "Model":
        """A model of a named preset (``"mares"`` or ``"jason_puma"``) with overrides.

        Parameters
        ----------
        rho : water density, kg/m^3 (>= 0; 0 = rigid bodies in vacuum). Default 1025.
        g : gravity, m/s^2 (>= 0). Default 9.81.
        drag : evaluate vehicle and link drag. Default True.
        current : NED current velocity (3,), m/s. Default zero.
        mass_scale, rho_scale, drag_scale : see :class:`uvms.physical.Scaling`.
        """
        preset = get_preset(name)
        changes = {k: v for k, v in (("rho", rho), ("g", g), ("drag", drag),
                                     ("current", current)) if v is not None}
        env = dataclasses.replace(preset.environment, **changes)
        return cls(preset, env, Scaling(mass=mass_scale, rho=rho_scale, drag=drag_scale))

    def scaled(self, *, mass: float = 1.0, rho: float = 1.0, drag: float = 1.0) -> "Model":
        """A copy whose inertia, density and drag are multiplied by the given factors
        (on top of this model's own scaling)."""
        s = Scaling(mass=self.scaling.mass * check_scalar("mass", mass, positive=True),
                    rho=self.scaling.rho * check_scalar("rho", rho, positive=True),
                    drag=self.scaling.drag * check_scalar("drag", drag, nonnegative=True))
        return Model(self.preset, self.environment, s)

    def __repr__(self) -> str:
        e, s = self.environment, self.scaling
        return (f"Model({self.preset.name!r}, ndof={self.ndof}, rho={e.rho}, g={e.g}, "
                f"drag={e.drag}, current={tuple(self.current)}, mass_scale={s.mass}, "
                f"rho_scale={s.rho}, drag_scale={s.drag})")

    def kernel_data(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, ws): the packed parameters and the workspace the compiled kernels take
        (uvms.dynamics; the compiled component steps of uvms.steps hold them). P holds the
        current (``set_current`` writes it in place); neither is ever replaced."""
        return self._P, self._ws

    # ---- the current is an input, not a parameter ---------------------------------------
    @property
    def current(self) -> np.ndarray:
        """The ocean current in use, NED, m/s (initially ``environment.current``)."""
        return self._P[dyn.H_CUR:dyn.H_CUR + 3].copy()

    def set_current(self, current) -> None:
        """Change the (uniform, constant-between-calls) ocean current, NED, m/s."""
        c0, c1, c2 = (float(v) for v in current) if len(current) == 3 else (math.nan,) * 3
        if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
            raise ValueError(f"current = {list(current)!r} is not allowed: three finite "
                             "reals (NED, m/s) are required")
        P = self._P
        P[dyn.H_CUR], P[dyn.H_CUR + 1], P[dyn.H_CUR + 2] = c0, c1, c2

    # ---- input checking ----------------------------------------------------------------
    def _vec(self, x, name: str) -> np.ndarray:
        if type(x) is np.ndarray and x.dtype is _F64 and x.shape == self._shape:
            return x
        return self._convert(x, name)

    def _convert(self, x, name: str) -> np.ndarray:
        try:
            a = np.ascontiguousarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {x!r} is not numeric; a vector of {self.ndof} finite "
                             "reals is required") from None
        if a.shape != self._shape:
            raise ValueError(f"{name} has shape {a.shape}; shape {self._shape} is required "
                             f"for preset {self.preset.name!r}")
        return a

    def _raise(self, status: int, **args) -> None:
        names = {dyn.STATUS_BAD_ETA: "eta", dyn.STATUS_BAD_ZETA: "zeta",
                 dyn.STATUS_BAD_TAU: "tau", dyn.STATUS_BAD_TAU_EXT: "tau_ext"}
        if status in names:
            name = names[status]
            a = args[name]
            bad = np.flatnonzero(~np.isfinite(a))
            raise ValueError(f"{name} has non-finite entries at index {bad.tolist()} "
                             f"(values {a[bad].tolist()}); finite reals are required")
        if status == dyn.STATUS_SINGULAR_ATTITUDE:
            theta = args.get("theta", float("nan"))
            raise AttitudeSingularityError(
                f"attitude theta = {theta!r} rad is within the margin of the Euler-angle "
                f"singularity: |cos(theta)| must be >= {COS_THETA_MIN}")
        if status == dyn.STATUS_BAD_STEP:
            raise ValueError(f"h = {args.get('h')!r} is not allowed: the step size must be a "
                             "finite real > 0")
        raise FloatingPointError(_STATUS_TEXT.get(status, f"kernel status {status}"))

    # ---- dynamics ----------------------------------------------------------------------
    def mass_matrix(self, eta) -> np.ndarray:
        """M(q): rigid-body plus added mass, (N, N), symmetric positive definite."""
        return self.mass_and_bias(eta, self._zeros)[0]

    def bias(self, eta, zeta) -> np.ndarray:
        """n(eta, zeta) = C(zeta) zeta + D(zeta_r) zeta_r + g(eta), (N,)."""
        return self.mass_and_bias(eta, zeta)[1]

    def mass_and_bias(self, eta, zeta) -> tuple[np.ndarray, np.ndarray]:
        """(M, n) in one evaluation."""
        eta, zeta = self._vec(eta, "eta"), self._vec(zeta, "zeta")
        M = np.empty(self.ndof * self.ndof)
        n = np.empty(self.ndof)
        st = dyn.mass_and_bias(self._P, eta, zeta, self._ws, M, n)
        if st:
            self._raise(st, eta=eta, zeta=zeta)
        return M.reshape(self.ndof, self.ndof), n

    def drag(self, eta, zeta) -> np.ndarray:
        """d(zeta_r): the drag part of the bias vector (generalised forces), (N,)."""
        eta, zeta = self._vec(eta, "eta"), self._vec(zeta, "zeta")
        d = np.empty(self.ndof)
        st = dyn.drag_force(self._P, eta, zeta, self._ws, d)
        if st:
            self._raise(st, eta=eta, zeta=zeta)
        return d

    def forward_dynamics(self, eta, zeta, tau, tau_ext=None, *, out=None) -> np.ndarray:
        """zeta_dot = M^-1 (tau + tau_ext - n(eta, zeta)), (N,).

        ``out`` (optional, float64 (N,)) receives the result instead of a new array.
        """
        # the hot call of every simulation: the packed kernels are compiled for contiguous
        # float64 vectors only and check the lengths, so valid input goes straight through
        # and anything else (TypeError, STATUS_BAD_SHAPE) takes the checked path
        if out is None:
            out = np.empty(self.ndof)
        try:
            if tau_ext is None:
                st = _FD(self._buf, eta, zeta, tau, out)
            else:
                st = _FD_EXT(self._buf, eta, zeta, tau, tau_ext, out)
        except TypeError:
            st = dyn.STATUS_BAD_SHAPE
        if st:
            if st == dyn.STATUS_BAD_SHAPE:
                return self._forward_dynamics_checked(eta, zeta, tau, tau_ext, out)
            self._raise(st, eta=eta, zeta=zeta, tau=tau, tau_ext=tau_ext)
        return out

    def _forward_dynamics_checked(self, eta, zeta, tau, tau_ext, out) -> np.ndarray:
        eta, zeta = self._vec(eta, "eta"), self._vec(zeta, "zeta")
        tau = self._vec(tau, "tau")
        if tau_ext is not None:
            tau_ext = self._vec(tau_ext, "tau_ext")
        if not (type(out) is np.ndarray and out.dtype is _F64 and out.shape == self._shape
                and out.flags.writeable):
            raise ValueError(f"out (a {type(out).__name__} of dtype {getattr(out, 'dtype', None)}"
                             f", shape {getattr(out, 'shape', None)}) is not allowed: a "
                             f"writeable float64 array of shape {self._shape} is required")
        # the packed kernel's one signature: contiguous, writeable (read-only and strided
        # vectors are copied; out is written in place)
        eta, zeta, tau = _plain(eta), _plain(zeta), _plain(tau)
        result = out if out.flags.c_contiguous else np.empty(self.ndof)
        if tau_ext is None:
            st = _sealed_kernel(False)(self._buf, eta, zeta, tau, result)
        else:
            tau_ext = _plain(tau_ext)
            st = _sealed_kernel(True)(self._buf, eta, zeta, tau, tau_ext, result)
        if st:
            self._raise(st, eta=eta, zeta=zeta, tau=tau, tau_ext=tau_ext)
        if result is not out:
            out[:] = result
        return out

    def kinematics(self, eta, zeta) -> np.ndarray:
        """eta_dot = blockdiag(R, T, I) zeta, (N,)."""
        eta, zeta = self._vec(eta, "eta"), self._vec(zeta, "zeta")
        out = np.empty(self.ndof)
        st = dyn.kinematics(eta, zeta, out)
        if st:
            self._raise(st, eta=eta, zeta=zeta, theta=float(eta[4]))
        return out

    def energy(self, eta, zeta) -> float:
        """Total energy 1/2 zeta^T M zeta + sum_j (-W_j z_CG,j + B_j z_CB,j), J."""
        eta, zeta = self._vec(eta, "eta"), self._vec(zeta, "zeta")
        E = dyn.energy(self._P, eta, zeta, self._ws)
        if not math.isfinite(E):
            self._raise(dyn.STATUS_BAD_ETA if not np.all(np.isfinite(eta))
                        else dyn.STATUS_BAD_ZETA, eta=eta, zeta=zeta)
        return E

    def body_frames(self, eta, zeta=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Poses and velocities of every body (vehicle first, then the links).

        Returns
        -------
        R : (nb, 3, 3) body -> NED rotations
        p : (nb, 3) body-frame origins in NED, m
        v : (nb, 6) spatial velocities [linear; angular] of each body at its origin, in its
            own axes (m/s, rad/s)
        """
        eta = self._vec(eta, "eta")
        zeta = self._zeros if zeta is None else self._vec(zeta, "zeta")
        st = dyn.forward_kinematics(self._P, eta, zeta, self._ws)
        if st:
            self._raise(st, eta=eta, zeta=zeta)
        stride = dyn.W_STRIDE
        blocks = self._ws[:self.nbodies * stride].reshape(self.nbodies, stride)
        return (blocks[:, dyn.W_RN:dyn.W_RN + 9].reshape(-1, 3, 3).copy(),
                blocks[:, dyn.W_PN:dyn.W_PN + 3].copy(),
                blocks[:, dyn.W_V:dyn.W_V + 6].copy())

    def step(self, eta, zeta, tau, h: float, tau_ext=None, *, nsteps: int = 1
             ) -> tuple[np.ndarray, np.ndarray]:
        """Advance the state by ``nsteps`` classical RK4 steps of ``h`` s, inputs held.

        Returns new arrays (eta, zeta). Raises ``AttitudeSingularityError`` if the attitude
        reaches the singularity margin and ``FloatingPointError`` if the state diverges.
        """
        eta, zeta = self._vec(eta, "eta"), self._vec(zeta, "zeta")
        tau = self._vec(tau, "tau")
        tau_ext = self._zeros if tau_ext is None else self._vec(tau_ext, "tau_ext")
        h = float(h)
        if not (h > 0.0 and math.isfinite(h)):
            self._raise(dyn.STATUS_BAD_STEP, h=h)
        if int(nsteps) != nsteps or nsteps < 1:
            raise ValueError(f"nsteps = {nsteps!r} is not allowed: a whole number >= 1")
        eta_out, zeta_out = np.empty(self.ndof), np.empty(self.ndof)
        st = dyn.rk4_steps(self._P, eta, zeta, tau, tau_ext, h, int(nsteps), self._ws,
                           eta_out, zeta_out)
        if st:
            self._raise(st, eta=eta, zeta=zeta, tau=tau, tau_ext=tau_ext, h=h,
                        theta=float(eta_out[4]))
        return eta_out, zeta_out

    # ---- earth-frame form for the controllers -------------------------------------------
    def earth_frame(self, eta, eta_dot) -> tuple[np.ndarray, np.ndarray]:
        """(M_e, n_e) with ``M_e eta_ddot + n_e = J^-T tau`` (docs/model.md; Fossen ch. 7).

        ``M_e = J^-T M J^-1`` and ``n_e = J^-T (n(eta, zeta) - M J^-1 J_dot zeta)`` with
        ``zeta = J^-1 eta_dot``; M_e is returned exactly symmetric.
        """
        eta, eta_dot = self._vec(eta, "eta"), self._vec(eta_dot, "eta_dot")
        M_e = np.empty(self.ndof * self.ndof)
        n_e = np.empty(self.ndof)
        st = dyn.earth_frame(self._P, eta, eta_dot, self._ws, M_e, n_e)
        if st:
            if st == dyn.STATUS_BAD_ZETA:
                bad = np.flatnonzero(~np.isfinite(eta_dot))
                raise ValueError(f"eta_dot has non-finite entries at index {bad.tolist()}; "
                                 "finite reals are required")
            self._raise(st, eta=eta, theta=float(eta[4]))
        return M_e.reshape(self.ndof, self.ndof), n_e
