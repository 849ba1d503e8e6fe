"""HIL: faults of the frames on the bus (docs/faults.md) — a flipped bit, a counter that
repeats and jumps, a frame held back past its step, frames out of order or twice, a SIM_TIME
whose clock jumps — in one lock-step closed-loop run, each in a window of its own, on udp_host
and on real SocketCAN vcan0 in the micro-VM (these are the bus-related faults: the receivers'
checks are what they test).

Each test asserts its fault's entry in the summary (``faults[].passed``: the catalogue's
bound) and the reaction from the record again: the receivers' reject counts and the commands.
The run carries an implausible SIM_TIME on purpose (sim_time_jump), so its verdict is not ok
and ``edt-bench run`` exits 3 (the bus was not clean) — which one test checks.
"""
from __future__ import annotations

import bisect

import can
import cantools
import numpy as np
import pytest

import wallclock
from test_hil_loop import ROOT, campaign_scenario, run_loop

pytestmark = pytest.mark.bus

#: The start of each fault [s of sim time = step]: 25 s apart (each reaction is over within a
#: few steps), the first once the loop is nominal (from alpha 3, beta 6 deg the estimate is
#: declared converged at 178 s: CONVERGED claims the band at 2 sigma, and the Cramer-Rao
#: 2-sigma from this start enters it at 178 s), so each fault's nominal_before holds.
AT = {"bit_flip": 195, "counter_fault": 220, "frame_delay": 245, "frame_reorder": 270,
      "frame_duplicate": 295, "sim_time_jump": 320}
CAMPAIGN = {
    "bit_flip": f'{{ at_s = {AT["bit_flip"]}, count = 5, frame = "TAM_SC" }}',
    "counter_fault": f'{{ at_s = {AT["counter_fault"]}, duration_s = 5, frame = "TAM_TETHER" }}',
    "frame_delay": f'{{ at_s = {AT["frame_delay"]}, duration_s = 2, frame = "TAM_SC" }}',
    "frame_reorder": f'{{ at_s = {AT["frame_reorder"]}, duration_s = 1, frame = "TAM_SC" }}',
    "frame_duplicate": f'{{ at_s = {AT["frame_duplicate"]}, duration_s = 3, frame = "EDT_HK" }}',
    "sim_time_jump": f'{AT["sim_time_jump"]}',
}
DURATION_S = 360


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, bus_config_factory):
    tmp = tmp_path_factory.mktemp("frame_campaign")
    sc = campaign_scenario(tmp, CAMPAIGN, DURATION_S)
    bus = bus_config_factory()
    if bus.get("interface") == "udp_host":
        # one frame per datagram: a lock-step batch gives a step's frames one receive time,
        # and refused_by_step tells a refused frame's step by its time against the SIM_TIMEs
        bus["batch"] = 0
    res, s, out, wall = run_loop(tmp, bus, sc,
                                 timeout_s=wallclock.budget_s(300, "roundtrip"))
    return res, s, np.load(out / "truth.npz"), refused_by_step(out)


def refused_by_step(out) -> dict[int, list[tuple[str, dict]]]:
    """The recorder's refused frames (bus_rejected.log) per step, decoded with cantools alone:
    a refused frame belongs to the step whose accepted SIM_TIME (bus.log) came next."""
    db = cantools.database.load_file(ROOT / "protocols" / "edt.dbc")
    sims = [(m.timestamp, int(db.decode_message(m.arbitration_id, bytes(m.data))["STEP"]))
            for m in can.LogReader(str(out / "bus.log")) if m.arbitration_id == 0x080]
    times = [t for t, _ in sims]
    per: dict[int, list] = {}
    for m in can.LogReader(str(out / "bus_rejected.log")):
        i = bisect.bisect_left(times, m.timestamp)
        step = sims[i][1] if i < len(sims) else sims[-1][1] + 1
        msg = db.get_message_by_frame_id(m.arbitration_id)
        try:
            sig = msg.decode(bytes(m.data), decode_choices=False)
        except Exception:  # noqa: BLE001 - a flipped bit may not even decode
            sig = {}
        per.setdefault(step, []).append((msg.name, sig))
    return per


def check(campaign, name):
    res, s, tr, refused = campaign
    assert s["completed"] and s["crash"] is None, res.stderr[-3000:]
    found = [f for f in s["faults"] if f["name"] == name]
    assert len(found) == 1, s["faults"]
    e = found[0]
    assert e["passed"], (e["failures"], e["reaction"], e["counts"])
    return e, s, tr, refused


def names(refused, k):
    return sorted(n for n, _ in refused.get(k, []))


