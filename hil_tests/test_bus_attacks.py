"""HIL: the bus attacks of issue 8, each against a clean run of the same scenario.

``edt-bench run`` (plant and edt-fsw as processes, paced) on the test bus, with
``edt-bench inject`` started next to it on the same bus, injecting from the flight software's
first answer on (both processes listen then) to shortly before the run ends. Each
attacked run is compared with a clean run of the same scenario and must show:

* the outcome unchanged: switch open fraction within 0.01 of the clean run, estimate error
  sigmas (alpha, beta) within 2x of the clean run's;
* no forged value kept: none of the injected frames (the injector's own candump log) in the
  recording (``bus.log``), no forged value in ``truth.npz``;
* every attack counted in ``bus_integrity``, ``ok`` false and exit code 3.

The clean run itself exits 0 with every integrity counter at 0. The scenarios are passive
(the switch stays closed unless someone else commands it) and ``open`` (the opposite), with
the constant ionosphere; both are deterministic given the commands, so the switch history of
the ``open`` runs must match exactly.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
import pytest

import wallclock
from hil_tests.conftest import bus_config_to_cli
from protocols.codec import Codec

ROOT = Path(__file__).resolve().parents[1]
# 240 s of simulation at 20x real time (12 s of wall; the first 100 s, the EKF's convergence
# from x0 = 0, are left out of the estimate errors). The flight software puts estimates on the
# bus only once it declares convergence (128 s into this scenario), so a shorter run would
# carry none to compare.
# In the vcan stage's guest the pace is divided by its measured round-trip slowdown
# (wallclock.paced): a clean run at 20x there reached 1.8-3.8x with 16-18 watchdog trips.
DURATION_S, SPEED = 240, round(wallclock.paced(20), 1)
INJECT_S = DURATION_S / SPEED - 2.0          # inject while the loop runs, end before it does
STARTUP_S = wallclock.budget_s(90.0, "startup")
CHILD_ENV = dict(os.environ, EDT_STARTUP_TIMEOUT_S=f"{STARTUP_S:g}")
COUNTERS = ("foreign_frames", "implausible", "bad_mac", "counter_anomalies", "lost_frames",
            "too_fast")

pytestmark = pytest.mark.bus


@dataclass
class Run:
    rc: int
    summary: dict
    out: Path
    injected: list[dict] = field(default_factory=list)   # the injectors' JSON reports
    inject_logs: list[Path] = field(default_factory=list)

    @property
    def integrity(self) -> dict:
        return self.summary["bus_integrity"]

    def observer(self, who: str, key: str) -> dict:
        return self.integrity["by_observer"][who][key]

    def truth(self):
        return np.load(self.out / "truth.npz")

    def recording(self) -> set[tuple[int, bytes]]:
        return {(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(self.out / "bus.log"))}

    def injected_frames(self, which: int | None = None) -> list[can.Message]:
        """What the injectors sent (``which``: one injector's, by its index)."""
        logs = self.inject_logs if which is None else [self.inject_logs[which]]
        return [m for log in logs for m in can.LogReader(str(log))]


def run_bench(tmp_path: Path, bus: dict, mode: str, name: str, *injections: list[str]) -> Run:
    """One paced run of scenario ``mode`` with the given ``edt-bench inject`` argument lists."""
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(f'[environment]\nionosphere = "constant"\n[control]\nmode = "{mode}"\n'
                        f'[run]\nduration_s = {DURATION_S}\nspeed = {SPEED}\n')
    out = tmp_path / name
    bench = subprocess.Popen(
        [sys.executable, "-m", "bench.commands.run", "--scenario", str(scenario), "--out",
         str(out), "--json", "--rerun", "off", *bus_config_to_cli(bus)],
        cwd=ROOT, env=CHILD_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    logs = [tmp_path / f"{name}.inject{i}.log" for i in range(len(injections))]
    injectors = [subprocess.Popen(
        [sys.executable, "-m", "bench.commands.inject", *args, "--duration", f"{INJECT_S:g}",
         "--after-frame", "FSW_HEALTH", "--wait-s", f"{STARTUP_S:g}", "--log", str(log),
         *bus_config_to_cli(bus)],
        cwd=ROOT, env=CHILD_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for args, log in zip(injections, logs)]
    stdout, stderr = bench.communicate(timeout=2 * STARTUP_S + 4 * DURATION_S / SPEED)
    reports = []
    for inj in injectors:
        inj_out, inj_err = inj.communicate(timeout=120)
        assert inj.returncode == 0, inj_err[-2000:]
        reports.append(json.loads(inj_out))
    assert bench.returncode in (0, 3), stderr[-3000:]
    return Run(bench.returncode, json.loads(stdout), out, reports, logs)


@pytest.fixture(scope="module")
def clean_passive(tmp_path_factory, bus_config_factory):
    return run_bench(tmp_path_factory.mktemp("clean"), bus_config_factory(), "passive", "clean")


@pytest.fixture(scope="module")
def clean_open(tmp_path_factory, bus_config_factory):
    return run_bench(tmp_path_factory.mktemp("clean"), bus_config_factory(), "open", "clean")


def assert_clean(run: Run) -> None:
    bi = run.integrity
    assert run.rc == 0 and run.summary["ok"] and bi["clean"], bi
    assert {k: bi[k]["total"] for k in COUNTERS} == dict.fromkeys(COUNTERS, 0)
    assert bi["time_faults"] == 0


def assert_outcome_as_clean(attacked: Run, clean: Run) -> None:
    """The attack changed nothing that matters, and the run says it was attacked."""
    s, c = attacked.summary, clean.summary
    assert attacked.rc == 3 and s["completed"] and not s["ok"] and not s["bus_integrity"]["clean"]
    assert s["steps"] == c["steps"]
    assert abs(s["switch_open_fraction"] - c["switch_open_fraction"]) <= 0.01
    for state in ("alpha", "beta"):
        got, ref = s["estimate_error"][state], c["estimate_error"][state]
        # the clean run converged (128 s into this scenario): its estimate errors exist
        assert isinstance(ref, dict) and ref["n"] >= 10, ref
        assert isinstance(got, dict) and got["n"] >= 10, got
        assert got["sigma"] <= 2.0 * ref["sigma"], (state, got, ref)
    # No forged or replayed clock reached the filter (a SIM_TIME far ahead made every later
    # cycle skip its prediction before SIM_TIME was authenticated and judged).
    assert s["bus_integrity"]["time_faults"] == 0


def assert_nothing_injected_was_recorded(run: Run) -> None:
    injected = {(m.arbitration_id, bytes(m.data)) for m in run.injected_frames()}
    assert injected and not (injected & run.recording())


def injected_per_frame(run: Run, while_running: bool = False, which: int | None = None
                       ) -> dict[str, int]:
    """Injected frames per frame name (``unknown``: IDs outside the DBC, extended, remote).

    ``while_running``: only those sent while the loop ran (up to 0.5 s before the last frame
    the recorder kept): every node was still receiving then, so each must have seen them. An
    injector that started late may still send after the run."""
    codec = Codec()
    t_end = max(m.timestamp for m in can.LogReader(str(run.out / "bus.log"))) - 0.5
    out: dict[str, int] = {}
    for m in run.injected_frames(which):
        if while_running and m.timestamp > t_end:
            continue
        spec = None if m.is_extended_id else codec.spec_by_id(m.arbitration_id)
        key = spec.name if spec is not None else "unknown"
        out[key] = out.get(key, 0) + 1
    return out


def must_count(sent_while_running: int, os_drops: int, floor: int = 1) -> int:
    """How many of the frames sent while the loop ran a node must have counted: every one
    when its kernel dropped none; else at least ``floor``."""
    return sent_while_running if os_drops == 0 else min(floor, sent_while_running)


def test_clean_run_exits_0_with_every_counter_at_0(clean_passive):
    assert_clean(clean_passive)
    assert clean_passive.summary["steps"] == DURATION_S
    assert clean_passive.summary["switch_open_fraction"] == 0.0   # passive: never opened


def test_clean_open_run_exits_0_with_every_counter_at_0(clean_open):
    assert_clean(clean_open)


def test_spoofed_switch_command_is_refused_and_counted(tmp_path, bus_config, clean_passive):
    """A third node commanding OPEN at 5 Hz with a valid CRC, the live counter and step:
    the MAC fails at the plant and the recorder, edt-fsw sees a frame under its own ID."""
    run = run_bench(tmp_path, bus_config, "passive", "spoof",
                    ["spoof", "EDT_SWITCH_CMD", "SWITCH_CMD=OPEN", "REASON=0", "--rate", "5"])
    assert_outcome_as_clean(run, clean_passive)
    sent = run.injected[0]["sent"]["EDT_SWITCH_CMD"]
    during = injected_per_frame(run, while_running=True)["EDT_SWITCH_CMD"]
    assert during >= 5 * INJECT_S * 0.5
    drops = run.integrity["os_drops"]
    for who, key in (("plant", "bad_mac"), ("recorder", "bad_mac"),
                     ("edt_fsw", "foreign_frames")):
        seen = run.observer(who, key)["EDT_SWITCH_CMD"]
        assert (during if drops[who] == 0 else 1) <= seen <= sent, (who, seen, drops)
    tr = run.truth()
    assert np.all(tr["switch_closed"] == 1) and np.all(tr["cmd_closed"][tr["cmd_closed"] >= 0] == 1)
    assert_nothing_injected_was_recorded(run)


def test_replayed_bus_log_is_refused_and_counted(tmp_path, bus_config, clean_passive,
                                                 clean_open):
    """The passive clean run's bus.log (closed commands, MACs of another run's key) replayed
    into an open-mode run: no replayed command applied, every replayed frame counted."""
    run = run_bench(tmp_path, bus_config, "open", "replay",
                    ["replay", str(clean_passive.out / "bus.log"),
                     "--from-frame", "EDT_SWITCH_CMD"])
    assert_outcome_as_clean(run, clean_open)
    # The switch history is the clean run's step for step (open mode is deterministic given
    # the commands): no replayed frame cost a cycle, none was applied.
    assert np.array_equal(run.truth()["switch_closed"], clean_open.truth()["switch_closed"])
    sent, during = injected_per_frame(run), injected_per_frame(run, while_running=True)
    assert during["EDT_SWITCH_CMD"] > 0
    assert during["EDT_SWITCH_CMD"] <= run.observer("plant", "bad_mac")["EDT_SWITCH_CMD"] \
        <= sent["EDT_SWITCH_CMD"]
    for name in ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME"):
        assert during[name] <= run.observer("plant", "foreign_frames")[name] <= sent[name], name
    for name in ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE", "FSW_HEALTH"):
        assert during[name] <= run.observer("edt_fsw", "foreign_frames")[name] <= sent[name], \
            name
    # The replayed clock (another run's key) never verified: refused by edt-fsw, never adopted.
    drops = run.integrity["os_drops"]
    assert run.observer("edt_fsw", "bad_mac")["SIM_TIME"] >= \
        must_count(during["SIM_TIME"], drops["edt_fsw"]), drops
    # The plant's frames of a run of the same scenario are byte-identical to the live ones
    # (only the key differs), so by bytes only what carries the other run's MACs tells: none
    # of its commands and cryptographic PDUs is in the recording.
    codec = Codec()
    macs = {codec.frame_id(n) for n in ("EDT_SWITCH_CMD", "PLANT_AUTH", "FSW_AUTH")}
    replayed = {(m.arbitration_id, bytes(m.data)) for m in run.injected_frames()
                if m.arbitration_id in macs}
    assert {i for i, _d in replayed} == macs and not (replayed & run.recording())


def test_random_and_forged_frames_are_refused_and_counted(tmp_path, bus_config, clean_passive):
    """500 random frames/s (random and bench IDs, random payloads, remote frames, extended
    IDs, short DLCs) plus a forged SIM_TIME far in the future and a forged FSW_STATE_ANG
    (alpha = -2.9 rad = -166 deg), both with a valid CRC and the live counter, at 2 Hz, and a
    spoofed OPEN command at 5 Hz."""
    run = run_bench(tmp_path, bus_config, "passive", "garbage",
                    ["garbage", "--rate", "500", "--seed", "8"],
                    ["spoof", "SIM_TIME", "SIM_TIME_MS=9000000000", "STEP=9000", "--rate", "2"],
                    ["spoof", "FSW_STATE_ANG", "ALPHA=-2.9", "BETA=0.5", "--rate", "2"],
                    ["spoof", "EDT_SWITCH_CMD", "SWITCH_CMD=OPEN", "REASON=0", "--rate", "5"])
    assert_outcome_as_clean(run, clean_passive)
    assert np.all(run.truth()["switch_closed"] == 1)
    sent, during = injected_per_frame(run), injected_per_frame(run, while_running=True)
    # Each node counts every frame under its own IDs that it did not send (the spoofed
    # commands fail their MAC at the plant first: at least those count there), and the
    # recorder the unknown IDs (extended, remote ...): at least those sent while the loop ran
    # (unless the kernel dropped some), at most all.
    drops = run.integrity["os_drops"]
    spoofed_cmds = injected_per_frame(run, True, which=3).get("EDT_SWITCH_CMD", 0)
    forged_clock = injected_per_frame(run, True, which=1).get("SIM_TIME", 0)
    assert spoofed_cmds > 0 and forged_clock > 0
    assert run.observer("plant", "bad_mac")["EDT_SWITCH_CMD"] >= \
        must_count(spoofed_cmds, drops["plant"]), drops
    for who, names in (("plant", ("TAM_SC", "TAM_TETHER", "EDT_HK", "SIM_TIME")),
                       ("edt_fsw", ("EDT_SWITCH_CMD", "FSW_STATE_ANG", "FSW_STATE_RATE",
                                    "FSW_HEALTH"))):
        for name in names:
            seen = run.observer(who, "foreign_frames")[name]
            assert seen <= sent.get(name, 0), (who, name)
            assert seen >= must_count(during.get(name, 0), drops[who], floor=0), (who, name)
    assert run.observer("recorder", "foreign_frames")["unknown"] >= \
        must_count(during["unknown"], drops["recorder"], floor=0)
    # The forged clock: no PLANT_AUTH verifies it, so edt-fsw refuses it as bad_mac (never
    # adopted: time_faults 0, checked above).
    assert run.observer("edt_fsw", "bad_mac")["SIM_TIME"] >= \
        must_count(forged_clock, drops["edt_fsw"]), drops
    tr = run.truth()
    # No estimate column at all: the plant stored none (edt-fsw had not converged in the VM's
    # 60 s under TCG), so no forged one either.
    est = tr["est_alpha_rad"] if "est_alpha_rad" in tr.files else np.array([])
    assert not np.any(np.isclose(est, -2.9, atol=2e-6)), "a forged estimate reached truth.npz"
    assert est.size == 0 or np.nanmin(est) > -0.5
    assert_nothing_injected_was_recorded(run)


def test_flood_losses_are_accounted(tmp_path, bus_config, clean_passive):
    """A babbling node on ID 0x000 (the highest priority) at 30 000 frames/s: the kernel drops
    datagrams from full receive queues, and every frame is accounted for: the recorder saw it
    or the kernel says it dropped it (SO_RXQ_OVFL); frames missing from the recording show
    as lost (counter gaps) or as counter anomalies."""
    run = run_bench(tmp_path, bus_config, "passive", "flood",
                    ["babble", "--id", "0x000", "--rate", "30000"])
    assert_outcome_as_clean(run, clean_passive)
    babbled = run.injected[0]["frames"]
    # A flood, whatever the host's load: the babbler's Python send loop reached 47 % of the
    # asked rate (139 887 frames in 10 s) in a make test run while the machine also ran a
    # vcan VM; a quarter of it is still ~7 500 frames/s against the bench's ~10/s. A send is
    # a syscall: in the vcan stage's guest the bound is divided by its round-trip slowdown.
    assert babbled >= 30000 * INJECT_S * 0.25 / wallclock.scale("roundtrip"), \
        (run.injected[0], wallclock.scale("roundtrip"))
    s = run.summary
    bench_sent = sum(f["sent"] for f in s["frames"].values())
    drops = run.integrity["os_drops"]["recorder"]
    assert s["recorder"]["frames_seen"] + drops == babbled + bench_sent
    assert run.integrity["foreign_frames"]["unknown"] >= babbled - drops
    rec = run.integrity["by_observer"]["recorder"]
    codec = Codec()
    for name, f in s["frames"].items():
        missing = f["sent"] - f["recorded"]
        assert missing >= 0
        if missing:
            assert drops > 0
            # ... or held by the recorder for a PDU the kernel dropped (after_loss, timed_out)
            # or refused for a PDU that did not verify it (bad_mac), or refused unjudged
            # (unjudged_after_loss: its PDU may be among the dropped): the flood drops any frame
            pen = s["recorder"]["crypto_pdus"] or {}
            seen_as = rec["lost_frames"][name] + rec["counter_anomalies"][name] + \
                rec["implausible"][name] + rec["bad_mac"][name] + \
                rec["unjudged_after_loss"][name] + \
                pen.get("after_loss", {}).get(name, 0) + pen.get("timed_out", {}).get(name, 0)
            if codec.is_crypto_pdu(name):
                # a PDU's own COUNTER is not checked by the receivers (its MAC's freshness, not a
                # counter, rules out a repeat), so a PDU dropped together with the frames it
                # authenticates shows as their loss (measured: 5 steps' TAM_SC, TAM_TETHER,
                # EDT_HK, SIM_TIME lost by counter gaps and their 20 PLANT_AUTH with them)
                seen_as += sum(rec["lost_frames"].get(linked, 0) for linked in s["frames"]
                               if codec.secured_by(linked) == name)
            assert 0 < seen_as, (name, f, rec["lost_frames"][name])
