"""Helpers shared by the benchmarks."""

from __future__ import annotations

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_json(script: str, *args) -> dict:
    """Run a Python snippet in a fresh process (FMU hosts must not share this one) and
    return the JSON object it prints last."""
    r = subprocess.run([sys.executable, "-P", "-c", script, *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


#: Source of an ``interleave(fns, steps, repeats)`` function for the benchmark snippets:
#: each repeat runs every named function once on the next ``steps`` steps, timed per step.
INTERLEAVE = r"""
def interleave(fns, steps, repeats, k_start=0):
    # k_start: where the steps begin (an FMU's time only runs forward: a second
    # interleave over the same instances starts after the first's last step)
    import time
    for fn in fns.values():
        fn(k_start)
    res = {name: [] for name in fns}
    k0 = k_start + steps
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn(k0)
            res[name].append((time.perf_counter() - t0) / steps * 1e6)
        k0 += steps
    return res
"""