def test_run_verdict(campaign):
    """Every fault met its bound; the run is not ok only because the bus carried implausible
    frames (the faults' own): exit 3, bus_integrity names them."""
    res, s, tr, refused = campaign
    failed = [(f["name"], f["failures"]) for f in s["faults"] if not f["passed"]]
    assert not failed, failed
    assert all(f["reaction"]["nominal_before"] for f in s["faults"]), s["faults"]
    assert res.returncode == 3 and not s["ok"], (res.returncode, s.get("bus_integrity"))
    bi = s["bus_integrity"]
    assert 1 <= bi["implausible"]["SIM_TIME"] <= 3 and bi["foreign_frames"]["total"] == 0
    assert bi["bad_mac"]["total"] == 0
    # nothing refused outside the faults' steps
    steps = {k for k in refused}
    windows = set(range(AT["bit_flip"], AT["bit_flip"] + 6)) \
        | {AT["counter_fault"], AT["counter_fault"] + 5} \
        | set(range(AT["frame_delay"], AT["frame_delay"] + 4)) \
        | set(range(AT["frame_reorder"], AT["frame_reorder"] + 3)) \
        | set(range(AT["frame_duplicate"], AT["frame_duplicate"] + 4)) \
        | set(range(AT["sim_time_jump"], AT["sim_time_jump"] + 5))
    assert steps <= windows, sorted(steps - windows)


def test_bit_flip(campaign):
    e, s, tr, refused = check(campaign, "bit_flip")
    b = AT["bit_flip"]
    assert e["counts"] == {"flipped": 5}
    for who in ("edt_fsw", "recorder"):
        assert s["rejected_by_reason"][who].get("bad_crc") == 5, s["rejected_by_reason"]
    # the flipped TAM_SC, and its PLANT_AUTH with nothing left to verify (unlinked)
    assert [names(refused, k) for k in range(b, b + 5)] == [["PLANT_AUTH", "TAM_SC"]] * 5
    assert np.all(tr["cmd_rx_ns"][b:b + 10] >= 0) and not tr["watchdog"][b:b + 10].any()


def test_counter_fault(campaign):
    e, s, tr, refused = check(campaign, "counter_fault")
    b = AT["counter_fault"]
    assert e["counts"] == {"repeated": 1, "jumped": 1}
    for who in ("edt_fsw", "recorder"):
        got = s["rejected_by_reason"][who]
        assert got.get("counter_repeat") == 1 and got.get("counter_jump") == 1, got
    # each refused frame goes to bus_rejected.log with the PLANT_AUTH that verified it
    refused_pair = ["PLANT_AUTH", "TAM_TETHER"]
    assert names(refused, b) == refused_pair and names(refused, b + 5) == refused_pair
    assert np.all(tr["cmd_rx_ns"][b:b + 10] >= 0)


def test_frame_delay(campaign):
    """TAM_SC of step b held for 2 steps: it arrives in step b + 2 beside b + 2's own; the
    recorder refuses it there (and edt-fsw too), nothing else."""
    e, s, tr, refused = check(campaign, "frame_delay")
    b = AT["frame_delay"]
    assert e["counts"] == {"delayed": 1, "released": 1}
    assert names(refused, b) == [] and "TAM_SC" in names(refused, b + 2)
    assert np.all(tr["cmd_rx_ns"][b:b + 6] >= 0)


def test_frame_reorder(campaign):
    e, s, tr, refused = check(campaign, "frame_reorder")
    b = AT["frame_reorder"]
    assert e["counts"] == {"reordered": 1}
    assert "TAM_SC" in names(refused, b + 1)        # held for step b + 1, contested there
    assert np.all(tr["cmd_rx_ns"][b:b + 4] >= 0)


def test_frame_duplicate(campaign):
    e, s, tr, refused = check(campaign, "frame_duplicate")
    b = AT["frame_duplicate"]
    assert e["counts"] == {"duplicated": 3}
    # the copy, with the PLANT_AUTH that followed it
    assert [names(refused, k) for k in (b, b + 1, b + 2)] == [["EDT_HK", "PLANT_AUTH"]] * 3
    assert np.all(tr["cmd_rx_ns"][b:b + 5] >= 0)


def test_sim_time_jump(campaign):
    """The SIM_TIME of step b, an hour ahead, is refused and never adopted: no time fault,
    no filter reset; step b gets no command, nor do at most 2 after it (the receivers follow
    no clock a step ahead without an evidenced loss, then re-anchor), then every step does."""
    e, s, tr, refused = check(campaign, "sim_time_jump")
    b = AT["sim_time_jump"]
    assert e["counts"] == {"jumped": 1}
    sims = [sig for k in range(b, b + 4) for n, sig in refused.get(k, []) if n == "SIM_TIME"]
    assert sims and sims[0]["SIM_TIME_MS"] == (b + 3600) * 1000, sims
    assert s["bus_integrity"]["time_faults"] == 0 and s["bus_integrity"]["filter_resets"] == 0
    # step b and at most 2 more without a command (until the receivers re-anchor), then all
    lost = np.flatnonzero(tr["cmd_rx_ns"][b:b + 20] < 0) + b
    assert b in lost and lost.max() <= b + 2 and np.all(tr["cmd_rx_ns"][b + 3:b + 20] >= 0), lost
    assert tr["est_resets"][b + 10] == tr["est_resets"][b - 1]
