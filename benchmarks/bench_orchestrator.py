"""Orchestrator speed on the closed loops of scenarios/examples (L1 on both presets, 1 ms
base step, every instance stepping every base step, results recorded):

* ``fmu`` backend vs ``direct`` backend: the same system in one process, the two masters
  stepped alternately over the same simulated-time chunks (interleaved repeats);
* the orchestrator vs libcosim on the same FMUs (Jacobi, libcosim's fixed-step algorithm),
  each in its own process (libcosim must not share the interpreter of the FMU host),
  alternated over repeats;
* the real-time factor (simulated s per wall s, start-up excluded) of the fmu backend;
* the fmu backend under the master's compiled loop (``orchestrator.compiled``, what a run
  uses) and under its Python loop, in one process, alternated, with and without the
  components' work.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile

from common import ROOT, run_json

_BACKENDS = r"""
import json, sys, time
import numpy as np
from orchestrator import scenario as S, system, wiring
from orchestrator.master import Master
from orchestrator.metrics import Metrics
from orchestrator.results import Recorder
from orchestrator.runner import tau_max_of
path, fmu_dir, chunk, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
sc = S.load(path).with_overrides(duration=chunk * 1e-3 * (2 * repeats + 1))
links = wiring.wire(sc)
masters = {}
# the fmu backend twice: under the compiled master loop (what a run takes) and under the
# Python loop (loop="python"), stepped alternately with the direct backend
for key, backend, loop in (("direct", "direct", "auto"), ("fmu", "fmu", "compiled"),
                           ("fmu_python", "fmu", "python")):
    units = system.make_units(sc, links, backend, fmu_dir)
    m = Master(sc, units, links, loop=loop)
    m.initialize()
    rec = Recorder(m, Metrics(len(tau_max_of(sc)), sc.step, 10.0, tau_max_of(sc),
                              l1=sc.controller_law == "l1"))
    masters[key] = (m, rec)
res = {b: [] for b in masters}
for b, (m, rec) in masters.items():          # warm-up chunk (and the loop's compile/load)
    m.run(rec, until=chunk)
for r in range(1, repeats + 1):
    for b, (m, rec) in masters.items():
        t0 = time.perf_counter()
        m.run(rec, until=(r + 1) * chunk)
        res[b].append((time.perf_counter() - t0) / chunk * 1e6)
# The floor: the same two systems with every component's work removed (each component,
# direct or inside an FMU, gets a no-op do_step): what the master, the recording and (fmu
# backend) the FMI calls and slaves cost by themselves.
import gc
from uvms.components import Component
comps = [o for o in gc.get_objects() if any(c.__name__ == "Component" and c.__module__.endswith(".component") for c in type(o).__mro__[1:])]
assert len(comps) == 4 * len(masters), len(comps)
for o in comps:
    o.do_step = lambda t, h: None
for b in masters:
    res[b + "_floor"] = []
for r in range(repeats + 1, 2 * repeats + 1):
    for b, (m, rec) in masters.items():
        t0 = time.perf_counter()
        m.run(rec, until=(r + 1) * chunk)
        res[b + "_floor"].append((time.perf_counter() - t0) / chunk * 1e6)
for m, _ in masters.values():
    m.close()
