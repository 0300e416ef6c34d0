"""Resumable batch runs on dask.distributed.

Each item names the output file that proves it is done; items whose output exists are skipped,
so an interrupted run continues where it stopped. Workers write their results atomically.
By default a ``LocalCluster`` (one single-threaded worker process per core) is started; pass a
scheduler address to use an existing cluster.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable


@dataclass(frozen=True)
class BatchItem:
    """One unit of work: ``func(**kwargs)`` must write ``output`` (atomically)."""

    key: str
    output: str
    kwargs: dict = field(default_factory=dict)


def _run_one(func, item: BatchItem):
    t0 = time.perf_counter()
    try:
        result = func(**item.kwargs)
        return {"key": item.key, "ok": True, "seconds": time.perf_counter() - t0,
                "result": result}
    except Exception as e:  # reported per item; the batch goes on
        return {"key": item.key, "ok": False, "seconds": time.perf_counter() - t0,
                "error": f"{type(e).__name__}: {e}"}


def run_batch(func: Callable[..., dict], items: list[BatchItem], workers: int | None = None,
              scheduler: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Run ``func`` over ``items`` on dask.distributed; returns one record per item.

    Records: ``key``, ``ok``, ``seconds`` and ``result`` (func's return value) or ``error``;
    skipped items (output already there) have ``skipped: True``.
    """
    todo = [it for it in items if not Path(it.output).exists()]
    records = [{"key": it.key, "ok": True, "skipped": True, "seconds": 0.0}
               for it in items if Path(it.output).exists()]
    done = len(records)
    if progress:
        progress(done, len(items))
    if not todo:
        return records
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        n = workers or max(1, min(os.cpu_count() or 1, len(todo)))
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    try:
        futures = [client.submit(_run_one, func, it, key=f"facespace-{it.key}-{i}", pure=False)
                   for i, it in enumerate(todo)]
        for fut in as_completed(futures):
            records.append(fut.result())
            done += 1
            if progress:
                progress(done, len(items))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return records
