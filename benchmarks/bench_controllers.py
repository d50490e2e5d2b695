"""Controller step cost, jason_puma: each controller component stepped directly in Python
and its FMU stepped through fmpy (raw FMI calls, preallocated buffers), interleaved in one
process. Per step: the five input vectors in (45 values), doStep, tau out (9 values);
Ts = communication step = 1 ms, so every step is a sample.
"""

from __future__ import annotations

import statistics
import sys
import tempfile

from common import INTERLEAVE, run_json

_SCRIPT = r"""
import json, sys, time
import numpy as np
from orchestrator.fmi import Instance
from uvms.components import COMPONENTS
from uvms.kinds import LAWS
folder, steps, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
h = 1e-3
out = {}
for kind in LAWS.values():            # every controller of the table of kinds
    direct = COMPONENTS[kind]("jason_puma"); direct.initialize(0.0)
    inst = Instance(f"{folder}/jason_puma/{kind}.fmu", kind); inst.initialize(0.0)
    names = ("eta", "eta_dot", "eta_d", "eta_d_dot", "eta_d_ddot")
    pin = inst.port(*names); pout = inst.port("tau")
    def values(k):
        return 0.01 * np.sin(k * h + np.arange(45))
    def run_direct(k0):
        for k in range(k0, k0 + steps):
            v = values(k)
            for j, n in enumerate(names):
                direct.inputs[n][:] = v[9 * j:9 * (j + 1)]
            direct.do_step(k * h, h)
            tau = direct.outputs["tau"].copy()
    def run_fmu(k0):
        for k in range(k0, k0 + steps):
            pin.values[:] = values(k)
            inst.set_port(pin)
            inst.do_step(k * h, h)
            tau = inst.get_port(pout)
    out[kind] = interleave({"direct": run_direct, "fmu": run_fmu}, steps, repeats)
    inst.close()
print(json.dumps(out))
"""


def main(folder: str | None = None) -> list[str]:
    from orchestrator.build import build
    from uvms.kinds import KINDS
    TITLES = {name: k.title for name, k in KINDS.items()}
    with tempfile.TemporaryDirectory() as d:
        if folder is None:
            build(presets=("jason_puma",), out=d, log=lambda *a: None)
            folder = d
        res = run_json(INTERLEAVE + _SCRIPT, folder, 500, 7)
    lines = ["## FMU suite II: controller step, directly and through its FMU", "",
             "jason_puma, Ts = h = 1 ms; per step 45 input values, doStep, 9 output values; "
             "7 interleaved repeats of 500 steps in one process.", "",
             "| controller | direct µs/step | FMU µs/step | ratio (min-max) |", "|---|---|---|---|"]
    for kind, v in res.items():
        ratios = [f / g for f, g in zip(v["fmu"], v["direct"])]
        lines.append(f"| {TITLES[kind]} | {statistics.median(v['direct']):.0f} | "
                     f"{statistics.median(v['fmu']):.0f} | {statistics.median(ratios):.2f}x "
                     f"({min(ratios):.2f}-{max(ratios):.2f}) |")
    return lines


if __name__ == "__main__":
    print("\n".join(main(sys.argv[1] if len(sys.argv) > 1 else None)))