print(json.dumps(res))
"""


_LIBCOSIM = r"""
import json, os, sys, time
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
ssp, h_ns, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
log_output_level(CosimLogLevel.ERROR)
exe = CosimExecution.from_ssp_file(ssp)
exe.add_observer(CosimObserver.create_last_value())
exe.simulate_until(target_time=h_ns)           # initialisation and the first step
t0 = time.perf_counter()
exe.simulate_until(target_time=(steps + 1) * h_ns)
print(json.dumps({"us_per_step": (time.perf_counter() - t0) / steps * 1e6}))
sys.stdout.flush()
os._exit(0)
"""

_ORCH = r"""
import json, sys, time
from orchestrator import scenario as S, system, wiring
from orchestrator.master import Master
from orchestrator.metrics import Metrics
from orchestrator.results import Recorder
from orchestrator.runner import tau_max_of
sc = S.from_dict(json.loads(sys.argv[1]))
links = wiring.wire(sc)
m = Master(sc, system.make_units(sc, links, "fmu", sys.argv[2]), links)
m.initialize()
rec = Recorder(m, Metrics(len(tau_max_of(sc)), sc.step, 10.0, tau_max_of(sc), l1=True))
m.run(rec, until=1)
t0 = time.perf_counter()
m.run(rec)
print(json.dumps({"us_per_step": (time.perf_counter() - t0) / (m.n_steps - 1) * 1e6}))
m.close()
"""


def libcosim_lines(fmu_dir: str, steps: int = 3000, repeats: int = 3) -> list[str]:
    """The orchestrator against libcosim on the same FMUs and steps (Jacobi: libcosim's
    algorithm), each run in its own process, alternated."""
    import json
    import tomllib
    from orchestrator import scenario as S
    from orchestrator.ssp import export_ssp
    data = tomllib.loads(open(os.path.join(ROOT, "scenarios/examples/jason_l1_helix.toml"))
                         .read())
    data.update(algorithm="jacobi", duration=(steps + 1) * 1e-3)
    sc = S.from_dict(data)
    with tempfile.TemporaryDirectory() as d:
        ssp = export_ssp(sc, fmu_dir, os.path.join(d, "jason.ssp"))
        lc, orch = [], []
        for _ in range(repeats):
            lc.append(run_json(_LIBCOSIM, ssp, 1_000_000, steps)["us_per_step"])
            orch.append(run_json(_ORCH, json.dumps(data), fmu_dir)["us_per_step"])
    ratios = [o / c for o, c in zip(orch, lc)]
    return ["", "### The orchestrator vs libcosim, same FMUs and steps", "",
            f"jason_l1_helix with algorithm = jacobi (libcosim's fixed-step algorithm), "
            f"{steps} steps of 1 ms after initialisation and a first step; libcosim from "
            "the scenario's SSP export (`uvms-cosim export-ssp`) with a last-value "
            "observer, the orchestrator's fmu backend recording every output; each in "
            f"its own process, {repeats} alternated runs.", "",
            "| libcosim µs/step | orchestrator µs/step | orchestrator/libcosim | target |",
            "|---|---|---|---|",
            f"| {statistics.median(lc):.0f} | {statistics.median(orch):.0f} | "
            f"**{statistics.median(ratios):.2f}×** ({min(ratios):.2f}-{max(ratios):.2f}) | "
            "≤ 1.0× |"]


def main(fmu_dir: str | None = None, chunk: int = 1000, repeats: int = 7) -> list[str]:
    if fmu_dir is None:
        from orchestrator.build import build
        with tempfile.TemporaryDirectory() as d:
            build(out=d, log=lambda *a: None)
            return main(d, chunk, repeats)
    lines = ["## Orchestrator: fmu vs direct backend, real-time factor", "",
             f"Closed loop of 4 instances (controller, plant, reference, disturbance), "
             f"Gauss-Seidel, 1 ms base step, recording every step, the master's default "
             f"loop (fmu: compiled); {repeats} interleaved "
             f"chunks of {chunk} steps per backend (after one warm-up chunk), µs per base "
             "step (median, min-max).", "",
             "| scenario | direct µs/step | fmu µs/step | fmu/direct | fmu RTF | target |",
             "|---|---|---|---|---|---|"]
    floors, loops = [], []
    for name in ("jason_l1_helix", "mares_l1_helix"):
        res = run_json(_BACKENDS, f"scenarios/examples/{name}.toml",
                       os.path.abspath(fmu_dir), chunk, repeats)
        d, f = res["direct"], res["fmu"]
        ratios = [b / a for a, b in zip(d, f)]
        rtf = 1e3 / statistics.median(f)
        lines.append(
            f"| {name} | {statistics.median(d):.0f} | {statistics.median(f):.0f} | "
            f"**{statistics.median(ratios):.2f}×** ({min(ratios):.2f}-{max(ratios):.2f}) | "
            f"**{rtf:.1f}×** | fmu/direct ≤ 1.5×, RTF ≥ 20× |")
        floors.append((name, statistics.median(res["direct_floor"]),
                       statistics.median(res["fmu_floor"])))
        loops.append((name, res))
    lines += ["", "### The master loop: compiled vs Python (fmu backend)", "",
              "The same FMUs in one process under the master's compiled loop (numba over "
              "the FMI C functions, rows written into the recorder's chunk; the table "
              "above) and under its Python loop (ctypes calls from Python, `loop=\"python\"`), "
              "chunks alternated; with the components' work and without it (the floor "
              "below). µs per base step, median.", "",
              "| scenario | Python loop | compiled loop | Python − compiled | floor, Python "
              "loop | floor, compiled loop | RTF compiled |",
              "|---|---|---|---|---|---|---|"]
    for name, res in loops:
        py, cc = statistics.median(res["fmu_python"]), statistics.median(res["fmu"])
        fpy, fcc = (statistics.median(res["fmu_python_floor"]),
                    statistics.median(res["fmu_floor"]))
        lines.append(f"| {name} | {py:.0f} | {cc:.0f} | {py - cc:.0f} | {fpy:.0f} | "
                     f"{fcc:.0f} | **{1e3 / cc:.1f}×** |")
    lines += ["", "### The floor: the same loops with every component's work removed", "",
              "Each component (directly, and inside each FMU) gets a no-op `do_step`; the "
              "master, the recording and, in the fmu backend, the 10 FMI calls per step "
              "(set, doStep and get for the controller and the plant; doStep and get for "
              "the reference and the disturbance) and the slaves' code remain. The "
              "real-time factor through these FMUs cannot exceed the floor's, however fast "
              "the components are made; RTF ≥ 20× needs ≤ 50 µs per step in all.", "",
              "| scenario | direct floor µs/step | fmu floor µs/step | fmu RTF ceiling |",
              "|---|---|---|---|"]
    for name, d_fl, f_fl in floors:
        lines.append(f"| {name} | {d_fl:.0f} | {f_fl:.0f} | **{1e3 / f_fl:.1f}×** |")
    lines += libcosim_lines(os.path.abspath(fmu_dir))
    return lines


if __name__ == "__main__":
    print("\n".join(main(*sys.argv[1:2])))
