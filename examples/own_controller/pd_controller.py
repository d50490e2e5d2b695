"""A user's PD controller as an FMI 2.0 co-simulation FMU, written with pythonfmu in the
user's own names (inputs ``pose``, ``pose_rate``, ``pose_ref``, ``pose_ref_rate``; output
``force``; parameters ``kp``, ``kd``), for MARES (6 DOF). The law is in pd_law.py. Build:

    pythonfmu build --no-external-tool -f pd_controller.py pd_law.py

docs/own-controller.md walks through using it in a scenario and on the fair grid."""

from pd_law import N, pd_force
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real

INPUTS = ("pose", "pose_rate", "pose_ref", "pose_ref_rate")


class PDController(Fmi2Slave):

    author = "a user of uvms-cosim"
    description = "PD on the earth-frame pose error, body forces by J(eta)^T, clipped"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.kp, self.kd = 60.0, 80.0
        self.values = {name: [0.0] * N for name in INPUTS + ("force",)}
        for name in ("kp", "kd"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        for name in INPUTS + ("force",):
            out = name == "force"
            for i in range(N):
                self.register_variable(Real(
                    f"{name}[{i + 1}]",
                    causality=Fmi2Causality.output if out else Fmi2Causality.input,
                    initial=Fmi2Initial.exact if out else None,
                    getter=lambda a=name, k=i: self.values[a][k],
                    setter=None if out else
                    (lambda v, a=name, k=i: self.values[a].__setitem__(k, v))))

    def exit_initialization_mode(self):
        self._command()             # the output at t0, from the inputs set before

    def do_step(self, current_time, step_size):
        self._command()
        return True

    def _command(self):
        v = self.values
        v["force"][:] = pd_force(v["pose"], v["pose_rate"], v["pose_ref"],
                                 v["pose_ref_rate"], self.kp, self.kd).tolist()
