"""docs/architecture.md names only what exists: its tree, its modules, its public names.

The page is the contract between the bench's parts ("change a name here first, then in the
code"), so a module or name it lists that the code does not have is a broken contract:
- every folder and file of the tree block exists where the block's indentation puts it;
- every ``- `name.py` `` bullet of a section titled with a package, e.g.
  "## Plant core (bench.plant)", is a file of that package;
- every backticked path (``bench/loop/recorder/node.py``, ``docs/operator.md``) exists;
- every backticked dotted name of a room (``protocols.codec.Codec``, ``bench.plant.kernels``)
  resolves: its longest module prefix is a file or package, and the next part, if any, is
  defined at the top level of that module (def, class, assignment or import);
- every bench.commands module is a subcommand (``HELP``, ``add_arguments``, ``run``), as the
  tree block says.
"""
from __future__ import annotations

import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "architecture.md"
ROOMS = ("bench", "protocols", "firmware_sim", "telemetry")


def _text() -> str:
    return PAGE.read_text()


def _prose(text: str) -> str:
    """The page without its fenced blocks (their backticks would pair with the prose's)."""
    return re.sub(r"```.*?```", "", text, flags=re.S)


def _tree_paths(text: str) -> list[str]:
    """Paths of the first code block: 'name/' opens a folder, indentation nests (2 spaces)."""
    block = text.split("```", 2)[1]
    stack: list[tuple[int, str]] = []
    paths = []
    for line in block.splitlines():
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip(" "))
        name = line.split()[0]
        if not re.fullmatch(r"[\w.-]+/|[\w.-]+\.\w+", name):
            continue                      # a description carried over to the next line
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = "/".join([p for _, p in stack] + [name.rstrip("/")])
        paths.append(path)
        if name.endswith("/"):
            stack.append((indent, name.rstrip("/")))
    return paths


def _sections(text: str):
    """(package folder, body) of each '## ... (package...)' section naming a room package."""
    for part in re.split(r"^## ", text, flags=re.M)[1:]:
        title, _, body = part.partition("\n")
        m = re.search(r"\(((?:%s)(?:\.\w+)*)" % "|".join(ROOMS), title)
        if m:
            yield m.group(1).replace(".", "/"), body


def _top_level_names(path: pathlib.Path) -> set[str]:
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        names.add(n.id)
        elif isinstance(node, (ast.AnnAssign, ast.AugAssign)) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def _resolve(dotted: str) -> str | None:
    """None if ``dotted`` (room.module[.name...]) resolves, else what is missing."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        base = ROOT.joinpath(*parts[:k])
        module = base.with_suffix(".py")
        if not module.exists() and (base / "__init__.py").exists():
            module = base / "__init__.py"
        if module.exists():
            if k == len(parts):
                return None
            name = parts[k]
            if (module.name == "__init__.py" and (base / f"{name}.py").exists()) or \
                    name in _top_level_names(module):
                return None
            return f"{'.'.join(parts[:k])} has no {name}"
    return f"no module {parts[0]}"


def test_tree_block_paths_exist():
    paths = _tree_paths(_text())
    assert "bench/plant" in paths and "protocols" in paths
    missing = [p for p in paths if not (ROOT / p).exists()]
    assert not missing, f"docs/architecture.md's tree lists what is not there: {missing}"


def test_section_modules_exist():
    checked, missing = 0, []
    for folder, body in _sections(_text()):
        for name in re.findall(r"^- `(\w+\.py)`", body, flags=re.M):
            checked += 1
            if not (ROOT / folder / name).exists():
                missing.append(f"{folder}/{name}")
    assert checked >= 10, "the sections list the modules of their packages"
    assert not missing, f"docs/architecture.md lists modules that do not exist: {missing}"


def test_backticked_paths_exist():
    paths = {p for p in re.findall(r"`([\w./-]+/[\w.-]+\.(?:py|md|dbc|toml|sh|csv|json))`",
                                    _prose(_text()))
             if p.split("/")[0] in ROOMS + ("hil_tests", "docs", "tools")}
    assert paths
    missing = sorted(p for p in paths if not (ROOT / p).exists())
    assert not missing, f"docs/architecture.md names files that do not exist: {missing}"


def test_backticked_dotted_names_resolve():
    names = set()
    for token in re.findall(r"`([^`]+)`", _prose(_text())):
        m = re.match(r"((?:%s)(?:\.\w+)+)" % "|".join(ROOMS), token)
        if m:
            names.add(m.group(1))
    assert len(names) >= 10
    broken = sorted(f"{n}: {why}" for n in names if (why := _resolve(n)))
    assert not broken, "docs/architecture.md names what the code does not have:\n" + \
        "\n".join(broken)


@pytest.mark.parametrize("path", sorted((ROOT / "bench" / "commands").glob("[!_]*.py")),
                         ids=lambda p: p.stem)
def test_every_command_module_is_a_subcommand(path):
    assert {"HELP", "add_arguments", "run"} <= _top_level_names(path)


def test_the_checker_sees_a_missing_name():
    assert _resolve("bench.plant.kernels.sensor_field_nt") is None
    assert _resolve("bench.plant.kernels.no_such_kernel") is not None
    assert _resolve("bench.no_such_module") is not None
    assert _tree_paths("```\na/\n  b.py\nc/\n```") == ["a", "a/b.py", "c"]
