"""The fault catalogue: every fault ``edt-bench run`` can inject and the reaction it must give.

Inject with ``edt-bench run --fault NAME[@T_S][:DURATION_S]`` (repeatable) or a scenario's
``[faults]`` table (the same names; a table value takes the fault's parameters). Each injected
fault appears in the run's summary under ``faults`` with its observed reaction and whether it
met the bound listed here; one that did not makes the run not ok. docs/faults.md has the same
table.

examples:
  edt-bench faults                       the catalogue, one fault a paragraph
  edt-bench faults --json                the same as one JSON object (name -> entry)
  edt-bench faults tam_stuck bus_down    only these
  edt-bench run --scenario active --fault tam_stuck@120:30 --fault fsw_hang@300:5 --json
"""
from __future__ import annotations

import json
import sys
import textwrap

HELP = "the fault catalogue: what edt-bench run --fault injects, the reaction it must give"


def add_arguments(parser) -> None:
    parser.add_argument("names", nargs="*", metavar="NAME", help="only these faults")
    from bench.options import add_json_argument

    add_json_argument(parser, "the catalogue")


def _human(spec) -> str:
    def para(label: str, text: str) -> str:
        return textwrap.fill(text, width=96, initial_indent=f"  {label:<10}",
                             subsequent_indent=" " * 12)
    when = f"@{spec.at_s:g}" + (f":{spec.duration_s:g}  ({spec.duration})"
                                if spec.has_duration else "  (one event)")
    lines = [f"{spec.name}  [{spec.layer}]  default {spec.name}{when}",
             para("injects", spec.injected), para("reaction", spec.reaction_text())]
    if spec.params:
        lines.append(para("params", "; ".join(
            f"{k} (default {p.default!r}): {p.help}" for k, p in spec.params.items())))
    if spec.needs:
        lines.append(para("needs", spec.needs))
    lines.append(para("test", spec.test))
    return "\n".join(lines)


def run(args) -> int:
    from bench.errors import BenchError
    from bench.faults.catalogue import CATALOGUE
    from bench.faults.spec import make

    for name in args.names:
        make(name, where="edt-bench faults")      # unknown -> error with a suggestion
    chosen = [CATALOGUE[n] for n in (args.names or CATALOGUE)]
    if not chosen:
        raise BenchError("the fault catalogue is empty")
    if args.json:
        print(json.dumps({spec.name: spec.as_json() for spec in chosen}))
    else:
        print("\n\n".join(_human(spec) for spec in chosen))
    return 0


if __name__ == "__main__":
    from bench.cli import run_standalone as _main
    sys.exit(_main(sys.modules[__name__], "edt-bench faults"))
