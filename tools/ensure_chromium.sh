#!/usr/bin/env bash
# Install Debian's chromium for the browser test when /usr/bin/chromium is missing, and Mesa's
# EGL + llvmpipe (libegl-mesa0, libgl1-mesa-dri: the browser test's and the load benchmark's
# second WebGL rasterizer, bench/perf/web_viewer.py GL) when they are missing
# (non-interactive, as root or through password-less sudo), like tools/vcan_vm/lib.sh's
# ensure_debs does for the micro-VM's packages. Playwright drives this browser through
# executable_path: nothing downloads a browser of its own.
set -uo pipefail
need=()
[ -x /usr/bin/chromium ] || need+=(chromium)
ls /usr/lib/*/libEGL_mesa.so.0 >/dev/null 2>&1 || need+=(libegl1 libegl-mesa0)
ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1 || need+=(libgl1-mesa-dri)
[ ${#need[@]} = 0 ] && exit 0
as_root() {
    if [ "$(id -u)" = 0 ]; then "$@";
    elif command -v sudo >/dev/null 2>&1; then sudo -n "$@";
    else echo "error: browser test: need root (or password-less sudo) to install chromium: $*" >&2; return 1; fi
}
command -v apt-get >/dev/null 2>&1 \
    || { echo "error: browser test: no apt-get here to install ${need[*]}; install them by hand" >&2; exit 1; }
echo "-- installing ${need[*]} (apt-get)" >&2
as_root env DEBIAN_FRONTEND=noninteractive apt-get update -q >&2 \
    || { echo "error: browser test: apt-get update failed; check the network / apt sources" >&2; exit 1; }
as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need[@]}" >&2 \
    || { echo "error: browser test: apt-get install ${need[*]} failed (see above)" >&2; exit 1; }
[ -x /usr/bin/chromium ] || { echo "error: browser test: chromium installed but /usr/bin/chromium is missing" >&2; exit 1; }
