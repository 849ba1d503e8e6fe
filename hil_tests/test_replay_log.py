"""edt-bench replay's log reader, diff and golden writer, without a bus (issue 20).

The logs are synthetic bench logs (hil_tests/replay_logs.py: what a lock-step run's recorder
writes, under a key the replay never has). Checked: the cut into steps (the start-up
handshake's repeated bursts, an outage and its restart, the answers' 4- and 16-bit STEPs), each
bad log named with ``error:`` and exit 2 before a frame is fed (truncated line, not a candump
log, no SIM_TIME, steps that jump, a foreign ID), the diff (a one-LSB change within the default
tolerance, a two-LSB one beyond it with its signal and first step, a discrete signal exact,
missing and extra frames, TOML overrides and their errors), and the golden log (the same
answers give the same bytes; written atomically).
"""
from __future__ import annotations

import gzip
import subprocess
import sys
from pathlib import Path

import pytest

from bench.errors import BenchError
from bench.replay import diff, golden
from bench.replay.log import LogError, read_log
from hil_tests.replay_logs import answers, bench_log
from protocols.codec import Codec
from protocols.secoc import new_key

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def codec():
    return Codec(key=new_key())


def test_a_log_is_cut_into_steps(tmp_path, codec):
    log = read_log(bench_log(tmp_path / "bus.log", 40, handshake=2), codec)
    assert [s.k for s in log.steps] == list(range(40)) and log.period_ms == 1000.0
    for s in log.steps:
        assert [r.frame.name for r in s.inputs] == ["TAM_SC", "TAM_TETHER", "EDT_HK",
                                                    "SIM_TIME"]
        assert [r.frame.name for r in s.answers] == ["EDT_SWITCH_CMD", "FSW_STATE_ANG",
                                                     "FSW_STATE_RATE", "FSW_PARAMS",
                                                     "FSW_HEALTH"]
        # the 4-bit STEP of the estimates resolves to the full step
        assert all(int(r.frame.signals["STEP"]) == s.k % (16 if "STATE" in r.frame.name
                                                          else 65536) for r in s.answers)
    # of the handshake's three bursts of step 0, the last (the answered one) is fed
    assert log.steps[0].inputs[0].line_no == 1 + 2 * 8 and log.orphans == 0
    assert log.restarts() == [] and log.answered() == 40


def test_an_outage_is_a_restart(tmp_path, codec):
    log = read_log(bench_log(tmp_path / "bus.log", 30, silent=range(10, 14)), codec)
    assert log.restarts() == [14] and log.outages() == [(9, 14)]
    assert log.steps[9].stop_after and not log.steps[8].stop_after
    # a single unanswered step is a missing answer, not an outage
    log = read_log(bench_log(tmp_path / "one.log", 30, silent=[10]), codec)
    assert log.restarts() == [] and log.answered() == 29


def test_a_gzip_log_reads_the_same(tmp_path, codec):
    plain = bench_log(tmp_path / "bus.log", 12)
    gz = tmp_path / "bus.log.gz"
    gz.write_bytes(gzip.compress(plain.read_bytes()))
    a, b = read_log(plain, codec), read_log(gz, codec)
    assert [[r.frame.data for r in s.inputs + s.answers] for s in a.steps] == \
        [[r.frame.data for r in s.inputs + s.answers] for s in b.steps]


def _edit(path: Path, fn) -> Path:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(fn(lines)))
    return path


