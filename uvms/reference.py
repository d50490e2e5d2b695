"""Reference trajectories with analytic derivatives (docs/fmus.md, "Reference").

Vehicle paths (NED), selected by ``vehicle_path`` (the code's names: VEHICLE_PATHS):
  0 hold: constant pose [x0, y0, z0, 0, 0, heading];
  1 helix: ``P(s) = [R sin(W s), R (1 - cos(W s)), v_z s]`` rotated by ``heading`` about z
    and offset by (x0, y0, z0);
  2 semicircle: the same curve over half a turn (W s from 0 to pi), then hold.
The path parameter s(t) starts at rest: its rate ds/dt rises from 0 to 1 with the quintic
smoothstep ``10 u^3 - 15 u^4 + 6 u^5`` (u = t / blend) over the first ``blend`` seconds
(the "5th-order blend"), and for the semicircle falls back to 0 the same way at the end.
Position, velocity and acceleration then start at zero and stay continuous.
Attitude follows the path tangent: psi_d = heading + W s (the unwrapped course angle),
theta_d = -atan(v_z / (R W)) ds/dt (the climb angle of the path, blended in with the
speed, so that the vehicle starts and ends level), phi_d = 0.
Joints (``joint_path`` 1): ``q_d,i = q0_i + A_i (1 - cos(2 pi t / T_i)) / 2``; 0 holds q0.
Time is the simulation time (t = 0 at the start of the path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._jit import njit
from .checks import ParameterError, check_code, check_scalar, fields_from_mapping
from .parameter_table import param, table
from .presets import get_preset

#: the enumerations' names, in code order (vehicle_path = 1 is the helix)
VEHICLE_PATHS = ("hold", "helix", "semicircle")
JOINT_PATHS = ("hold", "raised_cosine")
THETA_D_MAX = math.radians(60.0)   # keep clear of the Euler singularity (docs/model.md)
#: physically meaningful ranges (low, high, unit): positions within the plant's initial-state
#: bounds (uvms.components.Plant.INITIAL_LIMITS: 100 km, 100 rad), a helix from 1 mm to
#: 100 km radius turning at most 100 rad/s, times from 1 ms to 1e6 s (11 days): beyond
#: them the path's products and quotients under- or overflow
RANGES = {"radius": (1e-3, 1e5, "m"), "omega": (1e-6, 1e2, "rad/s"),
          "v_z": (-1e2, 1e2, "m/s"), "x0": (-1e5, 1e5, "m"), "y0": (-1e5, 1e5, "m"),
          "z0": (-1e5, 1e5, "m"), "heading": (-1e2, 1e2, "rad"), "blend": (1e-3, 1e6, "s"),
          "q0": (-1e2, 1e2, "rad"), "amplitude": (-1e2, 1e2, "rad"),
          "period": (1e-3, 1e6, "s")}


def _vehicle(preset, mares: float, jason: float) -> float:
    """A helix default: Jason's speed R W = 0.2 m/s (docs/fmus.md, "Reference")."""
    return jason if preset.name == "jason_puma" else mares


