"""Shared fixtures of the bench test suite: which CAN bus the tests run on.

``EDT_TEST_BUS`` chooses the bus for every test through one fixture, :func:`bus_config`:

* ``virtual`` (default): python-can's in-process bus; for unit tests.
* ``udp_host``: real datagrams between processes on this host (:mod:`protocols.udp_host`:
  multicast on loopback, hop limit 0, nothing leaves the host). Each test gets its own group
  in 239.255.0.0/16 *and* its own port, so parallel runs and leftovers never cross-talk.
* ``socketcan``: channel ``EDT_TEST_CHANNEL`` (default ``vcan0``); must exist, or the session
  fails loudly (it was asked for explicitly).

Tests that need a real inter-process bus carry ``@pytest.mark.bus``; under ``virtual`` they are
skipped with the reason. ``make test`` runs them with ``EDT_TEST_BUS=udp_host`` on the host (inside a
network namespace of their own where the Makefile can make one) and with ``socketcan`` on a real
vcan0 (``make test-vcan``: natively, or in a User-Mode Linux guest). A bus test that exists only
for udp_host carries ``@pytest.mark.udp_host_only(reason=...)``.
"""
from __future__ import annotations

import itertools
import os
import random
from pathlib import Path

import pytest

BUS_KINDS = ("virtual", "udp_host", "socketcan")
_SEQ = itertools.count()
# One random base per session (pytest-xdist workers each draw their own): group and port both
# derive from it plus a per-test sequence number.
_BASE = random.SystemRandom().randrange(1 << 20)


def bench_bus_kind() -> str:
    """The bus kind named by ``EDT_TEST_BUS`` (default ``virtual``); raises on a bad value."""
    kind = os.environ.get("EDT_TEST_BUS", "virtual").strip() or "virtual"
    if kind == "udp_multicast":
        raise pytest.UsageError("EDT_TEST_BUS=udp_multicast: the tests no longer use python-can's "
                                "udp_multicast (its frames leave the host); use "
                                "EDT_TEST_BUS=udp_host")
    if kind not in BUS_KINDS:
        raise pytest.UsageError(f"EDT_TEST_BUS={kind!r}: use one of {', '.join(BUS_KINDS)}")
    return kind


def _socketcan_channel() -> str:
    return os.environ.get("EDT_TEST_CHANNEL", "vcan0")


def pytest_report_header(config):
    kind = bench_bus_kind()
    where = f" channel {_socketcan_channel()}" if kind == "socketcan" else ""
    return f"bench bus: {kind}{where} (EDT_TEST_BUS; tests marked 'bus' need udp_host or socketcan)"


#: Why this pytest-xdist worker's bus interface may be another worker's too (None: it has a
#: network namespace of its own, or it is not a worker): set by pytest_configure.
WORKER_NETNS_MISSING: str | None = None


def pytest_configure(config):
    global WORKER_NETNS_MISSING
    if os.environ.get("PYTEST_XDIST_WORKER"):
        kind = bench_bus_kind()
        if kind == "udp_host":
            # a link fault (bus_down: lo down) of one worker's test must not reach the others'
            from worker_netns import enter_own_netns
            WORKER_NETNS_MISSING = enter_own_netns()
        else:                   # vcan0 is the machine's (or the guest's): every worker's
            WORKER_NETNS_MISSING = f"EDT_TEST_BUS={kind}: its interface is every worker's"
    config.addinivalue_line(
        "markers", "udp_host_only(reason): a bus test that exists only for the udp_host bus "
        "(its containment, its own options); skipped on socketcan with the reason. Every "
        "other bus test runs on both buses (docs/ci.md lists the exceptions)")


# Fixture scopes that outlive one test: the tests using such a fixture (a run shared by a
# module's tests) must run in one pytest-xdist worker, or each worker would make the run again.
_SHARED_SCOPES = ("class", "module", "package")


def _shares_a_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    for name in info.names_closure:
        defs = info.name2fixturedefs.get(name) or ()
        # bus_config_factory is module-scoped but only hands out fresh bus configs.
        if name != "bus_config_factory" and any(d.scope in _SHARED_SCOPES for d in defs):
            return True
    return False


