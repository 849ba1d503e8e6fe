#!/usr/bin/env bash
# The bus tests on a real SocketCAN vcan0, with candump recording it as an independent peer.
#
# Usage: bus_run.sh OUT_DIR [--setup-vcan]
#
# Runs the same way natively (host with vcan) and inside the micro-VM (as its --exec command).
# Everything it writes goes to OUT_DIR, because inside the VM the checkout may be read-only
# and vng may lose stdout:
#   stage             the stage reached last (vcan-setup, candump, bus-tests, recording, done)
#   bus_tests.rc/.log  `pytest -m bus` on vcan0
#   recording.rc/.log  `pytest -m vm` (the candump recording check)
#   candump.log       `candump -L vcan0` for the whole bus-test run
#   windows.json      wall-clock window of every bus test (to split the recording by test)
#   timings.txt       seconds per stage, as measured here
#   rc                0 when every stage passed, else the first failing stage's code
set -uo pipefail
OUT=${1:?usage: bus_run.sh OUT_DIR [--setup-vcan]}
SETUP=${2:-}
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

if [ "$SETUP" = --setup-vcan ]; then
    # Guest only. Everything taken from /lib/modules (vcan, CAN raw sockets, virtio-blk, ext4)
    # is loaded first, before anything is mounted over the host's tree: the kernel modules
    # virtme-ng serves at /lib/modules must still be visible (with merged /usr, /lib is
    # usr/lib; an image once mounted over /usr hid them and modprobe vcan failed).
    case ":$PATH:" in *:/usr/sbin:*) ;; *) PATH="$PATH:/usr/sbin:/sbin" ;; esac
    stage vcan-setup
    t=$(now)
    { modprobe vcan && modprobe can_raw \
        && { ip link show "$CHANNEL" >/dev/null 2>&1 || ip link add dev "$CHANNEL" type vcan; } \
        && ip link set up "$CHANNEL"; } > "$OUT/vcan_setup.log" 2>&1 || finish 10
    lap vcan_setup_s "$t"
fi

if [ "$SETUP" = --setup-vcan ] && [ -n "${EDT_VM_PY_STDLIB:-}" ]; then
    # Guest only: the venv and the base Python's standard library from the block images of
    # pyimage.sh (vda, vdb in --disk order), mounted over the same paths. Not fatal: without
    # them 9p serves the files.
    stage py-images
    t=$(now)
    if { modprobe virtio_blk; modprobe ext4; } > "$OUT/py_images.log" 2>&1 \
        && for i in 1 2 3 4 5 6 7 8 9 10; do [ -b /dev/vdb ] && break; sleep 0.5; done \
        && mkdir -p /tmp/edt-img/venv /tmp/edt-img/stdlib \
        && mount -o ro /dev/vda /tmp/edt-img/venv && mount -o ro /dev/vdb /tmp/edt-img/stdlib \
        && [ -f /tmp/edt-img/stdlib/os.py ] && [ -x /tmp/edt-img/venv/bin/python ] \
        && mount --bind /tmp/edt-img/venv "$ROOT/.venv" \
        && mount --bind /tmp/edt-img/stdlib "$EDT_VM_PY_STDLIB" >> "$OUT/py_images.log" 2>&1; then
        echo "venv and $EDT_VM_PY_STDLIB from block images" >> "$OUT/py_images.log"
    else
        echo "block images not mounted; python runs from 9p (slower)" >> "$OUT/py_images.log"
    fi
    lap py_images_s "$t"
fi
ip -details link show "$CHANNEL" >> "$OUT/vcan_setup.log" 2>&1 || finish 10
grep -q vcan "$OUT/vcan_setup.log" || { echo "$CHANNEL is not a vcan device" >> "$OUT/vcan_setup.log"; finish 10; }

