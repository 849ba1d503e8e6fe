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

from test_hil_loop import IN_VM, ROOT, run_loop, write_scenario

pytestmark = pytest.mark.bus

CAMPAIGN = {
    "bit_flip": '{ at_s = 150, count = 5, frame = "TAM_SC" }',
    "counter_fault": '{ at_s = 200, duration_s = 5, frame = "TAM_TETHER" }',
    "frame_delay": '{ at_s = 300, duration_s = 2, frame = "TAM_SC" }',
    "frame_reorder": '{ at_s = 400, duration_s = 1, frame = "TAM_SC" }',
    "frame_duplicate": '{ at_s = 500, duration_s = 3, frame = "EDT_HK" }',
    "sim_time_jump": '600',
}
DURATION_S = 700


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, bus_config_factory):
    tmp = tmp_path_factory.mktemp("frame_campaign")
    faults = "".join(f"{k} = {v}\n" for k, v in CAMPAIGN.items())
    sc = write_scenario(tmp, '[control]\nmode = "active"\n[libration]\nalpha_deg = 3.0\n'
                        f'beta_deg = 6.0\n[run]\nduration_s = {DURATION_S}\n'
                        f'speed = "lockstep"\n[faults]\n{faults}')
    res, s, out, wall = run_loop(tmp, bus_config_factory(), sc,
                                 timeout_s=900 if IN_VM else 300)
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
    assert res.returncode == 3 and not s["ok"], (res.returncode, s.get("bus_integrity"))
    bi = s["bus_integrity"]
    assert 1 <= bi["implausible"]["SIM_TIME"] <= 3 and bi["foreign_frames"]["total"] == 0
    assert bi["bad_mac"]["total"] == 0
    # nothing refused outside the faults' steps
    steps = {k for k in refused}
    windows = set(range(150, 156)) | {200, 205} | set(range(300, 304)) | set(range(400, 403)) \
        | set(range(500, 504)) | set(range(600, 605))
    assert steps <= windows, sorted(steps - windows)


def test_bit_flip(campaign):
    e, s, tr, refused = check(campaign, "bit_flip")
    assert e["counts"] == {"flipped": 5}
    for who in ("edt_fsw", "recorder"):
        assert s["rejected_by_reason"][who].get("bad_crc") == 5, s["rejected_by_reason"]
    assert [names(refused, k) for k in range(150, 155)] == [["TAM_SC"]] * 5
    assert np.all(tr["cmd_rx_ns"][150:160] >= 0) and not tr["watchdog"][150:160].any()


def test_counter_fault(campaign):
    e, s, tr, refused = check(campaign, "counter_fault")
    assert e["counts"] == {"repeated": 1, "jumped": 1}
    for who in ("edt_fsw", "recorder"):
        got = s["rejected_by_reason"][who]
        assert got.get("counter_repeat") == 1 and got.get("counter_jump") == 1, got
    assert names(refused, 200) == ["TAM_TETHER"] and names(refused, 205) == ["TAM_TETHER"]
    assert np.all(tr["cmd_rx_ns"][200:210] >= 0)


def test_frame_delay(campaign):
    """TAM_SC of step 300 held for 2 steps: it arrives in step 302 beside 302's own; the
    recorder refuses it there (and edt-fsw too), nothing else."""
    e, s, tr, refused = check(campaign, "frame_delay")
    assert e["counts"] == {"delayed": 1, "released": 1}
    assert names(refused, 300) == [] and "TAM_SC" in names(refused, 302)
    assert np.all(tr["cmd_rx_ns"][300:306] >= 0)


def test_frame_reorder(campaign):
    e, s, tr, refused = check(campaign, "frame_reorder")
    assert e["counts"] == {"reordered": 1}
    assert "TAM_SC" in names(refused, 401)        # held for step 401, contested there
    assert np.all(tr["cmd_rx_ns"][400:404] >= 0)


def test_frame_duplicate(campaign):
    e, s, tr, refused = check(campaign, "frame_duplicate")
    assert e["counts"] == {"duplicated": 3}
    assert [names(refused, k) for k in (500, 501, 502)] == [["EDT_HK"]] * 3
    assert np.all(tr["cmd_rx_ns"][500:505] >= 0)


def test_sim_time_jump(campaign):
    """The SIM_TIME of step 600, an hour ahead, is refused and never adopted: no time fault,
    no filter reset; step 600 gets no command, nor do at most 2 after it (the receivers follow
    no clock a step ahead without an evidenced loss, then re-anchor), then every step does."""
    e, s, tr, refused = check(campaign, "sim_time_jump")
    assert e["counts"] == {"jumped": 1}
    sims = [sig for k in range(600, 604) for n, sig in refused.get(k, []) if n == "SIM_TIME"]
    assert sims and sims[0]["SIM_TIME_MS"] == 600_000 + 3_600_000, sims
    assert s["bus_integrity"]["time_faults"] == 0 and s["bus_integrity"]["filter_resets"] == 0
    # step 600 and at most 2 more without a command (until the receivers re-anchor), then all
    lost = np.flatnonzero(tr["cmd_rx_ns"][600:620] < 0) + 600
    assert 600 in lost and lost.max() <= 602 and np.all(tr["cmd_rx_ns"][603:620] >= 0), lost
    assert tr["est_resets"][610] == tr["est_resets"][599]
