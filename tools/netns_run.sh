#!/usr/bin/env bash
# Run a command inside a network namespace of its own (only loopback), where the machine allows.
#
# Usage: tools/netns_run.sh COMMAND [ARGS...]
#
# `make test-bus-udp` runs the bus tests through this, so that nothing a test does can reach a
# network: the new namespace has one interface, `lo`, and no route anywhere else. The bench's
# default bus (protocols/udp_host.py: multicast on loopback, hop limit 0) is host-only by
# itself; the namespace makes that hold for everything else a test might open too.
# Creating a namespace needs root (CAP_SYS_ADMIN), or passwordless sudo; without either the
# command runs here, and the line printed says so. EDT_NO_NETNS=1 skips the namespace.
set -uo pipefail
[ $# -gt 0 ] || { echo "usage: tools/netns_run.sh COMMAND [ARGS...]" >&2; exit 2; }
as_root=()
if [ "$(id -u)" != 0 ]; then
    sudo -n true 2>/dev/null && as_root=(sudo -n --preserve-env)
fi
if [ "${EDT_NO_NETNS:-0}" = 1 ]; then
    echo "-- network namespace: not used (EDT_NO_NETNS=1)" >&2
elif { [ "$(id -u)" = 0 ] || [ ${#as_root[@]} -gt 0 ]; } \
        && "${as_root[@]}" unshare --net true 2>/dev/null; then
    echo "-- network namespace: a new one (unshare --net), loopback only" >&2
    # The command runs as the calling user again when sudo was needed (setpriv keeps the
    # environment; the namespace is entered as root, then the ids are dropped).
    if [ ${#as_root[@]} -gt 0 ]; then
        exec "${as_root[@]}" unshare --net -- bash -c 'ip link set lo up && exec setpriv \
            --reuid="$1" --regid="$2" --init-groups -- "${@:3}"' bash "$(id -u)" "$(id -g)" "$@"
    fi
    exec unshare --net -- bash -c 'ip link set lo up && exec "$@"' bash "$@"
else
    echo "-- network namespace: not available (needs root or passwordless sudo); the bus is" \
         "still host-only (udp_host: loopback, hop limit 0)" >&2
fi
exec "$@"
