"""edt-bench replay into edt-fsw on the bus: the golden logs of hil_tests/data/replay/ (issue 20).

* ``demo_600`` (the demo scenario's first 600 s: cold start, convergence, the law acting)
  replays bit-identical: exit 0, every signal's max |d| 0, and the replay's own golden-log form
  (``--out DIR/answers.log``) is the golden log byte for byte (determinism).
* ``ground_restart`` (ground commands over MAVLink, edt-fsw killed and restarted from its
  checkpoint) replays bit-identical, with the restart at the step the original's new
  edt-fsw first answered.
* A test double of edt-fsw with one deliberate line changed in its estimator
  (hil_tests/replay_fsw_double.py, through ``--fsw CMD``) fails (exit 1), and the report names
  each diverging signal with its first step, which a direct comparison of the two logs
  (independent of bench.replay.diff) confirms.
* ``--update-golden`` on a copy says "unchanged" for the same answers (edt-fsw-c's), and
  writes the double's answers with what changed.
"""
from __future__ import annotations

import gzip
import json
import shutil
import subprocess
import sys
from pathlib import Path

import can
import pytest

from protocols.codec import Codec

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "hil_tests" / "data" / "replay"
DOUBLE = ROOT / "hil_tests" / "replay_fsw_double.py"

pytestmark = pytest.mark.bus


