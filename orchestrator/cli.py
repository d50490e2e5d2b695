"""``uvms-cosim``: the command-line entry point, one parser per subcommand (the commands
themselves are orchestrator.commands).

Exit codes: 0 success, 1 a check failed, 2 bad input (with a message, no traceback).
An unexpected exception (a bug) prints one line, ``uvms-cosim: internal error: ...``, with
the traceback written to a file, and exits with 1: never a traceback on the terminal.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import commands
from .commands import one_line
from .defaults import BACKENDS, DEFAULT_BACKEND, DEFAULT_FMU_DIR, PRESET_NAMES, PROJECT_ROOT
from .plots import DEFAULT_FORMAT


def _shown(path: Path) -> str:
    """A project path as the help shows it (relative to the project, not this machine's)."""
    try:
        return str(Path(path).relative_to(PROJECT_ROOT))
    except ValueError:
        return str(path)


def _add_fmu_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR, metavar="DIR",
                   help="where the FMUs are (built there if missing; default: the "
                        f"project's {_shown(DEFAULT_FMU_DIR)})")


def _add_outputs(p: argparse.ArgumentParser, folder: str, force: str, *,
                 backend: bool = True, fmt: str = "file format of the figures "
                                                  "(default {default})") -> None:
    """The options every command that runs and writes a folder shares: --out, --force,
    --backend (unless a command has one fixed), --fmu-dir, --format and --quiet."""
    p.add_argument("--out", metavar="DIR", help=f"{folder} (default: results/<name>)")
    p.add_argument("--force", action="store_true", help=force)
    if backend:
        p.add_argument("--backend", choices=BACKENDS, default=DEFAULT_BACKEND,
                       help="fmu: the built FMUs through fmpy (default); direct: the same "
                            "components in-process, without FMI")
    _add_fmu_dir(p)
    _add_format(p, fmt)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_format(p: argparse.ArgumentParser,
                text: str = "file format of the figures (default {default})",
                default: str | None = DEFAULT_FORMAT):
    from .plots import FORMATS
    p.add_argument("--format", default=default, metavar="|".join(FORMATS),
                   help=text.format(default=DEFAULT_FORMAT))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uvms-cosim",
        description="FMI co-simulation components for underwater vehicle-manipulator "
                    "systems: plant and controller FMUs, an orchestrator, analyses.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser(
        "demo", help="the main job: FBL, SMC and L1 on MARES under the thesis's FBL/SMC "
                     "condition, through the FMUs; prints the comparison table",
        description="Build the FMUs if needed, then run scenarios/demo_grid.toml (MARES on "
                    "the helix with 10 % error in rho and 25 % in M, the condition of the "
                    "thesis's FBL and SMC experiments, which every controller can hold; "
                    "FBL, SMC and L1, 60 s each, in parallel processes) and print the "
                    "comparison table and a line on what it shows. Same as `uvms-cosim "
                    "grid scenarios/demo_grid.toml --out results/demo`.")
    p.add_argument("--out", default="results/demo", metavar="DIR",
                   help="output folder (default results/demo)")
    p.add_argument("--jobs", type=int, metavar="N", help="parallel processes")
    p.add_argument("--force", action="store_true", help="rerun finished cells too")
    _add_fmu_dir(p)
    _add_format(p)
    p.set_defaults(func=commands.cmd_demo)

    from .build import KINDS, RUNTIMES
    p = sub.add_parser(
        "build", help="build the FMUs (FMI 2.0 co-simulation) of one or all presets",
        description=f"Build <out>/<preset>/<kind>.fmu for the {len(KINDS)} kinds "
                    f"({', '.join(KINDS)}) "
                    "with pythonfmu from the thin slaves under fmus/, bundling the core "
                    "package and a warm numba compile cache; post-process each "
                    "modelDescription.xml (units, dependencies, initial unknowns, default "
                    "experiment) and validate it with fmpy; the native binary is the "
                    "project's runtime (fmus/runtime/) unless --runtime pythonfmu. Takes "
                    "about a minute per preset (36-62 s measured on 2 cores).")
    p.add_argument("--preset", choices=[*PRESET_NAMES, "all"], default="all",
                   help="which preset to build (default: all)")
    p.add_argument("--out", type=Path, default=DEFAULT_FMU_DIR, metavar="DIR",
                   help=f"output folder (default: the project's {_shown(DEFAULT_FMU_DIR)})")
    p.add_argument("--runtime", choices=RUNTIMES, default=RUNTIMES[0],
                   help="the FMUs' native binary: uvms (default: the project's runtime, "
                        "compiled here with cc; loads in any FMI host, linux64) or "
                        "pythonfmu (pythonfmu's prebuilt binary, linux64 and win64: needs "
                        "a Python host set up like this one, may abort at exit)")
    p.set_defaults(func=commands.cmd_build)

    p = sub.add_parser(
        "run", help="run a scenario file (co-simulation of the FMUs) and write its results",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run a scenario (TOML; every key in docs/scenarios.md, every "
                    "parameter also\nin `uvms-cosim parameters`).\n\n"
                    "The scenario is validated first: an unknown key, a wrong type or an "
                    "out-of-range\nvalue stops here with exit code 2 and a message naming "
                    "the key.\n\nThe run folder (--out, default results/<name>) gets "
                    "results.csv, results.mat,\nmetrics.json, run.json (scenario as "
                    "resolved, versions, git revision, seeds, wall\ntime, real-time factor, "
                    "status) and figures (--format). A failed or interrupted run\n(Ctrl-C, "
                    "SIGTERM) keeps what it computed, with status failed or interrupted.\n\n"
                    "Exit codes: 0 completed, 1 failed, 2 bad input, 130 interrupted.",
        epilog="example: uvms-cosim run scenarios/examples/mares_fbl_helix.toml "
               "--duration 20")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml)")
    _add_outputs(p, "run folder", "replace a run folder uvms-cosim wrote (only its own "
                 "files are deleted)", fmt="the figures' file format (default: {default})")
    p.add_argument("--algorithm", choices=["gauss-seidel", "jacobi"],
                   help="coupling algorithm (default: the scenario's, else gauss-seidel)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds (default: the scenario's)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.set_defaults(func=commands.cmd_run)

    p = sub.add_parser(
        "plot", help="redraw a run folder's figures from its results.mat",
        description="Draw every figure of a run (path, errors, commands, l1_estimates for "
                    "L1; docs/results.md) again from RUN_DIR/results.mat alone, into "
                    "RUN_DIR or --out. Only the figure files are written (atomically): "
                    "nothing else in either folder is changed. Exit codes: 0 drawn, 1 a "
                    "figure could not be written, 2 bad input (no such folder, no or a "
                    "damaged results.mat, an unknown format).",
        epilog="example: uvms-cosim plot results/jason_l1_helix --format pdf")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (uvms-cosim run --out)")
    _add_format(p, "file format (default: the one the run used, else {default})", None)
    p.add_argument("--out", metavar="DIR",
                   help="write the figures here (created if needed) instead of RUN_DIR")
    p.set_defaults(func=commands.cmd_plot)

    p = sub.add_parser(
        "export-ssp", help="write a scenario as an SSP 1.0 package (for libcosim etc.)",
        description="Write an SSP 1.0 package: the scenario's FMUs, their parameters and "
                    "connections, and the base step (as the Open Simulation Platform's "
                    "FixedStepAlgorithm annotation). libcosim runs it with "
                    "CosimExecution.from_ssp_file.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml)")
    p.add_argument("--out", required=True, metavar="FILE.ssp", help="package to write")
    _add_fmu_dir(p)
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=commands.cmd_export_ssp)

    p = sub.add_parser(
        "grid", help="run a comparison grid (controllers x conditions x presets) in parallel",
        description="Run every cell of a grid spec (every controller x every condition x "
                    "every preset, same references and seeds) on local worker processes "
                    "(the batch engine: docs/batch.md), each cell into its run folder "
                    "cells/<cell>/, then write comparison.csv, comparison.md (the table, "
                    "also printed) and the comparison_* figures. Cells recorded for the "
                    "same definition are not rerun; results of a changed spec are "
                    "refused unless --force (which reruns everything). Exit codes: 0 "
                    "every cell ran (a cell may have failed: see its status), 1 a cell "
                    "could not run, 2 bad input.")
    p.add_argument("spec", metavar="SPEC", help="grid spec (.toml), e.g. "
                   "scenarios/fair_grid.toml")
    p.add_argument("--jobs", type=int, metavar="N",
                   help="parallel worker processes (default: the number of cores)")
    _add_outputs(p, "output folder", "discard the folder's recorded cells and run every "
                 "cell", backend=False)
    p.set_defaults(func=commands.cmd_grid)

    p = sub.add_parser(
        "campaign", help="run a robustness campaign (sampled/gridded factors) on Dask",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run every sample of a campaign file (TOML: a base scenario, sampled "
                    "or gridded factors,\nsamples, seed; schema in docs/batch.md) as "
                    "one task\non Dask: a local cluster of "
                    "--workers processes (1 thread each) or an existing\nscheduler "
                    "(--scheduler; the FMUs are shipped to its workers).\n\n"
                    "The campaign is validated first (every sample as a scenario): a "
                    "problem stops\nhere with exit code 2 and a message naming the key "
                    "or the sample.\n\nThe folder (--out, default results/<name>) gets "
                    "runs.csv (one row appended as each\nsample finishes), metrics.jsonl, "
                    "campaign.json, samples.csv, summary.csv,\nworst.csv and box_<metric>"
                    " figures. A failed sample (FMU error, divergence, timeout)\nis recorded "
                    "and the campaign goes on; a killed worker's sample is retried.\n"
                    "Rerunning the same command resumes: only the samples missing from "
                    "runs.csv run;\nresults of a changed campaign are refused, not "
                    "mixed (--force discards them).\n\nExit codes: 0 every sample "
                    "recorded (some may have failed: see the summary),\n1 samples "
                    "missing (cluster lost) or the cluster cannot run them, 2 bad input, "
                    "130\ninterrupted (rerun to resume).",
        epilog="example: uvms-cosim campaign campaigns/smoke.toml --workers 2")
    p.add_argument("spec", metavar="SPEC", help="campaign file (.toml)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="local worker processes (default 2; ignored with --scheduler)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    _add_outputs(p, "campaign folder", "discard the folder's recorded results and run "
                 "every sample")
    p.add_argument("--retry-failed", action="store_true",
                   help="run the samples recorded as failed again")
    p.set_defaults(func=commands.cmd_campaign)

    p = sub.add_parser(
        "l1-check", help="check the L1-norm condition of a scenario's L1 design",
        description="Check lambda = L ||G||_L1 < 1 for the scenario's L1 controller "
                    "(docs/l1-analysis.md): L from sampled Jacobians of the mismatch between the "
                    "plant (true) and controller (nominal) models over the state range of "
                    "the scenario's reference (widened by fixed margins), ||G||_L1 "
                    "certified. Reports the verdict, the smallest filter bandwidth that "
                    "satisfies the condition and the time-delay margin. Exit codes: 0 the "
                    "condition holds, 1 it does not, 2 bad input.")
    p.add_argument("scenario", metavar="SCENARIO", nargs="+",
                   help="scenario file(s) (.toml) with controller.type = 'l1'")
    p.add_argument("--json", action="store_true", help="print the full report as JSON")
    p.add_argument("--figure", metavar="FILE.png",
                   help="also plot lambda against filter bandwidth for the scenario(s)")
    p.add_argument("--samples", type=int, default=200, metavar="N",
                   help="states sampled for L (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    p.set_defaults(func=commands.cmd_l1_check)

    p = sub.add_parser(
        "check", help="validate scenario, grid spec or campaign files without running them",
        description="Validate each FILE as `run`, `grid` or `campaign` would before "
                    "running anything (every key, type, range and connection; a grid's "
                    "cells and a campaign's samples as scenarios) and print one line per "
                    "valid file. The kind is told from the top-level keys (a grid spec has "
                    "presets/controllers/conditions; a campaign factors, samples, "
                    "[scenario], timeout, or base without preset) unless --kind is given. "
                    "Exit codes: 0 every file is valid, 2 one is not (its message names "
                    "the file or the key, the value and what is allowed).",
        epilog="example: uvms-cosim check scenarios/examples/*.toml campaigns/smoke.toml")
    p.add_argument("files", metavar="FILE", nargs="+",
                   help="scenario (.toml, .json), grid spec or campaign file")
    p.add_argument("--kind", choices=["scenario", "grid", "campaign"],
                   help="what the files are (default: told from their keys)")
    p.set_defaults(func=commands.cmd_check)

    from .scenario_docs import add_parser
    add_parser(sub).set_defaults(func=commands.cmd_parameters)
    return parser


def _internal_error(exc: BaseException) -> int:
    """A bug: one line for the user, the traceback in a file; exit code 1."""
    import tempfile
    import traceback
    text = "".join(traceback.format_exception(exc))
    try:
        fd, where = tempfile.mkstemp(prefix="uvms-cosim-internal-error-", suffix=".txt")
        with open(fd, "w") as fh:
            fh.write(f"uvms-cosim {' '.join(sys.argv[1:])}\n{text}")
    except OSError:
        where = "(could not be written)"
    print(f"uvms-cosim: internal error: {type(exc).__name__}: {one_line(exc)} (a bug: "
          f"please report it; traceback in {where})", file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except ValueError as exc:   # bad input from the core: a message, not a traceback
        print(f"uvms-cosim: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uvms-cosim: interrupted", file=sys.stderr)
        return 130
    except RuntimeError as exc:  # a computation that could not finish: say why, no traceback
        print(f"uvms-cosim: failed: {one_line(exc)}", file=sys.stderr)
        return 1
    except Exception as exc:     # noqa: BLE001 - a bug: never a traceback on the terminal
        return _internal_error(exc)


if __name__ == "__main__":
    raise SystemExit(main())
