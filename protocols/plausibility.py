"""Plausibility of the simulation clock on the bus: is this ``SIM_TIME`` the next step?

A receiver that adopted any ``SIM_TIME`` that passes CRC and counter could be moved anywhere by
one forged frame (a clock far in the future froze the flight software's filter: every later
real cycle had dt <= 0). :class:`StepClock` accepts a ``SIM_TIME`` only when

* its time is consistent with its step: ``SIM_TIME_MS`` = step x period (± 1 ms of rounding)
  and ``STEP`` = step mod 2**16 — the full step is ``round(SIM_TIME_MS / period)``;
* it is the next step, or step 0 again before step 1 (the plant's start-up handshake repeats
  step 0 until the flight software answers), or -- only when the receiver knows it lost
  frames (``lossy``: its receive queue overflowed) -- a few steps ahead (at most ``max_gap``,
  the SIM_TIME counter's tolerated gap). Without evidence of a loss a frame ahead of the next
  step is refused: a replayed or forged clock slightly ahead of the plant's must not pull
  the receiver along;
* or, the first one, it anchors the clock.

A clock anchored on a forged frame would refuse every real one; so ``reanchor_after``
consecutive refused frames that form a consistent sequence of their own (each the next step of
the one before) re-anchor it (counted in ``reanchors``). One frame alone can never move it.

Pure logic; :meth:`check` and :meth:`commit` split judging from adopting, so that a receiver can
judge a frame before its counter check and adopt it only once it was accepted.
"""
from __future__ import annotations

#: Tolerated forward gap in steps (the 4-bit SIM_TIME counter's: half the circle minus one).
MAX_STEP_GAP = 7
#: Consecutive, mutually consistent refused SIM_TIMEs that re-anchor the clock.
REANCHOR_AFTER = 3


class StepClock:
    """The last adopted simulation step, and the judge of the next ``SIM_TIME``.

    Parameters
    ----------
    period_ms : float
        Simulation time per step [ms] (the plant's ``run.step_s``; the DBC's SIM_TIME cycle,
        1000 ms, by default).
    step_bits : int
        Width of the ``STEP`` signal (16).
    """

    def __init__(self, period_ms: float = 1000.0, step_bits: int = 16,
                 max_gap: int = MAX_STEP_GAP, reanchor_after: int = REANCHOR_AFTER):
        if not period_ms > 0:
            raise ValueError(f"period_ms must be > 0 (got {period_ms})")
        self.period_ms = float(period_ms)
        self.modulus = 1 << step_bits
        self.max_gap = max_gap
        self.reanchor_after = reanchor_after
        self.step: int | None = None       # the last adopted step (full)
        self.reanchors = 0
        self._chain: list[int] = []        # refused but mutually consistent steps, in order

    def full_step(self, sim_time_ms: float, step_lo: int) -> int | None:
        """The full step of a SIM_TIME frame, or None when its time and step disagree."""
        k = int(round(float(sim_time_ms) / self.period_ms))
        if k < 0 or abs(sim_time_ms - round(k * self.period_ms)) > 1.0 \
                or k % self.modulus != int(step_lo):
            return None
        return k

    def check(self, sim_time_ms: float, step_lo: int, lossy: bool = False
              ) -> tuple[str | None, int | None]:
        """(None, step) when the frame is plausible, else (why not, step or None).

        ``lossy``: frames were lost since the last adopted step (a gap is then plausible). A
        refused frame is remembered for re-anchoring (see the module docstring).
        """
        k = self.full_step(sim_time_ms, step_lo)
        if k is None:
            return (f"SIM_TIME_MS {sim_time_ms:g} is not step {step_lo} x "
                    f"{self.period_ms:g} ms"), None
        why = self._judge(k, lossy)
        if why is None:
            return None, k
        if self._chain and k == self._chain[-1] + 1:
            self._chain.append(k)
        else:
            self._chain = [k]
        if len(self._chain) >= self.reanchor_after:
            return None, k                  # a consistent sequence of its own: re-anchor
        return why, k

    def _judge(self, k: int, lossy: bool = False) -> str | None:
        last = self.step
        if last is None:
            return None
        if k == last:
            return None if k == 0 else f"step {k} again"
        if k - last == 1 or (lossy and 1 <= k - last <= self.max_gap):
            return None
        expected = f"{last + 1} .. {last + self.max_gap}" if lossy else f"{last + 1}"
        return f"step {k} after step {last} (expected {expected})"

    def commit(self, k: int) -> None:
        """Adopt step ``k`` (a frame that passed :meth:`check` and every other check)."""
        if self._judge(k, lossy=True) is not None:
            self.reanchors += 1
        self.step = k
        self._chain = []
