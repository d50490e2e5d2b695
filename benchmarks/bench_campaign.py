"""Campaign scaling on Dask: the same campaign (24 samples of Jason + PUMA, the three
controllers under random uncertainty, 4 s simulated, tens of ms of wall time each) on a local
cluster of 1 and of 2 worker processes, alternated over repeats (1, 2, then 2, 1, ...) in
one run, each campaign into a fresh folder with a fresh cluster.

Reported per worker count (median, min-max over the repeats): the task phase (first
submission to last result: what more workers divide), the start-up (cluster and per-worker
plugin set-up) and the end-to-end ``run_batch`` wall time (plus validation, the summary
and the box plots, done once in the client); the median real-time factor of the samples
(if the host throttles when both cores are busy, it falls with 2 workers). The speed-up is
the ratio of the task phases within each (1, 2) pair. As the machine's own reference, each
repeat also times a plain CPU loop alone and as two processes at once: its "speed-up" (2 x
time alone / time of two at once) is what two cores give any process at that moment.

A worker makes its FMU instances (0.3-1 s per controller type) once, at set-up (counted in
the start-up, not in the task phase), and resets them for every sample.

The campaigns run in a child process (``benchmarks/run.py`` is not re-imported by the
spawned workers); this process never loads an FMU.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile

from common import run_json

#: simulated seconds per sample (the campaign's duration below)
SAMPLE_TIME = 4.0
CAMPAIGN = """
name = "bench"
duration = SAMPLE_TIME
samples = 8
seed = 7
[scenario]
preset = "jason_puma"
settling_time = 0.5
reference.vehicle_path = "helix"
disturbance.mode = "filtered"
outputs.interval = 0.01
[factors]
controller.type = {grid = ["fbl", "smc", "l1"]}
uncertainty.delta_rho = {uniform = [0.0, 0.2]}
uncertainty.delta_M = {uniform = [0.0, 0.5]}
disturbance.seed = {integers = [0, 1000000]}
""".replace("SAMPLE_TIME", repr(SAMPLE_TIME))

_SCRIPT = r"""
import json, statistics, subprocess, sys, tempfile, time
from pathlib import Path
from orchestrator.batch import load_campaign, read_runs, run_batch
BURN = "x = 0\nfor i in range(10_000_000):\n    x += i"

def burn(n):
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", BURN]) for _ in range(n)]
    for p in procs:
        p.wait()
    return time.perf_counter() - t0

if __name__ == "__main__":
    spec, fmu_dir, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
    c = load_campaign(spec)
    res = {"1": [], "2": [], "burn": []}
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats):
            res["burn"].append(2 * burn(1) / burn(2))
            for n in ((1, 2) if r % 2 == 0 else (2, 1)):
                out = Path(d) / f"r{r}-w{n}"
                t0 = time.perf_counter()
                s = run_batch(c, out=out, workers=n, fmu_dir=fmu_dir, progress=False,
                                 log=lambda msg: None)
                total = time.perf_counter() - t0
                sess = json.loads((out / "campaign.json").read_text())["sessions"][-1]
                rows = read_runs(out / "runs.csv")
                res[str(n)].append({
                    "total": total, "tasks": sess["tasks_s"], "start": sess["start_up_s"],
                    "completed": s["completed"], "samples": len(c.tasks),
                    "rtf": statistics.median(float(x["rtf"]) for x in rows)})
    print(json.dumps(res))
