"""The C flight software's command line: ``.build/edt-fsw-c --help`` teaches, and every bad
input (flag, environment, key file, configuration, bus) is one ``error:`` line and exit 2,
never a crash; the configuration comes from the run folder's ``fsw.toml`` as edt-fsw's does;
no object of the program calls the heap."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from hil_tests.fsw_c_build import BINARY, build

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def binary() -> Path:
    build("fsw-c")
    return BINARY


def clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("EDT_", "CAN_"))}
    env.update(extra)
    return env


def run_c(binary, *args, env=None, timeout=20):
    return subprocess.run([str(binary), *args], capture_output=True, text=True,
                          timeout=timeout, env=clean_env() if env is None else env)


# ---- the command line -------------------------------------------------------------------
def test_help_teaches_and_exits_0(binary):
    out = run_c(binary, "--help")
    assert out.returncode == 0, out.stderr
    for text in ("-i, --interface", "--key-file", "udp_host", "socketcan", "exit codes",
                 "--fsw '.build/edt-fsw-c -i {interface} -c {channel} --key-file {key_file}'"):
        assert text in out.stdout
    assert run_c(binary, "--version").stdout.startswith("edt-fsw-c ")


@pytest.mark.parametrize("args, text", [
    (["--bogus"], "unknown option '--bogus'"),
    (["-i"], "--interface needs a value"),
    (["-i", "kvaser", "--key-file", "K"], "unknown CAN interface"),
    (["-i", "udp_host"], "needs the run's key"),
    (["-i", "udp_host", "--key-file", "/nonexistent/run.key"], "key file /nonexistent/run.key"),
    (["-i", "udp_host", "-c", "10.0.0.1", "--key-file", "K"], "not an IPv4 multicast group"),
    (["-i", "udp_host", "--bus-kwargs", "scope=lan", "--key-file", "K"], "host-only"),
    (["-i", "udp_host", "--port", "70000", "--key-file", "K"], "--port must be a number"),
    (["-i", "socketcan", "-c", "nosuchcan9", "--key-file", "K"], "cannot open the CAN bus"),
    (["--mode", "sideways", "--key-file", "K"], "mode has a bad value"),
    (["--set", "warp_factor=9", "--key-file", "K"], "warp_factor is not a field"),
    (["--set", "nvm_file=x.bin", "--key-file", "K"], "not supported by edt-fsw-c"),
    (["--max-cycles", "-3", "--key-file", "K"], "--max-cycles must be a number"),
    (["-i", "udp_host", "--key-file", "K", "--config", "/"], "--config /: Is a directory"),
    (["-i", "udp_host", "--key-file", "K", "--stats-file", "/nonexistent/dir/r.json"],
     "--stats-file /nonexistent/dir/r.json cannot be written"),
    (["-i", "udp_host", "--key-file", "/"], "key file / is not a regular file"),
])
def test_bad_input_is_an_error_line_and_exit_2(binary, tmp_path, key_file, args, text):
    args = [str(key_file) if a == "K" else a for a in args]
    out = run_c(binary, *args)
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert out.stderr.startswith("error: ") and text in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and "Segmentation" not in out.stderr


def test_key_file_readable_by_others_and_bad_config_are_refused(binary, tmp_path, key_file):
    loose = tmp_path / "loose.key"
    loose.write_text(key_file.read_text())
    loose.chmod(0o644)
    out = run_c(binary, "-i", "udp_host", "--key-file", str(loose))
    assert out.returncode == 2 and "can be read by others" in out.stderr
    toml = tmp_path / "fsw.toml"
    toml.write_text('[plant]\nmode = "x"\n[fsw]\nmode = "active"\nstep_s = -0.5\n')
    out = run_c(binary, "-i", "udp_host", "--key-file", str(key_file), "--config", str(toml))
    assert out.returncode == 2 and "check step_s" in out.stderr, out.stderr
    toml.write_text("[fsw]\nthis line is not toml\n")
    out = run_c(binary, "-i", "udp_host", "--key-file", str(key_file), "--config", str(toml))
    assert out.returncode == 2 and "fsw.toml line 2" in out.stderr, out.stderr


def test_no_heap_function_in_the_program(binary):
    """No object of the program calls the heap: every table is static (stdio's fopen for the
    report and the key file may allocate inside libc, outside the cycle)."""
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm (binutils) to list the objects' imports")
    objs = sorted((ROOT / ".build" / "obj").glob("*.o"))
    app = [o for o in objs if o.name.startswith("app_")]
    assert len(app) >= 8, objs
    imported = set()
    for o in objs:
        out = subprocess.run([nm, "--undefined-only", str(o)], capture_output=True, text=True,
                             check=True).stdout
        imported |= {line.split()[-1] for line in out.splitlines() if line.strip()}
    assert not imported & {"malloc", "calloc", "realloc", "free", "aligned_alloc", "strdup"}
    assert {"recvmsg", "sendto", "poll"} <= imported      # the listing works


@pytest.mark.parametrize("var, value, text", [
    ("EDT_BUS_PORT", "0x", "EDT_BUS_PORT must be a number"),
    ("EDT_STEP_S", "fast", "EDT_STEP_S must be a number"),
    ("EDT_BUS_INTERFACE", "pcan", "unknown CAN interface"),
    ("EDT_FSW_MODE", "sideways", "mode has a bad value"),
])
def test_bad_environment_is_an_error_line_and_exit_2(binary, key_file, var, value, text):
    out = run_c(binary, "--key-file", str(key_file), env=clean_env(**{var: value}))
    assert out.returncode == 2 and out.stderr.startswith("error: ") and text in out.stderr, \
        (out.returncode, out.stderr)


def start_line(binary, key_file, *args, **env) -> str:
    """The start-up line of a run that exits at once (no frame for 0.1 s)."""
    out = run_c(binary, "-i", "udp_host", "--key-file", str(key_file), "--exit-after-idle",
                "0.1", "--bus-kwargs", "port=47391", *args, env=clean_env(**env))
    assert out.returncode == 0, out.stderr
    return out.stderr.splitlines()[0]


def test_the_run_folders_fsw_toml_is_the_default_configuration(binary, tmp_path, key_file):
    """edt-bench run --fsw exports EDT_RUN_DIR, where the scenario's [fsw] table is (as
    edt-fsw's --config): read when --config is not given, --config none ignores it, a flag
    wins over it."""
    (tmp_path / "fsw.toml").write_text('[fsw]\nmode = "open"\nv_tilde_threshold = 0.3\n')
    line = start_line(binary, key_file, EDT_RUN_DIR=str(tmp_path))
    assert f"config {tmp_path}/fsw.toml; mode open, Vtilde_th 0.3," in line, line
    line = start_line(binary, key_file, "--config", "none", EDT_RUN_DIR=str(tmp_path))
    assert "config defaults; mode active, Vtilde_th 0.1," in line, line
    line = start_line(binary, key_file, "--mode", "passive", EDT_RUN_DIR=str(tmp_path))
    assert "mode passive, Vtilde_th 0.3," in line, line
    line = start_line(binary, key_file, EDT_RUN_DIR=str(tmp_path / "nothing-here"))
    assert "config defaults; mode active" in line, line
    assert "udp_host on 239.255.69.84 port 47391" in line
