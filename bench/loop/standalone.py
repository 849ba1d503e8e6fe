"""Run one ``edt-bench`` subcommand module on its own (``python -m bench.commands.plant``).

The supervisor starts the plant this way, so a child process depends only on its own
command module, not on every other subcommand importing cleanly. Error handling is the
CLI's: ``error: ...`` and exit code 2 for a BenchError, the traceback under ``--debug``.
"""
from __future__ import annotations

import argparse
import sys

from bench.errors import BenchError


def main(module, prog: str, argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=module.__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    module.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(module.run(args) or 0)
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