"""


def _fmt(xs, unit="s") -> str:
    return f"{statistics.median(xs):.2f} {unit} ({min(xs):.2f}-{max(xs):.2f})"


def main(fmu_dir: str | None = None, repeats: int = 3) -> list[str]:
    if fmu_dir is None:
        from orchestrator.build import build
        with tempfile.TemporaryDirectory() as d:
            build(presets=("jason_puma",), out=d, log=lambda *a: None)
            return main(d, repeats)
    with tempfile.TemporaryDirectory() as d:
        spec = os.path.join(d, "bench.toml")
        with open(spec, "w") as fh:
            fh.write(CAMPAIGN)
        res = run_json(_SCRIPT, spec, os.path.abspath(fmu_dir), repeats)
    one, two = res["1"], res["2"]
    n = one[0]["samples"]
    speed = [a["tasks"] / b["tasks"] for a, b in zip(one, two)]
    speed_total = [a["total"] / b["total"] for a, b in zip(one, two)]
    ok = all(x["completed"] == n for x in one + two)
    lines = ["## Campaigns on Dask: 1 vs 2 worker processes", "",
             f"The same campaign of {n} samples (Jason + PUMA, FBL/SMC/L1 x {n // 3} random "
             "uncertainty draws, 4 s simulated each, fmu backend) on a local cluster of 1 "
             "and of 2 worker processes (1 thread each), alternated over "
             f"{repeats} repeats, fresh cluster and folder each time; median (min-max). "
             "Task phase: first submission to last result; start-up: cluster + worker "
             "plugin set-up; end-to-end: `run_batch` (with validation, summary and box "
             f"plots).{'' if ok else ' **Some samples did not complete.**'}", "",
             "| workers | task phase | start-up | end-to-end | samples/s (task phase) | "
             "median sample RTF |",
             "|---|---|---|---|---|---|"]
    for k, rs in (("1", one), ("2", two)):
        lines.append(f"| {k} | {_fmt([r['tasks'] for r in rs])} | "
                     f"{_fmt([r['start'] for r in rs])} | {_fmt([r['total'] for r in rs])} | "
                     f"{statistics.median(n / r['tasks'] for r in rs):.2f} | "
                     f"{statistics.median(r['rtf'] for r in rs):.2f}x |")
    lines += ["", f"- **speed-up of the task phase, 2 vs 1 workers: "
                  f"{statistics.median(speed):.2f}x** (min {min(speed):.2f}, max "
                  f"{max(speed):.2f} over the {repeats} pairs; target >= 1.7x)",
              f"- the machine's reference in the same run, a plain CPU loop as 2 processes "
              f"vs 1: {statistics.median(res['burn']):.2f}x (min {min(res['burn']):.2f}, "
              f"max {max(res['burn']):.2f})",
              f"- end to end: {statistics.median(speed_total):.2f}x (min "
              f"{min(speed_total):.2f}, max {max(speed_total):.2f}): the client's fixed "
              "costs (validation, summary, plots) do not divide",
              "- a per-sample RTF lower on 2 workers than on 1 is the host throttling two "
              "busy cores (measured on this machine before: a plain 2-process CPU burn alternated "
              "between 1x and 2x per-process time), not Dask"]
    # what a real-time factor means for a campaign: the task phase's time per sample is
    # its simulated time / RTF plus a fixed cost per sample (reset, initialisation,
    # metrics, records, Dask); both from this run, on 2 workers
    rate2 = statistics.median(n / r["tasks"] for r in two)
    rtf2 = statistics.median(r["rtf"] for r in two)
    fixed = max(0.0, 2.0 / rate2 - SAMPLE_TIME / rtf2)
    per_hour = {T: 2 * 3600.0 / (T / rtf2 + fixed) for T in (SAMPLE_TIME, 60.0, 120.0)}
    lines += ["", "### Runs per hour on 2 cores", "",
              f"From the 2-worker figures above: each worker spends {2.0 / rate2 * 1e3:.0f} ms "
              f"of the task phase per {SAMPLE_TIME:g} s sample, of which "
              f"{SAMPLE_TIME / rtf2 * 1e3:.0f} ms are the simulation at the median sample RTF "
              f"({rtf2:.0f}x) and about {fixed * 1e3:.0f} ms the fixed cost per sample (reset, "
              "initialisation, metrics, records, Dask). So a campaign of Jason + PUMA runs "
              "of the length below does, on 2 local workers (the client's start-up, "
              "validation, summary and plots, a few seconds once, not counted):", "",
              "| simulated per run | wall per run (one worker) | runs per hour (2 workers) |",
              "|---|---|---|"]
    for T, rate in per_hour.items():
        lines.append(f"| {T:g} s | {T / rtf2 + fixed:.2f} s | **{rate:,.0f}** |")
    return lines


if __name__ == "__main__":
    print("\n".join(main(*sys.argv[1:2])))
