"""``edt-bench``: the bench's command-line entry point.

Subcommands live one per module in :mod:`bench.commands` and are imported lazily, so
``edt-bench --help`` stays fast and a broken optional dependency only affects its own command.
Each module exposes ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.

Errors print as ``error: ...`` with exit code 2; the traceback only under ``--debug``.
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys

from bench.errors import BenchError

# name -> (module, one-line help); the order is the order in --help. The help text lives here
# so that `edt-bench --help` imports no command module (they pull in numba and the plant).
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("bench.commands.design",
               "paper Sec. II: C_M, C_ED, Kevlar length (Eq. 14'), Eq. 12, OML current and force"),
    "deploy": ("bench.commands.deploy",
               "paper Sec. III: passive deployment time and rate (Eq. 15, Figs. 2-3)"),
    "deorbit": ("bench.commands.deorbit",
                "paper Sec. IV: deorbit 650 -> 200 km with libration (Figs. 4-5), passive or active"),
    "montecarlo": ("bench.commands.montecarlo",
                   "paper Table 1: EKF Monte Carlo (300 runs x 1000 s, TAMs at 1 Hz, 50 nT)"),
    "plant": ("bench.commands.plant",
              "the plant as a bus process: sensors out at 1 Hz sim time, switch commands in"),
    "run": ("bench.commands.run",
            "closed loop: plant <-> CAN <-> edt-fsw, recorded, Rerun view, JSON summary"),
    "verify": ("bench.commands.verify",
               "conformance campaign of a flight software (docs/icd.md): JUnit XML verdict"),
    "view": ("bench.commands.view",
             "open a saved run in the web viewer: its recording and the viewer page on 127.0.0.1"),
    "replay": ("bench.commands.replay",
               "feed a recorded run to a flight software in lock-step and diff its answers (golden log)"),
    "inject": ("bench.commands.inject",
               "put garbage, spoofed, replayed or babbling frames on the bench bus (prints JSON)"),
    "faults": ("bench.commands.faults",
               "the fault catalogue: what edt-bench run --fault injects, the reaction it must give"),
    "stream-demo": ("bench.commands.stream_demo",
                    "plant-less TAM frame stream (synthetic field) decoded by a second process"),
    "ionosphere": ("bench.commands.ionosphere",
                   "build or show the cached PyIRI n_e grid (date, F10.7)"),
}

EPILOG = """\
examples:
  edt-bench design --json                 paper Sec. II: C_M, C_ED, Kevlar length, Eq. 12
  edt-bench deploy --v0 2.0 --plot d.png  paper Sec. III: passive deployment (Figs. 2-3)
  edt-bench deorbit --f107 150 --out runs/deorbit   paper Sec. IV: 650 -> 200 km (Figs. 4-5)
  edt-bench montecarlo --runs 300 --json  paper Table 1: EKF Monte Carlo
  edt-bench run --speed lockstep --duration 600 --json   closed loop plant <-> CAN <-> edt-fsw
  edt-bench view runs/<ts>                a saved run in the web viewer (prints the URL)

Run 'edt-bench COMMAND --help' for the options of one command.
"""


def add_debug_argument(parser: argparse.ArgumentParser) -> None:
    """``--debug``: the traceback instead of the one-line ``error: ...`` (edt-fsw has its own:
    the flight software may not import bench)."""
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")


def _load(name: str):
    return importlib.import_module(COMMANDS[name][0])


def _chosen_command(argv: list[str]) -> str | None:
    """The first argument that names a command (options before it are global ones)."""
    for arg in argv:
        if arg in COMMANDS:
            return arg
        if not arg.startswith("-"):
            return None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the module of the command named in ``argv`` is imported.

    With ``argv=None`` every command module is loaded (used by tests that check every
    ``--help``).
    """
    chosen = None if argv is None else _chosen_command(argv)
    parser = argparse.ArgumentParser(
        prog="edt-bench",
        description="Micro-EDOARD hardware-in-the-loop bench: plant simulator, analyses of the "
        "paper, and the closed loop with the flight software over CAN.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_debug_argument(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in COMMANDS.items():
        load = argv is None or name == chosen
        mod = _load(name) if load else None
        p = sub.add_parser(
            name,
            help=help_text,
            description=(getattr(mod, "__doc__", None) or help_text),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        add_debug_argument(p)
        if mod is not None:
            mod.add_arguments(p)
            p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    return run_module(args._module, args)


def run_module(module, args) -> int:
    """Run ``module.run(args)`` the way every bench entry point does.

    ``error: ...`` and exit 2 for a :class:`BenchError`, exit 1 with a one-line message for
    anything else, 130 on Ctrl-C, 141 on a closed stdout; the traceback only under ``--debug``.
    """
    debug = getattr(args, "debug", False)
    # A process started in the background of a non-interactive shell inherits SIGINT as
    # ignored, and Python then never raises KeyboardInterrupt. The bench's processes are
    # stopped with SIGINT (Ctrl-C, and the supervisor's first stop signal), so restore it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return int(module.run(args) or 0)
    except BrokenPipeError:
        # stdout closed early (e.g. piped into `head`): not an error of the command.
        sys.stderr.close()
        return 141
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BenchError as exc:
        if debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - last-resort handler of a CLI
        if debug:
            raise
        print(f"error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


def run_standalone(module, prog: str, argv: list[str] | None = None) -> int:
    """Run one ``edt-bench`` subcommand module on its own (``python -m bench.commands.plant``).

    The supervisor starts the plant this way, so a child process depends only on its own
    command module, not on every other subcommand importing cleanly; errors as
    :func:`run_module`'s."""
    parser = argparse.ArgumentParser(prog=prog, description=module.__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_debug_argument(parser)
    module.add_arguments(parser)
    return run_module(module, parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
