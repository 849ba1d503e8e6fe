"""Which compiled kernels a process holds, and whether any was compiled or loaded after a mark.

A numba kernel is compiled (or loaded from the on-disk cache) at its *first call* with a new
type signature. A call first made inside the 1 Hz loop -- a code path first reached late: the
warm restart's coast, a mode change, a sensor fault -- then costs the cycle that makes it
0.1-3 s of cache load, or 10-60 s of compilation on a cold cache: at 60x real time that is a
silence of tens to thousands of simulated seconds and a switch-watchdog trip nobody planned
(issue 23). The processes warm every kernel before step 0; this module makes that checkable:

- :meth:`KernelWatch.mark`, called when the process is ready (just before it answers, or
  sends, step 0), counts the signatures of every numba dispatcher of the project's packages
  (module-level objects of :data:`jitcache.PACKAGES` modules in ``sys.modules``);
- :meth:`KernelWatch.report`, called at the end, counts them again: a dispatcher with more
  signatures than at the mark was compiled or loaded inside the loop (``in_loop``); numba's
  ``numba:compile`` event (fired for real compilations only, not cache loads) counts the
  compilations before and after the mark (``compiled``, ``compiled_in_loop``).

``in_loop`` empty is the invariant (hil_tests/test_no_silence.py). The counts at the mark
differ with the cache (a kernel loaded from the cache brings its callees inlined, a fresh
compilation also gives each callee's dispatcher a signature): only the growth matters.

numba is imported only by :meth:`KernelWatch.start`, so that importing this module costs
nothing in a process without compiled code.

**The collector, too** (:class:`GcWatch`). After the imports and the kernels a process holds
~125 000-230 000 objects that Python's cyclic collector tracks; a full (generation 2)
collection walks them all: 0.3-0.7 s measured on a loaded 2-core host (issue 23), 20-40 steps
of a 60x run. :class:`GcWatch` reports every collection after the mark (count per generation,
the longest), so that a run shows whether one landed in the loop (none did in 3000 cycles of
edt-fsw's cycle path: its objects die young).
"""
from __future__ import annotations

import gc
import sys
import time

from jitcache import PACKAGES


def dispatchers(packages=PACKAGES) -> dict:
    """``module.qualname`` -> numba dispatcher, for every one the loaded project modules hold."""
    from numba.core.dispatcher import Dispatcher

    found = {}
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] not in packages or module is None:
            continue
        for obj in list(vars(module).values()):
            if isinstance(obj, Dispatcher):
                fn = obj.py_func
                found[f"{fn.__module__}.{fn.__qualname__}"] = obj
    return found


def signatures(packages=PACKAGES) -> dict[str, int]:
    """``module.qualname`` -> number of signatures (compiled or loaded), for those with any."""
    out = {}
    for name, d in dispatchers(packages).items():
        n = len(d.overloads)
        if n:
            out[name] = n
    return out


class KernelWatch:
    """Counts compilations from :meth:`start` on and signature growth after :meth:`mark`."""

    def __init__(self, packages=PACKAGES):
        self.packages = packages
        self.at_mark: dict[str, int] | None = None
        self.compiled: list[str] = []           # every compilation seen, in order
        self.compiled_at_mark = 0
        self._listener = None

    def start(self) -> "KernelWatch":
        """Listen to numba's compile events (call before the warm-up)."""
        from numba.core import event

        watch = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                d = ev.data.get("dispatcher")
                fn = getattr(d, "py_func", None)
                watch.compiled.append(f"{fn.__module__}.{fn.__qualname__}" if fn else "?")

            def on_end(self, ev):
                pass

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def mark(self) -> dict[str, int]:
        """The process is ready: remember every dispatcher's signature count."""
        self.at_mark = signatures(self.packages)
        self.compiled_at_mark = len(self.compiled)
        return self.at_mark

    def report(self) -> dict:
        """The ``jit`` entry of a process's stats (module doc); ``in_loop`` lists the
        dispatchers that gained a signature after the mark, with how many."""
        now = signatures(self.packages)
        before = self.at_mark if self.at_mark is not None else {}
        grown = {name: n - before.get(name, 0) for name, n in sorted(now.items())
                 if n > before.get(name, 0)}
        after = self.compiled[self.compiled_at_mark:] if self.at_mark is not None else []
        return {"marked": self.at_mark is not None,
                "kernels_at_mark": len(before), "signatures_at_mark": sum(before.values()),
                "signatures_now": sum(now.values()),
                "compiled": self.compiled_at_mark if self.at_mark is not None
                else len(self.compiled),
                "in_loop": grown if self.at_mark is not None else {},
                "compiled_in_loop": sorted(set(after))}


class GcWatch:
    """The cyclic collector's runs after :meth:`mark`: count and longest per generation."""

    def __init__(self):
        self.marked = False
        self.runs = [0, 0, 0]
        self.longest_ms = [0.0, 0.0, 0.0]
        self.total_ms = 0.0
        self._t0 = None

    def _callback(self, phase, info) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        if self._t0 is None or not self.marked:
            return
        ms = 1e3 * (time.perf_counter() - self._t0)
        g = int(info.get("generation", 0))
        self.runs[g] += 1
        self.longest_ms[g] = max(self.longest_ms[g], ms)
        self.total_ms += ms

    def mark(self) -> "GcWatch":
        """The loop starts: count from now on."""
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)
        self.marked = True
        return self

    def report(self) -> dict:
        return {"frozen": gc.get_freeze_count(), "runs": list(self.runs),
                "longest_ms": [round(v, 3) for v in self.longest_ms],
                "total_ms": round(self.total_ms, 3)}


#: The file a process writes once its kernels are in (set by ``edt-bench run`` per child).
READY_ENV = "EDT_READY_FILE"


def announce_ready(what: dict, env=None) -> str | None:
    """Write ``what`` (JSON) to ``$EDT_READY_FILE`` atomically, when it is set: the supervisor
    waits for it, however long the kernels took to compile, before it counts the run's
    start-up (``bench.loop.supervisor``). Returns the path, or None."""
    import json
    import os

    path = (os.environ if env is None else env).get(READY_ENV)
    if not path:
        return None
    try:
        with open(path + ".tmp", "w") as fh:
            json.dump({"pid": os.getpid(), **what}, fh)
        os.replace(path + ".tmp", path)
    except OSError as exc:
        print(f"warning: cannot write the ready file {path}: {exc}", file=sys.stderr)
        return None
    return path


__all__ = ["KernelWatch", "GcWatch", "announce_ready", "READY_ENV", "dispatchers",
           "signatures"]
