"""Modules small enough to read in one sitting, functions short enough to hold in one's head.

The house rule (issue 22): every module of the product (``bench``,
``firmware_sim``, ``protocols``, ``telemetry``, ``tools``) is at most 400 lines and every
function or method at most 60 lines (from its ``def`` to its last line, docstring included).
The test names each offender, so the message says what to split.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "firmware_sim", "protocols", "telemetry", "tools")
MODULE_MAX_LINES = 400
FUNCTION_MAX_LINES = 60

#: Offenders being split by their owners (issue 22), tolerated until then; an entry may go
#: as soon as its file is within the limits (it is only skipped, never required to offend).
KNOWN: set[str] = set()      # protocols/codec.py was here (441 lines) until its split


def _sources():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel not in KNOWN:
                yield rel, path.read_text()


def _long_functions(text: str):
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > FUNCTION_MAX_LINES:
                yield node.lineno, node.name, n


def test_every_module_is_at_most_400_lines():
    long = [f"{rel}: {n} lines" for rel, text in _sources()
            if (n := len(text.splitlines())) > MODULE_MAX_LINES]
    assert long == [], f"modules over {MODULE_MAX_LINES} lines: {long}"


def test_every_function_is_at_most_60_lines():
    long = [f"{rel}:{line} {name}() {n} lines" for rel, text in _sources()
            for line, name, n in _long_functions(text)]
    assert long == [], f"functions over {FUNCTION_MAX_LINES} lines: {long}"


def test_the_check_sees_a_long_function():
    body = "\n".join(f"    x{i} = {i}" for i in range(FUNCTION_MAX_LINES))
    assert [n for _, _, n in _long_functions(f"def f():\n{body}\n")] == [61]
    assert list(_long_functions("def g():\n    return 1\n")) == []
