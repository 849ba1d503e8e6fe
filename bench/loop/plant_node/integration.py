"""The plant's integration in simulation time, with the switch changes it has not reached yet.

A paced command applies at the simulation time of its arrival, inside the step the plant is
integrating (:mod:`bench.loop.plant_node.process`). The switch unit takes it at once; the
plant's switch changes when the integration reaches that instant: :meth:`Integration.switch_at`
notes it, :meth:`Integration.run_to` integrates to it with the switch as it was, switches, and
goes on. The physics are those of integrating to the arrival first, without that integration
between the command's arrival and the switch unit taking it.
"""
from __future__ import annotations

EPS_S = 1e-12      # sim times are sums of steps: closer than this is the same instant


class Integration:
    """``plant`` (``step(dt_s)``, ``set_switch(closed)``) integrated to ``to`` [s sim]."""

    def __init__(self, plant):
        self.plant = plant
        self.to = 0.0                                   # integrated to [s sim]
        self.switches: list[tuple[float, bool]] = []    # (sim time, closed), not reached yet

    def reached(self) -> float:
        """The simulation time the loop has reached: the plant's, or a later switch's [s]."""
        return max(self.to, self.switches[-1][0]) if self.switches else self.to

    def switch_at(self, t_s: float, closed: bool) -> None:
        """The plant's switch to ``closed`` at ``t_s`` (now, if the plant is there)."""
        if not self.switches and t_s <= self.to + EPS_S:
            self.plant.set_switch(closed)
        else:
            self.switches.append((t_s, closed))

    def catch_up(self) -> None:
        """Integrate through the switches noted since the plant was last integrated."""
        for t_s, closed in self.switches:
            if t_s - self.to > EPS_S:
                self.plant.step(t_s - self.to)
                self.to = t_s
            self.plant.set_switch(closed)
        self.switches.clear()

    def run_to(self, t_s: float) -> None:
        """Integrate to ``t_s`` through the noted switches."""
        self.catch_up()
        if t_s - self.to > EPS_S:
            self.plant.step(t_s - self.to)
        self.to = t_s
