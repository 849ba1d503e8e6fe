"""The plant node: the plant process's per-step loop (``python -m bench.commands.plant``), its
bus I/O, plausibility checks, per-step records, pacing, switch unit and start-up handshake."""