# Tests that measure time or throughput against a bound, and ran short of it with a second
# test beside them on this 2-core host, or that change what every test shares: under
# pytest-xdist each runs alone (an exclusive lock; every other test holds it shared), and they
# are handed out after the long tests, before the short ones (an exclusive test waits for the
# other worker's test in hand: a short one then). Their bounds are unchanged.
EXCLUSIVE = {
    "test_bus_attacks.py::test_flood_losses_are_accounted":
        "the injector must reach half of 30 000 frames/s (62 564 in 10 s beside other tests)",
    "test_hil_loop.py::test_realtime_30s_timing": "latency p50 <= 10 ms, lateness p50 <= 1 ms",
    "test_hil_loop.py::test_lockstep_passive_600s": "lock-step >= 20x real time",
    # these two share one lock-step run (the module's restart_and_hang) with lockstep_timeout_s
    # 0.5 s: the watchdog 3-4 steps after the last command (66 once beside another test)
    "test_faults_process.py::test_fsw_crash_restart": "lock-step steps within 0.5 s of wall",
    "test_faults_process.py::test_fsw_crash": "lock-step steps within lockstep_timeout_s 0.5 s",
    "test_faults_process.py::test_fsw_hang": "lock-step steps within lockstep_timeout_s 0.5 s",
    "test_faults_process.py::test_plant_stall": "a 3 s stall measured to +0.05 s of wall time",
    # a unit test (stage 1): 40 cycles of 10 ms on the real clock, most within 2 ms (beside
    # another worker at load 10 only 5 of 40 were, 05:25 UTC)
    "test_loop_pacing.py::test_real_clock_lateness_small": "most 10 ms cycles within 2 ms",
}


#: Exclusive only in a worker whose bus interface may be another worker's too
#: (WORKER_NETNS_MISSING: no namespace of its own, or SocketCAN's vcan0): bus_down takes it
#: down, and the soak beside it lost 5 steps ("Network is unreachable").
EXCLUSIVE_IN_A_SHARED_NETNS = {
    "test_faults_bus.py::test_bus_down": "takes the shared namespace's lo down for 3 s",
}


def _is_exclusive(item) -> bool:
    name = item.nodeid.split("/")[-1]
    return name in EXCLUSIVE or (WORKER_NETNS_MISSING is not None
                                 and name in EXCLUSIVE_IN_A_SHARED_NETNS)


# The bus stage's long tests and shared runs: wall time [s] of set-up + call + tear-down, from
# `make test-bus-udp PYTEST_ARGS=--durations=60` (2026-12-25 02:27 UTC, load 1.5-3 on 2 cores,
# numba's cache warm as make test leaves it after the unit stage). Only the order of the work
# units uses it, longest first, so that no long test starts last and holds up the end (in file
# order the whole campaign was handed out after 70 of 88 tests and ran on alone); a figure
# out of date costs minutes, never a result. A key is a test (file::name[id]) or a shared-run
# module (file).
_BROKEN = "test_verify_fsw.py::test_a_broken_flight_software_fails_the_named_requirement"
EXPECTED_S = {
    # the whole campaigns, 2 sessions at a time (--jobs 2, 2026-12-25 07:58 UTC: 147-150 s in
    # a 4-worker bus stage; 253 s one at a time). The C one's all 22 since 03:05 UTC
    "test_verify_fsw.py::test_edt_fsw_passes_the_whole_campaign": 150,
    "test_verify_fsw.py::test_the_c_flight_software_passes_verify": 150,
    f"{_BROKEN}[never_open]": 115,
    "test_bus_attacks.py": 98,
    "test_demo.py": 55,
    f"{_BROKEN}[wrong_key]": 48,
    "test_verify_fsw.py::test_edt_fsw_passes_a_fast_subset": 41,
    "test_verify_fsw.py::test_frames_not_sent_are_not_applicable_never_passed": 40,
    "test_faults_frames.py": 32,
    "test_fsw_restart.py": 32,
    "test_no_silence.py::test_demo_like_run_has_no_unplanned_event": 30,
    "test_ground_station.py::test_a_dead_and_a_restarted_fsw_are_what_the_station_is_told": 28,
    "test_faults_sensors.py": 28,
    "test_soak.py::test_soak_smoke_15s": 23,
    f"{_BROKEN}[late]": 22,
    "test_verdict_runs.py::"
    "test_a_starved_recorder_in_a_paced_run_is_recording_incomplete_not_an_attack": 19,
    "test_ground_mavproxy.py::test_mavproxy_reads_parameters_and_overrides_the_switch": 18,
    "test_faults_bus.py": 17,
    "test_ground_station.py::test_a_pymavlink_ground_station_commands_the_bench": 16,
}


