#!/usr/bin/env bash
# Pre-compile the bench's numba code on the host into the cache the micro-VM reads.
#
# Usage: prewarm.sh NUMBA_CACHE_DIR
#
# Under TCG the guest compiles ~30x slower than the host: the plant and flight-software
# kernels take ~40 s of host CPU to compile, which would be many minutes inside the VM.
# numba keys a cache entry on the source file's path and mtime (identical in the guest: it
# sees this filesystem) and on the CPU name and features (different: TCG is not the host CPU).
# With NUMBA_CPU_NAME=generic on both sides the keys are equal, so the guest loads what the
# host compiled here (in the subdirectory jitcache keys by the sources, the same on both
# sides). The warm-up is two short lock-step closed loops (active and passive control,
# constant ionosphere as in the HIL tests) over udp_host (host-only) on this host.
# A stamp of the source files' mtimes and sizes skips the warm-up when nothing changed.
set -uo pipefail
CACHE_DIR=${1:?usage: prewarm.sh NUMBA_CACHE_DIR}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
PY=$ROOT/.venv/bin/python
mkdir -p "$CACHE_DIR"
cd "$ROOT"
stamp=$(find bench firmware_sim protocols jitcache -name '*.py' -printf '%p %T@ %s\n' | sort | sha1sum | cut -d' ' -f1)
if [ "$(cat "$CACHE_DIR/.prewarm-stamp" 2>/dev/null)" = "$stamp" ]; then
    echo "-- numba cache for the VM is warm (sources unchanged)"
    exit 0
fi
work=$(mktemp -d "${TMPDIR:-/tmp}/edt-prewarm.XXXXXX")
trap 'rm -rf "$work"' EXIT
printf '[environment]\nionosphere = "constant"\n' > "$work/scenario.toml"
# A group/port of our own in the IPv4 Local Scope (RFC 2365), away from other runs.
group="239.255.$((RANDOM % 256)).$((RANDOM % 254 + 1))"
port=$((40000 + RANDOM % 20000))
for control in active passive; do
    if ! NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR="$CACHE_DIR" EDT_STARTUP_TIMEOUT_S=600 timeout 900 "$PY" -m bench.commands.run \
            --scenario "$work/scenario.toml" --speed lockstep --duration 5 --control "$control" \
            --rerun off --json -i udp_host -c "$group" --bus-kwargs "port=$port" \
            --out "$work/run-$control" > "$work/$control.json" 2> "$work/$control.err"; then
        # Not fatal: the guest then compiles for itself (slowly); the bus tests say what broke.
        echo "warning: vcan prewarm: the $control warm-up loop failed; last lines:" >&2
        tail -20 "$work/$control.err" >&2
        exit 0
    fi
done
echo "$stamp" > "$CACHE_DIR/.prewarm-stamp"
echo "-- numba cache for the VM compiled on the host: $(du -sh "$CACHE_DIR" | cut -f1)"
