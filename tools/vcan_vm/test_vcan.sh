#!/usr/bin/env bash
# `make test-vcan`: the bus tests (pytest -m bus) on a real SocketCAN vcan0, recorded by candump
# as an independent peer, and the recording decoded with the DBC (pytest -m vm).
#
# Route 1, native: the host kernel can make a vcan (a workstation, a GitHub runner).
# Route 2, User-Mode Linux: Debian's user-mode-linux kernel (linux.uml, an ordinary process,
#          with vcan.ko and the CAN core) boots with the host's root over hostfs, so the same
#          checkout and venv run inside at native compute speed. See docs/ci.md.
#
# Usage: test_vcan.sh            run the stage
#        test_vcan.sh --install  only install what the stage needs (make test-install)
#
# Environment knobs (docs/ci.md has the full list):
#   EDT_SKIP_VCAN_VM=1     skip the UML route (exit 0, says so); the native route still runs
#   EDT_VCAN_NATIVE=0      never take the native route (force UML, e.g. to test it)
#   EDT_TEST_CHANNEL       vcan interface name (default vcan0)
#   EDT_VCAN_GUESTS        UML guests side by side, each a shard of the modules (default 2)
#   EDT_VCAN_TEST_PATHS    test paths of the bus run, in one guest (default: the SocketCAN set
#                          VCAN_DEFAULT_MODULES below, in EDT_VCAN_GUESTS shards)
#   EDT_VCAN_ALL=1         every bus module instead of the default set (-m "bus and not browser")
#   EDT_VCAN_VM_TIMEOUT    seconds before the guest is killed (default 1800)
#   EDT_VCAN_VM_MEMORY     guest memory (default 2G)
set -uo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
# shellcheck source=lib.sh
. "$HERE/lib.sh"
PY=$ROOT/.venv/bin/python
CHANNEL=${EDT_TEST_CHANNEL:-vcan0}
RUN_DIR=$ROOT/runs/vcan-$(date -u +%Y%m%dT%H%M%SZ)
t0=$(date +%s.%N)
secs() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN {printf "%.1f", b - a}'; }

[ -x "$PY" ] || { log "error: vcan: $PY missing; run 'make venv' first"; exit 2; }

# ---- native route --------------------------------------------------------------------------
native_why=""
native_vcan() {
    [ "${EDT_VCAN_NATIVE:-1}" = 0 ] && { native_why="EDT_VCAN_NATIVE=0"; return 1; }
    if ip -details link show "$CHANNEL" 2>/dev/null | grep -q vcan; then :
    elif as_root ip link add dev "$CHANNEL" type vcan 2>/dev/null; then :
    elif modprobe=$(find_cmd modprobe) && as_root "$modprobe" vcan 2>/dev/null \
         && as_root ip link add dev "$CHANNEL" type vcan 2>/dev/null; then :
    else
        native_why="host kernel $(uname -r) cannot make a vcan ('ip link add dev $CHANNEL type vcan' and 'modprobe vcan' failed)"
        return 1
    fi
    as_root ip link set up "$CHANNEL" || { native_why="could not bring $CHANNEL up"; return 1; }
}

report_run() {  # report_run DIR: print the logs the bus run left in DIR
    local dir=$1 f
    for f in vcan_setup.log calibration.log candump.err bus_tests.log recording.log; do
        [ -s "$dir/$f" ] || continue
        echo "---- $f"
        cat "$dir/$f"
    done
    [ -s "$dir/candump.log" ] && echo "---- candump.log: $(wc -l < "$dir/candump.log") frames recorded"
    [ -s "$dir/timings.txt" ] && { echo "---- timings (s)"; cat "$dir/timings.txt"; }
    echo "---- saved in $dir"
}

stage_failure() {  # stage_failure DIR: name the failing stage from the run's rc and stage files
    local rc stage
    rc=$(cat "$1/rc" 2>/dev/null || echo missing); stage=$(cat "$1/stage" 2>/dev/null || echo none)
    case "$rc" in
        0) return 0 ;;
        10) log "error: vcan setup: insmod of the CAN modules / ip link add $CHANNEL failed (vcan_setup.log)" ;;
        11) log "error: vcan candump: candump could not record $CHANNEL (candump.err)" ;;
        12) log "error: vcan calibrate: the guest's wall-clock probe failed (calibration.log)" ;;
        20) if [ "$(cat "$1/bus_tests.rc")" = 124 ]; then
                log "error: vcan tests: bus tests stopped at the guest's limit (bus_tests.log; raise EDT_VCAN_VM_TIMEOUT)"
            else
                log "error: vcan tests: bus tests failed on $CHANNEL (bus_tests.log, rc $(cat "$1/bus_tests.rc"))"
            fi ;;
        30) log "error: vcan tests: the candump recording check failed (recording.log, rc $(cat "$1/recording.rc"))" ;;
        *) log "error: vcan tests: the run stopped in stage '$stage' without an exit code (uml.log)" ;;
    esac
    return 1
}

