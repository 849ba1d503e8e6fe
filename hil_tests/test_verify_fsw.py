"""``edt-bench verify`` on the test bus: edt-fsw passes; a flight software with one defect
fails the requirement that defect breaks, and verify exits non-zero.

The doubles are edt-fsw itself with one defect (hil_tests/fsw_doubles/broken_fsw.py), so
everything else about them is conforming. Each test selects only the requirements it needs
(--only), which runs only the sessions they need and only as long as they need; the whole
campaign runs for edt-fsw (test_edt_fsw_passes_the_whole_campaign: ~150 s on udp_host with
--jobs 2, ~250 s one session at a time as on SocketCAN, most of it the paced and real-time
sessions) and for the C flight software (all 22: issue 18 asks every requirement of both;
EDT_VERIFY_FAST=1 runs only its lock-step groups).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import wallclock
from bench.verify.requirements import BY_ID, REQUIREMENTS, select

ROOT = Path(__file__).resolve().parents[1]
DOUBLE = ROOT / "hil_tests" / "fsw_doubles" / "broken_fsw.py"
IN_VM = os.environ.get("EDT_IN_VM") == "1"
#: The start-up wait handed to verify (--fsw-wait): imports and the numba cache's load on a
#: loaded host, and under TCG in the micro-VM.
WAIT_S = 600.0 if IN_VM else 90.0
#: TIM-04 (jitter, p95 - p50 of 60 wall-clock latencies at 1 Hz) is the host's scheduler as
#: much as the flight software's: measured 9.7 ms on a quiet host, 22.4 ms of its 25 ms on the
#: 2-core build host under load (docs/verify.md). verify judges it against the requirement's
#: bound, unchanged; these tests accept a TIM-04 failure from a loaded host if the jitter is
#: within twice the bound (half the 100 ms deadline) times the stage's round-trip slowdown.
JITTER_HOST_SLACK = 2.0


def not_passed(v) -> dict[str, str]:
    """Requirements not passed, less a TIM-04 over its bound by no more than a loaded host's
    slack (JITTER_HOST_SLACK x wallclock's round-trip scale); a jitter beyond that stays."""
    st = statuses(v)
    bad = {i: s for i, s in st.items() if s != "passed"}
    tim = next((r for r in v["requirements"] if r["id"] == "TIM-04"), None)
    limit = BY_ID["TIM-04"].limit * JITTER_HOST_SLACK * wallclock.scale("roundtrip")
    if tim and bad.get("TIM-04") == "failed" and tim["measured"] is not None \
            and tim["measured"] <= limit:
        del bad["TIM-04"]
    return bad


def _bus_flags(cfg: dict) -> list[str]:
    flags = ["-i", cfg["interface"], "-c", str(cfg["channel"])]
    if "port" in cfg:
        flags += ["--bus-kwargs", f"port={cfg['port']}"]
    return flags


def _double(defect: str, bus_config: dict) -> str:
    port = " --bus-kwargs port={port}" if bus_config["interface"] == "udp_host" else ""
    return (f"{sys.executable} {DOUBLE} --defect {defect} -i {{interface}} -c {{channel}}"
            f"{port} --key-file {{key_file}}")


def verify(tmp_path, bus_config, *extra, fsw=None, wait_s=WAIT_S, timeout_s=1800):
    """Run edt-bench verify; (process, verdict JSON, JUnit root)."""
    junit = tmp_path / "verify.xml"
    cmd = [sys.executable, "-m", "bench.commands.verify", "--json", "--junit", str(junit),
           "--out", str(tmp_path / "campaign"), "--fsw-wait", f"{wait_s:g}",
           *_bus_flags(bus_config), *extra]
    if fsw:
        cmd += ["--fsw", fsw]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout_s)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    verdict = json.loads(lines[-1]) if lines else None
    root = ET.parse(junit).getroot() if junit.exists() else None
    return res, verdict, root


def jobs(bus_config) -> tuple[str, ...]:
    """The whole campaigns' ``--jobs``: 2 sessions at a time on udp_host where each can have a
    network namespace of its own (~150 s instead of ~250 s: these tests name the group and
    port, which sessions may share only apart); one at a time elsewhere (SocketCAN refuses
    more: one channel for all)."""
    from bench.verify.pool import can_isolate

    return ("--jobs", "2") if bus_config["interface"] == "udp_host" and can_isolate() else ()


def flt03_measured(bus_config) -> bool:
    """Whether the whole campaign can take the bus down (FLT-03): root on SocketCAN; on
    udp_host a namespace of the bench's own, which is this test's (tools/netns_run.sh, a
    worker's) or, with --jobs, each session's when root."""
    from bench.faults.link import Link

    if jobs(bus_config):
        return True
    try:
        Link.for_bus(bus_config)
        return True
    except Exception:  # noqa: BLE001 - no root / no namespace of our own: FLT-03 not measured
        return False


