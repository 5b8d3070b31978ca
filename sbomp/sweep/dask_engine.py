"""``--engine dask``: the tasks on a Dask ``distributed`` cluster (the optional extra).

``--address tcp://HOST:PORT`` (or a scheduler file ``*.json``) connects to a running cluster
(``dask scheduler`` on one machine, ``dask worker ADDRESS --nthreads 1`` on each); without an
address a local cluster of ``workers`` single-threaded worker processes is started for the sweep
and stopped after it.

Fault tolerance is the scheduler's: a task whose worker dies (or leaves) is rerun on another
worker; a task whose workers died ``distributed.scheduler.allowed-failures`` + 1 times
(default 4) is reported as a machine failure (``KilledWorker``). The retries are counted by a
small scheduler plugin installed for the sweep (a task's attempts are its transitions into
``processing``), so the count includes workers retired gracefully and results lost before the
driver fetched them, which the scheduler's own ``suspicious`` counter leaves out.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from sbomp.sweep import (
    MACHINE,
    Engine,
    EngineConfig,
    EngineError,
    Outcome,
    Task,
    outcome_of,
    probe_worker,
    run_attempt,
    warm_worker,
)

#: how long to wait for the first worker of a running cluster [s]
WORKER_TIMEOUT = 60.0


def _install_counter(name: str, dask_scheduler: Any = None) -> None:
    """Run on the scheduler: a plugin counting, per task key, the attempts (transitions into
    ``processing``): more than one means a worker died or left while running the task or
    before its result was fetched. Shipped by value (:func:`_ship_by_value`)."""
    from distributed.diagnostics.plugin import SchedulerPlugin

    class _AttemptCounter(SchedulerPlugin):
        def __init__(self) -> None:
            self.counts: dict[str, int] = {}

        def transition(self, key: Any, start: str, finish: str, *args: Any, **kw: Any) -> None:
            if finish == "processing":
                self.counts[str(key)] = self.counts.get(str(key), 0) + 1

    dask_scheduler.add_plugin(_AttemptCounter(), name=name)


def _pop_retries(name: str, keys: list[str], dask_scheduler: Any = None) -> list[int]:
    """Run on the scheduler: the retries of finished tasks (their attempts - 1), forgotten."""
    plugin = dask_scheduler.plugins.get(name)
    counts = plugin.counts if plugin is not None else {}
    return [max(int(counts.pop(key, 1)) - 1, 0) for key in keys]


def _remove_counter(name: str, dask_scheduler: Any = None) -> None:
    if name in dask_scheduler.plugins:
        dask_scheduler.remove_plugin(name=name)


class DaskEngine(Engine):
    """A Dask client of a running cluster (``cfg.address``) or of a local cluster."""

    name = "dask"

    def __init__(self, cfg: EngineConfig) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError as e:
            raise EngineError(
                f"--engine: dask needs the optional extra: pip install -e '.[distributed]' ({e})"
            ) from None
        _ship_by_value()
        self.cluster: Any = None
        self.client: Any = None
        try:
            if cfg.address is None:
                self.cluster = LocalCluster(
                    n_workers=cfg.resolved_workers(),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",  # any free port (8787 may be taken)
                    silence_logs=logging.ERROR,
                )
                self.client = Client(self.cluster)
            elif cfg.address.endswith(".json"):
                self.client = Client(scheduler_file=cfg.address, timeout=30)
            else:
                self.client = Client(cfg.address, timeout=30)
            self.client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
        except (OSError, TimeoutError) as e:
            self.close()
            raise EngineError(f"--address: cannot use the Dask cluster {cfg.address}: {e}") from e
        self.address = cfg.address if cfg.address is not None else None
        info = self.client.scheduler_info()
        self.workers = int(sum(w.get("nthreads", 1) for w in info["workers"].values()))
        self.plugin = f"sbomp-sweep-retries-{uuid.uuid4().hex[:12]}"
        self.client.run_on_scheduler(_install_counter, self.plugin)

    def warm(self, modules: tuple[str, ...]) -> None:
        """Import ``modules`` on every worker now (and compute its versions)."""
        self.client.run(warm_worker, modules)

    def worker_view(self, probe: Path) -> dict[str, dict[str, Any]]:
        return dict(self.client.run(probe_worker, str(probe)))

    def retries_of(self, keys: list[str]) -> list[int]:
        return [int(r) for r in self.client.run_on_scheduler(_pop_retries, self.plugin, keys)]

    def map_unordered(self, fn: Callable[[Any], Any], tasks: list[Task]) -> Iterator[Outcome]:
        """Submit every task; yield the outcomes in batches of the tasks finished meanwhile:
        their results are fetched by the client in the background as each task ends
        (``with_results``), and one scheduler call per batch asks their retries."""
        from distributed import as_completed

        token = uuid.uuid4().hex[:8]
        futures = {}
        for t in tasks:
            key = f"sbomp-sweep-{token}-{t.key}"
            futures[self.client.submit(run_attempt, fn, t.payload, key=key, pure=False)] = t
        remaining = set(futures)
        done = as_completed(list(futures), with_results=True, raise_errors=False)
        try:
            for batch in done.batches():
                retries = self.retries_of([str(fut.key) for fut, _ in batch])
                for (fut, att), n in zip(batch, retries, strict=True):
                    remaining.discard(fut)
                    yield self._outcome(futures[fut], fut, att, n)
        finally:
            if remaining:
                self.client.cancel(list(remaining))

    @staticmethod
    def _outcome(task: Task, fut: Any, att: Any, retries: int) -> Outcome:
        """A finished future's outcome: its attempt's, or a machine failure (its workers
        died: KilledWorker; or it was cancelled)."""
        status = fut.status
        fut.release()
        if status == "finished":
            return outcome_of(task.key, att, retries)
        e = att[1] if isinstance(att, tuple) and len(att) == 3 else att  # (type, exc, tb)
        return Outcome(task.key, MACHINE, error=f"{type(e).__name__}: {e}", retries=retries)

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            try:
                if getattr(self, "plugin", None):
                    client.run_on_scheduler(_remove_counter, self.plugin)
            except Exception:  # the cluster may be gone already
                pass
            client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None


def _ship_by_value() -> None:
    """The scheduler may not have sbomp installed: its helpers here travel by value."""
    import sys

    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
