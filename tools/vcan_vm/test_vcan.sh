#!/usr/bin/env bash
# `make test-vcan`: the bus tests (pytest -m bus) on a real SocketCAN vcan0, recorded by candump
# as an independent peer, and the recording decoded with the DBC (pytest -m vm).
#
# Route 1, native: the host kernel can make a vcan (a workstation, a GitHub runner).
# Route 2, micro-VM: a Debian kernel with vcan under QEMU (TCG) via virtme-ng, sharing this
#          root filesystem, so the same venv and checkout run inside. See docs/ci.md.
#
# Environment knobs (docs/ci.md has the full list):
#   EDT_SKIP_VCAN_VM=1     skip the micro-VM route (exit 0, says so); the native route still runs
#   EDT_VCAN_NATIVE=0      never take the native route (force the VM, e.g. to test it)
#   EDT_TEST_CHANNEL       vcan interface name (default vcan0)
#   EDT_VCAN_KERNEL_DIR    an unpacked kernel (boot/vmlinuz-*, lib/modules/*) instead of Debian's
#   EDT_VCAN_CACHE         cache folder (default .cache/vcan-vm)
#   EDT_VCAN_VM_TIMEOUT    seconds before the VM is killed (default 2400)
#   EDT_VCAN_VM_CPUS / EDT_VCAN_VM_MEMORY   guest size (default 2 / 2G)
#
# `test_vcan.sh --prepare` only builds the python images when the micro-VM route will be
# taken (disk-bound, ~1 min; `make test` runs it in the background, niced, during the host
# stages) and exits; no VM, no Debian packages, no kernel fetch (apt's locks stay free for
# the browser stage's chromium install).
set -uo pipefail
PREPARE=0
[ "${1:-}" = --prepare ] && PREPARE=1
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
# shellcheck source=lib.sh
. "$HERE/lib.sh"
PY=$ROOT/.venv/bin/python
CHANNEL=${EDT_TEST_CHANNEL:-vcan0}
CACHE=${EDT_VCAN_CACHE:-$ROOT/.cache/vcan-vm}
STAMP=$(date -u +%Y%m%dT%H%M%SZ)
RUN_DIR=$ROOT/runs/vcan-$STAMP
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
    for f in vcan_setup.log candump.err bus_tests.log recording.log; do
        [ -s "$dir/$f" ] || continue
        echo "---- $f"
        cat "$dir/$f"
    done
    [ -s "$dir/candump.log" ] && echo "---- candump.log: $(wc -l < "$dir/candump.log") frames recorded"
    [ -s "$dir/timings.txt" ] && { echo "---- timings (s)"; cat "$dir/timings.txt"; }
    echo "---- saved in $RUN_DIR"
}

stage_failure() {  # stage_failure DIR: name the failing stage from the run's rc and stage files
    local rc stage
    rc=$(cat "$1/rc" 2>/dev/null || echo missing); stage=$(cat "$1/stage" 2>/dev/null || echo none)
    case "$rc" in
        0) return 0 ;;
        10) log "error: vcan setup: modprobe vcan / ip link add $CHANNEL failed (vcan_setup.log)" ;;
        11) log "error: vcan candump: candump could not record $CHANNEL (candump.err)" ;;
        20) if [ "$(cat "$1/bus_tests.rc")" = 124 ]; then
                log "error: vcan tests: bus tests stopped at the guest's limit of ${EDT_VCAN_VM_TIMEOUT:-2400} - 240 s (bus_tests.log; raise EDT_VCAN_VM_TIMEOUT)"
            else
                log "error: vcan tests: bus tests failed on $CHANNEL (bus_tests.log, rc $(cat "$1/bus_tests.rc"))"
            fi ;;
        30) log "error: vcan tests: the candump recording check failed (recording.log, rc $(cat "$1/recording.rc"))" ;;
        *) log "error: vcan tests: the run stopped in stage '$stage' without an exit code" ;;
    esac
    return 1
}