@pytest.mark.parametrize("case, words", [
    ("truncated", ["line 153", "truncated", "cut short"]),
    ("not_candump", ["is not a candump log", "(TIMESTAMP) CHANNEL ID#HEXDATA"]),
    ("no_sim_time", ["no SIM_TIME frame"]),
    ("steps_jump", ["the steps jump", "step 7 after step 5"]),
    ("foreign_id", ["ID 0x7FF is not a frame of edt.dbc"]),
    ("bad_line", ["line 20 is not a candump line"]),
    ("empty", ["no SIM_TIME frame in 0 frames"]),
])
def test_a_bad_log_is_named(tmp_path, codec, case, words):
    path = bench_log(tmp_path / "bus.log", 10)
    edits = {
        "truncated": lambda ls: ls[:152] + [ls[152][:20]],
        "not_candump": lambda ls: ["t,id,data\n", "0.1,256,00\n"] + ls,
        "no_sim_time": lambda ls: [x for x in ls if " 080#" not in x and " 118#" not in x],
        "steps_jump": lambda ls: ls[:6 * 17] + ls[7 * 17:],
        "foreign_id": lambda ls: ls[:30] + ["(1000.5) udp0 7FF#0011223344556677\n"] + ls[30:],
        "bad_line": lambda ls: ls[:19] + ["(1000.5) udp0 100#00112\n"] + ls[19:],
        "empty": lambda ls: [],
    }
    _edit(path, edits[case])
    with pytest.raises(LogError) as err:
        read_log(path, codec)
    for w in words:
        assert w in str(err.value), str(err.value)


def test_a_bad_log_exits_2_and_leaves_no_out(tmp_path):
    path = _edit(bench_log(tmp_path / "bus.log", 10), lambda ls: ls[:100] + [ls[100][:15]])
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "bench.cli", "replay", str(path), "--out",
                        str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("error: ") and "truncated" in r.stderr, r.stderr
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bus.log"]


def _frames(codec, k, alpha=None):
    return [codec.decode(m) for m in answers(codec, k, alpha)
            if not codec.is_crypto_pdu(codec.spec_by_id(m.arbitration_id).name)]


def test_the_diff_within_and_beyond_one_lsb(codec):
    tol = diff.default_tolerances(codec)
    assert tol["FSW_STATE_ANG.ALPHA"] == 1 and tol["EDT_SWITCH_CMD.REASON"] == 0
    ref = {k: _frames(codec, k, 0.1) for k in range(20)}
    same = diff.compare(ref, ref, codec, tol, range(20))
    assert same["ok"] and same["identical"] and same["diverged"] == []
    one = {k: _frames(codec, k, 0.1 + (1e-6 if k >= 7 else 0)) for k in range(20)}
    d = diff.compare(one, ref, codec, tol, range(20))
    assert d["ok"] and not d["identical"]
    two = {k: _frames(codec, k, 0.1 + (2e-6 if k >= 7 else 0)) for k in range(20)}
    d = diff.compare(two, ref, codec, tol, range(20))
    assert not d["ok"] and d["diverged"] == ["FSW_STATE_ANG.ALPHA"]
    (alpha,) = [s for s in d["signals"] if s["signal"] == "FSW_STATE_ANG.ALPHA"]
    assert alpha["first_step"] == 7 and alpha["beyond"] == 13
    assert alpha["max_abs"] == pytest.approx(2e-6, rel=1e-3)
    assert alpha["rms"] == pytest.approx(2e-6 * (13 / 20) ** 0.5, rel=1e-3)
    assert d["first_divergence"] == {"step": 7, "what": "FSW_STATE_ANG.ALPHA"}
    assert diff.verdict_lines(d)[0] == "first divergence at step 7: FSW_STATE_ANG.ALPHA"
    assert "FSW_STATE_ANG.ALPHA diverges first at step 7" in diff.verdict_lines(d)[1]
    assert "FSW_STATE_ANG.ALPHA" in diff.table(d)


def test_a_discrete_signal_is_exact_and_counts_are_per_frame(codec):
    tol = diff.default_tolerances(codec)
    ref = {k: _frames(codec, k) for k in range(10)}
    mine = {k: list(v) for k, v in ref.items()}
    sw = codec.decode(codec.encode("EDT_SWITCH_CMD", SWITCH_CMD=1, REASON=2, STEP=4))
    mine[4] = [sw] + mine[4][1:]
    mine[6] = [f for f in mine[6] if f.name != "FSW_HEALTH"]
    mine[8] = mine[8] + [mine[8][-1]]
    d = diff.compare(mine, ref, codec, tol, range(10))
    assert d["diverged"] == ["EDT_SWITCH_CMD.REASON"] and not d["ok"]
    (health,) = [f for f in d["frames"] if f["frame"] == "FSW_HEALTH"]
    assert (health["missing"], health["extra"], health["first_step"]) == (1, 1, 6)
    assert health["missing_steps"] == [6] and health["extra_steps"] == [8]
    assert d["first_divergence"] == {"step": 4, "what": "EDT_SWITCH_CMD.REASON"}