# Nothing of the run may need the checkout to be writable (9p snapshot in the VM):
# bytecode is read but not written, pytest's cache is off, the rest points elsewhere.
# TMPDIR must NOT be on the 9p share: pytest's capture files are unlinked-while-open temp
# files, and 9p fails ftruncate on those (FileNotFoundError at every test's setup). In the
# guest /tmp is a tmpfs overlay; what should outlive the VM (run folders, pytest's tmp_path
# with the HIL runs' logs) goes to OUT.
SCRATCH=$(mktemp -d "/tmp/edt-vcan.XXXXXX")
export PYTHONDONTWRITEBYTECODE=1
export TMPDIR="$SCRATCH" EDT_RUNS_DIR="$OUT/runs" MPLCONFIGDIR="$SCRATCH/mpl"
export HYPOTHESIS_STORAGE_DIRECTORY="$SCRATCH/hypothesis"
export XDG_CACHE_HOME="$SCRATCH/xdg-cache"
# NUMBA_CACHE_DIR: the VM route passes the pre-warmed cache (jitcache keys a subdirectory of it
# by the sources, the same in host and guest); natively the Makefile's or jitcache's default.
mkdir -p "$EDT_RUNS_DIR" "$MPLCONFIGDIR"
export EDT_TEST_BUS=socketcan EDT_TEST_CHANNEL="$CHANNEL"
export EDT_CANDUMP_WINDOWS="$OUT/windows.json"
# The window plugin lives beside this script; pytest loads it with -p.
export PYTHONPATH="$ROOT/tools/vcan_vm${PYTHONPATH:+:$PYTHONPATH}"
cd "$ROOT"

if [ "${EDT_VCAN_PROFILE:-0}" = 1 ]; then
    # Where Python's start-up time goes here, instead of the tests (startup_profile.sh).
    stage profile
    t=$(now)
    bash "$ROOT/tools/vcan_vm/startup_profile.sh" "$OUT"
    lap profile_s "$t"
    lap total_s "$t_start"
    stage done
    finish 0
fi

stage candump
command -v candump >/dev/null || { echo "candump not found (Debian package can-utils)" > "$OUT/candump.err"; finish 11; }
# candump writes to local scratch (fully buffered stdio, no 9p round trip per line) and the
# file is copied to OUT once candump has stopped and flushed. -D: it keeps recording when the
# fault test bus_down takes vcan0 down and up (by default candump exits then).
candump -L -D "$CHANNEL" > "$SCRATCH/candump.log" 2> "$OUT/candump.err" &
candump_pid=$!
sleep 0.5
kill -0 "$candump_pid" 2>/dev/null || finish 11

# Collect only the modules that carry bus tests: under TCG every import costs seconds, and
# collecting all of hil_tests imports the whole bench. EDT_VCAN_TEST_PATHS overrides.
# Hypothesis' pytest plugin is not loaded here (no bus test uses it; 4 s of every pytest
# start-up under TCG).
if [ -n "${EDT_VCAN_TEST_PATHS:-}" ]; then
    read -r -a paths <<< "$EDT_VCAN_TEST_PATHS"
else
    mapfile -t paths < <(grep -l -E 'pytest\.mark\.bus|mark\.bus\b' hil_tests/test_*.py)
    [ ${#paths[@]} -gt 0 ] || paths=(hil_tests)
fi
echo "${paths[*]}" > "$OUT/bus_test_paths.txt"

stage bus-tests
t=$(now)
# A guest-side limit below the VM's own timeout, so a hung test still leaves the logs and the
# recording (the VM being killed would lose both).
timeout -k 10 "${EDT_VCAN_TESTS_TIMEOUT:-100000}" \
"$PY" -m pytest -q -p no:cacheprovider -p no:hypothesispytest -p candump_windows --basetemp="$OUT/pytest-tmp" \
    -m bus "${paths[@]}" \
    > "$OUT/bus_tests.log" 2>&1
bus_rc=$?
echo "$bus_rc" > "$OUT/bus_tests.rc"
lap bus_tests_s "$t"
sleep 0.3  # let candump write the last frames before it stops
kill -INT "$candump_pid" 2>/dev/null; wait "$candump_pid" 2>/dev/null
cp "$SCRATCH/candump.log" "$OUT/candump.log"

stage recording
t=$(now)
EDT_CANDUMP_LOG="$OUT/candump.log" "$PY" -m pytest -q -s -p no:cacheprovider -p no:hypothesispytest -m vm \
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
