"""The import rules of docs/architecture.md, each checked statically and by a clean import.

- the rooms of the tree import each other only downwards (:data:`ROOMS`): ``protocols`` at the
  bottom imports no other room; ``telemetry`` (the shared Rerun channel) at most
  ``protocols``; ``firmware_sim`` knows only what the bus tells it: ``protocols`` and
  ``telemetry``, never ``bench``;
- no module imports itself back through others (no import circle), and nothing in
  ``bench.faults`` imports ``bench.loop``: the fault hooks' interface lives in ``bench.faults``
  and the loop imports it (faults plug in from one side);
- ``bench.plant`` is a pure core: besides itself and ``bench.errors`` it imports only the
  numerical and date/dataclass modules of :data:`PLANT_ALLOWED` (so no bus, clock, file,
  logger or Rerun module, and not the bus format's codec), and calls no clock, file or print,
  except the two documented exceptions of :data:`PLANT_EXCEPTIONS` (the ionosphere cache and
  ppigrf's coefficient file).

Each rule is checked on the source (every ``import``, ``from ... import`` and
``importlib.import_module("...")``, including those inside functions) and again by importing
every module of the package in a fresh interpreter and looking at ``sys.modules``.
"""
import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: Room -> the other rooms (top-level project packages) it may import.
#: ``jitcache`` (numba's cache directory keyed by the sources) is a tool room below both
#: compiled rooms: their package __init__ runs it before any compiled module is imported.
ROOMS = {"jitcache": set(), "protocols": set(), "telemetry": {"protocols"},
         "firmware_sim": {"protocols", "telemetry", "jitcache"},
         "bench": {"protocols", "telemetry", "firmware_sim", "jitcache"}}

#: What bench.plant may import (top-level names; bench.plant.* and bench.errors besides).
PLANT_ALLOWED = {"__future__", "math", "numbers", "dataclasses", "datetime", "functools",
                 "collections", "typing", "numba", "numpy"}
#: The documented exceptions: module -> (extra imports, calls it may make).
PLANT_EXCEPTIONS = {
    # builds the PyIRI grid with a progress bar and a timing, caches it as .npz
    "ionosphere_cache.py": ({"os", "sys", "time", "zipfile", "pathlib", "importlib", "PyIRI",
                             "tqdm"},
                      {"open", "print", "np.load", "np.savez_compressed", "time.perf_counter"}),
    # reads ppigrf's bundled coefficient file once (found with importlib.util.find_spec:
    # importing ppigrf would import pandas)
    "igrf.py": ({"pathlib", "importlib"}, {"open"}),
}
#: Calls that read a clock, touch a file or print (by their dotted name in the source).
PLANT_FORBIDDEN_CALLS = {"open", "print", "input", "datetime.now", "datetime.utcnow",
                         "datetime.today", "date.today", "time.time", "time.perf_counter",
                         "time.monotonic", "time.sleep", "np.load", "np.save", "np.savez",
                         "np.savez_compressed", "np.loadtxt", "np.savetxt", "np.fromfile"}
#: Loaded by importing bench.plant would mean a bus, Rerun or higher-room module inside it.
PLANT_NEVER_LOADED = ("can", "cantools", "rerun", "pymavlink", "protocols", "firmware_sim",
                      "bench.loop", "bench.commands", "bench.studies", "telemetry")


def _modules(package: str) -> list[str]:
    base = ROOT / package.replace(".", "/")
    return sorted(package + "." + p.relative_to(base).with_suffix("").as_posix().replace("/", ".")
                  for p in base.rglob("*.py") if p.name != "__init__.py")


def _imports(path: pathlib.Path):
    """(line, dotted name) of every absolute import in the file, wherever it stands."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.lineno, node.module or ""
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and getattr(node.func, "attr", getattr(node.func, "id", ""))
              in ("import_module", "__import__")):
            yield node.lineno, str(node.args[0].value)


def _dotted(node) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        inner = _dotted(node.value)
        return f"{inner}.{node.attr}" if inner else ""
    return ""


def _calls(path: pathlib.Path):
    """(line, dotted name) of every call whose callee is a plain dotted name."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Call):
            name = _dotted(node.func)
            if name:
                yield node.lineno, name


