"""A deliberately broken flight software for ``edt-bench verify``'s tests: ``edt-fsw`` with
one defect.

Usage: ``python hil_tests/fsw_doubles/broken_fsw.py --defect NAME [edt-fsw's arguments]``
(``-i {interface} -c {channel} --key-file {key_file}`` under ``--fsw``). The defects:

``late``             each cycle's frames go out ``LATE_S`` after the SIM_TIME (the answer
                     deadline is 100 ms): TIM-02 / TIM-03 must fail;
``wrong_key``        frames received are verified with the run's key, but everything sent is
                     signed with another (a provisioning mistake): SEC-01 must fail;
``never_open``       every EDT_SWITCH_CMD says closed, whatever the law chose: LAW-01 must
                     fail;
``early_converged``  FSW_HEALTH says CONVERGED, with the estimate on the bus, from the first
                     cycle, whatever the filter knows: EST-02 / EST-03 must fail.

Everything else is ``edt-fsw`` itself (``firmware_sim.process.main``), so a double fails
only the requirements its defect breaks.
"""
from __future__ import annotations

import dataclasses
import sys
import time

DEFECTS = ("late", "wrong_key", "never_open", "early_converged")
LATE_S = 0.3


def install(defect: str) -> None:
    """Patch edt-fsw's I/O shell with ``defect``."""
    from firmware_sim import process

    node = process.FswNode
    if defect == "late":
        run_cycle = node._run_cycle

        def late(self, t_s, step, t_recv_ns):
            time.sleep(LATE_S)
            run_cycle(self, t_s, step, t_recv_ns)
        node._run_cycle = late
    elif defect == "wrong_key":
        init = node.__init__

        def wrong(self, fsw, codec, bus, *a, **kw):
            from protocols.codec import Codec
            from protocols.secoc import new_key

            init(self, fsw, Codec(key=new_key()), bus, *a, **kw)
        node.__init__ = wrong
    elif defect == "never_open":
        send = node._send

        def closed(self, name, **signals):
            if name == "EDT_SWITCH_CMD":
                signals["SWITCH_CMD"] = 1
            send(self, name, **signals)
        node._send = closed
    elif defect == "early_converged":
        init = node.__init__

        def claim(self, fsw, *a, **kw):
            cycle = fsw.cycle

            def cycle_claiming(*ca, **ckw):
                import numpy as np

                r = cycle(*ca, **ckw)       # the filter's working values, finite for the bus
                return dataclasses.replace(r, converged=True,
                                           x_hat=np.nan_to_num(np.asarray(r.x_hat, float)),
                                           v_tilde=float(np.nan_to_num(r.v_tilde)))
            fsw.cycle = cycle_claiming
            init(self, fsw, *a, **kw)
        node.__init__ = claim
    else:
        raise SystemExit(f"error: --defect must be one of {', '.join(DEFECTS)} (got {defect!r})")


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] != "--defect":
        print(f"usage: broken_fsw.py --defect {{{','.join(DEFECTS)}}} [edt-fsw args]",
              file=sys.stderr)
        return 2
    install(argv[1])
    from firmware_sim.process import main as edt_fsw

    return edt_fsw(argv[2:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
