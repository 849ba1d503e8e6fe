#!/usr/bin/env bash
# Where the Python start-up time goes, inside the micro-VM (or natively): instead of the bus
# tests, bus_run.sh runs this when EDT_VCAN_PROFILE=1 (`EDT_VCAN_PROFILE=1 make test-vcan`).
#
# Usage: startup_profile.sh OUT_DIR     (from bus_run.sh, cwd = the checkout, vcan0 up)
#
# Writes OUT_DIR/profile/:
#   wall.txt             seconds of wall per command (the guest's clock)
#   <name>.importtime    `python -X importtime` of each entry point (stderr)
#   run/                 a 3-step lock-step `edt-bench run` on vcan0 with
#                        PYTHONPROFILEIMPORTTIME=1 in every process: supervisor.stderr here,
#                        plant.stderr and fsw.stderr in the run folder (EDT_PROFILE_BUS_ARGS:
#                        other bus options, e.g. "-i udp_host -c 239.255.69.84" on a host)
# tools/vcan_vm/importtime_report.py reads them (on the host: it is faster there).
set -uo pipefail
OUT=${1:?usage: startup_profile.sh OUT_DIR}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
PY=$ROOT/.venv/bin/python
P=$OUT/profile
mkdir -p "$P"
: > "$P/wall.txt"
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN {printf "%.1f", b - a}'; }
timed() {  # timed NAME CMD...: wall time of CMD into wall.txt, its stderr into NAME.importtime
    local name=$1 t rc; shift
    t=$(now)
    "$@" > /dev/null 2> "$P/$name.importtime"
    rc=$?
    echo "$name $(since "$t") rc=$rc" >> "$P/wall.txt"
}
timed python_pass "$PY" -X importtime -c pass
timed numpy "$PY" -X importtime -c 'import numpy'
timed supervisor_import "$PY" -X importtime -c 'import bench.commands.run, bench.loop.supervisor'
timed plant_import "$PY" -X importtime -c 'import bench.commands.plant'
timed fsw_import "$PY" -X importtime -c 'import firmware_sim.process'
timed pytest_collect "$PY" -X importtime -m pytest -q -s -p no:cacheprovider -p no:hypothesispytest --collect-only \
    -m bus hil_tests/test_faults_frames.py hil_tests/test_ground_station.py

# The cuts, against what they replaced, in this boot (3 rounds, alternating): jitcache's key
# from the sources vs from its memo (the signature: stat of the packages' files), and the
# coefficient file's path by importing ppigrf vs by find_spec.
for i in 1 2 3; do
    "$PY" - >> "$P/wall.txt" 2>&1 <<'PYEOF'
import time
t0 = time.perf_counter()
import jitcache
from pathlib import Path
t1 = time.perf_counter(); jitcache.source_key(); t2 = time.perf_counter()
jitcache.signature(); t3 = time.perf_counter()
jitcache.remembered_key(jitcache.cache_parent()); t4 = time.perf_counter()
print(f"ab_jitcache source_key {t2 - t1:.2f} signature {t3 - t2:.2f} remembered_key {t4 - t3:.2f}")
t5 = time.perf_counter(); import importlib.util; importlib.util.find_spec("ppigrf")
t6 = time.perf_counter(); import ppigrf.ppigrf; t7 = time.perf_counter()
print(f"ab_ppigrf find_spec {t6 - t5:.2f} import_ppigrf {t7 - t6:.2f}")
PYEOF
done

# One real run: the supervisor, its ground link and recorder, then the plant and edt-fsw.
printf '[environment]\nionosphere = "constant"\n[control]\nmode = "active"\n[run]\nduration_s = 3\nspeed = "lockstep"\n' \
    > "$P/profile.toml"
# The run folder's files' mtimes against run_started (same clock) say when the supervisor
# wrote config.json (set-up done), commands.txt (children spawned), bus.log's first frames.
t=$(now)
echo "run_started_epoch $t" >> "$P/wall.txt"
PYTHONPROFILEIMPORTTIME=1 EDT_STARTUP_TIMEOUT_S=600 "$PY" -m bench.commands.run \
    --scenario "$P/profile.toml" --out "$P/run" --json --rerun off \
    ${EDT_PROFILE_BUS_ARGS:--i socketcan -c ${EDT_TEST_CHANNEL:-vcan0}} > "$P/run.json" 2> "$P/supervisor.stderr"
rc=$?
echo "edt_bench_run $(since "$t") rc=$rc" >> "$P/wall.txt"
for f in config.json commands.txt fsw.stderr plant.stderr bus.log summary.json; do
    [ -e "$P/run/$f" ] && echo "mtime_$f $(stat -c %.9Y "$P/run/$f")" >> "$P/wall.txt"
done
exit 0
