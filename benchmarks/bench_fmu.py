"""FMI overhead of the plant FMU: jason_puma stepped through fmpy (orchestrator.fmi: raw
fmi2SetReal/fmi2DoStep/fmi2GetReal with preallocated buffers) against the same plant
component stepped directly in Python, at a 1 ms communication step, interleaved in one
process. Each step moves what a closed loop needs: tau in (9 values), eta and eta_dot out
(18 values); and the FMU's slave object called from Python (without the native layer).
Also instantiate + initialise (+ first step) of every FMU, each in a fresh
process (what a new co-simulation pays).
"""

from __future__ import annotations

import os
import statistics
import tempfile

from common import INTERLEAVE, ROOT, run_json

_OVERHEAD = r"""
import json, sys, time
import numpy as np
from orchestrator.fmi import Instance
from uvms.components import Plant
fmu, steps, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
h = 1e-3
tau = np.linspace(-20, 20, 9)
direct = Plant("jason_puma"); direct.initialize(0.0)
inst = Instance(fmu, "plant"); inst.initialize(0.0)
tin = inst.port("tau"); out = inst.port("eta", "eta_dot")
tin.values[:] = tau
d_in, d_eta, d_etad = direct.inputs["tau"], direct.outputs["eta"], direct.outputs["eta_dot"]
def run_direct(k0):
    for k in range(k0, k0 + steps):
        d_in[:] = tau
        direct.do_step(k * h, h)
        y = np.concatenate([d_eta, d_etad])
def run_fmu(k0):
    for k in range(k0, k0 + steps):
        inst.set_port(tin)
        inst.do_step(k * h, h)
        y = inst.get_port(out)
# The FMU's own slave object (in this process: the FMU runs it in our interpreter),
# called from Python with lists: the slave's code without the native layer.
import gc
slave = [o for o in gc.get_objects()
         if any(c.__name__ == "ComponentSlave" for c in type(o).__mro__)]
assert len(slave) == 1, len(slave)
slave = slave[0]
vr_in, vr_out, tau_l = list(tin.refs), list(out.refs), tau.tolist()
def run_slave(k0):
    for k in range(k0, k0 + steps):
        slave.set_real(vr_in, tau_l)
        slave.do_step(k * h, h)
        y = slave.get_real(vr_out)
res = interleave({"direct": run_direct, "slave": run_slave, "fmu": run_fmu}, steps, repeats)
inst.close()
print(json.dumps(res))
"""

_STARTUP = r"""
import json, sys, time
t0 = time.perf_counter()
from orchestrator.fmi import Instance
t1 = time.perf_counter()
inst = Instance(sys.argv[1], "x")
t2 = time.perf_counter()
inst.initialize(0.0)
t3 = time.perf_counter()
inst.do_step(0.0, 1e-3)
t4 = time.perf_counter()
inst.close()
print(json.dumps({"instantiate": t2 - t1, "initialize": t3 - t2, "first_step": t4 - t3}))
"""


def runtime_calls(fmu: str, tmp: str, calls: int = 1_000_000) -> dict:
    """fmi2SetReal of every input and fmi2GetReal of every output of an FMU, timed inside
    a C host (tests/fmu/c_host/host.c, compiled here): the runtime's own cost per call,
    without a Python host's ctypes overhead."""
    import re
    import subprocess
    import xml.etree.ElementTree as ET
    import zipfile
    exe = os.path.join(tmp, "c_host")
    subprocess.run(["cc", "-O1", "-o", exe, os.path.join(ROOT, "tests", "fmu", "c_host",
                                                          "host.c"), "-ldl", "-lm"],
                   check=True)
    d = os.path.join(tmp, "unzipped")
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d)
    md = ET.parse(os.path.join(d, "modelDescription.xml")).getroot()
    by = {c: [sv.get("valueReference") for sv in md.iter("ScalarVariable")
              if sv.get("causality") == c] for c in ("input", "output")}
    r = subprocess.run([exe, "bench", d, md.find("CoSimulation").get("modelIdentifier"),
                        ",".join(by["input"]), ",".join(by["output"]), str(calls)],
                       capture_output=True, text=True, check=True)
    out = {}
    for what, n, ns in re.findall(r"^(set|get) (\d+) values: ([0-9.]+) ns/call$", r.stdout,
                                  re.M):
        out[what] = (int(n), float(ns))
    return out


def main() -> list[str]:
    from orchestrator.build import build
    with tempfile.TemporaryDirectory() as d:
        build(out=d, log=lambda *a: None)
        calls = runtime_calls(os.path.join(d, "jason_puma", "controller_l1.fmu"), d)
        res = run_json(INTERLEAVE + _OVERHEAD, os.path.join(d, "jason_puma", "plant.fmu"),
                       2000, 9)
        ratios = [f / g for f, g in zip(res["fmu"], res["direct"])]
        med = {k: statistics.median(v) for k, v in res.items()}
        starts = {}
        for preset in ("mares", "jason_puma"):
            for kind in ("plant", "reference", "disturbance"):
                runs = [run_json(_STARTUP, os.path.join(d, preset, f"{kind}.fmu"))
                        for _ in range(3)]
                starts[(preset, kind)] = {k: statistics.median(r[k] for r in runs)
                                          for k in runs[0]}
    lines = [
        "## FMU suite I: plant FMU through fmpy vs the same plant stepped directly",
        "",
        "jason_puma, 1 ms communication step (one RK4 substep), per step: tau in (9), "
        "eta and eta_dot out (18); 9 interleaved repeats of 2000 steps in one process.",
        "",
        f"- direct (the core component's do_step from Python: one compiled call): "
        f"{statistics.median(res['direct']):.1f} µs/step",
        f"- through fmpy (raw FMI calls, preallocated buffers): "
        f"{statistics.median(res['fmu']):.1f} µs/step",
        f"- **FMI overhead ratio = {statistics.median(ratios):.2f}x** (min {min(ratios):.2f}, "
        f"max {max(ratios):.2f}; target <= 1.15x)",
        "",
        "The runtime's own cost per call (C host, `tests/fmu/c_host/host.c`, 10^6 calls, "
        "the jason_puma L1 controller FMU in step mode, every input set / every output "
        "read; target <= 1 µs each):",
        "",
        f"- fmi2SetReal of {calls['set'][0]} values: **{calls['set'][1] / 1e3:.3f} µs**",
        f"- fmi2GetReal of {calls['get'][0]} values: **{calls['get'][1] / 1e3:.3f} µs**",
        "",
        "The same plant's FMU slave object (the FMU runs it in this interpreter) called "
        "from Python with lists, i.e. without the native layer, in the same run: "
        f"{med['slave']:.1f} µs/step. Through the runtime, fmi2DoStep calls the plant's "
        "compiled step in C (no Python), so what the native layer adds is its three calls "
        f"from a Python host: {med['fmu'] - med['direct']:.1f} µs/step here.",
        "",
        "Start-up of each FMU in a fresh process (median of 3; instantiate includes "
        "extraction and importing the bundled core; initialise includes loading the "
        "shipped compile cache):",
        "",
        "| preset | FMU | instantiate | initialise | first doStep | total |",
        "|---|---|---|---|---|---|",
    ]
    for (preset, kind), s in starts.items():
        total = sum(s.values())
        lines.append(f"| {preset} | {kind} | {s['instantiate']:.2f} s | {s['initialize']:.2f} s "
                     f"| {s['first_step'] * 1e3:.0f} ms | {total:.2f} s |")
    return lines


if __name__ == "__main__":
    print("\n".join(main()))
