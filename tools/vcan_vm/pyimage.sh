#!/usr/bin/env bash
# Build read-only ext4 images of the venv and of its base Python's standard library for the
# micro-VM.
#
# Usage: pyimage.sh IMG_DIR      (prints "VENV_IMG STDLIB_IMG STDLIB_DIR" on stdout)
#
# Why: the guest reads the host's root over 9p under TCG, and every file access is a 9p round
# trip: `import numpy` took 70 s there against 15 s from a virtio-blk ext4 image of the same
# files (measured in one VM, same load; docs/ci.md). bus_run.sh mounts the images over
# .venv and the standard library folder, so the same paths resolve from the block device; the
# project's own code (editable install) still comes live from the checkout.
# Only the standard library folder (sysconfig's "stdlib", e.g. /usr/lib/python3.11 or
# ~/.pyenv/versions/X/lib/python3.11, lib-dynload included) is imaged, never the base prefix
# itself: with Debian's python3 that prefix is /usr (12 GB to image, and mounted over /usr in
# the guest it hid the kernel modules virtme-ng serves at /lib -> usr/lib). The interpreter
# binary and the shared libraries it loads are a handful of files; they stay on 9p.
# The images are rebuilt only when the venv changes (its stamp, the site-packages folder's
# mtime, the stdlib folder); built to *.new and moved into place, so a VM that has the old
# image open keeps a consistent file.
set -uo pipefail
IMG_DIR=${1:?usage: pyimage.sh IMG_DIR}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
VENV=$ROOT/.venv
PY=$VENV/bin/python
. "$(dirname "$0")/lib.sh"
STDLIB=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["stdlib"])') || exit 1
case "$STDLIB" in
    */lib/python3*|*/lib64/python3*) [ -f "$STDLIB/os.py" ] || { echo "error: vcan pyimage: no os.py in $STDLIB" >&2; exit 1; } ;;
    *) echo "error: vcan pyimage: unexpected standard library folder '$STDLIB'" >&2; exit 1 ;;
esac
SITE=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') || exit 1
mkdir -p "$IMG_DIR"
# One build at a time: `make test` starts one in the background during the host stages
# (test_vcan.sh --prepare); test_vcan.sh's own call then waits here and finds it current.
exec 8> "$IMG_DIR/build.lock"
flock 8
key="$STDLIB $(stat -c %Y "$VENV/.installed" 2>/dev/null) $(stat -c %Y "$SITE") $(stat -c %Y "$VENV/bin")"
if [ "$(cat "$IMG_DIR/key" 2>/dev/null)" = "$key" ] && [ -s "$IMG_DIR/venv.img" ] && [ -s "$IMG_DIR/stdlib.img" ]; then
    echo "-- python images for the VM are current" >&2
else
    MKE2FS=$(find_cmd mke2fs) || { echo "error: vcan pyimage: mke2fs missing (e2fsprogs)" >&2; exit 1; }
    rm -f "$IMG_DIR/base.img"  # the old layout's image of the whole base prefix
    for pair in "venv:$VENV" "stdlib:$STDLIB"; do
        name=${pair%%:*}; src=${pair#*:}
        size_mb=$(( $(du -sm "$src" | cut -f1) * 13 / 10 + 200 ))
        rm -f "$IMG_DIR/$name.img.new"
        "$MKE2FS" -q -t ext4 -O ^has_journal -L "edt-$name" -d "$src" -F "$IMG_DIR/$name.img.new" "${size_mb}M" >&2 \
            || { echo "error: vcan pyimage: mke2fs of $src failed (disk full?)" >&2; rm -f "$IMG_DIR/$name.img.new"; exit 1; }
        mv "$IMG_DIR/$name.img.new" "$IMG_DIR/$name.img"
    done
    echo "$key" > "$IMG_DIR/key"
    echo "-- python images for the VM built: $(du -sh --apparent-size "$IMG_DIR" | cut -f1) (sparse)" >&2
fi
echo "$IMG_DIR/venv.img $IMG_DIR/stdlib.img $STDLIB"
