"""`make bench`: run every benchmark in one process run and rewrite BENCHMARKS.md.

Figures are ratios measured side by side in the same run (the machine is shared and noisy);
absolute times are given for orientation only.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import bench_campaign  # noqa: E402
import bench_controllers  # noqa: E402
import bench_core  # noqa: E402
import bench_fmu  # noqa: E402
import bench_isolation  # noqa: E402
import bench_l1  # noqa: E402
import bench_orchestrator  # noqa: E402
import bench_units  # noqa: E402

SECTIONS = [bench_core, bench_fmu, bench_controllers, bench_orchestrator, bench_units,
            bench_isolation, bench_l1, bench_campaign]


def main() -> int:
    import numba
    import numpy

    header = [
        "# Benchmarks",
        "",
        "Written by `make bench` (`benchmarks/run.py`); do not edit by hand.",
        f"Last run: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}, "
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {numpy.__version__}, numba {numba.__version__}.",
        "Method: each comparison is timed side by side in one process, interleaved over "
        "repeats (`timeit`, many calls per repeat); the figure that matters is the ratio, "
        "reported as the median with its min-max spread over the repeats.",
        "",
    ]
    body: list[str] = []
    for section in SECTIONS:
        lines = section.main()
        print("\n".join(lines), flush=True)
        body += lines + [""]
    text = "\n".join(header + body)
    path = os.path.join(ROOT, "BENCHMARKS.md")
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)
    print(f"\nwrote {os.path.relpath(path, os.getcwd())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