@dataclass(frozen=True)
class ReferenceParams:
    vehicle_path: int = param("vehicle path", default=1, integer=True,
                              choices=VEHICLE_PATHS)
    joint_path: int = param("joint trajectory (hold keeps q0)", default=1, integer=True,
                            choices=JOINT_PATHS)
    radius: float = param("helix radius R (> 0)", "m", default=5.0,
                          value=lambda p: _vehicle(p, 5.0, 10.0))
    omega: float = param("angular rate along the helix W (> 0)", "rad/s",
                         default=2 * math.pi / 120,
                         value=lambda p: _vehicle(p, 2 * math.pi / 120, 0.02))
    v_z: float = param("descent rate along the helix (NED z down: > 0 dives)", "m/s",
                       default=0.02)
    x0: float = param("start north position", "m", default=0.0)
    y0: float = param("start east position", "m", default=0.0)
    z0: float = param("start depth", "m", default=0.0)
    heading: float = param("initial course / hold yaw", "rad", default=0.0)
    blend: float = param("smooth start (and stop) time of the quintic blend (> 0)", "s",
                         default=10.0)
    # joints (thesis figs. 7.4, 7.14 ranges): A = [0.8, 1.0, 1.0], q0 = [0, -0.2, -1.0], T = 60
    q0: tuple = param("joint offsets", "rad", default=(), size="joints",
                      value=lambda p: (0.0, -0.2, -1.0)[:p.ndof - 6])
    amplitude: tuple = param("joint amplitudes A", "rad", default=(), size="joints",
                             value=lambda p: (0.8, 1.0, 1.0)[:p.ndof - 6])
    period: tuple = param("joint periods T (> 0)", "s", default=(), size="joints",
                          value=lambda p: (60.0,) * (p.ndof - 6))

    def __post_init__(self):
        for name, names in (("vehicle_path", VEHICLE_PATHS), ("joint_path", JOINT_PATHS)):
            check_code(name, getattr(self, name), names)
        for name in ("radius", "omega", "blend"):
            check_scalar(name, getattr(self, name), positive=True)
        for name in ("v_z", "x0", "y0", "z0", "heading"):
            check_scalar(name, getattr(self, name))
        for name in ("q0", "amplitude", "period"):
            a = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(a)):
                raise ParameterError(name, a.tolist(), "has non-finite entries")
        if np.any(np.asarray(self.period, dtype=float) <= 0):
            raise ParameterError("period", list(self.period), "must be > 0 everywhere")
        for name, (low, high, unit) in RANGES.items():
            value = getattr(self, name)
            for i, v in enumerate(np.atleast_1d(np.asarray(value, dtype=float))):
                if not low <= v <= high:
                    label = f"{name}[{i + 1}]" if np.ndim(value) else name
                    raise ValueError(f"parameter {label} = {float(v)!r} {unit} is out of "
                                     f"range: {low:g} to {high:g} {unit} is allowed")
        theta = math.atan(self.v_z / (self.radius * self.omega))
        if abs(theta) >= THETA_D_MAX:
            raise ValueError(
                f"parameters v_z = {self.v_z!r}, radius = {self.radius!r}, omega = "
                f"{self.omega!r} give a path pitch of {math.degrees(theta):.1f} deg; "
                f"|theta_d| < 60 deg is required (|v_z| < 1.73 radius omega)")
        if self.vehicle_path == 2 and math.pi / self.omega < self.blend:
            raise ValueError(f"semicircle: half a turn takes pi/omega = "
                             f"{math.pi / self.omega:.3g} s, less than blend = {self.blend!r} "
                             "s; lower omega or blend")

    @classmethod
    def from_mapping(cls, values: dict, ndof: int) -> "ReferenceParams":
        n = ndof - 6
        return fields_from_mapping(cls, values, integers={"vehicle_path", "joint_path"},
                                   vectors={"q0": n, "amplitude": n, "period": n})


def defaults_for(preset: str) -> dict:
    """Default reference parameters of a preset (docs/fmus.md, "Reference"), from the
    table."""
    return {p.name: p.default for p in table(ReferenceParams, preset)}


# ---- the evaluation: one compiled form, called by the component's steps (uvms.steps, an
# FMU's native runtime) and from Python (``evaluate``) ------------------------------------
# params layout (``pack``; Reference._kernel_arrays): vehicle_path, joint_path, radius,
# omega, v_z, x0, y0, z0, heading, blend, then q0, amplitude and period of each joint
R_VEHICLE, R_JOINT, R_RADIUS, R_OMEGA, R_VZ, R_X0, R_Y0, R_Z0, R_HEADING, R_BLEND = range(10)
R_JOINTS = 10
_HOLD_PATH = float(VEHICLE_PATHS.index("hold"))
_SEMICIRCLE = float(VEHICLE_PATHS.index("semicircle"))
_RAISED_COSINE = float(JOINT_PATHS.index("raised_cosine"))


def pack(p: ReferenceParams) -> np.ndarray:
    """The params array of ``evaluate_packed`` (and the reference's compiled step)."""
    head = [p.vehicle_path, p.joint_path, p.radius, p.omega, p.v_z, p.x0, p.y0, p.z0,
            p.heading, p.blend]
    return np.array(head + list(p.q0) + list(p.amplitude) + list(p.period), dtype=float)


@njit
def _smoothstep(u):
    """b(u) = 10u^3 - 15u^4 + 6u^5, b', b'' and the integral of b from 0 (u in [0, 1])."""
    u2 = u * u
    b = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
    db = 30.0 * u2 * (1.0 - 2.0 * u + u2)
    ddb = 60.0 * u * (1.0 - 3.0 * u + 2.0 * u2)
    B = u2 * u2 * (2.5 - 3.0 * u + u2)
    return b, db, ddb, B


