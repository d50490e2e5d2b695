"""Reference trajectories with analytic derivatives (CONTROL.md §5).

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

from .parameters import param, table
from .params import check_code, check_scalar, fields_from_mapping

#: the enumerations' names, in code order (vehicle_path = 1 is the helix)
VEHICLE_PATHS = ("hold", "helix", "semicircle")
JOINT_PATHS = ("hold", "raised_cosine")
THETA_D_MAX = math.radians(60.0)   # keep clear of the Euler singularity (CONTROL.md §5)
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
    """A helix default: Jason's speed R W = 0.2 m/s (CONTROL.md §5)."""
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
            check_scalar(f"parameter {name}", getattr(self, name), positive=True)
        for name in ("v_z", "x0", "y0", "z0", "heading"):
            check_scalar(f"parameter {name}", getattr(self, name))
        for name in ("q0", "amplitude", "period"):
            a = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"parameter {name} = {a.tolist()} has non-finite entries")
        if np.any(np.asarray(self.period, dtype=float) <= 0):
            raise ValueError(f"parameter period = {list(self.period)} must be > 0 everywhere")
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
    """Default reference parameters of a preset (CONTROL.md §5), from the table."""
    return {p.name: p.default for p in table(ReferenceParams, preset)}


def _smoothstep(u: float) -> tuple[float, float, float, float]:
    """b(u) = 10u^3 - 15u^4 + 6u^5, b', b'' and the integral of b from 0 (u in [0, 1])."""
    u2 = u * u
    b = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)
    db = 30.0 * u2 * (1.0 - 2.0 * u + u2)
    ddb = 60.0 * u * (1.0 - 3.0 * u + 2.0 * u2)
    B = u2 * u2 * (2.5 - 3.0 * u + u2)
    return b, db, ddb, B


def _ramp_up(t: float, Tb: float) -> tuple[float, float, float, float]:
    """Path parameter s and its first three time derivatives, start from rest over Tb."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if t >= Tb:
        return t - 0.5 * Tb, 1.0, 0.0, 0.0
    b, db, ddb, B = _smoothstep(t / Tb)
    return Tb * B, b, db / Tb, ddb / (Tb * Tb)


def path_parameter(p: ReferenceParams, t: float) -> tuple[float, float, float, float]:
    """s(t) and its first three time derivatives."""
    if p.vehicle_path == 2:
        s_total = math.pi / p.omega
        t_end = s_total + p.blend
        if t >= t_end - p.blend:
            s, sd, sdd, sddd = _ramp_up(t_end - t, p.blend)   # mirrored ramp down
            return s_total - s, sd, -sdd, sddd
    return _ramp_up(t, p.blend)


def evaluate(p: ReferenceParams, t: float, eta_d: np.ndarray, eta_d_dot: np.ndarray,
             eta_d_ddot: np.ndarray) -> None:
    """Write eta_d(t) and its first two time derivatives into the given (N,) arrays.

    Computed in Python floats and written with one assignment per array (element-wise
    writes into numpy arrays cost more than the arithmetic)."""
    n = len(p.q0)
    pos, vel, acc = [0.0] * (6 + n), [0.0] * (6 + n), [0.0] * (6 + n)
    ch, sh = math.cos(p.heading), math.sin(p.heading)
    if p.vehicle_path == 0:
        pos[0], pos[1], pos[2] = p.x0, p.y0, p.z0
        pos[5] = p.heading
    else:
        R, W, vz = p.radius, p.omega, p.v_z
        s, sd, sdd, sddd = path_parameter(p, t)
        c, sn = math.cos(W * s), math.sin(W * s)
        P = (R * sn, R * (1.0 - c), vz * s)
        dP = (R * W * c, R * W * sn, vz)
        ddP = (-R * W * W * sn, R * W * W * c, 0.0)
        V = [dP[k] * sd for k in range(3)]
        A = [ddP[k] * sd * sd + dP[k] * sdd for k in range(3)]
        for arr, v in ((pos, P), (vel, V), (acc, A)):
            arr[0] = ch * v[0] - sh * v[1]
            arr[1] = sh * v[0] + ch * v[1]
            arr[2] = v[2]
        pos[0] += p.x0
        pos[1] += p.y0
        pos[2] += p.z0
        climb = -math.atan(vz / (R * W))
        pos[4] = climb * sd
        vel[4] = climb * sdd
        acc[4] = climb * sddd
        pos[5] = p.heading + W * s
        vel[5] = W * sd
        acc[5] = W * sdd
    for i in range(n):
        q0, A, T = p.q0[i], p.amplitude[i], p.period[i]
        if p.joint_path == 1:
            w = 2.0 * math.pi / T
            pos[6 + i] = q0 + 0.5 * A * (1.0 - math.cos(w * t))
            vel[6 + i] = 0.5 * A * w * math.sin(w * t)
            acc[6 + i] = 0.5 * A * w * w * math.cos(w * t)
        else:
            pos[6 + i] = q0
    eta_d[:] = pos
    eta_d_dot[:] = vel
    eta_d_ddot[:] = acc