#: Tests that must not be among the first work units (one per worker: what runs first fills
#: numba's cache after a source change) for what they measure: the whole campaign's TIM-05 is a
#: start-up within 60 s, and a cold cache makes edt-fsw's first start-up compile for ~200 s
#: (its ``compiled_kernels`` fixture fills the cache first when it does run first or alone:
#: this keeps that compile from holding up its worker at the start).
AFTER_THE_FIRST = ("test_verify_fsw.py::test_edt_fsw_passes_the_whole_campaign",)


def _expected_s(key: str, members) -> float:
    """A work unit's expected wall time [s]: its module's and its tests' EXPECTED_S (0 when
    none is listed)."""
    module = EXPECTED_S.get(key.split("/")[-1], 0) if "::" not in key else 0
    return module + sum(EXPECTED_S.get(m.nodeid.split("/")[-1], 0) for m in members)


def _xdist_schedule(items) -> None:
    """Under pytest-xdist (``-n N --dist loadgroup --no-loadscope-reorder``, as the Makefile
    runs it): a module whose tests share a module/class fixture is one work unit
    (``xdist_group``), so its expensive run is made once; and the work units are handed out
    longest first: those in EXPECTED_S, longest first; then tests marked ``slow``, shared-run
    modules with the most tests, the rest in their usual order; the EXCLUSIVE ones (and their
    module's unit) last, so that each waits for a short test only. So no long test starts last
    and holds up the end. (Until 2026-12-25 the EXCLUSIVE ones came right after EXPECTED_S's:
    the first of them to start waited, holding the turnstile, for the whole campaigns and for
    make test's vcan and browser stages beside this one, which hold the lock shared for
    ~200 s, and every other worker waited with it.) A test in AFTER_THE_FIRST is moved out of
    the first unit of each worker. Only the order and the worker change; every test runs as it would
    alone."""
    units: dict[str, list] = {}
    for item in items:
        key = item.nodeid
        if _shares_a_fixture(item):
            key = item.nodeid.split("::", 1)[0]
            item.add_marker(pytest.mark.xdist_group(key))
        units.setdefault(key, []).append(item)

    def rank(entry):
        index, (key, members) = entry
        expected = _expected_s(key, members)
        if any(_is_exclusive(m) for m in members):
            return (5, -expected, -len(members), index)
        if expected:
            return (0, -expected, 0, index)
        if any(m.get_closest_marker("slow") is not None for m in members):
            return (2, 0, 0, index)
        if len(members) > 1 or members[0].get_closest_marker("xdist_group") is not None:
            return (3, 0, -len(members), index)
        return (4, 0, 0, index)

    ordered = [unit for _, unit in sorted(enumerate(units.items()), key=rank)]
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "2"))
    late = [u for u in ordered[:2 * workers]
            if any(m.nodeid.split("/")[-1] in AFTER_THE_FIRST for m in u[1])]
    rest = [u for u in ordered if u not in late]
    # xdist hands unit i of the first 2 x workers to worker i mod workers (each keeps two in
    # hand): index 2 x workers - 1 is the second unit of the worker with the shortest first one
    # (measured at index workers, with 3: behind the C campaign on one worker, 26-569 s, and the
    # exclusive tests waiting behind it left the other two idle ~190 s each)
    at = min(2 * workers - 1, len(rest))
    ordered = rest[:at] + late + rest[at:]
    items[:] = [m for _, members in ordered for m in members]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under pytest-xdist: an EXCLUSIVE test holds an exclusive lock over its set-up, call and
    tear-down, every other test a shared one, so that no other test runs beside it. A
    turnstile lock taken first keeps a waiting exclusive test from being starved by the
    other worker's stream of shared ones."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if not worker:
        yield
        return
    import fcntl

    # The workers' basetemps (popen-gwN) share the run's basetemp as their parent; or
    # EDT_TEST_LOCK_DIR, where make test's vcan and browser stages, run beside this one, hold
    # the lock shared (so that no exclusive test runs beside the guests or Chromium; docs/ci.md).
    root = Path(os.environ.get("EDT_TEST_LOCK_DIR")
                or item.config._tmp_path_factory.getbasetemp().parent)
    mode = fcntl.LOCK_EX if _is_exclusive(item) else fcntl.LOCK_SH
    with open(root / "exclusive.turnstile", "a") as gate, open(root / "exclusive.lock", "a") as lk:
        fcntl.flock(gate, fcntl.LOCK_EX)
        fcntl.flock(lk, mode)
        fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lk, fcntl.LOCK_UN)


