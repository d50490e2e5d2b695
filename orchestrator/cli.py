"""``uvms-cosim``: the command-line entry point, one parser per subcommand (the commands
themselves are orchestrator.commands).

Exit codes: 0 success, 1 a check failed, 2 bad input (with a message, no traceback).
An unexpected exception (a bug) prints one line, ``uvms-cosim: internal error: ...``, with
the traceback written to a file, and exits with 1: never a traceback on the terminal.
"""

from __future__ import annotations

import argparse
import inspect
import math
import re
import sys
from pathlib import Path

from analysis import L_SAMPLES  # the package only: python-control stays unloaded

from . import commands
from .batch import commands as batch_commands
from .batch.session import DEFAULT_WORKERS
from .commands import one_line
from .defaults import BACKENDS, DEFAULT_BACKEND, DEFAULT_FMU_DIR, PRESET_NAMES, PROJECT_ROOT
from .plots import DEFAULT_FORMAT
from .scenario import ALGORITHMS


def _shown(path: Path) -> str:
    """A project path as the help shows it (relative to the project, not this machine's)."""
    try:
        return str(Path(path).relative_to(PROJECT_ROOT))
    except ValueError:
        return str(path)


class _Parser(argparse.ArgumentParser):
    """argparse with bad input as one line (``uvms-cosim campaign: error: --workers 'two':
    a whole number >= 1 is required``), exit code 2, no usage block (``--help`` has it)."""

    def error(self, message: str):
        m = re.match(r"argument ([^:]+): (.*)", " ".join(message.split()))
        if m and m[2].startswith("'"):           # a value our types refused (_whole ...)
            text = f"{m[1]} {m[2]}"
        else:
            text = (f"{m[1]}: {m[2]}" if m else " ".join(message.split())) + \
                f" (`{self.prog} --help` lists the options)"
        self.exit(2, f"{self.prog}: error: {text}\n")


