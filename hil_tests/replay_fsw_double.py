"""A test double of edt-fsw with one deliberate change to its estimator, for the replay tests.

edt-fsw itself (``firmware_sim.process``), but the spacecraft TAM's measurement noise the EKF
assumes is 10 % larger (its variance x 1.21): the line marked below. Nothing else differs: the
same bus protocol, checkpoint and configuration. ``edt-bench replay RUN --fsw 'PYTHON
hil_tests/replay_fsw_double.py --config {run_dir}/fsw.toml --key-file {key_file}'`` must
then fail, naming the estimates' signals and the first step they diverge at
(hil_tests/test_replay.py).
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from firmware_sim import records, step  # noqa: E402
from firmware_sim.process import main  # noqa: E402

_make_config = records.make_config


def make_config(c):
    r = _make_config(c)
    r["r_sc_t2"][0] *= 1.21          # THE CHANGE: sigma_tam_sc 10 % larger in the EKF
    return r


step.make_config = make_config      # FlightSoftware looks it up at start-up

if __name__ == "__main__":
    sys.exit(main())
