"""The Table 1 Monte Carlo on a Dask cluster: chunks of runs as tasks, gathered in run order.

Runs are seeded individually (``SeedSequence(seed).spawn(runs)[i]``), so the arrays -- and the
statistics -- are identical to the local path whatever the partition (tested).

This module knows Dask, not the study: the caller hands it the chunk task (a module-level
function, so that Dask pickles it by reference), which is how
:mod:`bench.studies.montecarlo` uses it without being imported back.
"""
from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from bench.errors import BenchError

def _client(scheduler, workers):
    """(client, cluster or None, where) for a scheduler address or a local thread cluster."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise BenchError(f"montecarlo: Dask distributed is not installed ({exc})") from None
    if scheduler:
        try:
            return Client(scheduler, timeout=20), None, f"dask scheduler {scheduler}"
        except (OSError, TimeoutError) as exc:
            raise BenchError(f"montecarlo: cannot reach the Dask scheduler {scheduler} "
                             f"({exc}); start one with 'dask scheduler' and workers with "
                             f"'dask worker {scheduler}', or drop --scheduler") from None
    cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=False,
                           dashboard_address=None)
    return Client(cluster), cluster, f"dask LocalCluster, {workers} thread workers"


def simulate_on_dask(task, cfg, runs, scheduler=None, workers=None, chunk_runs=None, log=None):
    """Simulate ``runs`` on Dask; returns (arrays dict in run order, where).

    ``task(cfg_dict, run_indices)`` simulates one chunk and returns a dict of arrays whose
    first axis is the run, with the runs' indices under ``"run_index"``."""
    client, cluster, where = _client(scheduler, workers)
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        chunk = chunk_runs or max(1, math.ceil(len(runs) / (4 * n_workers)))
        d = asdict(cfg)
        futures = [client.submit(task, dict(d, fsw=dict(d["fsw"])), runs[i:i + chunk],
                                 pure=False) for i in range(0, len(runs), chunk)]
        if log:
            log(f"montecarlo: {len(futures)} chunks of <= {chunk} runs on {where}")
        parts = client.gather(futures)
        client.close()
    finally:
        if cluster is not None:
            cluster.close()
    pos = np.argsort(np.concatenate([p["run_index"] for p in parts]))
    keys = [k for k in parts[0] if k != "run_index"]
    return {k: np.concatenate([p[k] for p in parts])[pos] for k in keys}, where