if [ "$PREPARE" = 1 ]; then
    if [ "${EDT_VCAN_NATIVE:-1}" != 0 ] && ip -details link show "$CHANNEL" 2>/dev/null | grep -q vcan; then
        echo "-- vcan prepare: $CHANNEL exists (native route); nothing to prepare"; exit 0
    fi
    [ "${EDT_SKIP_VCAN_VM:-0}" = 1 ] && { echo "-- vcan prepare: EDT_SKIP_VCAN_VM=1"; exit 0; }
    if [ "${EDT_VCAN_NATIVE:-1}" != 0 ] && as_root ip link add dev "$CHANNEL" type vcan 2>/dev/null; then
        echo "-- vcan prepare: the host makes a vcan (native route); nothing to prepare"; exit 0
    fi
    find_cmd mke2fs >/dev/null || { echo "-- vcan prepare: no mke2fs yet; the run builds the images"; exit 0; }
    t=$(date +%s.%N)
    low=(nice -n 10); command -v ionice >/dev/null && low+=(ionice -c 3)
    "${low[@]}" bash "$HERE/pyimage.sh" "$CACHE/img" > /dev/null || exit 1
    echo "-- vcan prepare: python images ready in $(secs "$t") s"
    exit 0
fi

if native_vcan; then
    echo "== vcan: native ($CHANNEL on host kernel $(uname -r))"
    ensure_debs candump:can-utils || exit 1
    mkdir -p "$RUN_DIR"
    bash "$HERE/bus_run.sh" "$RUN_DIR"
    report_run "$RUN_DIR"
    echo "== vcan: native run took $(secs "$t0") s"
    stage_failure "$RUN_DIR" || exit 1
    exit 0
fi

# ---- micro-VM route ------------------------------------------------------------------------
if [ "${EDT_SKIP_VCAN_VM:-0}" = 1 ]; then
    echo "== vcan: micro-VM SKIPPED because EDT_SKIP_VCAN_VM=1 ($native_why);"
    echo "   the bus tests ran over udp_host only, not over real SocketCAN"
    exit 0
fi
echo "== vcan: no native vcan: $native_why; taking the micro-VM route"

ensure_debs qemu-system-x86_64:qemu-system-x86 depmod:kmod /bin/busybox:busybox-static \
            candump:can-utils ip:iproute2 mke2fs:e2fsprogs || exit 1
# virtme-ng's initramfs needs a *static* busybox; a dynamic one at /bin/busybox does not do.
if ! dpkg-query -W -f='${Status}' busybox-static 2>/dev/null | grep -q 'ok installed'; then
    apt_update_once && as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
        busybox-static >&2 || { log "error: vcan apt: apt-get install busybox-static failed"; exit 1; }
fi
VNG=$ROOT/.venv/bin/vng
[ -x "$VNG" ] || { log "error: vcan VM boot: $VNG missing; 'make venv' installs virtme-ng ('.[test]')"; exit 1; }

# One VM at a time per cache: two would halve each other's CPU on a small machine, and the
# kernel unpack must not race. A second run waits (and says so) instead of failing.
mkdir -p "$CACHE"
exec 9> "$CACHE/vm.lock"
if ! flock -n 9; then
    echo "-- another vcan VM run holds $CACHE/vm.lock; waiting up to ${EDT_VCAN_LOCK_WAIT:-1800} s"
    flock -w "${EDT_VCAN_LOCK_WAIT:-1800}" 9 \
        || { log "error: vcan VM boot: $CACHE/vm.lock still held after ${EDT_VCAN_LOCK_WAIT:-1800} s (another make test-vcan?)"; exit 1; }
fi

if [ -n "${EDT_VCAN_KERNEL_DIR:-}" ]; then
    KDIR=$EDT_VCAN_KERNEL_DIR
    kernel_usable "$KDIR" || { log "error: vcan kernel fetch: EDT_VCAN_KERNEL_DIR=$KDIR has no boot/vmlinuz-* with vcan.ko and can-raw.ko"; exit 1; }
else
    t=$(date +%s.%N)
    KDIR=$(fetch_kernel "$CACHE") || exit 1
    echo "-- kernel ready in $(secs "$t") s: $KDIR"
