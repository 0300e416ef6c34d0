"""Several shapes optimised at once on dask.distributed workers (``--parallel-shapes K``).

A deviation from the thesis's strict shape-wise order (issue #14): the shapes of an iteration's
random order are taken ``K`` at a time, each optimised by its own worker against the same
snapshot of the others, and the ``K`` results are then committed one after another, in that
order, to the run and to every worker's replica of it. Each worker holds a full replica of the
run (built once from the database and the run's state; then only the committed shapes travel),
and replicas commit with the same arithmetic as the run itself, so they stay bit-identical and
the result depends on ``K`` and the seed only, not on timing or on which worker ran what.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..errors import FacespaceError


class ShapeWorker:
    """A replica of a run on one dask worker (a dask actor): ``make(db, options, initial)``
    builds the run, which then takes over ``state`` (the run's ``state()``)."""

    def __init__(self, make: Callable, db, options, state: dict, initial=None):
        self.run = make(db, options, initial)
        self.run.load_state(state)

    def optimised(self, q: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """Shape ``q`` optimised against the replica's state (left unchanged)."""
        return (q, *self.run.optimised(q))

    def commit(self, updates: Sequence[tuple]) -> int:
        """Commit ``(q, alpha, rot, trans)`` updates in order; returns their count."""
        for q, alpha, rot, trans in updates:
            self.run.commit(q, alpha, rot, trans)
        return len(updates)


class ShapePool:
    """``workers`` replicas of ``run`` on a local dask.distributed cluster (one single-threaded
    process each) or on the cluster at ``scheduler``; a context manager.

    Parameters
    ----------
    run : facespace.groupwise.optimize._Run
        The run (its current state is copied to every worker; a replica is built from its
        class, database and options).
    workers : int
        ``K``: shapes optimised at once.
    scheduler : str, optional
        Address of a running dask scheduler (with at least ``workers`` workers).
    """

    def __init__(self, run, workers: int, scheduler: str | None = None):
        # imported here: dask.distributed takes a second to import, and most runs never need it
        from dask.distributed import Client, LocalCluster

        self.run = run
        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise FacespaceError(f"cannot reach the dask scheduler {scheduler!r}: "
                                     f"{exc}") from None
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                        processes=True, dashboard_address=None,
                                        silence_logs=40)
            self.client = Client(self.cluster)
        try:
            addresses = sorted(self.client.scheduler_info()["workers"])[:workers]
            if len(addresses) < workers:
                raise FacespaceError(f"{workers} parallel shapes need {workers} dask workers; "
                                     f"the scheduler has {len(addresses)}")
            db = self.client.scatter(run.db, broadcast=True)
            state, = self.client.scatter([{k: np.array(v) for k, v in run.state().items()}],
                                         broadcast=True)
            futures = [self.client.submit(ShapeWorker, type(run), db, run.opt, state,
                                          run.initial, actor=True, workers=[a], pure=False)
                       for a in addresses]
            self.actors = [f.result() for f in futures]
        except BaseException:
            self.close()
            raise

    def step(self, group: Sequence[int]) -> None:
        """Optimise the shapes ``group`` (at most one per worker) against the current state,
        then commit them in order here and in every replica."""
        calls = [actor.optimised(int(q)) for actor, q in zip(self.actors, group, strict=False)]
        updates = [c.result() for c in calls]
        commits = [actor.commit(updates) for actor in self.actors]
        for q, alpha, rot, trans in updates:
            self.run.commit(q, alpha, rot, trans)
        for c in commits:
            c.result()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["ShapePool", "ShapeWorker"]
