"""A user's units against ours (examples/own_controller): what bringing your own controller or
actuator costs per base step. MARES helix, 1 ms, Gauss-Seidel, recording every step, in one
fresh process, runs alternated over the repeats:

* ours: mares_fbl_nominal's FBL (fmu backend, the compiled master loop);
* the user's PD as a pythonfmu FMU (pythonfmu's own native layer: Python and numpy per step;
  fmu backend, compiled loop through its FMI functions);
* the same law as a Python class (direct backend; a Python unit makes the master run its
  Python loop);
* ours plus the user's thruster lag, a Python class between controller and plant (fmu
  backend, Python loop).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile

from common import ROOT, run_json

_SCRIPT = r"""
import json, shutil, sys, time, tomllib
from pathlib import Path
from orchestrator import runner, scenario
fmu_dir, example, seconds, repeats = (sys.argv[1], Path(sys.argv[2]), float(sys.argv[3]),
                                      int(sys.argv[4]))
def load(path, backend):
    return scenario.load(path).with_overrides(duration=seconds), backend
cases = {
    "ours (FBL)": load(Path("scenarios/thesis/mares_fbl_nominal.toml"), "fmu"),
    "user's PD, pythonfmu FMU": load(example / "mares_pd.toml", "fmu"),
    "user's PD, Python class": load(example / "mares_pd_python.toml", "direct"),
    "ours + user's thruster class": load(example / "mares_fbl_thruster.toml", "fmu"),
}
res = {k: [] for k in cases}
for name, (sc, b) in cases.items():                 # warm-up (compile caches, imports)
    runner.run(sc.with_overrides(duration=1.0), backend=b, fmu_dir=fmu_dir, progress=False)
for _ in range(repeats):
    for name, (sc, b) in cases.items():
        r = runner.run(sc, backend=b, fmu_dir=fmu_dir, progress=False)
        assert r.status == "completed", r.message
        res[name].append(r.wall_time / r.steps * 1e6)
print(json.dumps(res))
"""


def main(fmu_dir: str | None = None, seconds: float = 10.0, repeats: int = 5) -> list[str]:
    if fmu_dir is None:
        from orchestrator.build import build
        with tempfile.TemporaryDirectory() as d:
            build(out=d, log=lambda *a: None, presets=("mares",))
            return main(d, seconds, repeats)
    with tempfile.TemporaryDirectory() as tmp:
        import shutil
        example = os.path.join(tmp, "own_controller")
        shutil.copytree(os.path.join(ROOT, "examples", "own_controller"), example,
                        ignore=shutil.ignore_patterns("*.fmu", "__pycache__"))
        subprocess.run([sys.executable, "-m", "pythonfmu", "build", "--no-external-tool",
                        "-f", "pd_controller.py", "pd_law.py"], cwd=example, check=True,
                       capture_output=True)
        res = run_json(_SCRIPT, os.path.abspath(fmu_dir), example, seconds, repeats)
    med = statistics.median
    ours = res["ours (FBL)"]
    lines = ["## A user's units: the worked example against ours", "",
             f"MARES helix, 1 ms base step, Gauss-Seidel, {seconds:g} s per run, recording "
             f"every step; {repeats} runs of each, alternated in one process (after a "
             "warm-up run each). µs per base step of the stepping loop (median, min-max "
             "of the per-repeat ratio to ours). The PD is `examples/own_controller` "
             "(pythonfmu's own native layer, its Python and numpy every step); a Python "
             "unit makes the master run its Python loop.", "",
             "| system | backend | µs/step | × ours | RTF |", "|---|---|---|---|---|"]
    backend = {"ours (FBL)": "fmu", "user's PD, pythonfmu FMU": "fmu",
               "user's PD, Python class": "direct", "ours + user's thruster class": "fmu"}
    for name, v in res.items():
        r = [x / y for x, y in zip(v, ours)]
        lines.append(f"| {name} | {backend[name]} | {med(v):.1f} | {med(r):.2f}× "
                     f"({min(r):.2f}-{max(r):.2f}) | {1e3 / med(v):.0f}× |")   # 1 ms steps
    return lines


if __name__ == "__main__":
    print("\n".join(main(*sys.argv[1:2])))
