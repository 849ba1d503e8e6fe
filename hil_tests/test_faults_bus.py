"""HIL: the bus itself fails or is attacked (docs/faults.md).

``bus_down``: the interface goes down for a few seconds of wall time and comes back. On the
host the bus is udp_host over the loopback interface, which can be taken down only inside a
network namespace of the bench's own (``make test-bus-udp`` runs the bus tests in one, as
root); on vcan0 (the vcan stage) it is ``ip link set vcan0 down/up``. Both processes must survive
(the errors counted, no crash) and the loop must resume within the catalogue's bound.

``spoof``, ``replay``, ``babble``: a third node on the bus, started by the supervisor (as
``--fault`` does) in one paced run: refused, counted, not applied, every bench frame accounted
for; exit 3.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

import wallclock
from test_hil_loop import run_loop, write_scenario

pytestmark = pytest.mark.bus


def _link_fault_possible(bus_config) -> str | None:
    """Why bus_down cannot run here, or None."""
    from bench.faults.link import own_netns

    if os.geteuid() != 0:
        return "bus_down needs root (CAP_NET_ADMIN) to take the interface down"
    if bus_config["interface"] == "udp_host" and not own_netns():
        return ("bus_down on udp_host takes lo down: only in a loopback-only network namespace "
                "of the bench's own (make test-bus-udp makes one when run as root)")
    return None


def test_bus_down(tmp_path, bus_config):
    """The link down for 3 s of wall time at t = 20 s of a 4x paced run (12 steps without a
    bus): the plant counts its socket errors and goes on, edt-fsw goes on, the switch unit
    falls back meanwhile (the outage is longer than watchdog_s) and within 5 s of the link
    coming back a command is applied every step again. The receivers refuse the first SIM_TIME
    after the gap (many steps ahead) until they re-anchor: the run exits 3."""
    why = _link_fault_possible(bus_config)
    if why:
        pytest.skip(why)
    # 4x with a 3 s (wall) outage on the host: 12 steps without the bus. Where the loop's round
    # trips are slower (the vcan stage's guest reached 1.6x of the 4x asked) the pace is
    # divided by the measured slowdown (wallclock.paced) and the outage lengthened to keep 12
    # steps.
    speed = wallclock.paced(4)
    sc = write_scenario(tmp_path, '[control]\nmode = "active"\n[faults]\n'
                        f'bus_down = "20:{12 / speed:g}"\n'
                        f'[run]\nduration_s = 48\nspeed = {speed:g}\n')
    res, s, out, wall = run_loop(tmp_path, bus_config, sc, timeout_s=wallclock.budget_s(120, "roundtrip"))
    # exit 3: the first SIM_TIMEs after the outage are far ahead, refused as implausible
    assert res.returncode == 3, res.stderr[-3000:]
    e = [f for f in s["faults"] if f["name"] == "bus_down"][0]
    assert e["passed"], (e["failures"], e["reaction"], e["counts"])
    assert s["crash"] is None and s["exit_codes"]["plant"] == 0 and s["exit_codes"]["fsw"] == 0
    assert e["counts"]["plant_socket_errors"] > 0
    # the recorder listened through it (SocketCAN reports ENETDOWN to every open socket)
    assert s["recorder"]["error"] is None and not s["not_recorded"], s["recorder"]
    tr = np.load(out / "truth.npz")
    a = int(e["at_s"])
    gap = np.flatnonzero(tr["cmd_rx_ns"][a:] < 0)
    assert gap.size >= 6, "the outage left no gap in the commands"   # 12 steps of outage
    k_back = int(e["end_s"])
    assert np.all(tr["cmd_rx_ns"][k_back + 5:] >= 0) and not tr["watchdog"][k_back + 5:].any()
    assert tr["watchdog"][a:k_back].any()          # fell back during the 12 s of sim time
    assert s["steps"] == 48 and s["completed"] and not s["ok"]
    bi = s["bus_integrity"]
    assert 1 <= bi["implausible"]["SIM_TIME"] <= 3 and bi["foreign_frames"]["total"] == 0
    assert bi["bad_mac"]["total"] == 0


@pytest.fixture(scope="module")
def attacked(tmp_path_factory, bus_config_factory):
    """One paced run, three third-node faults injected by the supervisor (as --fault does), far
    enough apart not to overlap: OPEN commands spoofed for 2 s, this run's own recording
    replayed for 2 s, ID 0x000 babbled as fast as the bus takes it for 3 s (wall time)."""
    tmp = tmp_path_factory.mktemp("attacked")
    # 8x on the host (15 s of wall). The supervisor starts each injector at its fault's time,
    # and the injector must be sending before the run ends: where a process starts slower (the
    # vcan stage's guest: the measured start-up slowdown) the run goes slower by as much.
    speed = max(1, round(8 / wallclock.scale("startup")))
    sc = write_scenario(tmp, '[control]\nmode = "active"\n[libration]\nalpha_deg = 3.0\n'
                        'beta_deg = 6.0\n[faults]\nspoof = "8:2"\nreplay = "40:2"\n'
                        f'babble = "72:3"\n[run]\nduration_s = 120\nspeed = {speed}\n')
    res, s, out, wall = run_loop(tmp, bus_config_factory(), sc,
                                 timeout_s=wallclock.budget_s(180, "roundtrip"))
    failed = [(f["name"], f["failures"]) for f in s.get("faults", []) if not f["passed"]]
    assert res.returncode == 3, (failed, res.stderr[-2000:])  # attacked: the bus was not clean
    assert s["completed"] and not s["ok"] and not s["bus_integrity"]["clean"]
    return s, out


def entry(s, name):
    e = [f for f in s["faults"] if f["name"] == name][0]
    assert e["passed"], (name, e["failures"], e["counts"])
    assert sum(e["counts"]["sent"].values()) > 0
    return e


def test_spoof_and_replay(attacked):
    """Spoofed and replayed frames: refused, counted, not applied; exit 3."""
    s, out = attacked
    entry(s, "spoof")
    entry(s, "replay")
    bi = s["bus_integrity"]
    assert bi["bad_mac"]["EDT_SWITCH_CMD"] > 0
    assert s["frames"]["EDT_SWITCH_CMD"]["received"] <= s["frames"]["EDT_SWITCH_CMD"]["sent"]
    tr = np.load(out / "truth.npz")
    assert np.all(tr["switch_closed"] == 1)       # the law keeps it closed: no OPEN applied
    # none of the spoofed frames made it into the recording of what passed the checks
    import can
    spoofed = {(m.arbitration_id, bytes(m.data))
               for m in can.LogReader(str(out / "inject_spoof.log"))}
    recorded = {(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(out / "bus.log"))}
    assert spoofed and not (spoofed & recorded)


def test_babble(attacked):
    """A node babbling on ID 0x000 as fast as it can for 3 s: the loop goes on, the babbler is
    counted as foreign, every bench frame is accounted for (sent = received + rejected +
    counted lost: the verdict's check)."""
    s, out = attacked
    e = entry(s, "babble")
    sent = sum(e["counts"]["sent"].values())
    # 1000 in 3 s on the host; the babbler's rate is one syscall per frame
    assert sent > 1000 / wallclock.scale("roundtrip"), (sent, wallclock.scale("roundtrip"))
    # Every babbled frame is counted foreign by the recorder or reported dropped by its kernel
    # (SO_RXQ_OVFL; on a loaded host more than half may be dropped).
    bi = s["bus_integrity"]
    seen, dropped = bi["by_observer"]["recorder"]["foreign_frames"]["unknown"], \
        bi["os_drops"]["recorder"] or 0
    assert 0 < seen <= sent and seen + dropped >= sent, (seen, dropped, sent)
    assert s["steps"] == 120 and s["crash"] is None