fi
VMLINUZ=$(ls "$KDIR"/boot/vmlinuz-* | sort -V | tail -1)
KVER=${VMLINUZ##*/vmlinuz-}
echo "== vcan: micro-VM (kernel $KVER, TCG)"

# One writable folder is shared into the guest: out-<run>/ (this run's results, copied to
# runs/ and removed afterwards) and the guest's numba cache (kept between runs, so only the
# first run compiles under TCG).
RW=$CACHE/rw
OUT=$RW/out-$STAMP-$$
rm -rf "$OUT"; mkdir -p "$OUT" "$RW/numba" "$RUN_DIR"
GUEST_OUT=$OUT
# Even when interrupted: keep what the guest wrote in runs/, leave no out-* behind.
trap 'cp -r "$GUEST_OUT"/. "$RUN_DIR"/ 2>/dev/null; rm -rf "$GUEST_OUT"' EXIT
# The guest never writes bytecode (read-only checkout): compile the project's modules here
# once, or every Python process in the guest compiles them again under TCG.
"$PY" -m compileall -q bench firmware_sim protocols telemetry jitcache hil_tests tools/vcan_vm > /dev/null \
    || echo "warning: vcan: compileall failed; the guest compiles the project's modules itself"
# The python images (disk-bound mke2fs, ~1 min when the venv changed) are built while the
# numba pre-warm (CPU-bound) runs.
t_img=$(date +%s.%N)
bash "$HERE/pyimage.sh" "$CACHE/img" > "$OUT.pyimage" &
pyimage_pid=$!
t=$(date +%s.%N)
bash "$HERE/prewarm.sh" "$RW/numba"
prewarm_s=$(secs "$t")
echo "-- host numba pre-warm took $prewarm_s s"
disks=()
if wait "$pyimage_pid" && read -r venv_img stdlib_img py_stdlib < "$OUT.pyimage"; then
    disks=(--disk "$venv_img" --disk "$stdlib_img")
    echo "-- python images ready $(secs "$t_img") s after they were started"
else
    py_stdlib=""
    echo "warning: vcan: no python images; the guest reads python over 9p (slower)"
fi
rm -f "$OUT.pyimage"
vm_timeout=${EDT_VCAN_VM_TIMEOUT:-2400}
inner="echo \$(date +%s.%N) \$(cut -d' ' -f1 /proc/uptime) > $OUT/started; EDT_IN_VM=1 EDT_VM_PY_STDLIB=$py_stdlib ${EDT_VCAN_TEST_PATHS:+EDT_VCAN_TEST_PATHS=\"$EDT_VCAN_TEST_PATHS\"} ${EDT_VCAN_PROFILE:+EDT_VCAN_PROFILE=$EDT_VCAN_PROFILE} EDT_VCAN_TESTS_TIMEOUT=$((vm_timeout - 240)) NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$RW/numba bash $HERE/bus_run.sh $OUT --setup-vcan"
t_vm=$(date +%s.%N)
PATH="$ROOT/.venv/bin:$PATH" timeout -k 10 "$vm_timeout" "$VNG" --run "$VMLINUZ" --disable-kvm \
    --memory "${EDT_VCAN_VM_MEMORY:-2G}" --cpus "${EDT_VCAN_VM_CPUS:-2}" --verbose \
    --rwdir "$RW" "${disks[@]}" --exec "$inner" < /dev/null > "$RUN_DIR/vng.log" 2>&1
vng_rc=$?
vm_s=$(secs "$t_vm")
cp -r "$GUEST_OUT"/. "$RUN_DIR"/ 2>/dev/null
OUT=$RUN_DIR

if [ ! -s "$OUT/started" ]; then
    echo "---- last lines of vng.log (full log: $RUN_DIR/vng.log)"; tail -40 "$RUN_DIR/vng.log"
    [ "$vng_rc" = 124 ] && log "error: vcan VM boot: the VM did not start the tests within ${EDT_VCAN_VM_TIMEOUT:-2400} s (killed)" \
        || log "error: vcan VM boot: the VM never ran the test command (vng exit $vng_rc; see vng.log)"
    exit 1
fi
read -r started_s uptime_s < "$OUT/started"
boot_s=$(awk -v a="$t_vm" -v b="$started_s" 'BEGIN {printf "%.1f", b - a}')
report_run "$RUN_DIR"
echo "== vcan: micro-VM (kernel $KVER, TCG): host pre-warm ${prewarm_s} s, VM boot to test command ${boot_s} s (guest uptime ${uptime_s} s), VM total ${vm_s} s, make test-vcan $(secs "$t0") s"
if [ "$vng_rc" = 124 ]; then
    log "error: vcan tests: the VM was killed after ${EDT_VCAN_VM_TIMEOUT:-2400} s in stage '$(cat "$OUT/stage" 2>/dev/null)'"
    exit 1
fi
stage_failure "$OUT" || exit 1
exit 0
