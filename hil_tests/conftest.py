"""Shared fixtures of the bench test suite: which CAN bus the tests run on.

``EDT_TEST_BUS`` chooses the bus for every test through one fixture, :func:`bus_config`:

* ``virtual`` (default): python-can's in-process bus; for unit tests.
* ``udp_multicast``: real datagrams between processes on this host. Each test gets its own
  multicast group *and* port: python-can binds the socket to ``("", port)``, and Linux delivers
  every group joined on a port to every socket bound there (``IP_MULTICAST_ALL``), so a unique
  group alone would not isolate parallel runs or leftovers.
* ``socketcan``: channel ``EDT_TEST_CHANNEL`` (default ``vcan0``); must exist, or the session
  fails loudly (it was asked for explicitly).

Tests that need a real inter-process bus carry ``@pytest.mark.bus``; under ``virtual`` they are
skipped with the reason. ``make test`` runs them with ``EDT_TEST_BUS=udp_multicast`` on the host
and with ``socketcan`` in the vcan micro-VM.
"""
from __future__ import annotations

import itertools
import os
import random
from pathlib import Path

import pytest

BUS_KINDS = ("virtual", "udp_multicast", "socketcan")
_SEQ = itertools.count()
# One random base per session (pytest-xdist workers each draw their own): group and port both
# derive from it plus a per-test sequence number.
_BASE = random.SystemRandom().randrange(1 << 20)


def bench_bus_kind() -> str:
    """The bus kind named by ``EDT_TEST_BUS`` (default ``virtual``); raises on a bad value."""
    kind = os.environ.get("EDT_TEST_BUS", "virtual").strip() or "virtual"
    if kind not in BUS_KINDS:
        raise pytest.UsageError(f"EDT_TEST_BUS={kind!r}: use one of {', '.join(BUS_KINDS)}")
    return kind


def _socketcan_channel() -> str:
    return os.environ.get("EDT_TEST_CHANNEL", "vcan0")


def pytest_report_header(config):
    kind = bench_bus_kind()
    where = f" channel {_socketcan_channel()}" if kind == "socketcan" else ""
    return f"bench bus: {kind}{where} (EDT_TEST_BUS; tests marked 'bus' need udp_multicast or socketcan)"


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "not_in_vm(reason): skipped inside the vcan micro-VM (EDT_IN_VM=1), where "
        "every Python process takes 30-60 s to start under TCG; the reason says why the test "
        "adds nothing bus-specific there (it runs on udp_multicast on the host, and on a native "
        "vcan0)")


def pytest_collection_modifyitems(config, items):
    if os.environ.get("EDT_IN_VM") == "1":
        for item in items:
            mark = item.get_closest_marker("not_in_vm")
            if mark is not None:
                why = mark.kwargs.get("reason") or (mark.args[0] if mark.args else "")
                item.add_marker(pytest.mark.skip(reason=f"not in the vcan micro-VM: {why}"))
    if bench_bus_kind() != "virtual":
        return
    skip = pytest.mark.skip(reason="needs a bus between processes: run with "
                            "EDT_TEST_BUS=udp_multicast or EDT_TEST_BUS=socketcan")
    for item in items:
        if "bus" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def bench_bus() -> str:
    """Session check of the chosen bus: prints it once and fails loudly if it cannot work."""
    kind = bench_bus_kind()
    if kind == "socketcan":
        channel = _socketcan_channel()
        if not (Path("/sys/class/net") / channel).exists():
            pytest.fail(f"EDT_TEST_BUS=socketcan but /sys/class/net/{channel} does not exist; "
                        f"create it (sudo modprobe vcan; sudo ip link add dev {channel} type "
                        f"vcan; sudo ip link set up {channel}) or use EDT_TEST_BUS=udp_multicast",
                        pytrace=False)
    elif kind == "udp_multicast":
        try:
            import msgpack  # noqa: F401  (python-can's udp_multicast packs frames with it)
        except ImportError:
            pytest.fail("EDT_TEST_BUS=udp_multicast needs msgpack: pip install "
                        "'python-can[multicast]'", pytrace=False)
    print(f"\n[bench bus: {kind}]")
    return kind


@pytest.fixture
def bus_config(bench_bus) -> dict:
    """``can.Bus`` keyword arguments for a fresh bus of the session's kind, isolated per test.

    Open as many buses as a test needs with ``can.Bus(**bus_config)``; pass the same dict to a
    subprocess (it is JSON-able) to put it on the same bus. Frames a bus sends are never
    received back by the same bus object (``receive_own_messages`` is off).
    """
    n = next(_SEQ)
    if bench_bus == "virtual":
        return {"interface": "virtual", "channel": f"edt-test-{os.getpid()}-{n}",
                "receive_own_messages": False}
    if bench_bus == "udp_multicast":
        k = (_BASE + n) % (1 << 18)
        # 239.192.0.0/14 is the IPv4 organisation-local scope (RFC 2365): 18 bits of group.
        group = f"239.{192 + (k >> 16)}.{(k >> 8) & 0xFF}.{k & 0xFF}"
        port = 40000 + (_BASE + n * 7919) % 20000  # 40000..59999
        if port == 43113:  # python-can's default port, where other runs' default group lives
            port += 1
        return {"interface": "udp_multicast", "channel": group, "port": port,
                "receive_own_messages": False}
    return {"interface": "socketcan", "channel": _socketcan_channel(),
            "receive_own_messages": False}


def bus_config_to_cli(config: dict) -> list[str]:
    """python-can command-line options (``-i``, ``-c``, ``--bus-kwargs``) for a bus config."""
    argv = ["-i", config["interface"], "-c", str(config["channel"])]
    extra = [f"{k}={v}" for k, v in config.items()
             if k not in ("interface", "channel", "receive_own_messages")]
    return argv + (["--bus-kwargs", *extra] if extra else [])


@pytest.fixture
def bus_cli_args(bus_config) -> list[str]:
    """The same bus as ``bus_config`` as CLI options for ``edt-bench``/``edt-fsw`` subprocesses
    (flags outrank CAN_* environment variables, so the subprocess lands on this test's bus)."""
    return bus_config_to_cli(bus_config)
