"""``edt-bench``: the bench's command-line entry point.

Subcommands live one per module in :mod:`bench.commands` and are imported lazily, so
``edt-bench --help`` stays fast and a broken optional dependency only affects its own command.
Each module exposes ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.

Errors print as ``error: ...`` with exit code 2; the traceback only under ``--debug``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from bench.errors import BenchError

# name -> module; the order is the order in --help.
COMMANDS: dict[str, str] = {
    "design": "bench.commands.design",
    "deploy": "bench.commands.deploy",
    "deorbit": "bench.commands.deorbit",
    "montecarlo": "bench.commands.montecarlo",
    "plant": "bench.commands.plant",
    "run": "bench.commands.run",
    "stream-demo": "bench.commands.stream_demo",
    "ionosphere": "bench.commands.ionosphere",
}

EPILOG = """\
examples:
  edt-bench design --json                 paper Sec. II: C_M, C_ED, Kevlar length, Eq. 12
  edt-bench deploy --v0 2.0 --plot d.png  paper Sec. III: passive deployment (Figs. 2-3)
  edt-bench deorbit --f107 150 --out runs/deorbit   paper Sec. IV: 650 -> 200 km (Figs. 4-5)
  edt-bench montecarlo --runs 300 --json  paper Table 1: EKF Monte Carlo
  edt-bench run --speed lockstep --duration 600 --json   closed loop plant <-> CAN <-> edt-fsw

Run 'edt-bench COMMAND --help' for the options of one command.
"""


def _load(name: str):
    return importlib.import_module(COMMANDS[name])


def build_parser(load_all: bool = True) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="edt-bench",
        description="Micro-EDOARD hardware-in-the-loop bench: plant simulator, analyses of the "
        "paper, and the closed loop with the flight software over CAN.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = _load(name) if load_all else None
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("bench.commands"):
                continue  # command not built yet in this checkout
            raise
        help_text = getattr(mod, "HELP", None) if mod else None
        p = sub.add_parser(
            name,
            help=help_text,
            description=(getattr(mod, "__doc__", None) or help_text),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
        if mod is not None:
            mod.add_arguments(p)
            p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BenchError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - last-resort handler of a CLI
        if args.debug:
            raise
        print(f"error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
