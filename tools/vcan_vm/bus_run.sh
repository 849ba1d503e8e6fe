#!/usr/bin/env bash
# The bus tests on a real SocketCAN vcan0, with candump recording it as an independent peer.
#
# Usage: bus_run.sh OUT_DIR
#
# Runs the same way natively (a host with vcan0 up) and inside the User-Mode Linux guest
# (from uml_init.sh, vcan0 made there). Everything it writes goes to OUT_DIR:
#   stage             the stage reached last (calibrate, candump, bus-tests, recording, done)
#   calibration.json  the guest/host wall-clock ratios (calibrate.py), when
#                     EDT_HOST_CALIBRATION names the host's probe (the UML route)
#   bus_tests.rc/.log  `pytest -m bus` on vcan0
#   recording.rc/.log  `pytest -m vm` (the candump recording check)
#   candump.log       `candump -L vcan0` for the whole bus-test run
#   windows.json      wall-clock window of every bus test (to split the recording by test)
#   timings.txt       seconds per stage, as measured here
#   rc                0 when every stage passed, else the first failing stage's code
set -uo pipefail
OUT=${1:?usage: bus_run.sh OUT_DIR}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
PY=$ROOT/.venv/bin/python
CHANNEL=${EDT_TEST_CHANNEL:-vcan0}
mkdir -p "$OUT"
: > "$OUT/timings.txt"
now() { date +%s.%N; }
stage() { echo "$1" > "$OUT/stage"; }
finish() { echo "$1" > "$OUT/rc"; [ -n "${SCRATCH:-}" ] && rm -rf "$SCRATCH"; sync; exit "$1"; }
t_start=$(now)
lap() { echo "$1 $(awk -v a="$2" -v b="$(now)" 'BEGIN {printf "%.1f", b - a}')" >> "$OUT/timings.txt"; }

ip -details link show "$CHANNEL" >> "$OUT/vcan_setup.log" 2>&1 || finish 10
grep -q vcan "$OUT/vcan_setup.log" || { echo "$CHANNEL is not a vcan device" >> "$OUT/vcan_setup.log"; finish 10; }

# Scratch (pytest's capture files, candump's log while it records) on local disk, or the
# guest's tmpfs; what should outlive the run (run folders, pytest's tmp_path with the HIL
# runs' logs) goes to OUT.
SCRATCH=$(mktemp -d "/tmp/edt-vcan.XXXXXX")
export TMPDIR="$SCRATCH" EDT_RUNS_DIR="$OUT/runs" MPLCONFIGDIR="$SCRATCH/mpl"
export HYPOTHESIS_STORAGE_DIRECTORY="$SCRATCH/hypothesis"
mkdir -p "$EDT_RUNS_DIR" "$MPLCONFIGDIR"
export EDT_TEST_BUS=socketcan EDT_TEST_CHANNEL="$CHANNEL"
export EDT_CANDUMP_WINDOWS="$OUT/windows.json"
# The window plugin lives beside this script; pytest loads it with -p.
export PYTHONPATH="$ROOT/tools/vcan_vm${PYTHONPATH:+:$PYTHONPATH}"
cd "$ROOT"

if [ -n "${EDT_HOST_CALIBRATION:-}" ]; then
    # The guest's own figures on vcan0 against the host's (taken just before the boot):
    # the ratios become the tests' wall-clock budgets (hil_tests/wallclock.py).
    stage calibrate
    t=$(now)
    "$PY" tools/vcan_vm/calibrate.py probe -i socketcan -c "$CHANNEL" > "$OUT/calibration.guest.json" \
        2> "$OUT/calibration.log" \
        && "$PY" tools/vcan_vm/calibrate.py ratio "$EDT_HOST_CALIBRATION" "$OUT/calibration.guest.json" \
               "$OUT/calibration.json" >> "$OUT/calibration.log" 2>&1 || finish 12
    export EDT_WALL_CALIBRATION="$OUT/calibration.json"
    lap calibrate_s "$t"
fi

stage candump
command -v candump >/dev/null || { echo "candump not found (Debian package can-utils)" > "$OUT/candump.err"; finish 11; }
# -D: candump keeps recording when the fault test bus_down takes vcan0 down and up (by
# default it exits then).
# -r: an 8 MiB receive buffer (the default, ~200 kB, overflowed when a loaded guest descheduled
# candump during a 60x run: counters with gaps of one in its log).
candump -L -D -r 8388608 "$CHANNEL" > "$SCRATCH/candump.log" 2> "$OUT/candump.err" &
candump_pid=$!
sleep 0.5
kill -0 "$candump_pid" 2>/dev/null || finish 11

# Every module with bus tests: the marker decides (-m bus), so a new module's bus tests run
# here without more work. EDT_VCAN_TEST_PATHS narrows it (e.g. to one module while editing).
read -r -a paths <<< "${EDT_VCAN_TEST_PATHS:-hil_tests}"

stage bus-tests
t=$(now)
# A limit below test_vcan.sh's own, so a hung test still leaves the logs and the recording.
timeout -k 10 "${EDT_VCAN_TESTS_TIMEOUT:-100000}" \
"$PY" -m pytest -q -p no:cacheprovider -p candump_windows --basetemp="$OUT/pytest-tmp" \
    --durations=15 ${EDT_VCAN_PYTEST_ARGS:-} -m "bus and not browser" "${paths[@]}" \
    > "$OUT/bus_tests.log" 2>&1
bus_rc=$?
echo "$bus_rc" > "$OUT/bus_tests.rc"
lap bus_tests_s "$t"
sleep 0.3  # let candump write the last frames before it stops
kill -INT "$candump_pid" 2>/dev/null; wait "$candump_pid" 2>/dev/null
cp "$SCRATCH/candump.log" "$OUT/candump.log"

stage recording
t=$(now)
EDT_CANDUMP_LOG="$OUT/candump.log" "$PY" -m pytest -q -s -p no:cacheprovider -m vm \
    hil_tests/test_vcan_recording.py \
    > "$OUT/recording.log" 2>&1
rec_rc=$?
echo "$rec_rc" > "$OUT/recording.rc"
lap recording_s "$t"
lap total_s "$t_start"
stage done
[ "$bus_rc" = 0 ] || finish 20
[ "$rec_rc" = 0 ] || finish 30
finish 0
