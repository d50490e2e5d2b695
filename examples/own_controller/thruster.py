"""A user's actuator model added between our controller and our plant: each channel's
force follows the command with a first-order lag of time constant ``T`` (s), held exactly
over each step (y <- y + (1 - exp(-h / T)) (u - y)); ``T = 0`` passes the command through.
A Python class the orchestrator calls in-process (``python = "thruster.py:Thruster"``):
``uvms-cosim check`` reads its ``interface`` from this file's text, ``run`` imports it."""

import math

import numpy as np

N = {"mares": 6, "jason_puma": 9}               # the preset's generalised DOF count


class Thruster:

    # what `uvms-cosim check` reads, from this file's text: it does not import the file.
    # "N": one element per DOF of the preset; the units (one per element) are stated for
    # the 6-DOF vehicle and taken where the signal has 6 elements.
    interface = {
        "inputs": {"command": "N"},
        "outputs": {"thrust": "N"},
        "parameters": {"T": 0.1},                                   # s
        "units": {"command": ("N", "N", "N", "N.m", "N.m", "N.m"),
                  "thrust": ("N", "N", "N", "N.m", "N.m", "N.m")},
    }

    def __init__(self, preset):
        n = N[preset]
        self.inputs = {"command": np.zeros(n)}
        self.outputs = {"thrust": np.zeros(n)}
        self.parameters = dict(self.interface["parameters"])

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
