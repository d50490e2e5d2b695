"""A user's actuator model added between our controller and our plant: each channel's
force follows the command with a first-order lag of time constant ``T`` (s), held exactly
over each step (y <- y + (1 - exp(-h / T)) (u - y)); ``T = 0`` passes the command through.
A Python class the orchestrator calls in-process (``python = "thruster.py:Thruster"``)."""

import math

import numpy as np

N = {"mares": 6, "jason_puma": 9}


class Thruster:

    units = {"command": ("N", "N", "N", "N.m", "N.m", "N.m"),
             "thrust": ("N", "N", "N", "N.m", "N.m", "N.m")}

    def __init__(self, preset):
        n = N[preset]
        if n != 6:
            self.units = {}             # (units stated for the 6-DOF vehicle only)
        self.inputs = {"command": np.zeros(n)}
        self.outputs = {"thrust": np.zeros(n)}
        self.parameters = {"T": 0.1}

    def initialize(self, t0):
        if not self.parameters["T"] >= 0:
            raise ValueError(f"T = {self.parameters['T']!r}: a time constant >= 0 s is "
                             "required")
        self.outputs["thrust"][:] = 0.0            # no thrust before the first command

    def do_step(self, t, h):
        T = self.parameters["T"]
        a = 1.0 if T == 0 else 1.0 - math.exp(-h / T)
        y = self.outputs["thrust"]
        y += a * (self.inputs["command"] - y)