def test_tolerance_overrides(tmp_path, codec):
    f = tmp_path / "tol.toml"
    f.write_text("[FSW_STATE_ANG]\nALPHA = 3e-6\n[FSW_HEALTH]\nNIS = 0.1\n")
    tol = diff.load_tolerances(f, codec)
    assert tol["FSW_STATE_ANG.ALPHA"] == 3 and tol["FSW_HEALTH.NIS"] == 2
    assert tol["FSW_STATE_ANG.BETA"] == 1
    for text, words in (("[FSW_STATE_ANG]\nGAMMA = 1\n", "not an output signal"),
                        ("[FSW_STATE_ANG]\nALPHA = -1\n", "must be a number >= 0"),
                        ("FSW_STATE_ANG = 1\n", "must be a table"),
                        ("[FSW_STATE_ANG\n", "not TOML")):
        f.write_text(text)
        with pytest.raises(BenchError, match=words):
            diff.load_tolerances(f, codec)
    with pytest.raises(BenchError, match="--tolerance"):
        diff.load_tolerances(tmp_path / "nope.toml", codec)


def test_the_golden_log_is_deterministic_and_replayable(tmp_path, codec):
    log = read_log(bench_log(tmp_path / "bus.log", 15, handshake=1), codec)
    ans = {s.k: [r.frame for r in s.answers] for s in log.steps}
    for name in ("a.log", "b.log.gz", "c.log.gz"):
        golden.write(tmp_path / name, golden.lines(log, ans, codec))
    assert (tmp_path / "b.log.gz").read_bytes() == (tmp_path / "c.log.gz").read_bytes()
    again = read_log(tmp_path / "b.log.gz", codec)
    assert [[r.frame.data for r in s.inputs] for s in again.steps] == \
        [[r.frame.data for r in s.inputs] for s in log.steps]

    def outputs(lg):      # every signal but the MAC (of the replay's key) and the counter
        return [[(r.name, {n: v for n, v in r.frame.signals.items() if n != "MAC"})
                 for r in s.answers] for s in lg.steps]
    assert outputs(again) == outputs(log)
    assert {r.frame.mac for s in again.steps for r in s.answers} == {None, 0}
    # the counters renumbered: a replay whose handshake made the flight software answer
    # twice writes the same file
    counters = [r.frame.counter for s in again.steps for r in s.answers
                if r.name == "FSW_HEALTH"]
    assert counters == [k % 16 for k in range(15)]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_refused_frames_are_kept_as_they_were(tmp_path, codec):
    """bus_rejected.log merged by receive time: a forged TAM_SC and garbage are inputs fed as
    recorded; the flight software's refused answers mark their step (no reference there)."""
    path = bench_log(tmp_path / "bus.log", 20, silent=range(8, 12))
    lines = path.read_text().splitlines(keepends=True)
    t3 = float(lines[3 * 17 + 2].split(")")[0][1:])       # inside step 3's plant burst
    forged = codec.encode("TAM_SC", BX=40000, BY=0, BZ=0, STATUS=0)
    t12 = float(lines[8 * 17 + 4 * 8 + 8].split(")")[0][1:])   # EDT_SWITCH_CMD(12)
    new_fsw = answers(codec, 12)[1:3]                     # FSW_STATE_ANG(12) and its FSW_AUTH
    (tmp_path / "bus_rejected.log").write_text(
        f"({t3 + 1e-5:.6f}) udp0 {forged.arbitration_id:03X}#{bytes(forged.data).hex()}\n"
        f"({t3 + 2e-5:.6f}) udp0 7FF#DEADBEEF\n"
        + "".join(f"({t12 + 1e-5 * i:.6f}) udp0 {m.arbitration_id:03X}#"
                  f"{bytes(m.data).hex().upper()}\n" for i, m in enumerate(new_fsw)))
    log = read_log(path, codec, rejected=tmp_path / "bus_rejected.log")
    assert (log.refused_inputs, log.refused_answers) == (2, 1)
    s3 = log.steps[3]
    assert [(r.name, r.refused) for r in s3.inputs] == [
        ("TAM_SC", False), ("TAM_TETHER", False), ("TAM_SC", True), (None, True),
        ("EDT_HK", False), ("SIM_TIME", False)]
    assert bytes(s3.inputs[2].message().data) == bytes(forged.data)
    assert s3.inputs[3].message().arbitration_id == 0x7FF
    assert log.steps[12].refused == {"FSW_STATE_ANG"} and log.restarts() == [12]
    # the diff: the replay's FSW_STATE_ANG(12) is no_reference, not extra
    mine = {s.k: [r.frame for r in s.answers] for s in log.steps}
    ref = {k: [f for f in v if k != 12 or f.name != "FSW_STATE_ANG"] for k, v in mine.items()}
    d = diff.compare(mine, ref, codec, diff.default_tolerances(codec), range(20),
                     {s.k: s.refused for s in log.steps if s.refused})
    (ang,) = [f for f in d["frames"] if f["frame"] == "FSW_STATE_ANG"]
    assert (ang["extra"], ang["no_reference"]) == (0, 1) and d["ok"]
    # a golden log keeps the refused inputs on the channel "refused", read back as refused
    golden.write(tmp_path / "g.log", golden.lines(log, mine, codec))
    assert sum(" refused " in x for x in (tmp_path / "g.log").read_text().splitlines()) == 2
    again = read_log(tmp_path / "g.log", codec)
    assert [(r.name, r.refused) for r in again.steps[3].inputs] == \
        [(r.name, r.refused) for r in s3.inputs]


