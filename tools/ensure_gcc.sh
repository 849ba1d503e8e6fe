#!/usr/bin/env bash
# Install Debian's C compiler for the C flight software (firmware_sim/c, `make fsw-c`) when it
# is missing: gcc, make and the C library's headers (libc6-dev, which gcc only recommends), non-
# interactively, as root or through password-less sudo, with tools/vcan_vm/lib.sh's ensure_debs
# (the way the vcan micro-VM's packages are installed).
set -uo pipefail
. "$(dirname "$0")/vcan_vm/lib.sh"
ensure_debs gcc:gcc make:make /usr/include/stdio.h:libc6-dev \
    || { log "error: fsw-c: cannot install the C compiler (see above); install gcc, make and libc6-dev by hand"; exit 1; }