@njit
def _ramp_up(t, Tb):
    """Path parameter s and its first three time derivatives, start from rest over Tb."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if t >= Tb:
        return t - 0.5 * Tb, 1.0, 0.0, 0.0
    b, db, ddb, B = _smoothstep(t / Tb)
    return Tb * B, b, db / Tb, ddb / (Tb * Tb)


@njit
def _path_parameter(p, t):
    """s(t) and its first three time derivatives (the semicircle ramps down at its end)."""
    omega, blend = p[R_OMEGA], p[R_BLEND]
    if p[R_VEHICLE] == _SEMICIRCLE:
        s_total = math.pi / omega
        t_end = s_total + blend
        if t >= t_end - blend:
            s, sd, sdd, sddd = _ramp_up(t_end - t, blend)      # mirrored ramp down
            return s_total - s, sd, -sdd, sddd
    return _ramp_up(t, blend)


@njit
def evaluate_packed(p, t, out, N):
    """eta_d, eta_d_dot, eta_d_ddot at t into out[0:N], out[N:2N], out[2N:3N] (``pack``)."""
    pos, vel, acc = out[0:N], out[N:2 * N], out[2 * N:3 * N]
    for i in range(3 * N):
        out[i] = 0.0
    heading = p[R_HEADING]
    ch, sh = math.cos(heading), math.sin(heading)
    if p[R_VEHICLE] == _HOLD_PATH:
        pos[0], pos[1], pos[2] = p[R_X0], p[R_Y0], p[R_Z0]
        pos[5] = heading
    else:
        R, W, vz = p[R_RADIUS], p[R_OMEGA], p[R_VZ]
        s, sd, sdd, sddd = _path_parameter(p, t)
        c, sn = math.cos(W * s), math.sin(W * s)
        P0, P1, P2 = R * sn, R * (1.0 - c), vz * s
        dP0, dP1, dP2 = R * W * c, R * W * sn, vz
        ddP0, ddP1 = -R * W * W * sn, R * W * W * c
        V0, V1, V2 = dP0 * sd, dP1 * sd, dP2 * sd
        A0 = ddP0 * sd * sd + dP0 * sdd
        A1 = ddP1 * sd * sd + dP1 * sdd
        A2 = 0.0 * sd * sd + dP2 * sdd
        pos[0], pos[1], pos[2] = ch * P0 - sh * P1, sh * P0 + ch * P1, P2
        vel[0], vel[1], vel[2] = ch * V0 - sh * V1, sh * V0 + ch * V1, V2
        acc[0], acc[1], acc[2] = ch * A0 - sh * A1, sh * A0 + ch * A1, A2
        pos[0] += p[R_X0]
        pos[1] += p[R_Y0]
        pos[2] += p[R_Z0]
        climb = -math.atan(vz / (R * W))
        pos[4] = climb * sd
        vel[4] = climb * sdd
        acc[4] = climb * sddd
        pos[5] = heading + W * s
        vel[5] = W * sd
        acc[5] = W * sdd
    n = N - 6
    for i in range(n):
        q0, A, T = p[R_JOINTS + i], p[R_JOINTS + n + i], p[R_JOINTS + 2 * n + i]
        if p[R_JOINT] == _RAISED_COSINE:
            w = 2.0 * math.pi / T
            pos[6 + i] = q0 + 0.5 * A * (1.0 - math.cos(w * t))
            vel[6 + i] = 0.5 * A * w * math.sin(w * t)
            acc[6 + i] = 0.5 * A * w * w * math.cos(w * t)
        else:
            pos[6 + i] = q0


def start(values: dict, preset: str) -> np.ndarray:
    """eta_d(0), where the reference of ``preset`` starts with these parameter ``values``
    (the others the preset's defaults, ``defaults_for``), shape (N,): a plant's default
    initial pose, so a run starts on its reference. The compiled evaluation at t = 0, as
    the Reference component's first output; raises ParameterError (a ValueError) for a
    refused value."""
    ndof = get_preset(preset).ndof
    p = ReferenceParams.from_mapping({**defaults_for(preset), **values}, ndof)
    out = np.empty(3 * ndof)
    evaluate_packed(pack(p), 0.0, out, ndof)
    return out[:ndof] + 0.0         # + 0.0: no -0.0


def evaluate(p: ReferenceParams, t: float, eta_d: np.ndarray, eta_d_dot: np.ndarray,
             eta_d_ddot: np.ndarray) -> None:
    """Write eta_d(t) and its first two time derivatives into the given (N,) arrays (the
    compiled evaluation, from Python)."""
    n = len(eta_d)
    out = np.empty(3 * n)
    evaluate_packed(pack(p), float(t), out, n)
    eta_d[:], eta_d_dot[:], eta_d_ddot[:] = out[:n], out[n:2 * n], out[2 * n:]
