"""FMI overhead of the plant FMU: jason_puma stepped through fmpy (orchestrator.fmi: raw
fmi2SetReal/fmi2DoStep/fmi2GetReal with preallocated buffers) against the same plant
component stepped directly in Python, at a 1 ms communication step, interleaved in one
process. Each step moves what a closed loop needs: tau in (9 values), eta and eta_dot out
(18 values). Also instantiate + initialise (+ first step) of every FMU, each in a fresh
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
fmu, ref_fmu, steps, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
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
slave = [o for o in gc.get_objects() if any(c.__name__ == "ComponentSlave" for c in type(o).__mro__)]
assert len(slave) == 1, len(slave)
slave = slave[0]
vr_in, vr_out, tau_l = list(tin.refs), list(out.refs), tau.tolist()
def run_slave(k0):
    for k in range(k0, k0 + steps):
        slave.set_real(vr_in, tau_l)
        slave.do_step(k * h, h)
        y = slave.get_real(vr_out)
# Interference: the direct plant alternated with another FMU's calls (the reference FMU's
# doStep and getReal), against the two loops run separately.
ref = Instance(ref_fmu, "reference"); ref.initialize(0.0)
ref_out = ref.port("eta_d")
def run_ref(k0):
    for k in range(k0, k0 + steps):
        ref.do_step(k * h, h)
        ref.get_port(ref_out)
ref2 = Instance(ref_fmu, "reference2"); ref2.initialize(0.0)   # time runs forward per
ref2_out = ref2.port("eta_d")                                   # instance: its own one
def run_direct_and_ref(k0):
    for k in range(k0, k0 + steps):
        ref2.do_step(k * h, h)
        ref2.get_port(ref2_out)
        d_in[:] = tau
        direct.do_step(k * h, h)
        y = np.concatenate([d_eta, d_etad])
res = interleave({"direct": run_direct, "slave": run_slave, "fmu": run_fmu, "ref": run_ref,
                  "direct_and_ref": run_direct_and_ref}, steps, repeats)
fns = {"direct": run_direct, "slave": run_slave, "fmu": run_fmu}
# The floor: the same loops with the plant's work removed (both plant components, the
# direct one and the one inside the FMU, get a no-op do_step), i.e. what the FMI layer and
# the slave cost by themselves.
comps = [o for o in gc.get_objects() if isinstance(o, type) is False and type(o).__name__ == "Plant"]
assert len(comps) == 2, len(comps)
for o in comps:
    o.do_step = lambda t, h: None
floor = interleave(fns, steps, repeats, k_start=(repeats + 1) * steps)
res.update({k + "_floor": v for k, v in floor.items()})
inst.close()
ref.close()
ref2.close()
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
                       os.path.join(d, "jason_puma", "reference.fmu"), 2000, 9)
        ratios = [f / g for f, g in zip(res["fmu"], res["direct"])]
        med = {k: statistics.median(v) for k, v in res.items()}
        over = med["fmu"] - med["direct"]
        fixed = med["fmu_floor"] - med["direct_floor"]
        ctx = (med["fmu"] - med["slave"]) - (med["fmu_floor"] - med["slave_floor"])
        interference = med["direct_and_ref"] - med["direct"] - med["ref"]
        starts = {}
        for preset in ("mares", "jason_puma"):
            for kind in ("plant", "reference", "disturbance"):
                runs = [run_json(_STARTUP, os.path.join(d, preset, f"{kind}.fmu")) for _ in range(3)]
                starts[(preset, kind)] = {k: statistics.median(r[k] for r in runs)
                                          for k in runs[0]}
    lines = [
        "## FMU suite I: plant FMU through fmpy vs the same plant stepped directly",
        "",
        "jason_puma, 1 ms communication step (one RK4 substep), per step: tau in (9), "
        "eta and eta_dot out (18); 9 interleaved repeats of 2000 steps in one process.",
        "",
        f"- direct (core component in Python): {statistics.median(res['direct']):.1f} µs/step",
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
        f"Where the {over:.1f} µs/step of overhead go, from two more loops timed in the "
        "same run: (a) the FMU's own slave object (the FMU runs it in this interpreter) "
        "called from Python with lists, so without the native layer; (b) "
        "all three loops again with the plant's work removed (both plant components get a "
        "no-op `do_step`):",
        "",
        "| loop | with the plant | plant removed |",
        "|---|---|---|",
        f"| direct | {med['direct']:.1f} | {med['direct_floor']:.1f} |",
        f"| slave from Python | {med['slave']:.1f} | {med['slave_floor']:.1f} |",
        f"| through fmpy and the FMU's native runtime | {med['fmu']:.1f} | "
        f"{med['fmu_floor']:.1f} |",
        "",
        f"- the slave's Python code: {med['slave'] - med['direct']:.1f} µs/step",
        f"- the native runtime and ctypes, three calls: "
        f"{med['fmu_floor'] - med['slave_floor']:.1f} µs/step with nothing to step",
        f"- the plant's own code between FMI calls instead of in a tight Python loop: "
        f"{ctx:.1f} µs/step slower (the same code and object). This is interference in the "
        "CPU (caches, branch predictors) between two workloads, not a cost of the calls: "
        "the direct plant alternated with another FMU's calls (the reference FMU's doStep "
        f"and getReal, {med['ref']:.1f} µs/step "
        f"alone) takes {med['direct_and_ref']:.1f} µs/step, {interference:.1f} µs more than "
        "the two loops run separately.",
        f"- 1.15x allows {0.15 * med['direct']:.1f} µs/step of overhead for this plant; the "
        f"calls alone (plant removed) cost {fixed:.1f} µs/step (set and get in C, doStep "
        "one Python call of the slave), and the interference comes on top.",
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
