"""The ``edt-bench`` entry point: every command's --help works, errors are one line."""
import subprocess
import sys

import pytest

from bench.cli import COMMANDS, _chosen_command, build_parser


def _run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_top_level_help_lists_every_command_without_importing_them():
    out = _run("--help")
    assert out.returncode == 0
    for name in COMMANDS:
        assert name in out.stdout
    # The top-level help must stay cheap: no command module (numba, plant) gets imported.
    probe = subprocess.run(
        [sys.executable, "-c",
         "import sys; from bench.cli import build_parser; build_parser(['--help']); "
         "print(sorted(m for m in sys.modules if m.startswith('bench.commands.')))"],
        capture_output=True, text=True, timeout=60)
    assert probe.stdout.strip() == "[]", probe.stdout + probe.stderr


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_help(name):
    parser = build_parser([name])
    sub = parser._subparsers._group_actions[0].choices[name]
    text = sub.format_help()
    assert "--debug" in text
    assert len(text.splitlines()) > 3


def test_unknown_command_is_a_usage_error():
    out = _run("no-such-command")
    assert out.returncode == 2
    assert "invalid choice" in out.stderr


def test_chosen_command_skips_global_options():
    assert _chosen_command(["--debug", "design", "--json"]) == "design"
    assert _chosen_command(["--help"]) is None