def check_side_by_side(v, bus_config) -> None:
    """With --jobs 2 the longest session ran beside the others, each in a network namespace
    of its own (not this test's), so that the active session's bus_down reached nobody
    else."""
    if not jobs(bus_config):
        return
    ses = v["sessions"]
    act = ses["active"]
    beside = [n for n, d in ses.items() if n != "active"
              and d["started_unix_s"] < act["started_unix_s"] + act["wall_s"]]
    assert beside, ses
    from bench.netns import netns_of
    assert v["jobs"] == 2
    assert netns_of("self") not in {d["netns"] for d in ses.values()}, ses
    # (namespaces alive at once differ; a later one may reuse an ended one's number)
    assert all(ses[n]["netns"] != act["netns"] for n in beside), ses


def statuses(verdict) -> dict[str, str]:
    return {r["id"]: r["status"] for r in verdict["requirements"]}


def junit_cases(root) -> dict[str, dict]:
    """``{requirement ID: {property: value}}`` of the JUnit file, checked one per ID."""
    cases = root.find("testsuite").findall("testcase")
    out = {}
    for c in cases:
        props = {p.get("name"): p.get("value") for p in c.find("properties")}
        assert props["requirement"] not in out
        out[props["requirement"]] = props
    return out


@pytest.mark.bus
def test_edt_fsw_passes_a_fast_subset(tmp_path, bus_config):
    # not TIM-05 (start-up within 60 s): the first bus test after a source change compiles
    # edt-fsw's kernels (measured: 200 s at load 12); the whole campaign, later, has it
    only = "TIM-01,TIM-02,SEC,LAW-03"
    res, v, root = verify(tmp_path, bus_config, "--only", only)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    ids = [r.id for r in select(only)]
    assert list(statuses(v)) == ids and set(statuses(v).values()) == {"passed"}
    cases = junit_cases(root)
    assert list(cases) == ids
    assert all(c["status"] == "passed" and c["measured"] != "n/a" for c in cases.values())
    assert list(v["sessions"]) == ["lockstep", "ground"]    # 60 s lock-step, 185 s at 10 x
    assert "session 1 of 2: lockstep" in res.stderr             # progress on stderr


BROKEN = [
    # defect, requirements run, the one that must fail
    ("late", "TIM-01,TIM-02", "TIM-02"),
    ("wrong_key", "SEC-01", "SEC-01"),
    ("never_open", "LAW-01,LAW-02", "LAW-01"),
    ("early_converged", "EST-01,EST-02,EST-03", "EST-02"),
]


@pytest.mark.bus
@pytest.mark.parametrize("defect,only,failing", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_flight_software_fails_the_named_requirement(tmp_path, bus_config, defect,
                                                              only, failing):
    wait = min(WAIT_S, 45.0) if defect == "wrong_key" else WAIT_S   # it never gets through
    res, v, root = verify(tmp_path, bus_config, "--only", only,
                          fsw=_double(defect, bus_config), wait_s=wait)
    assert res.returncode == 1, res.stdout[-3000:] + res.stderr[-3000:]
    st = statuses(v)
    assert st[failing] == "failed", v["requirements"]
    cases = junit_cases(root)
    assert cases[failing]["status"] == "failed"
    fail = [c for c in root.iter("testcase") if c.find("failure") is not None]
    assert failing in [c.get("name").split()[0] for c in fail]
    # the defect breaks what it breaks, and nothing it does not touch
    passing = {"late": ["TIM-01"], "never_open": ["LAW-02"], "early_converged": ["EST-01"],
               "wrong_key": []}[defect]
    assert all(st[i] == "passed" for i in passing), v["requirements"]
    if defect == "early_converged":
        assert st["EST-03"] == "failed"
    if defect == "wrong_key":
        sec = next(r for r in v["requirements"] if r["id"] == "SEC-01")
        assert sec["measured"] == 0.0 and "refused for their MAC" in sec["detail"]


@pytest.fixture(scope="module")
def compiled_kernels():
    """edt-fsw's numba kernels in numba's cache before the whole campaign: its TIM-05 is a
    start-up within 60 s, and on a cold cache (a fresh clone, this test run alone) edt-fsw's
    first start-up compiles for ~200 s instead, which is not what TIM-05 measures. Where an
    earlier test filled the cache (make test's unit stage), this only loads it."""
    code = ("from firmware_sim.config import FSWConfig; "
            "from firmware_sim.process import warm_up; warm_up(FSWConfig())")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=1200)