def replay(*argv, bus_cli_args, codes=(0,)) -> dict:
    r = subprocess.run([sys.executable, "-m", "bench.cli", "replay", *map(str, argv), "--json",
                        *bus_cli_args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode in codes, (r.returncode, r.stderr[-3000:])
    report = json.loads(r.stdout)
    assert report["exit_code"] == r.returncode
    return report


def test_the_demo_golden_log_replays_bit_identical(tmp_path, bus_cli_args):
    golden = DATA / "demo_600" / "golden.log.gz"
    out = tmp_path / "out"
    rep = replay(golden, "--golden", golden, "--out", out, bus_cli_args=bus_cli_args)
    assert rep["ok"] and rep["identical"] and rep["steps"] == 600
    assert rep["replay"]["unanswered"] == 0 and rep["replay"]["unauthenticated"] == {}
    by = {s["signal"]: s for s in rep["diff"]["signals"]}
    assert all(s["max_abs"] == 0 and s["compared"] > 0 for s in by.values()), by
    assert by["FSW_STATE_ANG.ALPHA"]["compared"] > 200     # converged: the estimates flow
    assert gzip.decompress(golden.read_bytes()) == (out / "answers.log").read_bytes()
    assert {p.name for p in out.iterdir()} >= {"answers.log", "fsw.toml", "replay.log",
                                               "report.json", "fsw_stats.json"}
    assert json.loads((out / "report.json").read_text())["identical"]


def test_the_ground_and_restart_golden_log_replays_bit_identical(tmp_path, bus_cli_args):
    golden = DATA / "ground_restart" / "golden.log.gz"
    rep = replay(golden, "--golden", golden, bus_cli_args=bus_cli_args)
    assert rep["ok"] and rep["identical"], rep["diff"]["diverged"]
    assert len(rep["outages"]) == 1 and len(rep["starts"]) == 2
    assert rep["starts"][1] == rep["outages"][0]["restart_at"]
    # the ground's commands are in it: GND_CMDs fed, the override answered with REASON GROUND
    codec = Codec()
    frames = [codec.decode(m) for m in can.LogReader(str(golden))
              if m.arbitration_id in (0x040, 0x060)]
    assert sum(f.name == "GND_CMD" for f in frames) >= 2
    assert any(f.name == "EDT_SWITCH_CMD" and f.signals["REASON"] == 5 for f in frames)


def _first_beyond(golden: Path, answers: Path, name: str, signal: str, lsb: float):
    """The first step where two logs' ``name.signal`` differ by more than one LSB (a direct
    reading of both logs, not bench.replay)."""
    codec = Codec()

    def values(path):
        out, k = {}, -1
        for m in can.LogReader(str(path)):
            if m.arbitration_id == codec.frame_id("SIM_TIME"):
                k = codec.decode(m).signals["STEP"]
            elif m.arbitration_id == codec.frame_id(name):
                out[k] = codec.decode(m).signals[signal]
        return out
    a, b = values(golden), values(answers)
    return min((k for k in a if k in b and abs(a[k] - b[k]) > 1.5 * lsb), default=None)


def test_a_one_line_estimator_change_fails_with_signal_and_step(tmp_path, bus_cli_args):
    golden = DATA / "demo_600" / "golden.log.gz"
    copy = tmp_path / "golden.log.gz"
    shutil.copyfile(golden, copy)
    fsw = f"{sys.executable} {DOUBLE} --config {{run_dir}}/fsw.toml --key-file {{key_file}}"
    out = tmp_path / "out"
    # 300 s: the estimates' first frames (converged at ~260 s) and every other signal
    rep = replay(golden, "--golden", golden, "--fsw", fsw, "--out", out, "--duration", "300",
                 bus_cli_args=bus_cli_args, codes=(1,))
    assert not rep["ok"] and rep["diff"]["diverged"]
    assert "FSW_HEALTH.NIS" in rep["diff"]["diverged"]
    first = rep["diff"]["first_divergence"]
    assert first["step"] == min(s["first_step"] for s in rep["diff"]["signals"]
                                if s["beyond"])
    by = {s["signal"]: s for s in rep["diff"]["signals"]}
    for name in rep["diff"]["diverged"]:
        frame, signal = name.split(".")
        scale = Codec().signal(frame, signal).scale
        if scale != 1:
            assert by[name]["first_step"] == _first_beyond(golden, out / "answers.log", frame,
                                                           signal, scale), name
    # --update-golden: the same answers leave the copy unchanged (the C build's: the same
    # bits as edt-fsw's, and no start-up to wait for) ...
    from hil_tests.fsw_c_build import BINARY, build

    build("fsw-c")
    same = replay(golden, "--golden", copy, "--update-golden", "--fsw",
                  f"{BINARY} -i {{interface}} -c {{channel}} --key-file {{key_file}}",
                  bus_cli_args=bus_cli_args)
    assert same["golden_updated"]["written"] and not same["golden_updated"]["changed"]
    assert copy.read_bytes() == golden.read_bytes()
    # ... the double's are written, with what changed
    r = subprocess.run([sys.executable, "-m", "bench.cli", "replay", str(golden), "--golden",
                        str(copy), "--fsw", fsw, "--update-golden", "--duration", "300",
                        *bus_cli_args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "written: changed" in r.stdout and "FSW_HEALTH.NIS diverges first at step" in r.stdout
    assert gzip.decompress(copy.read_bytes()) == (out / "answers.log").read_bytes()


def test_a_flight_software_without_optional_frames_replays(tmp_path, bus_cli_args):
    """hil_tests/fsw_doubles/icd_minimal.py (written from docs/icd.md alone; EDT_SWITCH_CMD
    only, REASON MODE) through --fsw CMD: every step answered, the missing frames and the
    REASON counted against the golden log, exit 1; without FSW_HEALTH a step does not wait
    for the step timeout (generous bound: 60 steps well under 60 x 2 s)."""
    golden = DATA / "demo_600" / "golden.log.gz"
    minimal = ROOT / "hil_tests" / "fsw_doubles" / "icd_minimal.py"
    rep = replay(golden, "--golden", golden, "--duration", "60", "--fsw",
                 f"{sys.executable} {minimal}", bus_cli_args=bus_cli_args, codes=(1,))
    assert rep["replay"]["answered"] == 60 and rep["replay"]["unanswered"] == 0
    frames = {f["frame"]: f for f in rep["diff"]["frames"]}
    assert frames["FSW_HEALTH"]["missing"] == 60 and frames["EDT_SWITCH_CMD"]["missing"] == 0
    assert "EDT_SWITCH_CMD.REASON" in rep["diff"]["diverged"]
    assert rep["replay"]["incomplete"] == [] and rep["replay"]["feed_wall_s"] < 40


def test_the_c_flight_software_replays_the_demo_golden_log_bit_identical(bus_cli_args):
    """The golden log edt-fsw (Python) wrote, replayed into the C build (firmware_sim/c,
    .build/edt-fsw-c, through --fsw CMD like any other flight software): bit-identical."""
    from hil_tests.fsw_c_build import BINARY, build

    build("fsw-c")
    golden = DATA / "demo_600" / "golden.log.gz"
    rep = replay(golden, "--golden", golden, "--fsw",
                 f"{BINARY} -i {{interface}} -c {{channel}} "
                 f"--key-file {{key_file}}", bus_cli_args=bus_cli_args)
    assert rep["ok"] and rep["identical"] and rep["replay"]["answered"] == 600


def test_refused_frames_are_fed_as_they_were_and_refused_again(tmp_path, bus_cli_args):
    """demo_600 with a forged TAM_SC (BX 40000 nT, the next counter, a valid CRC, no
    PLANT_AUTH) after the genuine one of steps 300..309, on the channel 'refused' (as a golden
    log keeps what the recorder refused): the replayer sends them as they were, never
    authenticated again, so edt-fsw refuses them as it did then and its answers stay
    bit-identical. Authenticated, the forgery would be the step's TAM_SC (the last one):
    measured with the same lines on the channel 'golden' (fed, and so authenticated, as
    accepted frames), the answers diverge from step 300 on (FSW_HEALTH.NIS first)."""
    golden = DATA / "demo_600" / "golden.log.gz"
    codec = Codec()
    lines = gzip.decompress(golden.read_bytes()).decode().splitlines(keepends=True)
    out, k, forged = [], -1, 0
    for line in lines:
        out.append(line)
        t, _chan, frame = line.split()
        fid, data = frame.split("#")
        if fid == "080":
            k += 1
        elif fid == "101" and 299 <= k < 309:          # TAM_SC of step k + 1
            genuine = codec.decode(can.Message(arbitration_id=0x101, data=bytes.fromhex(data),
                                               is_extended_id=False))
            msg = codec.encode("TAM_SC", BX=40000, BY=0, BZ=0, STATUS=0,
                               COUNTER=(genuine.counter + 1) % 16)
            out.append(f"({float(t[1:-1]) + 5e-7:.6f}) refused 101#{bytes(msg.data).hex()}\n")
            forged += 1
    assert forged == 10
    shutil.copyfile(DATA / "demo_600" / "fsw.toml", tmp_path / "fsw.toml")
    edited = tmp_path / "forged.log"
    edited.write_text("".join(out))
    rep = replay(edited, "--golden", golden, "--duration", "320", bus_cli_args=bus_cli_args)
    assert rep["ok"] and rep["identical"] and rep["steps"] == 320
    assert rep["recorded_verdicts"]["refused_inputs_fed"] == 10