def _loaded_after_importing(package: str) -> set[str]:
    """Module names in sys.modules after importing every module of ``package`` afresh."""
    code = ("import importlib, sys\n"
            f"for m in {_modules(package)!r}:\n"
            "    importlib.import_module(m)\n"
            "print(' '.join(sorted(sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split())


def _hits(loaded: set[str], roots) -> list[str]:
    return sorted(m for m in loaded for r in roots if m == r or m.startswith(r + "."))


# -- the rooms import downwards only ----------------------------------------------------
@pytest.mark.parametrize("room", sorted(ROOMS))
def test_room_source_imports_only_the_rooms_below(room):
    forbidden = set(ROOMS) - ROOMS[room] - {room}
    offenders = [f"{p.relative_to(ROOT)}:{line}: {name}"
                 for p in (ROOT / room).rglob("*.py") for line, name in _imports(p)
                 if name.split(".")[0] in forbidden]
    assert not offenders, (f"{room} may import {sorted(ROOMS[room]) or 'no other room'}:\n"
                           + "\n".join(offenders))


@pytest.mark.parametrize("room", ["protocols", "telemetry", "firmware_sim"])
def test_importing_a_room_loads_no_room_above_it(room):
    assert _hits(_loaded_after_importing(room), set(ROOMS) - ROOMS[room] - {room}) == []


def test_the_fsw_room_is_what_it_was_checked_on():
    mods = _modules("firmware_sim")
    assert "firmware_sim.process" in mods and "firmware_sim.cycle" in mods


@pytest.mark.parametrize("argv", [["--help"]])
def test_edt_fsw_help_loads_no_bench(argv):
    code = ("import sys, runpy\n"
            "sys.argv = ['edt-fsw'] + %r\n"
            "try:\n"
            "    runpy.run_module('firmware_sim.process', run_name='__main__')\n"
            "except SystemExit:\n"
            "    pass\n"
            "print('BENCH=' + ','.join(m for m in sys.modules if m.split('.')[0] == 'bench'))\n"
            % argv)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert "BENCH=" in out.stdout, out.stderr
    assert out.stdout.strip().endswith("BENCH="), out.stdout


# -- no import circle, and faults plug in from one side ---------------------------------
PACKAGES = ("bench", "firmware_sim", "protocols", "telemetry", "jitcache")
#: bench sub-room -> the bench sub-rooms it may not import (the arrows that would run back up).
BENCH_NEVER = {"bench.faults": ("bench.loop",), "bench.plant": ("bench.loop", "bench.faults")}


def _module_files() -> dict[str, pathlib.Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = p
    return out


def _import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (``from a import b`` counts a.b when that is a
    module, else a), wherever the import stands (inside functions too)."""
    files = _module_files()

    def resolve(name):
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name

    graph = {}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        targets = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets |= {resolve(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets |= {resolve(f"{node.module}.{a.name}") for a in node.names}
        # a package's own __init__ runs first anyway: not an arrow of the module's
        graph[mod] = {t for t in targets if t and t != mod and not mod.startswith(t + ".")}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]; counter[0] += 1
        stack.append(root); on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]; counter[0] += 1
                    stack.append(w); on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop(); on.discard(x); comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_no_import_circle():
    circles = _circles(_import_graph())
    assert not circles, "import circles (docs/architecture.md):\n" + "\n".join(
        " <-> ".join(c) for c in circles)


@pytest.mark.parametrize("room", sorted(BENCH_NEVER))
def test_no_arrow_runs_back_up(room):
    offenders = [f"{m} imports {t}" for m, ts in _import_graph().items()
                 if m == room or m.startswith(room + ".")
                 for t in ts for bad in BENCH_NEVER[room] if t == bad or t.startswith(bad + ".")]
    assert not offenders, "\n".join(offenders)


#: bench.loop's rooms -> the other rooms of the loop each may import. The rooms are the run's
#: parts; the loop's top level (the supervisor, run_*, scenario, backpressure, ...) composes
#: them, so no room imports it: the plant node, the recorder and the ground link stand alone,
#: the results read the recorder's integrity counts, the view shows the results' story.
LOOP_ROOMS = {"plant_node": set(), "recorder": set(), "ground": set(),
              "results": {"recorder"}, "view": {"results"}}


def _loop_room(module: str) -> str | None:
    """``plant_node`` for bench.loop.plant_node.x, ``""`` for the loop's top level, else None."""
    parts = module.split(".")
    if parts[:2] != ["bench", "loop"] or len(parts) < 3:
        return None
    return parts[2] if parts[2] in LOOP_ROOMS else ""


def test_the_loop_rooms_are_its_subpackages():
    found = {p.name for p in (ROOT / "bench" / "loop").iterdir()
             if p.is_dir() and (p / "__init__.py").exists()}
    assert found == set(LOOP_ROOMS), "docs/architecture.md and LOOP_ROOMS name bench/loop's rooms"


def _loop_room_offenders(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for mod, targets in graph.items():
        room = _loop_room(mod)
        if not room:
            continue
        for t in targets:
            other = _loop_room(t)
            if other is not None and other != room and other not in LOOP_ROOMS[room]:
                out.append(f"{mod} imports {t}" + (" (the loop's top level)" if other == ""
                                                   else ""))
    return out


def test_loop_rooms_import_only_the_rooms_they_name():
    offenders = _loop_room_offenders(_import_graph())
    assert not offenders, "bench.loop's room rules (docs/architecture.md):\n" + "\n".join(
        offenders)


def test_the_loop_room_checker_sees_a_violation():
    g = {"bench.loop.view.rerun_view": {"bench.loop.plant_node.records"},
         "bench.loop.results.summary": {"bench.loop.recorder.integrity", "bench.loop.supervisor"},
         "bench.loop.supervisor": {"bench.loop.view.rerun_view"}}
    assert sorted(_loop_room_offenders(g)) == [
        "bench.loop.results.summary imports bench.loop.supervisor (the loop's top level)",
        "bench.loop.view.rerun_view imports bench.loop.plant_node.records"]


def test_the_circle_finder_sees_a_circle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _circles(g) == [["a", "b", "c"]]


# -- bench.plant is a pure core ----------------------------------------------------------
def _plant_files():
    files = sorted((ROOT / "bench" / "plant").glob("*.py"))
    assert {"kernels.py", "plant.py", "sensors.py", "ionosphere.py", "ionosphere_cache.py",
            "igrf.py"} <= \
        {p.name for p in files}
    return files


def test_plant_imports_only_numerics_and_itself():
    offenders = []
    for p in _plant_files():
        extra = PLANT_EXCEPTIONS.get(p.name, (set(), set()))[0]
        for line, name in _imports(p):
            if name.startswith("bench."):
                ok = name.startswith("bench.plant") or name == "bench.errors"
            else:
                ok = name.split(".")[0] in PLANT_ALLOWED | extra
            if not ok:
                offenders.append(f"bench/plant/{p.name}:{line}: {name}")
    assert not offenders, ("bench.plant imports no bus, clock, file, logger, Rerun or "
                           "higher-room module (docs/architecture.md):\n" + "\n".join(offenders))


def test_plant_reads_no_clock_touches_no_file_prints_nothing():
    offenders = []
    for p in _plant_files():
        allowed = PLANT_EXCEPTIONS.get(p.name, (set(), set()))[1]
        offenders += [f"bench/plant/{p.name}:{line}: {name}()" for line, name in _calls(p)
                      if name in PLANT_FORBIDDEN_CALLS and name not in allowed]
    assert not offenders, "bench.plant is a pure core:\n" + "\n".join(offenders)


def test_the_exceptions_are_still_needed():
    # An exception that its module no longer uses is a stale word in the rules: drop it.
    for name, (imports, calls) in PLANT_EXCEPTIONS.items():
        path = ROOT / "bench" / "plant" / name
        used_imports = {n.split(".")[0] for _, n in _imports(path)}
        used_calls = {n for _, n in _calls(path)}
        assert imports <= used_imports, (name, imports - used_imports)
        assert calls <= used_calls, (name, calls - used_calls)


def test_importing_every_plant_module_loads_no_bus_rerun_or_higher_room():
    assert _hits(_loaded_after_importing("bench.plant"), PLANT_NEVER_LOADED) == []


def test_the_rule_checker_sees_a_violation(tmp_path):
    # The scanners must catch what they are meant to: an import inside a function, a
    # dynamic import and a clock call.
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    import can\n    import importlib\n"
                   "    importlib.import_module('rerun')\n    return time.monotonic()\n")
    assert [n for _, n in _imports(bad)] == ["can", "importlib", "rerun"]
    assert "time.monotonic" in {n for _, n in _calls(bad)}
