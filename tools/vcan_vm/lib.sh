# Shared shell functions of the vcan stage (sourced by test_vcan.sh; not run on its own).
#
# Every function that can fail prints "error: vcan <stage>: <what to do>" and returns
# non-zero; the caller turns that into a loud failure of `make test-vcan`.

log() { printf '%s\n' "$*" >&2; }

# find_cmd NAME: print the path of NAME from PATH or, failing that, from the sbin folders.
# CI runs make under a minimal PATH (env -i ... PATH=/usr/local/bin:/usr/bin:/bin) that lacks
# /usr/sbin and /sbin, where modprobe and insmod live. PATH itself is left alone.
find_cmd() {
    local d
    command -v "$1" 2>/dev/null && return 0
    for d in /usr/local/sbin /usr/sbin /sbin; do
        [ -x "$d/$1" ] && { printf '%s\n' "$d/$1"; return 0; }
    done
    return 1
}
fail() { log "error: vcan $1: $2"; return 1; }

# Run as root, or through password-less sudo (a GitHub runner); empty when root.
as_root() {
    if [ "$(id -u)" = 0 ]; then "$@";
    elif command -v sudo >/dev/null 2>&1; then sudo -n "$@";
    else log "need root (or password-less sudo) for: $*"; return 1; fi
}

APT_UPDATED=0
apt_update_once() {
    [ "$APT_UPDATED" = 1 ] && return 0
    log "-- apt-get update"
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -q >&2 \
        || fail apt "apt-get update failed; check the network / apt sources" || return 1
    APT_UPDATED=1
}

# ensure_debs CMD:PKG ... : install PKG when CMD is missing (non-interactive, once). CMD is a
# path, or a name looked up by find_cmd (PATH, then the sbin folders).
ensure_debs() {
    local missing=() pair cmd pkg
    for pair in "$@"; do
        cmd=${pair%%:*}; pkg=${pair#*:}
        if [ "${cmd#/}" != "$cmd" ]; then [ -e "$cmd" ] && continue
        else find_cmd "$cmd" >/dev/null && continue; fi
        missing+=("$pkg")
    done
    [ ${#missing[@]} = 0 ] && return 0
    command -v apt-get >/dev/null 2>&1 \
        || fail apt "missing ${missing[*]} and no apt-get here; install them by hand" || return 1
    log "-- installing Debian packages: ${missing[*]}"
    apt_update_once || return 1
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        "${missing[@]}" >&2 \
        || fail apt "apt-get install ${missing[*]} failed (see above)" || return 1
}

# floor_mtimes DIR...: set every .py file's mtime under DIR to its whole second. hostfs gives the
# User-Mode Linux guest whole-second mtimes, and numba keeps a cached kernel only while its
# source file's (mtime, size) is the one it was compiled with: with a sub-second mtime on the
# host every guest process would compile every kernel again (minutes), and its index then
# invalidate the host's. Idempotent; a file already on a whole second is left alone.
floor_mtimes() {
    python3 - "$@" <<'PY'
import os, sys
for top in sys.argv[1:]:
    for folder, _dirs, files in os.walk(top):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                st = os.stat(path)
                if st.st_mtime_ns % 10**9:
                    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns - st.st_mtime_ns % 10**9))
PY
}