def test_answers_that_stop_for_good_stop_the_replay(tmp_path, codec):
    log = read_log(bench_log(tmp_path / "bus.log", 20, silent=range(15, 20)), codec)
    assert log.restarts() == [] and log.steps[14].stop_after
    assert not any(s.stop_after for s in log.steps[:14])


def test_answers_cut_by_the_kill_have_no_reference(tmp_path, codec):
    """The last step before an outage: the original was killed after EDT_SWITCH_CMD, before
    FSW_HEALTH; the replay's FSW_HEALTH there is no_reference, not extra."""
    from bench.replay.pipeline import _no_reference

    path = bench_log(tmp_path / "bus.log", 20, silent=range(10, 14))
    lines = path.read_text().splitlines(keepends=True)
    # step 9's answers end at line 10 * 17: drop its FSW_HEALTH and FSW_AUTH (the last two)
    path.write_text("".join(lines[:10 * 17 - 2] + lines[10 * 17:]))
    log = read_log(path, codec)
    assert log.steps[9].stop_after and "FSW_HEALTH" not in {r.name for r in log.steps[9].answers}
    ref = {s.k: [r.frame for r in s.answers] for s in log.steps}
    mine = {k: list(v) for k, v in ref.items()}
    mine[9] = mine[9] + [_frames(codec, 9)[-1]]
    d = diff.compare(mine, ref, codec, diff.default_tolerances(codec), range(20),
                     _no_reference(log))
    (health,) = [f for f in d["frames"] if f["frame"] == "FSW_HEALTH"]
    assert (health["extra"], health["no_reference"]) == (0, 1) and d["ok"]
    # the same extra frame elsewhere is extra
    mine[5] = mine[5] + [_frames(codec, 5)[-1]]
    d = diff.compare(mine, ref, codec, diff.default_tolerances(codec), range(20),
                     _no_reference(log))
    assert not d["ok"] and [f["extra_steps"] for f in d["frames"]
                            if f["frame"] == "FSW_HEALTH"] == [[5]]
