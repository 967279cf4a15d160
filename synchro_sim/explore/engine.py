"""Where the runs of a study execute: Dask (a LocalCluster or an existing scheduler), or this process.

:class:`Engine` maps batches of samples onto Dask workers and collects the
results by sample index as they finish, so a study gives the same numbers
for any number of workers, any scheduler and any completion order. A
LocalCluster by default has one single-threaded worker process per core;
``scheduler`` connects to a cluster started with ``dask scheduler`` /
``dask worker`` instead. ``in_process`` runs the same batches here (the
reference of the benchmarks, and small sweeps that would not repay a
cluster start).
"""
from __future__ import annotations

import atexit
import logging
import math
import os
from dataclasses import replace

import numpy as np
from tqdm import tqdm

from ..params import Params
from ..profiles import PaperProfile
from ..simulate import simulate
from .runs import RunBatch, run_batch

#: Runs per Dask task at most: enough work per task to hide its ~1.7 ms of scheduling,
#: few enough that results stream to disk and the progress bar moves.
MAX_BATCH = 200
#: Tasks per worker at least, so that the work balances across workers.
TASKS_PER_WORKER = 4
#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT_S = 5.0


def _warm_worker() -> None:
    """Import the model and load its compiled kernels on a worker before the first batch."""
    simulate(Params(), PaperProfile())


def _apply(fn, items):
    """One Dask task of :meth:`Engine.map`: ``fn`` over a batch of items."""
    return [fn(x) for x in items]


class Engine:
    """A Dask client (or none, in process) with the study's batching and progress bar.

    Parameters
    ----------
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://host:8786``).
    workers : int or None
        Worker processes of the LocalCluster (default: the cores).
    in_process : bool
        No Dask: run the batches in this process.
    progress : bool
        Show the progress bar (runs done, runs/s, ETA) on stderr.
    """

    def __init__(self, *, scheduler: str | None = None, workers: int | None = None, in_process: bool = False,
                 progress: bool = True):
        self.scheduler = scheduler
        self.workers = workers or os.cpu_count() or 1
        self.in_process = in_process and scheduler is None
        self.progress = progress
        self.client = None
        self._cluster = None

    # ------------------------------------------------------------ lifetime
    def start(self) -> "Engine":
        """Start the LocalCluster or connect to the scheduler; ValueError (one line) if unreachable."""
        if self.in_process or self.client is not None:
            return self
        from dask.distributed import Client, LocalCluster  # noqa: PLC0415 - dask.distributed: 0.2-0.35 s; only when Dask is used

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise ValueError(f"--scheduler {self.scheduler}: cannot reach the Dask scheduler ({reason})") \
                    from None
            info = self.client.scheduler_info()
            self.workers = max(1, len(info.get("workers", {})))
        else:
            self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
        # every worker loads the kernels now, so the first batches (and the ETA) do not carry it
        self.client.run(_warm_worker)
        return self

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> "Engine":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def where(self) -> str:
        if self.in_process:
            return "this process"
        if self.scheduler:
            return f"Dask scheduler {self.scheduler} ({self.workers} workers)"
        return f"Dask LocalCluster ({self.workers} workers)"

    # -------------------------------------------------------------- mapping
    def batch_size(self, n: int) -> int:
        """Runs per task for ``n`` runs."""
        return max(1, min(MAX_BATCH, math.ceil(n / (TASKS_PER_WORKER * self.workers))))

    def _batches(self, index: np.ndarray):
        b = self.batch_size(len(index))
        return [index[i:i + b] for i in range(0, len(index), b)]

    def _completed(self, fn, payloads):
        """(position, result) of each payload as it finishes."""
        if self.in_process:
            for n, p in enumerate(payloads):
                yield n, fn(*p)
            return
        from dask.distributed import as_completed  # noqa: PLC0415 - dask.distributed: only when Dask is used

        futures = [self.client.submit(fn, *p, pure=False) for p in payloads]
        position = {f.key: n for n, f in enumerate(futures)}
        try:
            for fut, res in as_completed(futures, with_results=True):
                yield position[fut.key], res
        finally:
            for f in futures:
                f.cancel()

    def run_samples(self, template: RunBatch, X: np.ndarray, *, store=None, group: str = "samples",
                    desc: str = "runs", offset: int = 0) -> np.ndarray:
        """Outputs of every row of ``X`` (shape (len(X), len(outputs))), in row order.

        With a ``store``, samples already there (``--resume``) are not run
        again, and each finished batch is written at once. ``offset`` numbers
        the samples of ``X`` from ``offset`` in the store.
        """
        X = np.asarray(X, dtype=float)
        n = len(X)
        Y = np.full((n, len(template.outputs)), math.nan)
        done = np.zeros(n, dtype=bool)
        if store is not None:
            idx, Xd, Yd = store.read(group)
            sel = (idx >= offset) & (idx < offset + n)
            idx, Xd, Yd = idx[sel] - offset, Xd[sel], Yd[sel]
            if len(idx) and not np.array_equal(Xd, X[idx]):
                raise ValueError(f"--resume: the stored samples of {group} differ from this study's")
            Y[idx] = Yd
            done[idx] = True
        todo = np.flatnonzero(~done)
        batches = self._batches(todo)
        bar = tqdm(total=n, initial=int(done.sum()), desc=desc, unit="run", disable=not self.progress,
                   smoothing=0.1, leave=False)
        try:
            payloads = [(replace(template, X=X[b]),) for b in batches]
            for pos, Yb in self._completed(run_batch, payloads):
                b = batches[pos]
                Y[b] = Yb
                if store is not None:
                    store.write(group, b + offset, X[b], Yb)
                bar.update(len(b))
        finally:
            bar.close()
        return Y

    def map(self, fn, items, *, desc: str = "runs") -> list:
        """``[fn(x) for x in items]``, computed in batches on the engine (``fn`` must be importable)."""
        items = list(items)
        batches = self._batches(np.arange(len(items)))
        out = [None] * len(items)
        bar = tqdm(total=len(items), desc=desc, unit="run", disable=not self.progress, leave=False)
        try:
            for pos, res in self._completed(_apply, [(fn, [items[i] for i in b]) for b in batches]):
                for i, r in zip(batches[pos], res):
                    out[i] = r
                bar.update(len(res))
        finally:
            bar.close()
        return out


_SHARED: dict[int, Engine] = {}


def local_engine(workers: int, *, progress: bool = True) -> Engine:
    """An engine for ``workers`` processes that lives until the interpreter exits.

    One worker runs in this process; more share one LocalCluster for every
    study of the session (a cluster start costs most of a second).
    """
    if workers <= 1:
        return Engine(in_process=True, progress=progress)
    eng = _SHARED.get(workers)
    if eng is None:
        eng = _SHARED[workers] = Engine(workers=workers).start()
        atexit.register(eng.close)
    eng.progress = progress
    return eng
