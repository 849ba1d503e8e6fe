"""What the process faults may do to a run's children: the narrow interface they get.

:class:`bench.faults.process.ProcessFaults` and its actions (kill, stop, restart, an attack's
injector child) see the run through :class:`Children` only: spawn, kill, stop and continue a
named child, the run folder, the children's environment, the bus configuration and the run's
event log. They never see the supervisor, its process table or its other state. The
supervisor hands over :class:`bench.loop.run_children.RunChildren`; a test may hand over any
object with these members.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Protocol


class Children(Protocol):
    """A run's children, as the faults may touch them (``name``: ``"fsw"``, ``"plant"``)."""

    #: The run folder (an attack's injector writes its log and its JSON there).
    run_dir: Path
    #: The environment the run's children get (the bus they share).
    env: Mapping[str, str]
    #: The run's resolved bus configuration (protocols.bus.resolve_bus_config).
    bus_cfg: Mapping

    def kill(self, name: str) -> int:
        """SIGKILL child ``name``; return its pid."""

    def stop(self, name: str) -> None:
        """SIGSTOP child ``name``."""

    def cont(self, name: str) -> None:
        """SIGCONT child ``name``."""

    def respawn(self, name: str) -> int:
        """Wait for child ``name`` to have exited, start its command again; the new pid."""

    def event(self, text: str) -> None:
        """Record ``text`` among the run's events and tell the operator."""
