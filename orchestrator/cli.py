"""``uvms-cosim``: the command-line entry point (one parser per subcommand).

Exit codes: 0 success, 1 a check failed, 2 bad input (with a message, no traceback).
"""

from __future__ import annotations

import argparse
import sys


def _cmd_demo(args: argparse.Namespace) -> int:
    from . import demo
    return demo.main()


def _cmd_build(args: argparse.Namespace) -> int:
    from .build import BuildError, build
    presets = ("mares", "jason_puma") if args.preset == "all" else (args.preset,)
    try:
        build(presets=presets, out=args.out)
    except BuildError as exc:
        print(f"uvms-cosim build: failed: {exc}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uvms-cosim",
        description="FMI co-simulation components for underwater vehicle-manipulator "
                    "systems: plant and controller FMUs, an orchestrator, analyses.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("demo", help="run the demo (interim: open-loop core simulation)",
                       description="Run a short open-loop simulation of both presets and "
                                   "print energy and final state.")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser(
        "build", help="build the FMUs (FMI 2.0 co-simulation) of one or all presets",
        description="Build <out>/<preset>/plant.fmu, reference.fmu and disturbance.fmu "
                    "with pythonfmu from the thin slaves under fmus/, bundling the core "
                    "package and a warm numba compile cache; post-process each "
                    "modelDescription.xml (units, dependencies, core version) and validate "
                    "it with fmpy. Takes about 20 s for all presets.")
    p.add_argument("--preset", choices=["mares", "jason_puma", "all"], default="all",
                   help="which preset to build (default: all)")
    p.add_argument("--out", default="build/fmus", metavar="DIR",
                   help="output folder (default: build/fmus)")
    p.set_defaults(func=_cmd_build)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except ValueError as exc:   # bad input from the core: a message, not a traceback
        print(f"uvms-cosim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uvms-cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
