"""firmware_sim knows only what the bus tells it: it never imports bench (docs/architecture.md)."""
import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FSW = ROOT / "firmware_sim"
FORBIDDEN = ("bench",)


def _fsw_modules():
    return sorted("firmware_sim." + p.relative_to(FSW).with_suffix("").as_posix().replace("/", ".")
                  for p in FSW.rglob("*.py") if p.name != "__init__.py")


def test_static_scan_has_no_bench_import():
    offenders = []
    for path in FSW.rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] if node.level == 0 else []
            elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", ""))
                  in ("import_module", "__import__") and node.args
                  and isinstance(node.args[0], ast.Constant)):
                names = [str(node.args[0].value)]
            for n in names:
                if n.split(".")[0] in FORBIDDEN:
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: {n}")
    assert not offenders, "firmware_sim must not import bench:\n" + "\n".join(offenders)


def test_importing_every_fsw_module_loads_no_bench_module():
    mods = _fsw_modules()
    assert "firmware_sim.process" in mods and "firmware_sim.cycle" in mods
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n"
            "    try:\n"
            "        importlib.import_module(m)\n"
            "    except ImportError as e:\n"
            "        if 'bench' in str(e): raise\n"
            "bad = sorted(m for m in sys.modules if m == 'bench' or m.startswith('bench.'))\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"bench modules loaded: {out.stdout.strip()}"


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
