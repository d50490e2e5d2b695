"""The ``uvms-cosim grid``, ``campaign`` and ``demo`` (a grid) commands (their parsers are
in orchestrator.cli, the shared checks and messages in orchestrator.commands)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..commands import folder_error
from ..defaults import SCENARIOS_DIR


def cmd_demo(args: argparse.Namespace) -> int:
    """the main job: FBL, SMC and L1 on MARES under the thesis's FBL/SMC condition, through
    the FMUs; prints the comparison table

    Build the FMUs if needed, then run scenarios/demo_grid.toml: MARES on the helix
    with 10 % error in rho and 25 % in M (the condition of the thesis's FBL and SMC
    experiments, which every controller can hold), FBL, SMC, L1 and PID, 60 s each, in
    parallel processes; print the comparison table and a line on what it shows.
    Same as `uvms-cosim grid scenarios/demo_grid.toml --out results/demo`. The first
    call builds the 9 MARES FMUs (about 1.5 minutes on 2 cores); `make demo` took 2 min
    22 s on a clean clone (that build and the grid, the venv in place), `make test` 20 min
    (1087 tests).
    """
    ns = argparse.Namespace(spec=str(SCENARIOS_DIR / "demo_grid.toml"),
                            out=args.out, jobs=args.jobs, force=args.force,
                            fmu_dir=args.fmu_dir, format=args.format, quiet=False)
    return cmd_grid(ns)


def cmd_grid(args: argparse.Namespace) -> int:
    """run a comparison grid (controllers x conditions x presets) in parallel

    Run every cell of a grid spec (every controller x every condition x every
    preset, same references and seeds) on local worker processes (the batch engine:
    docs/batch.md), each cell into its run folder cells/<cell>/, then write
    comparison.csv, comparison.md (the table, also printed, with a line per vehicle
    and condition on what it shows) and the comparison_* figures. Cells recorded
    for the same definition are not rerun, except those that failed for a cause
    outside the scenario (a full disk, a killed worker: runs.csv's cause); results of
    a changed spec are refused unless --force (which reruns everything). The one
    writing rule: --force deletes only the files the folder's .uvms-cosim markers list
    as written by uvms-cosim (the grid's and each cell's); a file of yours is never
    replaced or deleted.

    Exit codes: 0 every cell ran (a cell may have failed: see its status), 1 a cell
    could not run or failed for a cause outside the scenario (rerun the same
    command), 2 bad input, 130 interrupted (rerun to resume).

    example: uvms-cosim grid scenarios/fair_grid.toml --out results/fair_grid
    """
    from . import load_grid, run_batch
    g = load_grid(args.spec)
    out = Path(args.out) if args.out else Path("results") / g.name
    try:
        res = run_batch(g, out=out, workers=args.jobs or os.cpu_count() or 1,
                        force=args.force, fmu_dir=Path(args.fmu_dir), fmt=args.format,
                        progress=False if args.quiet else None,
                        log=lambda msg: print(msg, file=sys.stderr))
    except OSError as exc:
        return folder_error("grid", "the output folder --out", out, exc)
    if res.get("write_error"):
        print(f"uvms-cosim grid: failed: {res['write_error']} ({out}/campaign.json says "
              "failed where it could be written; rerun the same command to resume)",
              file=sys.stderr)
    if res.get("markdown"):
        print(res["markdown"])
    for line in res.get("takeaway", []):
        print("What it shows: " + line)
    print(f"comparison in {out}/comparison.md, .csv and comparison_*.{args.format}; runs "
          f"in {out}/cells/")
    return 0 if res["status"] == "completed" else 1


def cmd_campaign(args: argparse.Namespace) -> int:
    """run a robustness campaign (sampled/gridded factors) on Dask

    Run every sample of a campaign file (TOML: a base scenario, sampled or gridded
    factors, samples, seed; docs/batch.md) as one task on Dask: a local cluster of
    --workers processes (1 thread each) or an existing scheduler (--scheduler; the
    FMUs are shipped to its workers).

    The campaign is validated first (every sample as a scenario): a problem stops
    here with exit code 2 and a message naming the key or the sample.

    The folder (--out, default results/<name>) gets runs.csv (one row appended as
    each sample finishes), metrics.jsonl, campaign.json, samples.csv, summary.csv,
    worst.csv and box_<metric> figures. A failed sample (FMU error, divergence,
    timeout) is recorded and the campaign goes on; a killed worker's sample is
    retried. Rerunning the same command resumes: the samples missing from runs.csv
    run, and those that failed for a cause outside the scenario (a full disk, a
    killed worker; --retry-failed: every failed one); results of a changed campaign
    are refused, not mixed (--force discards them: exactly the files the folder's
    .uvms-cosim marker lists as written by uvms-cosim; a file of yours is never
    replaced or deleted).

    Exit codes: 0 every sample recorded (some may have failed: see the summary),
    1 samples missing (cluster lost), failed for a cause outside the scenario
    (rerun) or the cluster cannot run them, 2 bad input, 130 interrupted (rerun
    to resume).

    example: uvms-cosim campaign campaigns/smoke.toml --workers 2
    """
    from . import load_campaign, run_batch
    c = load_campaign(args.spec)
    out = Path(args.out) if args.out else Path("results") / c.name
    try:
        res = run_batch(
            c, out=out, workers=args.workers, scheduler=args.scheduler,
            fmu_dir=Path(args.fmu_dir), backend=args.backend, fmt=args.format,
            progress=False if args.quiet else None, force=args.force,
            retry_failed=args.retry_failed)
    except OSError as exc:
        return folder_error("campaign", "the campaign folder --out", out, exc)
    if res.get("write_error"):
        print(f"uvms-cosim campaign: failed: {res['write_error']} ({out}/campaign.json "
              "says failed where it could be written; rerun to resume)", file=sys.stderr)
    return 0 if res["status"] == "completed" else 1


#: top-level keys that only a grid spec / a campaign file has (the rest is a scenario)
