"""What ``isolate = true`` costs per step (orchestrator/isolation.py): a foreign controller
FMU in plain C (tests/foreign/iso_controller.c) in the host's process and in its own,
with our plant, reference and disturbance on the direct backend (compiled steps), so the
compiled master loop calls either the FMU's functions or the isolation proxy's. MARES
helix, 1 ms, Gauss-Seidel, recording every step; runs alternated in one fresh process
after a warm-up run each.
"""

from __future__ import annotations

import os
import statistics
import tempfile

from common import run_json

_SCRIPT = r"""
import json, sys
from pathlib import Path
sys.path.insert(0, str(Path("tests") / "foreign"))
import build_iso
from orchestrator import runner, scenario
folder, seconds, repeats = Path(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
build_iso.build(folder)
cases = {}
for iso in (False, True):
    path = folder / f"iso_{iso}.toml"
    path.write_text(f'''preset = "mares"
duration = {seconds}
step = 0.001
[controller]
type = "c"
[controllers.c]
fmu = "iso_controller.fmu"
isolate = {str(iso).lower()}
[reference]
vehicle_path = "helix"
[disturbance]
mode = "off"
''')
    cases["isolated" if iso else "in-process"] = scenario.load(path)
res = {k: [] for k in cases}
for sc in cases.values():                           # warm-up (compile caches, the proxy)
    runner.run(sc.with_overrides(duration=0.5), backend="direct", progress=False)
for _ in range(repeats):
    for name, sc in cases.items():
        r = runner.run(sc, backend="direct", progress=False)
        assert r.status == "completed", r.message
        res[name].append(r.wall_time / r.steps * 1e6)
print(json.dumps(res))
"""


def main(seconds: float = 5.0, repeats: int = 7) -> list[str]:
    with tempfile.TemporaryDirectory() as tmp:
        res = run_json(_SCRIPT, tmp, seconds, repeats)
    med = statistics.median
    ours, iso = res["in-process"], res["isolated"]
    extra = [b - a for a, b in zip(ours, iso)]
    lines = ["## A foreign FMU in its own process (`isolate = true`)", "",
             f"A controller FMU in plain C (tests/foreign/iso_controller.c: 18 inputs, 6 "
             f"outputs) with our MARES plant, reference and disturbance (direct backend), "
             f"helix, 1 ms base step, Gauss-Seidel, {seconds:g} s per run, recording every "
             f"step; {repeats} runs of each, alternated in one process after a warm-up "
             "run each; µs per base step of the compiled stepping loop (median, min-max "
             "over the repeats). The isolated unit's step is one round trip over the "
             "shared page (fmi2SetReal goes with the step, the outputs come back with "
             "it); both sides wait yielding the CPU for up to 50 µs before they sleep.",
             "", "| controller FMU | µs/step | RTF |", "|---|---|---|"]
    for name, v in res.items():
        lines.append(f"| {name} | {med(v):.1f} ({min(v):.1f}-{max(v):.1f}) | "
                     f"{1e3 / med(v):.0f}× |")
    lines += ["", f"Cost of isolation: **{med(extra):.1f} µs per step** of the isolated "
              f"unit (median of the per-repeat differences, {min(extra):.1f} to "
              f"{max(extra):.1f}; target ≤ 5 µs). The figure depends on whether the "
              f"host and the FMU's process run on two cores at once: on a loaded machine "
              f"each round trip may wait for the scheduler ({os.cpu_count()} cores here, "
              f"load average {os.getloadavg()[0]:.1f} when this ended)."]
    return lines


if __name__ == "__main__":
    print("\n".join(main()))
