# Shared shell functions of the vcan route (sourced by test_vcan.sh; not run on its own).
#
# Every function that can fail prints "error: vcan <stage>: <what to do>" and returns
# non-zero; the caller turns that into a loud failure of `make test-vcan`.

log() { printf '%s\n' "$*" >&2; }

# find_cmd NAME: print the path of NAME from PATH or, failing that, from the sbin folders.
# CI runs make under a minimal PATH (env -i ... PATH=/usr/local/bin:/usr/bin:/bin) that lacks
# /usr/sbin and /sbin, where depmod, modprobe and mke2fs live. PATH itself is left alone.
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

# kernel_package: print the Debian kernel image package that linux-image-amd64 points at.
kernel_package() {
    local pkg
    pkg=$(apt-cache depends linux-image-amd64 2>/dev/null \
          | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')
    if [ -z "$pkg" ]; then
        apt_update_once || return 1
        pkg=$(apt-cache depends linux-image-amd64 2>/dev/null \
              | awk '/Depends: linux-image-[0-9]/ {print $2; exit}')
    fi
    [ -n "$pkg" ] || fail "kernel fetch" \
        "apt-cache knows no linux-image-amd64; is this Debian/Ubuntu with main enabled?" || return 1
    # The -unsigned twin carries the same vmlinuz and modules without the signed-shim chain.
    if apt-cache show "${pkg}-unsigned" >/dev/null 2>&1; then pkg="${pkg}-unsigned"; fi
    printf '%s\n' "$pkg"
}

# kernel_complete DIR: true when DIR holds a usable unpacked kernel (vmlinuz + CAN modules).
kernel_complete() {
    [ -f "$1/.complete" ] && kernel_usable "$1"
}

# kernel_usable DIR: DIR has boot/vmlinuz-* and the vcan, can and can-raw modules.
kernel_usable() {
    local dir=$1
    compgen -G "$dir/boot/vmlinuz-*" >/dev/null || return 1
    compgen -G "$dir/lib/modules/*/kernel/drivers/net/can/vcan.ko*" >/dev/null || return 1
    compgen -G "$dir/lib/modules/*/kernel/net/can/can-raw.ko*" >/dev/null || return 1
}

# fetch_kernel CACHE: download + unpack the kernel once into CACHE/kernel-<pkg>/ and print
# that folder. A partial unpack (no .complete marker, missing files) is thrown away and redone.
fetch_kernel() {
    local cache=$1 pkg dir tmp deb
    mkdir -p "$cache"
    pkg=$(kernel_package) || {
        # Offline but already fetched once: use the newest complete kernel in the cache.
        for dir in $(ls -d "$cache"/kernel-* 2>/dev/null | sort -rV); do
            if kernel_complete "$dir"; then log "-- apt-cache failed; reusing $dir"; echo "$dir"; return 0; fi
        done
        return 1
    }
    dir="$cache/kernel-$pkg"
    if kernel_complete "$dir"; then echo "$dir"; return 0; fi
    log "-- fetching kernel $pkg into $dir"
    rm -rf "$dir" "$dir.partial"
    tmp="$dir.partial"; mkdir -p "$tmp/deb"
    (cd "$tmp/deb" && apt-get download -q "$pkg" >&2) || {
        apt_update_once && (cd "$tmp/deb" && apt-get download -q "$pkg" >&2)
    } || { rm -rf "$tmp"; fail "kernel fetch" "apt-get download $pkg failed (network? apt lists?)"; return 1; }
    deb=$(ls "$tmp"/deb/*.deb 2>/dev/null | head -1)
    dpkg-deb -x "$deb" "$tmp/root" \
        || { rm -rf "$tmp"; fail "kernel fetch" "dpkg-deb -x $deb failed (disk full?)"; return 1; }
    touch "$tmp/root/.complete"
    kernel_complete "$tmp/root" || {
        rm -rf "$tmp"
        fail "kernel fetch" "$pkg has no vmlinuz or no vcan.ko/can-raw.ko; set EDT_VCAN_KERNEL_DIR to a kernel with CONFIG_CAN_VCAN=m"
        return 1
    }
    mv "$tmp/root" "$dir" && rm -rf "$tmp"
    echo "$dir"
}
