"""``make demo``: the closed loop, accelerated, with the Rerun view, ending with the summary.

Runs ``edt-bench run --scenario demo``: the plant and edt-fsw as two processes on the bench
bus (vcan0 if present, else the host-only udp_host), 3000 s of simulated time at 60x real time
(about a minute), the Sec. V switch law acting on a large initial libration (alpha 15 deg, beta
20 deg), the constant ionosphere so a first run needs no PyIRI grid build. The Rerun view is
spawned on a desktop; with no display it is saved into the run folder and the command says
how to open it (``rerun runs/<ts>/run.rrd``). Extra arguments go to ``edt-bench run``
(e.g. ``python -m bench.demo --rerun serve``).

If the plant or the flight software is missing from this checkout, it falls back to the
plant-less TAM frame stream (``edt-bench stream-demo``) and says so.
"""
import importlib.util
import sys


def _loop_available() -> bool:
    return all(importlib.util.find_spec(m) is not None
               for m in ("bench.plant.simulator", "firmware_sim.process", "protocols.codec"))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not _loop_available():
        from bench.cli import main as cli_main
        print("make demo: the closed loop is not complete in this checkout; running the "
              "plant-less TAM frame stream decoded by a second process (edt-bench stream-demo).",
              flush=True)
        return cli_main(["stream-demo", "--json"])
    from bench.commands import run as run_cmd
    from bench.loop.standalone import main as standalone
    print("make demo: closed loop plant <-> CAN <-> edt-fsw, 3000 s of simulated time at 60x "
          "real time (about a minute), active switch law (paper Sec. V), Rerun view.",
          flush=True)
    return standalone(run_cmd, "edt-bench run", ["--scenario", "demo", *argv])


if __name__ == "__main__":
    sys.exit(main())