@pytest.mark.bus
def test_edt_fsw_passes_the_whole_campaign(tmp_path, bus_config, compiled_kernels):
    link_ok = flt03_measured(bus_config)
    res, v, root = verify(tmp_path, bus_config, *jobs(bus_config), timeout_s=3600)
    st = statuses(v)
    assert list(st) == [r.id for r in REQUIREMENTS]
    assert list(junit_cases(root)) == [r.id for r in REQUIREMENTS]
    bad = not_passed(v)
    if link_ok:
        assert bad == {} and res.returncode == (1 if st["TIM-04"] == "failed" else 0), \
            v["requirements"]
    else:
        assert bad == {"FLT-03": "error"} and res.returncode == 1, v["requirements"]
    assert v["wall_s"] > 0 and list(v["sessions"]) == ["lockstep", "ground", "realtime",
                                                       "table1", "active"]
    check_side_by_side(v, bus_config)


@pytest.mark.bus
def test_frames_not_sent_are_not_applicable_never_passed(tmp_path, bus_config):
    """The minimal double (docs/icd.md alone: switch commands only, the ground ignored): the
    estimation requirements are not applicable, and so is refusing a forged ground command
    when the genuine one is ignored too; the JUnit cases are skipped; verify exits 3, not 0."""
    minimal = ROOT / "hil_tests" / "fsw_doubles" / "icd_minimal.py"
    port = " --port {port}" if bus_config["interface"] == "udp_host" else ""
    fsw = f"{sys.executable} {minimal} -i {{interface}} -c {{channel}} --key-file {{key_file}}" \
          f"{port}"
    res, v, root = verify(tmp_path, bus_config, "--only", "EST,SEC-02,TIM-01", fsw=fsw)
    assert res.returncode == 3, res.stdout[-3000:] + res.stderr[-3000:]
    st = statuses(v)
    assert st.pop("TIM-01") == "passed"
    assert set(st.values()) == {"not_applicable"}, v["requirements"]
    skipped = {c.get("name").split()[0] for c in root.iter("testcase")
               if c.find("skipped") is not None}
    assert skipped == set(st)


#: The C flight software's requirements: all 22 (measured: 22 of 22, 245-361 s on the host
#: over udp_host; 363 s on vcan0 in one UML guest at host load 2.5). EDT_VERIFY_FAST=1: only
#: the lock-step groups (49 s in the guest), e.g. while editing the C code.
C_SUBSET = "TIM-01,TIM-02,TIM-05,EST-01,SEC-01,SEC-04,SEC-05" \
    if os.environ.get("EDT_VERIFY_FAST") == "1" else None


@pytest.mark.bus
def test_the_c_flight_software_passes_verify(tmp_path, bus_config):
    """docs/icd.md's worked example, .build/edt-fsw-c (make fsw-c), with edt-fsw's bounds."""
    from hil_tests.fsw_c_build import BINARY, build

    build("fsw-c")
    link_ok = flt03_measured(bus_config)
    fsw = f"{BINARY} -i {{interface}} -c {{channel}} --key-file {{key_file}}"
    if bus_config["interface"] == "udp_host":
        fsw += " --bus-kwargs port={port}"
    extra = ("--only", C_SUBSET) if C_SUBSET else ()
    res, v, root = verify(tmp_path, bus_config, *extra, *jobs(bus_config), fsw=fsw,
                          timeout_s=3600)
    ids = [r.id for r in select(C_SUBSET)]
    assert list(junit_cases(root)) == ids
    bad = not_passed(v)
    expected = {} if link_ok or "FLT-03" not in ids else {"FLT-03": "error"}
    assert bad == expected, v["requirements"]
    jitter_failed = statuses(v).get("TIM-04") == "failed"
    assert res.returncode == (1 if expected or jitter_failed else 0)
    if not C_SUBSET:
        check_side_by_side(v, bus_config)


@pytest.mark.parametrize("status, measured, left", [
    ("passed", 9.7, {}), ("failed", 30.0, {}), ("failed", 51.0, {"TIM-04": "failed"}),
    ("error", None, {"TIM-04": "error"})])
def test_only_a_loaded_hosts_jitter_is_excused(status, measured, left):
    """not_passed(): a TIM-04 failure within the slack is the host's; beyond it, or any
    other status, it stays (on the host, wallclock's scale is 1: 50 ms)."""
    if wallclock.calibrated():
        pytest.skip("the limit scales with this stage's calibration")
    v = {"requirements": [{"id": "TIM-01", "status": "passed", "measured": 1.0},
                          {"id": "TIM-04", "status": status, "measured": measured}]}
    assert not_passed(v) == left
