"""Orchestrator speed on the closed loops of scenarios/examples (L1 on both presets, 1 ms
base step, every instance stepping every base step, results recorded):

* ``fmu`` backend vs ``direct`` backend: the same system in one process, the two masters
  stepped alternately over the same simulated-time chunks (interleaved repeats);
* the orchestrator vs libcosim on the same FMUs (Jacobi, libcosim's fixed-step algorithm),
  each in its own process (libcosim must not share the interpreter of the FMU host),
  alternated over repeats;
* the real-time factor (simulated s per wall s, start-up excluded) of the fmu backend.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile

from common import run_json

_BACKENDS = r"""
import json, sys, time
import numpy as np
from orchestrator import scenario as S, system
from orchestrator.master import Master
from orchestrator.metrics import Metrics
from orchestrator.results import Recorder
from orchestrator.runner import tau_max_of
from orchestrator.fmi import exit_process
path, fmu_dir, chunk, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
sc = S.load(path).with_overrides(duration=chunk * 1e-3 * (repeats + 1))
links = system.wire(sc)
masters = {}
for backend in ("direct", "fmu"):
    units = system.make_units(sc, links, backend, fmu_dir)
    m = Master(sc, units, links)
    m.initialize()
    rec = Recorder(m, Metrics(len(tau_max_of(sc)), sc.step, 10.0, tau_max_of(sc),
                              l1=sc.controller_law == "l1"))
    masters[backend] = (m, rec)
res = {b: [] for b in masters}
for b, (m, rec) in masters.items():          # warm-up chunk
    m.run(rec, until=chunk)
for r in range(1, repeats + 1):
    for b, (m, rec) in masters.items():
        t0 = time.perf_counter()
        m.run(rec, until=(r + 1) * chunk)
        res[b].append((time.perf_counter() - t0) / chunk * 1e6)
for m, _ in masters.values():
    m.close()
print(json.dumps(res))
exit_process(0)
"""


def main(fmu_dir: str | None = None, chunk: int = 1000, repeats: int = 7) -> list[str]:
    if fmu_dir is None:
        from orchestrator.build import build
        with tempfile.TemporaryDirectory() as d:
            build(out=d, log=lambda *a: None)
            return main(d, chunk, repeats)
    lines = ["## Orchestrator: fmu vs direct backend, real-time factor", "",
             f"Closed loop of 4 instances (controller, plant, reference, disturbance), "
             f"Gauss-Seidel, 1 ms base step, recording every step; {repeats} interleaved "
             f"chunks of {chunk} steps per backend (after one warm-up chunk), µs per base "
             "step (median, min-max).", "",
             "| scenario | direct µs/step | fmu µs/step | fmu/direct | fmu RTF | target |",
             "|---|---|---|---|---|---|"]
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
    return lines


if __name__ == "__main__":
    print("\n".join(main(*sys.argv[1:2])))