# The Debian packages of the test stages: stress-ng (the load tests' CPU hog, in every bus
# stage), can-utils (candump), and for the User-Mode Linux route its kernel and modules.
HOST_DEBS=(candump:can-utils stress-ng:stress-ng)
UML_DEBS=(linux.uml:user-mode-linux insmod:kmod ip:iproute2)
# The packages with numba kernels and what they import (floor_mtimes in lib.sh: why).
FLOOR_DIRS=("$ROOT/bench" "$ROOT/firmware_sim" "$ROOT/protocols" "$ROOT/telemetry" "$ROOT/jitcache")
if [ "${1:-}" = --install ]; then
    if native_vcan || [ "${EDT_SKIP_VCAN_VM:-0}" = 1 ]; then ensure_debs "${HOST_DEBS[@]}"
    else ensure_debs "${HOST_DEBS[@]}" "${UML_DEBS[@]}" && floor_mtimes "${FLOOR_DIRS[@]}"; fi
    exit $?
fi

if native_vcan; then
    echo "== vcan: native ($CHANNEL on host kernel $(uname -r))"
    ensure_debs "${HOST_DEBS[@]}" || exit 1
    mkdir -p "$RUN_DIR"
    bash "$HERE/bus_run.sh" "$RUN_DIR"
    report_run "$RUN_DIR"
    echo "== vcan: native run took $(secs "$t0") s"
    stage_failure "$RUN_DIR" || exit 1
    exit 0
fi

# ---- User-Mode Linux route -----------------------------------------------------------------
if [ "${EDT_SKIP_VCAN_VM:-0}" = 1 ]; then
    echo "== vcan: User-Mode Linux SKIPPED because EDT_SKIP_VCAN_VM=1 ($native_why);"
    echo "   the bus tests ran over udp_host only, not over real SocketCAN"
    exit 0
