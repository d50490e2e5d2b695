"""``uvms-cosim``: the command-line entry point (one parser per subcommand).

Exit codes: 0 success, 1 a check failed, 2 bad input (with a message, no traceback).
"""

from __future__ import annotations

import argparse
import sys


def _cmd_demo(args: argparse.Namespace) -> int:
    from . import demo
    return demo.main()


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
