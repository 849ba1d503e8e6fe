"""Run one ``edt-bench`` subcommand module on its own (``python -m bench.commands.plant``).

The supervisor starts the plant this way, so a child process depends only on its own
command module, not on every other subcommand importing cleanly. Error handling is the
CLI's (:func:`bench.cli.run_module`).
"""
from __future__ import annotations

import argparse

from bench.cli import run_module


def main(module, prog: str, argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=module.__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    module.add_arguments(parser)
    args = parser.parse_args(argv)
    return run_module(module, args)