fi
echo "== vcan: no native vcan: $native_why; taking the User-Mode Linux route"
ensure_debs "${HOST_DEBS[@]}" "${UML_DEBS[@]}" || exit 1
UML=$(find_cmd linux.uml)
MODS=$(ls -d /usr/lib/uml/modules/*/ 2>/dev/null | sort -V | tail -1)
MODS=${MODS%/}
[ -n "$MODS" ] && [ -f "$MODS/kernel/drivers/net/can/vcan.ko" ] \
    || { log "error: vcan uml: no vcan.ko under /usr/lib/uml/modules/<version>/kernel/drivers/net/can/ (package user-mode-linux)"; exit 1; }
mkdir -p "$RUN_DIR"
floor_mtimes "${FLOOR_DIRS[@]}" || { log "error: vcan uml: could not set the sources' mtimes to whole seconds"; exit 1; }

# The host's own figures, just before the boot, on udp_host in a namespace of its own: the
# guest measures the same on vcan0 and the ratios become the tests' budgets.
t=$(date +%s.%N)
group="239.255.$((RANDOM % 256)).$((RANDOM % 254 + 1))"
bash "$ROOT/tools/netns_run.sh" "$PY" "$HERE/calibrate.py" probe -i udp_host -c "$group" \
        --bus-kwargs "port=$((40000 + RANDOM % 20000))" > "$RUN_DIR/calibration.host.out" \
        2> "$RUN_DIR/calibration.log" \
    || { cat "$RUN_DIR/calibration.log" >&2; log "error: vcan calibrate: the host's wall-clock probe failed"; exit 1; }
grep '^{' "$RUN_DIR/calibration.host.out" > "$RUN_DIR/calibration.host.json"
echo "-- host calibration ($(secs "$t") s): $(cat "$RUN_DIR/calibration.host.json")"

# The bus test modules in EDT_VCAN_GUESTS shards, one guest each (shards.py: why and how).
DURATIONS=$ROOT/.cache/vcan-vm/durations.json
VCAN_DEFAULT_MODULES="hil_tests/test_vcan_smoke.py hil_tests/test_fsw_process.py hil_tests/test_fsw_c_loop.py hil_tests/test_verdict_runs.py hil_tests/test_faults_frames.py hil_tests/test_fsw_restart.py hil_tests/test_stream_two_process.py"
if [ -n "${EDT_VCAN_TEST_PATHS:-}" ]; then
    shards=("$EDT_VCAN_TEST_PATHS")
else
    # Default: the modules that exercise what only a real SocketCAN shows (the raw socket and
    # its drop counter, both flight softwares' SocketCAN backends, candump as a peer, frame
    # faults on the wire); EDT_VCAN_ALL=1: every bus module (over an hour of guest time on
    # 2 cores: docs/ci.md).
    only=""
    [ "${EDT_VCAN_ALL:-0}" = 1 ] || only="$VCAN_DEFAULT_MODULES"
    mapfile -t shards < <("$PY" "$HERE/shards.py" plan "${EDT_VCAN_GUESTS:-2}" --durations "$DURATIONS" --only "$only")
    [ ${#shards[@]} -gt 0 ] || { log "error: vcan uml: no shard of bus tests (tools/vcan_vm/shards.py plan)"; exit 1; }
fi

# boot_guest N PATHS: guest N runs bus_run.sh on PATHS with its own vcan0, into RUN_DIR/guest-N.
# Its PID 1 is init.sh there: this run's environment, then uml_init.sh. Only what the tests
# need crosses (the guest's PID 1 starts with an empty environment).
vm_timeout=${EDT_VCAN_VM_TIMEOUT:-1800}
boot_guest() {
    local out=$RUN_DIR/guest-$1 v
    mkdir -p "$out"
    {
        echo '#!/bin/bash'
        for v in HOME LANG PYTHONUNBUFFERED $(compgen -e | grep -E '^(NUMBA_|EDT_)'); do
            [ -n "${!v+x}" ] && printf 'export %s=%q\n' "$v" "${!v}"
        done
        printf 'export EDT_TEST_CHANNEL=%q EDT_HOST_CALIBRATION=%q EDT_VCAN_TESTS_TIMEOUT=%q\n' \
            "$CHANNEL" "$RUN_DIR/calibration.host.json" "$((vm_timeout - 120))"
        printf 'export EDT_VCAN_TEST_PATHS=%q\n' "$2"
        # the host's socket buffer limits, for the guest kernel (uml_init.sh)
        printf 'export EDT_GUEST_RMEM_MAX=%q EDT_GUEST_WMEM_MAX=%q\n' \
            "$(cat /proc/sys/net/core/rmem_max)" "$(cat /proc/sys/net/core/wmem_max)"
        printf 'exec /bin/bash %q %q %q\n' "$HERE/uml_init.sh" "$out" "$MODS"
    } > "$out/init.sh"
    chmod +x "$out/init.sh"
    echo "$2" > "$out/paths"
    date +%s.%N > "$out/booted"
    # The guest's memory is a sparse file (only what it touches is used).
    timeout -k 10 "$vm_timeout" "$UML" mem="${EDT_VCAN_VM_MEMORY:-2G}" root=/dev/root \
        rootfstype=hostfs rootflags=/ rw init="$out/init.sh" con0=fd:0,fd:1 con=null \
        < /dev/null > "$out/uml.log" 2>&1
    echo $? > "$out/uml.rc"
    # The host CPU the guest used (its kernel and every guest process are children of this
    # shell): user and system seconds, what the guest needs on a machine with no other load.
    times > "$out/cpu.times"   # (not in a pipe: a subshell has no children)
    tail -1 "$out/cpu.times" > "$out/cpu.txt"
}

echo "== vcan: User-Mode Linux ($UML, modules ${MODS##*/}), ${#shards[@]} guest(s)"
t_vm=$(date +%s.%N)
pids=()
for i in "${!shards[@]}"; do
    echo "-- guest $i: ${shards[$i]}"
    boot_guest "$i" "${shards[$i]}" &
    pids+=($!)
done
wait "${pids[@]}"
vm_s=$(secs "$t_vm")

# Every guest's logs, then one verdict for the stage.
rc=0
for i in "${!shards[@]}"; do
    out=$RUN_DIR/guest-$i
    echo "==== guest $i (${shards[$i]})"
    if [ ! -s "$out/started" ]; then
        echo "---- last lines of uml.log"; tail -30 "$out/uml.log"
        log "error: vcan uml boot: guest $i never ran its init (linux.uml exit $(cat "$out/uml.rc"); $out/uml.log)"
        rc=1; continue
    fi
    report_run "$out"
    read -r started_s _ < "$out/started"
    echo "-- guest $i: boot to init $(awk -v a="$(cat "$out/booted")" -v b="$started_s" 'BEGIN {printf "%.1f", b - a}') s; host CPU used (user, system): $(cat "$out/cpu.txt" 2>/dev/null)"
    if [ "$(cat "$out/uml.rc")" = 124 ]; then
        log "error: vcan tests: guest $i was killed after $vm_timeout s in stage '$(cat "$out/stage" 2>/dev/null)'"
        rc=1; continue
    fi
    stage_failure "$out" || rc=1
done
"$PY" "$HERE/shards.py" record "$DURATIONS" "$RUN_DIR"/guest-*/windows.json 2>/dev/null || true
# Every guest's tests by outcome (candump_windows.py writes each test's outcome with its
# window, so a guest stopped at its time limit still says what ran).
summary=$("$PY" - "$RUN_DIR"/guest-*/windows.json <<'PY'
import collections, json, sys
count = collections.Counter()
for path in sys.argv[1:]:
    try:
        count.update(w.get("outcome", "unknown") for w in json.load(open(path)))
    except (OSError, ValueError):
        pass
print(", ".join(f"{n} {k}" for k, n in sorted(count.items())) or "none")
PY
)
echo "== vcan: User-Mode Linux: ${#shards[@]} guest(s), bus tests on vcan0: ${summary:-none}; guests ${vm_s} s, make test-vcan $(secs "$t0") s"
exit $rc