def _whole(minimum: int):
    """An option's type: a whole number >= ``minimum``, refused with a one-line message."""
    def whole(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(
                f"{text!r}: a whole number >= {minimum} is required")
        return value
    return whole


def _seconds(text: str) -> float:
    """An option's type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: a number of seconds > 0 is required")
    return value


def _add_fmu_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fmu-dir", type=Path, default=DEFAULT_FMU_DIR, metavar="DIR",
                   help="where the FMUs are (built there if missing; default: the "
                        f"project's {_shown(DEFAULT_FMU_DIR)})")


def _command(sub, name: str, func, **fmt) -> argparse.ArgumentParser:
    """The subcommand ``name`` running ``func``: its one-line help, its description and its
    example (a last paragraph starting "example:") are ``func``'s docstring, written once
    (``fmt`` fills its {placeholders})."""
    doc = (inspect.getdoc(func) or "").format(**fmt)
    summary, _, text = doc.partition("\n\n")
    epilog = None
    if "\n\nexample:" in "\n\n" + text:
        text, _, example = ("\n\n" + text).rpartition("\n\nexample:")
        epilog, text = "example:" + example, text.strip()
    p = sub.add_parser(name, help=" ".join(summary.split()), description=text,
                       epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=func)
    return p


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


def _one_of(allowed):
    """An option's type: one of ``allowed``, refused with a one-line message naming them
    (``--format 'gif' is not allowed; allowed: png, pdf, svg``) before any work."""
    def one_of(text: str) -> str:
        if text not in allowed:
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed; allowed: "
                                             + ", ".join(allowed))
        return text
    return one_of


def _add_format(p: argparse.ArgumentParser,
                text: str = "file format of the figures (default {default})",
                default: str | None = DEFAULT_FORMAT):
    from .plots import FORMATS
    p.add_argument("--format", default=default, type=_one_of(FORMATS),
                   metavar="|".join(FORMATS), help=text.format(default=DEFAULT_FORMAT))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="uvms-cosim",
        description="FMI co-simulation components for underwater vehicle-manipulator "
                    "systems: plant and controller FMUs, an orchestrator, analyses.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = _command(sub, "demo", batch_commands.cmd_demo)
    p.add_argument("--out", default="results/demo", metavar="DIR",
                   help="output folder (default results/demo)")
    p.add_argument("--jobs", type=_whole(1), metavar="N", help="parallel processes")
    p.add_argument("--force", action="store_true", help="rerun finished cells too (only "
                   "the files the .uvms-cosim markers list are deleted)")
    _add_fmu_dir(p)
    _add_format(p)

    from .build import KINDS, RUNTIMES
    p = _command(sub, "build", commands.cmd_build, n_kinds=len(KINDS), kinds=", ".join(KINDS))
    p.add_argument("--preset", choices=[*PRESET_NAMES, "all"], default="all",
                   help="which preset to build (default: all)")
    p.add_argument("--out", type=Path, default=DEFAULT_FMU_DIR, metavar="DIR",
                   help=f"output folder (default: the project's {_shown(DEFAULT_FMU_DIR)})")
    p.add_argument("--force", action="store_true",
                   help="rebuild every FMU, current ones too (default: an FMU whose stored "
                        "digest matches its sources and parameters is kept, a stale one "
                        "rebuilt); only FMUs the folder's marker lists as uvms-cosim's are "
                        "ever replaced, a file of yours never is")
    p.add_argument("--runtime", choices=RUNTIMES, default=RUNTIMES[0],
                   help="the FMUs' native binary: uvms (default: the project's runtime, "
                        "compiled here with cc; loads in any FMI host, linux64) or "
                        "pythonfmu (pythonfmu's prebuilt binary, linux64 and win64: needs "
                        "a Python host set up like this one, may abort at exit)")

    p = _command(sub, "run", commands.cmd_run)
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml)")
    _add_outputs(p, "run folder", "replace a run folder uvms-cosim wrote (only the files "
                 "its .uvms-cosim marker lists are deleted; a file of yours is never "
                 "replaced)", fmt="the figures' file format (default: {default})")
    p.add_argument("--algorithm", choices=ALGORITHMS,
                   help="coupling algorithm (default: the scenario's, else gauss-seidel)")
    p.add_argument("--duration", type=_seconds, metavar="S",
                   help="simulated seconds (default: the scenario's)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--timeout", type=_seconds, metavar="SECONDS",
                   help="wall seconds (set-up included) after which the run stops and is "
                        "failed with a timeout message; an isolated unit stuck in a call "
                        "is killed then, an in-process one can only be waited for "
                        "(docs/own-controller.md, \"Isolation\")")

    p = _command(sub, "plot", commands.cmd_plot)
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (uvms-cosim run --out)")
    _add_format(p, "file format (default: the one the run used, else {default})", None)
    p.add_argument("--out", metavar="DIR",
                   help="write the figures here (created if needed) instead of RUN_DIR")
    p.add_argument("--force", action="store_true",
                   help="replace figures of the same name that uvms-cosim wrote (a file "
                        "the folder's marker does not list is never replaced)")

    p = _command(sub, "export-ssp", commands.cmd_export_ssp)
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml)")
    p.add_argument("--out", required=True, metavar="FILE.ssp", help="package to write")
    _add_fmu_dir(p)
    p.add_argument("--force", action="store_true",
                   help="replace FILE.ssp if uvms-cosim wrote it (a file the folder's "
                        "marker does not list is never replaced)")

    p = _command(sub, "grid", batch_commands.cmd_grid)
    p.add_argument("spec", metavar="SPEC", help="grid spec (.toml), e.g. "
                   "scenarios/fair_grid.toml")
    p.add_argument("--jobs", type=_whole(1), metavar="N",
                   help="parallel worker processes (default: the number of cores)")
    _add_outputs(p, "output folder", "discard the folder's recorded cells and run every "
                 "cell (only the files the .uvms-cosim markers list are deleted; a file of "
                 "yours stays)", backend=False)

    p = _command(sub, "campaign", batch_commands.cmd_campaign)
    p.add_argument("spec", metavar="SPEC", help="campaign file (.toml)")
    p.add_argument("--workers", type=_whole(1), default=DEFAULT_WORKERS, metavar="N",
                   help=f"local worker processes (default {DEFAULT_WORKERS}; ignored with "
                        "--scheduler)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    _add_outputs(p, "campaign folder", "discard the folder's recorded results and run "
                 "every sample (only the files its .uvms-cosim marker lists are deleted; a "
                 "file of yours stays)")
    p.add_argument("--retry-failed", action="store_true",
                   help="run every sample recorded as failed again (those that failed for "
                        "a cause outside the scenario run again without it)")

    p = _command(sub, "l1-check", commands.cmd_l1_check)
    p.add_argument("scenario", metavar="SCENARIO", nargs="+",
                   help="scenario file(s) (.toml) with controller.type = 'l1'")
    p.add_argument("--json", action="store_true", help="print the full report as JSON")
    p.add_argument("--figure", metavar="FILE.png",
                   help="also plot lambda against filter bandwidth for the scenario(s)")
    p.add_argument("--force", action="store_true",
                   help="replace --figure FILE if uvms-cosim wrote it (a file the "
                        "folder's marker does not list is never replaced)")
    p.add_argument("--samples", type=_whole(1), default=L_SAMPLES, metavar="N",
                   help=f"states sampled for L (default {L_SAMPLES})")
    p.add_argument("--seed", type=_whole(0), default=0,
                   help="seed of the sampling (default 0)")

    p = _command(sub, "check", commands.cmd_check)
    p.add_argument("files", metavar="FILE", nargs="+",
                   help="scenario (.toml, .json), grid spec or campaign file")
    p.add_argument("--kind", choices=["scenario", "grid", "campaign"],
                   help="what the files are (default: told from their keys)")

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
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:       # --help (0) or bad arguments (2, one line printed)
        return exc.code if isinstance(exc.code, int) else 2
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
