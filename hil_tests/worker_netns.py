"""Each pytest-xdist worker of the udp_host bus stage in a network namespace of its own.

Why: fault ``bus_down`` on udp_host takes the loopback interface down for a few seconds
(``ip link set lo down``: :mod:`bench.faults.link`), and with it every bus of that network
namespace, whoever's it is: the sends of every plant there fail with ENETUNREACH, so whole
steps never reach the wire. ``test_faults_bus.py::test_bus_down`` and the verify campaign's
``active`` session (FLT-03, in ``test_verify_fsw.py``'s whole campaigns) take it down. When
every worker shared ``tools/netns_run.sh``'s one namespace, that outage reached the tests the
other workers ran meanwhile, runs that were attacked by nobody: their receivers saw an
authentic SIM_TIME 30 steps ahead of the last one heard, with nothing lost in their own
receive queues, and refused it as implausible until they re-anchored, as they must
(docs/faults.md, ``bus_down``). Measured: the clean-clone ``make test`` of 2026-12-25 03:10
UTC with 3 workers, ``test_verdict_runs.py``'s starved-recorder run with 16 frames edt-fsw
refused as implausible (2 SIM_TIMEs and 3 measurements each, with their PLANT_AUTHs) and
``test_soak_smoke_15s`` with 13 of 15 SIM_TIMEs sent; the same 16 when lo is taken down for 3 s
beside that run alone.

So each worker moves itself (the thread that runs its tests, and every process it starts from
then on) into a new network namespace with ``lo`` up, before its first test: a test's link
fault reaches only its own worker, which runs one test at a time. The workers talk to the
controller over pipes, not the network. Only for ``EDT_TEST_BUS=udp_host`` (vcan0 lives in the
namespace the tests were started in) and as root (CAP_SYS_ADMIN; without it bus_down cannot
take ``lo`` down either, so nothing can reach another worker).
"""
from __future__ import annotations

from bench.netns import enter_own_netns, netns_of  # noqa: F401 (what the workers use)
