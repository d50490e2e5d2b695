"""A user's PD law for a 6-DOF vehicle (MARES), in the user's own names: the pose error in
the earth frame, mapped to body forces and moments by the transpose of the kinematic
transform (tau = J(eta)^T f: the force f that does the work of the earth-frame PD), then
clipped at the actuator limits. Used two ways:

* ``PDLaw``: a Python class the orchestrator calls in-process (``python =
  "pd_law.py:PDLaw"`` in a scenario): its ``interface`` declaration (literals, read by
  ``uvms-cosim check`` without importing this file), and ``PDLaw(preset)`` with
  ``inputs``, ``outputs``, ``parameters``, ``initialize(t0)`` and ``do_step(t, h)``;
* ``pd_controller.py``: the same law as an FMI 2.0 co-simulation FMU, built with pythonfmu.
"""

import numpy as np

N = 6                                           # x, y, z (m); roll, pitch, yaw (rad)
LIMIT = np.array([50.0, 50.0, 50.0, 10.0, 10.0, 10.0])     # N, N m: MARES's actuators


def pd_force(pose, pose_rate, pose_ref, pose_ref_rate, kp, kd, limit=LIMIT):
    """Body forces and moments of the PD law (the module docstring)."""
    e = np.asarray(pose, dtype=float) - pose_ref
    e[3:] = (e[3:] + np.pi) % (2 * np.pi) - np.pi           # angles: the short way round
    f = -kp * e - kd * (np.asarray(pose_rate, dtype=float) - pose_ref_rate)
    phi, theta, psi = pose[3], pose[4], pose[5]
    cf, sf, ct, st, cp, sp = (np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta),
                              np.cos(psi), np.sin(psi))
    R = np.array([[cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
                  [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
                  [-st, ct * sf, ct * cf]])                  # body -> earth (ZYX)
    T = np.array([[1.0, sf * st / ct, cf * st / ct],
                  [0.0, cf, -sf],
                  [0.0, sf / ct, cf / ct]])                  # body rates -> Euler rates
    tau = np.concatenate([R.T @ f[:3], T.T @ f[3:]])
    return np.clip(tau, -limit, limit)


class PDLaw:
    """The law as a unit of the orchestrator, called in-process on either backend."""

    # what `uvms-cosim check` reads, from this file's text: it does not import the file
    interface = {
        "inputs": {"pose": 6, "pose_rate": 6, "pose_ref": 6, "pose_ref_rate": 6},
        "outputs": {"force": 6},
        "parameters": {"kp": 60.0, "kd": 80.0},
        "units": {"pose": ("m", "m", "m", "rad", "rad", "rad"),
                  "pose_rate": ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s"),
                  "pose_ref": ("m", "m", "m", "rad", "rad", "rad"),
                  "pose_ref_rate": ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s"),
                  "force": ("N", "N", "N", "N.m", "N.m", "N.m")},
    }

    def __init__(self, preset):
        if preset != "mares":
            raise ValueError(f"this PD is written for MARES (6 DOF), not {preset!r}")
        self.inputs = {k: np.zeros(n) for k, n in self.interface["inputs"].items()}
        self.outputs = {k: np.zeros(n) for k, n in self.interface["outputs"].items()}
        self.parameters = dict(self.interface["parameters"])

    def initialize(self, t0):
        for k in ("kp", "kd"):
            if not self.parameters[k] >= 0:
                raise ValueError(f"{k} = {self.parameters[k]!r}: a gain >= 0 is required")
        self.do_step(t0, 0.0)           # the first command, from the inputs at t0

    def do_step(self, t, h):
        i = self.inputs
        self.outputs["force"][:] = pd_force(i["pose"], i["pose_rate"], i["pose_ref"],
                                            i["pose_ref_rate"], self.parameters["kp"],
                                            self.parameters["kd"])
