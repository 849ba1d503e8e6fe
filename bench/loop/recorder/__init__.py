"""The recorder: the third observer of the bus (``RUN/bus.log``), its passive per-frame checks
and the run's bus-integrity counts."""
