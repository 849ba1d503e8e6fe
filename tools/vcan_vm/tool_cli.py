"""The command line the vcan stage's Python tools share (calibrate.py, shards.py): a parser
whose description is the first paragraph of the tool's docstring and whose epilog is the
rest, with its subcommands. Run as scripts, they find this module beside them."""
from __future__ import annotations

import argparse


def tool_parser(doc: str):
    """(parser, subparsers) for a tool documented by ``doc``; each subcommand is required."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=doc.split("\n\n", 1)[1])
    return ap, ap.add_subparsers(dest="cmd", required=True)
