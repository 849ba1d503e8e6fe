"""``edt-bench verify --jobs N`` without a bus: what it refuses and why, the order it starts
the sessions in (bench/verify/pool.py). The parallel campaigns themselves run on the bus in
test_verify_fsw.py."""
import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from bench.commands.verify import add_arguments
from bench.errors import BenchError
from bench.loop.fsw_command import from_args
from bench.verify.pool import check_jobs, expected_wall_s
from bench.verify.requirements import select
from bench.verify.sessions import plan

ROOT = Path(__file__).resolve().parents[1]


def _args(*argv: str):
    ap = argparse.ArgumentParser()
    add_arguments(ap)
    args = ap.parse_args(list(argv))
    return args, from_args(args)


def test_the_longest_session_starts_first():
    sessions = plan(select(None))
    walls = {s.name: expected_wall_s(s) for s in sessions}
    assert walls["active"] == pytest.approx(700 / 5)      # 700 s at 5 x
    assert walls["realtime"] == pytest.approx(60)         # 60 s at 1 Hz
    assert walls["ground"] == pytest.approx(185 / 5)
    assert max(walls["lockstep"], walls["table1"]) < walls["ground"]
    assert sorted(walls, key=walls.get, reverse=True)[:3] == ["active", "realtime", "ground"]


@pytest.fixture
def key_file(tmp_path):
    from protocols.secoc import write_key_file

    write_key_file(tmp_path / "k.key")
    return str(tmp_path / "k.key")


@pytest.mark.parametrize("argv, words", [
    (("--jobs", "0"), "--jobs must be 1 or more"),
    (("--jobs", "2", "--fsw", "external", "--key-file", "{key}"), "--fsw external"),
    (("--jobs", "2", "-i", "socketcan", "-c", "vcan0"), "only udp_host"),
    (("--jobs", "3", "-i", "virtual", "-c", "x"), "only udp_host"),
])
def test_what_jobs_refuses(argv, words, key_file):
    args, fsw = _args(*[a.replace("{key}", key_file) for a in argv])
    with pytest.raises(BenchError, match=words):
        check_jobs(args.jobs, args, fsw)


def test_a_named_port_needs_a_namespace_per_session(monkeypatch):
    """Sessions that share a namespace must not share a group and port: each would count the
    others' frames as forged."""
    args, fsw = _args("--jobs", "2", "-i", "udp_host", "--bus-kwargs", "port=45123")
    monkeypatch.setenv("EDT_NO_NETNS", "1")
    with pytest.raises(BenchError, match="needs a network namespace per session"):
        check_jobs(2, args, fsw)
    args, fsw = _args("--jobs", "2", "-i", "udp_host")     # nothing named: each its own
    check_jobs(2, args, fsw)


def test_one_job_takes_any_bus(key_file):
    for argv in (("-i", "socketcan", "-c", "vcan0"), ("--fsw", "external", "--key-file",
                                                        key_file)):
        args, fsw = _args(*argv)
        assert args.jobs == 1
        check_jobs(1, args, fsw)


@pytest.mark.parametrize("argv, words", [
    (["--jobs", "2", "-i", "socketcan", "-c", "vcan0"], "error: --jobs above 1"),
    (["--jobs", "two"], "invalid int value"),
    (["--jobs", "0"], "error: --jobs must be 1 or more"),
    (["--rt-priority", "99"], "error: --rt-priority must be in 0..98"),
])
def test_the_command_line_says_why_and_exits_2(argv, words, tmp_path):
    res = subprocess.run([sys.executable, "-m", "bench.commands.verify", "--out",
                          str(tmp_path / "c"), *argv], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert res.returncode == 2, res.stderr
    assert words in res.stderr
    assert not (tmp_path / "c").exists()                    # nothing was started or made


def test_a_session_without_a_namespace_of_its_own_is_not_run(monkeypatch, tmp_path):
    """A session's process that was to have a namespace of its own and could not (here
    EDT_NO_NETNS=1 in its environment; on a host: no ``ip``, no CAP_SYS_ADMIN) runs nothing
    and says why: it would share the bus and the bus_down of the others."""
    import multiprocessing

    from bench.verify import pool

    monkeypatch.setenv("EDT_NO_NETNS", "1")
    session = plan(select("TIM-01"))[0]
    args, fsw = _args("-i", "udp_host")
    ctx = multiprocessing.get_context("spawn")
    here, there = ctx.Pipe(duplex=False)
    # run_session: print, which would not take these arguments: it must not be called
    proc = ctx.Process(target=pool._session_process,
                       args=(there, print, session, args, fsw, tmp_path, 1, 1, True))
    proc.start()
    there.close()
    assert here.poll(60), "the session's process sent nothing"
    data = here.recv()
    proc.join(timeout=30)
    assert proc.exitcode == 0
    assert data.error.startswith("not run: no network namespace of its own (EDT_NO_NETNS=1")


def test_the_shared_namespace_leaves_bus_down_out():
    """--jobs without a namespace per session: the active session's bus_down would cut every
    session's bus, so it is left out (FLT-03 then error, with the reason)."""
    from bench.verify.campaign import _left_out

    active = next(s for s in plan(select("FLT-03")) if s.name == "active")
    args, fsw = _args("-i", "udp_host")
    why = _left_out(active, args, fsw, shared_netns=True)["bus_down"]
    assert "share one network namespace" in why


def test_a_bus_named_as_the_default_is_named():
    """-c 239.255.69.84 (the default group) names the bus as edt-bench run sees it: every
    session would take it."""
    from bench.verify.pool import named_bus
    from protocols.udp_host import DEFAULT_GROUP

    assert named_bus(_args("-i", "udp_host", "-c", DEFAULT_GROUP)[0])
    assert named_bus(_args("-i", "udp_host", "--bus-kwargs", "port=45123")[0])
    assert not named_bus(_args("-i", "udp_host")[0])
