"""Core speed: ``Model.forward_dynamics`` of jason_puma with full hydrodynamics (added mass,
buoyancy, vehicle and link drag, current), timed side by side with Pinocchio's ``aba`` on
the rigid model in the same process, interleaved, so machine noise hits both alike.
Also the first-call cost in fresh processes: with the warm compile cache, and with an
empty cache folder (numba compiles).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import timeit

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests", "unit"))


def _per_call_us(fn, number: int) -> float:
    return timeit.timeit(fn, number=number) / number * 1e6


def speed_ratio(repeats: int = 15, number: int = 20000) -> dict:
    import pinocchio as pin
    from test_oracle_pinocchio import build_pinocchio, pin_configuration

    from uvms import Model

    m = Model.from_preset("jason_puma", current=(0.2, 0.1, 0.05), drag=True)
    rng = np.random.default_rng(1)
    eta = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3),
                          rng.uniform(-1, 1, 3)])
    zeta = rng.uniform(-0.5, 0.5, 9)
    tau = rng.uniform(-100, 100, 9)
    model, data = build_pinocchio("jason_puma")
    q = pin_configuration(eta)
    m.forward_dynamics(eta, zeta, tau)
    pin.aba(model, data, q, zeta, tau)
    ours, theirs, ratios = [], [], []
    for _ in range(repeats):
        a = _per_call_us(lambda: m.forward_dynamics(eta, zeta, tau), number)
        b = _per_call_us(lambda: pin.aba(model, data, q, zeta, tau), number)
        ours.append(a)
        theirs.append(b)
        ratios.append(a / b)
    out = np.empty(9)
    prealloc = statistics.median(
        _per_call_us(lambda: m.forward_dynamics(eta, zeta, tau, out=out), number)
        for _ in range(5))
    return {"ours_us": statistics.median(ours), "pin_us": statistics.median(theirs),
            "ratio_median": statistics.median(ratios), "ratio_min": min(ratios),
            "ratio_max": max(ratios), "prealloc_us": prealloc, "repeats": repeats}


_FIRST_CALL = r"""
import time, numpy as np
t0 = time.perf_counter()
from uvms import Model
m = Model.from_preset("jason_puma", current=(0.2, 0.0, 0.0))
t1 = time.perf_counter()
m.forward_dynamics(np.zeros(9), np.zeros(9), np.zeros(9))
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def first_call(cache_dir: str | None) -> tuple[float, float]:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    r = subprocess.run([sys.executable, "-c", _FIRST_CALL], capture_output=True, text=True,
                       env=env, cwd=ROOT, check=True)
    imp, call = map(float, r.stdout.split())
    return imp, call


def main() -> list[str]:
    first_call(None)  # make sure the package cache is warm
    warm = [first_call(None) for _ in range(3)]
    with tempfile.TemporaryDirectory() as d:
        cold = first_call(d)
    r = speed_ratio()
    lines = [
        "## Core: forward dynamics, jason_puma, full hydrodynamics vs Pinocchio aba (rigid)",
        "",
        f"- `Model.forward_dynamics` (input checks included, new output array): "
        f"**{r['ours_us']:.2f} µs/call** (median of {r['repeats']} interleaved repeats)",
        f"- with a preallocated `out=`: {r['prealloc_us']:.2f} µs/call",
        f"- Pinocchio `aba` on the rigid model, same run: {r['pin_us']:.2f} µs/call",
        f"- **ratio ours / Pinocchio = {r['ratio_median']:.2f}x** "
        f"(min {r['ratio_min']:.2f}, max {r['ratio_max']:.2f}; target <= 2x)",
        f"- first call in a fresh process, warm compile cache: import + build "
        f"{statistics.median(w[0] for w in warm):.2f} s, first call "
        f"{statistics.median(w[1] for w in warm) * 1e3:.0f} ms (median of 3)",
        f"- first call with an empty cache folder (numba compiles): import + build "
        f"{cold[0]:.2f} s, first call {cold[1]:.2f} s",
    ]
    return lines


if __name__ == "__main__":
    print("\n".join(main()))
