#!/bin/sh
# icd_minimal.py behind a wrapper script that neither execs nor forwards signals, as a
# flight-software team's launcher often is (docs/icd.md 3): the bench's SIGKILL, SIGSTOP and
# SIGTERM must reach the program, not only the script, or an orphan stays on the bus.
python3 "$(dirname "$0")/icd_minimal.py" "$@" &
echo $! >> "$EDT_RUN_DIR/wrapped.pids"
wait