def pytest_collection_modifyitems(config, items):
    if getattr(config.option, "dist", "no") != "no" or os.environ.get("PYTEST_XDIST_WORKER"):
        _xdist_schedule(items)
    if bench_bus_kind() == "socketcan":
        for item in items:
            mark = item.get_closest_marker("udp_host_only")
            if mark is not None:
                why = mark.kwargs.get("reason") or (mark.args[0] if mark.args else "")
                item.add_marker(pytest.mark.skip(reason=f"udp_host only: {why}"))
    if bench_bus_kind() != "virtual":
        return
    skip = pytest.mark.skip(reason="needs a bus between processes: run with "
                            "EDT_TEST_BUS=udp_host or EDT_TEST_BUS=socketcan")
    for item in items:
        if item.get_closest_marker("bus") is not None:  # a marker, not a keyword: a
            # checkout in a folder named "bus" must not match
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
                        f"vcan; sudo ip link set up {channel}) or use EDT_TEST_BUS=udp_host",
                        pytrace=False)
    elif kind == "udp_host":
        import can

        if "udp_host" not in can.VALID_INTERFACES:
            pytest.fail("EDT_TEST_BUS=udp_host but python-can does not know the interface: "
                        "the bench's can.interface entry point is not installed (make venv)",
                        pytrace=False)
    print(f"\n[bench bus: {kind}]")
    return kind


@pytest.fixture
def bus_config(bench_bus) -> dict:
    """``can.Bus`` keyword arguments for a fresh bus of the session's kind, isolated per test.

    Open as many buses as a test needs with ``can.Bus(**bus_config)``; pass the same dict to a
    subprocess (it is JSON-able) to put it on the same bus. Frames a bus sends are never
    received back by the same bus object (``receive_own_messages`` is off).
    """
    return new_bus_config(bench_bus)


@pytest.fixture(scope="module")
def bus_config_factory(bench_bus):
    """For module-scoped fixtures (a run shared by several tests): a callable returning a
    fresh, isolated ``bus_config`` each time."""
    return lambda: new_bus_config(bench_bus)


def new_bus_config(bench_bus: str) -> dict:
    """A fresh bus configuration of kind ``bench_bus`` (see :func:`bus_config`)."""
    n = next(_SEQ)
    if bench_bus == "virtual":
        return {"interface": "virtual", "channel": f"edt-test-{os.getpid()}-{n}",
                "receive_own_messages": False}
    if bench_bus == "udp_host":
        from protocols.udp_host import DEFAULT_PORT

        k = (_BASE + n) % (1 << 16)
        # 239.255.0.0/16 is the IPv4 Local Scope (RFC 2365): 16 bits of group per test.
        group = f"239.255.{k >> 8}.{k & 0xFF}"
        port = 40000 + (_BASE + n * 7919) % 20000  # 40000..59999
        if port == DEFAULT_PORT:  # where a hand-started bench on the default group lives
            port += 1
        return {"interface": "udp_host", "channel": group, "port": port,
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


@pytest.fixture
def run_key() -> bytes:
    """A fresh key for the authenticated frames (what edt-bench run makes per run)."""
    from protocols.secoc import new_key

    return new_key()


@pytest.fixture
def key_file(tmp_path, run_key) -> Path:
    """``run_key`` in a 0600 key file, for hand-started edt-fsw / edt-bench plant."""
    from protocols.secoc import write_key_file

    path = tmp_path / "run.key"
    write_key_file(path, run_key)
    return path
