"""``--fsw``: parsing, placeholders, environment, refusals (bench.loop.fsw_command; no bus)."""
from __future__ import annotations

import argparse
import os
import sys

import pytest

from bench.errors import BenchError
from bench.loop import fsw_command as fc
from protocols.secoc import write_key_file

UDP = {"interface": "udp_host", "channel": "239.255.10.20", "port": 45000}


@pytest.fixture()
def key(tmp_path):
    p = tmp_path / "k.key"
    write_key_file(p)
    return p


def test_default_and_external_are_words_of_their_own(key):
    assert fc.parse(None).is_default and fc.parse("edt-fsw").is_default
    ext = fc.parse("external", 5, key)
    assert ext.is_external and ext.wait_s == 5 and ext.key_file == key.resolve()
    assert ext.describe() == "the flight software (external)"


def test_external_needs_a_key_file():
    with pytest.raises(BenchError, match="--fsw external needs --key-file"):
        fc.parse("external")


def test_cmd_is_split_like_a_shell_but_never_run_by_one(tmp_path, key):
    cmd = fc.parse(f"{sys.executable} -c 'print(1); print(2)' -i {{interface}} "
                   f"--key-file={{key_file}} --out {{run_dir}}/x '{{{{literal}}}}' $HOME;true")
    v = cmd.values(UDP, key, tmp_path)
    argv = cmd.argv(v)
    assert argv == [sys.executable, "-c", "print(1); print(2)", "-i", "udp_host",
                    f"--key-file={key}", "--out", f"{tmp_path}/x", "{literal}", "$HOME;true"]


def test_values_and_environment(tmp_path, key):
    cmd = fc.parse(sys.executable)
    v = cmd.values(UDP, key, tmp_path)
    assert cmd.environment(v) == {"EDT_BUS_INTERFACE": "udp_host",
                                  "EDT_BUS_CHANNEL": "239.255.10.20", "EDT_BUS_PORT": "45000",
                                  "EDT_BUS_BATCH": "0",
                                  "EDT_KEY_FILE": str(key), "EDT_RUN_DIR": str(tmp_path)}
    sc = cmd.values({"interface": "socketcan"}, key, tmp_path)
    assert sc["channel"] == "vcan0" and "port" not in sc and "batch" not in sc
    with pytest.raises(BenchError, match=r"\{port\} has no value on this bus \(socketcan\)"):
        fc.parse(f"{sys.executable} {{port}}").argv(sc)


@pytest.mark.parametrize("text,match", [
    ("python3 {key-file}", r"unknown placeholder \{key-file\}"),
    ("python3 {channel", r"unmatched '\{'"),
    ("python3 x}", r"unmatched '\}'"),
])
def test_bad_placeholders_are_refused(text, match, tmp_path, key):
    """At parse time, before the run folder or any node exists."""
    with pytest.raises(BenchError, match=match):
        fc.parse(text)


@pytest.mark.parametrize("text,match", [
    ("", "empty command"),
    ("'unclosed", "No closing quotation"),
    ("./no/such/fsw -i x", "no such file"),
    ("no-such-fsw-program-here", "command not found on PATH"),
])
def test_bad_commands_are_refused_before_anything_starts(text, match):
    with pytest.raises(BenchError, match=match):
        fc.parse(text)


def test_a_file_that_is_not_executable(tmp_path):
    p = tmp_path / "fsw.sh"
    p.write_text("#!/bin/sh\n")
    with pytest.raises(BenchError, match="is not executable"):
        fc.parse(str(p))


def test_bad_wait_and_bad_key_file(tmp_path):
    with pytest.raises(BenchError, match="--fsw-wait must be a positive"):
        fc.parse("edt-fsw", 0)
    bad = tmp_path / "k"
    bad.write_text("00" * 32)
    os.chmod(bad, 0o644)
    with pytest.raises(BenchError, match="--key-file: .*can be read by others"):
        fc.parse("external", None, bad)


def test_process_faults_are_refused_only_for_external(key):
    fc.parse("edt-fsw").refuse_process_faults(["fsw_crash_restart"])
    fc.parse(sys.executable).refuse_process_faults(["fsw_crash_restart"])
    with pytest.raises(BenchError, match="fsw_crash_restart.*--fsw external"):
        fc.parse("external", None, key).refuse_process_faults(["tam_sc_silent",
                                                              "fsw_crash_restart"])
    fc.parse("external", None, key).refuse_process_faults(["tam_sc_silent"])


def test_add_fsw_arguments_round_trip(key):
    ap = argparse.ArgumentParser()
    fc.add_fsw_arguments(ap)
    args = ap.parse_args(["--fsw", "external", "--fsw-wait", "7", "--key-file", str(key)])
    cmd = fc.from_args(args)
    assert cmd.is_external and cmd.wait_s == 7.0
    assert fc.from_args(ap.parse_args([])).is_default
