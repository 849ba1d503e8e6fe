#!/bin/bash
# PID 1 of the User-Mode Linux guest (test_vcan.sh boots linux.uml with init=OUT/init.sh, a
# two-line wrapper that sets this run's environment and execs this script).
#
# Usage: uml_init.sh OUT_DIR UML_MODULE_DIR
#
# The guest's root is the host's root over hostfs (read-write), so the checkout, its venv and
# OUT_DIR are at the same paths. Here: proc and sysfs, a tmpfs on /tmp (or, for a checkout
# under /tmp, on /dev/edt-tmp as TMPDIR) and /dev/shm (guest mounts: the host's /tmp is untouched), the CAN modules in dependency order (can-raw needs
# can, vcan needs can-dev), lo and vcan0 up, then bus_run.sh. The guest has no network device
# besides lo and vcan0: nothing it does can leave the machine. PID 1 must never exit (the
# kernel would panic and linux.uml die of SIGABRT): whatever happens it ends in poweroff -f,
# after writing OUT_DIR/rc (bus_run.sh's, or 10 when the vcan set-up failed).
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
OUT=$1
MODS=$2/kernel
HERE=$(cd "$(dirname "$0")" && pwd)
mount -t proc proc /proc
mount -t sysfs sysfs /sys
case "$OUT/:$HERE/" in
    /tmp/*|*:/tmp/*)
        # the checkout is under the host's /tmp (a CI clone there): a tmpfs on /tmp would hide
        # it and OUT_DIR from the guest, so the guest's temporary files go to a tmpfs of its own
        mkdir -p /dev/edt-tmp && mount -t tmpfs -o size=1g tmpfs /dev/edt-tmp
        export TMPDIR=/dev/edt-tmp ;;
    *) mount -t tmpfs -o size=1g tmpfs /tmp ;;
esac
mkdir -p /dev/shm && mount -t tmpfs tmpfs /dev/shm
echo "$(date +%s.%N) $(cut -d' ' -f1 /proc/uptime)" > "$OUT/started"
echo vcan-setup > "$OUT/stage"
vcan_up() {
    local m
    for m in net/can/can.ko net/can/can-raw.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
        insmod "$MODS/$m" || return 1
    done
    ip link set up lo && ip link add dev "$EDT_TEST_CHANNEL" type vcan && ip link set up "$EDT_TEST_CHANNEL" \
        || return 1
    # The host's socket buffer limits (test_vcan.sh passes them): the guest kernel's defaults
    # (rmem_max 208 kB) would cap the recorder's 4 MiB receive buffer, and it lost 652 frames
    # at 20x where the host loses none.
    echo "${EDT_GUEST_RMEM_MAX:-4194304}" > /proc/sys/net/core/rmem_max \
        && echo "${EDT_GUEST_WMEM_MAX:-212992}" > /proc/sys/net/core/wmem_max
}
if vcan_up > "$OUT/vcan_setup.log" 2>&1; then
    bash "$HERE/bus_run.sh" "$OUT" > "$OUT/bus_run.out" 2>&1
else
    echo 10 > "$OUT/rc"
fi
sync
poweroff -f
