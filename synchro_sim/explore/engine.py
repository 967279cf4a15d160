"""Where the runs of a study execute: Dask (a LocalCluster or an existing scheduler), or this process.

:class:`Engine` hands slices of the samples to Dask workers and collects the
results by sample index as they finish, so a study gives the same numbers
for any number of workers, any scheduler, any batching and any completion
order. A LocalCluster by default has one single-threaded worker process per
core; ``scheduler`` connects to a cluster started with ``dask scheduler`` /
``dask worker`` instead. ``in_process`` runs the same batches here (the
reference of the benchmarks, and small sweeps that would not repay a
cluster start).

What the main process and the cluster start cost, since on a small machine
they take the cores the runs need:

* The LocalCluster starts when the first study begins, in a thread of the
  main process. Until its workers are up a stand-in worker
  (:mod:`.interim`), forked from the main process at idle priority, runs
  the study's first batches on the core the start leaves free: it gets a
  batch while the main process runs one itself (which gives the run rate),
  then about :data:`LAUNCH_S` of work while the main process imports Dask
  and forks the forkserver, so that both cores work from the first moment.
  Its results are the workers' results (a run depends only on its sample);
  what it still holds when the workers are up and does not finish soon
  after, the workers run again.
* The LocalCluster's workers are forked from a forkserver that is itself a
  fork of the main process (:func:`_fork_forkserver`), with Dask and the
  model imported and the compiled kernels loaded: a worker starts in a few
  ms, pays neither the imports nor the kernel loading, and never re-imports
  the main script. The whole start costs about 0.4 s of CPU (a spawned
  forkserver alone took 1 s, the fallback where a fork is not possible).
* Dask's per-process housekeeping (the statistical profiler that samples
  each worker every 10 ms, the 20 ms event-loop tick, the 100 ms memory
  monitor, work stealing, the active memory manager, the cluster's and the
  client's polling of the scheduler) is off or runs at a slower pace
  (:data:`LOCAL_CONFIG`): about 10 ms of CPU per second for the idle
  cluster.
* Batches are sized from the measured run rate: about :data:`TASK_S` of
  work per task, so that the cost of a task (about 13 ms of CPU on a 2-core
  machine, shared by the main process (scheduler, client, the Parquet part)
  and the worker) stays small whatever a run costs, and smaller towards the
  end (guided self-scheduling), so that the workers finish together. Each
  worker holds :data:`IN_FLIGHT` tasks, so it never waits for the main
  process between two of them.
"""
from __future__ import annotations

import atexit
import json
import logging
import math
import multiprocessing
import os
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass, replace
from multiprocessing import connection, forkserver, resource_tracker, spawn

import numpy as np
from tqdm import tqdm

from ..params import Params
from ..profiles import PaperProfile
from ..simulate import simulate
from .interim import Interim, InterimLost
from .runs import RunBatch, run_batch

#: Seconds of work per task once the run rate is known.
TASK_S = 2.0
#: Seconds of work of a batch of the stand-in worker (:mod:`.interim`) while the LocalCluster starts: short,
#: since what it holds when the workers are up and does not finish soon after is run again by them.
START_TASK_S = 0.05
#: Seconds of work the stand-in worker is handed before this process imports Dask (0.2 s of CPU) and forks the
#: forkserver, so that it keeps the other core busy meanwhile.
LAUNCH_S = 0.3
#: Seconds the stand-in worker has, once the workers are up, to finish the batches it holds.
INTERIM_GRACE_S = 2 * START_TASK_S
#: Seconds of work of the smallest task at the end of a study (its cost stays below ~5 %).
MIN_TASK_S = 0.05
#: Runs of the first tasks, before a rate is measured.
FIRST_BATCH = 8
#: Guided self-scheduling: a task takes at most 1 / (GUIDED * worker threads) of the runs not yet handed out.
GUIDED = 2
#: Tasks held per worker thread: one runs while the next waits there.
IN_FLIGHT = 2
#: Environment variable that tells the forkserver (:mod:`.preload`) the main script, which the forked workers
#: need not import, and the environment to restore.
FORKSERVER_ENV = "SYNCHRO_EXPLORE_FORKSERVER"
#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT_S = 5.0
#: Modules the LocalCluster's forkserver imports before it forks the workers: Dask, and the model with its
#: kernels loaded (and the main script, see :mod:`.preload`).
PRELOAD = ["distributed", "synchro_sim.explore.preload"]
#: Dask settings of the LocalCluster (its scheduler, nannies and workers).
LOCAL_CONFIG = {
    "distributed.worker.multiprocessing-method": "forkserver",
    "distributed.worker.profile.enabled": False,        # samples each worker's stack every 10 ms
    "distributed.admin.tick.interval": "1s",            # event-loop health check, 20 ms
    "distributed.admin.system-monitor.interval": "5s",  # CPU/memory/network samples for the dashboard, 500 ms
    "distributed.worker.memory.monitor-interval": "1s",  # the nannies' memory check, 100 ms
    # every worker holds IN_FLIGHT tasks of about the same length: nothing to balance (each 1 s)
    "distributed.scheduler.work-stealing": False,
    # the results are fetched once by the client, never replicated: nothing to reduce (each 2 s)
    "distributed.scheduler.active-memory-manager.start": False,
    "distributed.deploy.cluster-repr-interval": "10s",   # the cluster's worker list for its repr, 500 ms
    "distributed.client.scheduler-info-interval": "10s",  # the client's copy of the scheduler's info, 2 s
}


def warm_worker() -> None:
    """Import the model and load its compiled kernels on a worker before the first batch."""
    simulate(Params(), PaperProfile())


def _apply(fn, items):
    """One Dask task of :meth:`Engine.map`: ``fn`` over a batch of items."""
    return [fn(x) for x in items]


def _timed(fn, *args):
    """``fn(*args)``, when it started (epoch s), the seconds it took, the CPU seconds of its thread and the
    process that ran it."""
    # the wall interval encloses the CPU one, so the CPU seconds can exceed the wall seconds only by the
    # kernel's accounting of the CPU clock, not by the order of the readings
    start, t0, c0 = time.time(), time.perf_counter(), time.thread_time()
    out = fn(*args)
    cpu = time.thread_time() - c0
    return out, (os.getpid(), start, time.perf_counter() - t0, cpu)


@dataclass
class Batches:
    """Consecutive slices of ``todo`` (sample positions), sized from the measured run rate.

    A slice holds about :data:`TASK_S` seconds of work (:data:`FIRST_BATCH`
    runs until a rate is known: measured here, or ``prior_rate``, that of the
    engine's previous batches of the same function), at most 1 / (GUIDED *
    ``slots``) of what is left, and at least :data:`MIN_TASK_S` of work: the
    batches shrink towards the end, so the last ones finish close together.
    The slicing decides only which worker runs a sample, never its result.
    """

    todo: np.ndarray
    slots: int
    prior_rate: float = 0.0
    handed: int = 0
    runs_timed: int = 0
    seconds: float = 0.0

    def record(self, runs: int, seconds: float) -> None:
        """A batch of ``runs`` took ``seconds`` of work."""
        self.runs_timed += runs
        self.seconds += seconds

    @property
    def rate(self) -> float:
        """Runs per second of one worker thread: measured, else ``prior_rate`` (0: not known)."""
        return self.runs_timed / self.seconds if self.seconds > 0.0 else self.prior_rate

    def take(self, task_s: float | None = None) -> np.ndarray | None:
        """The next slice, about ``task_s`` (default :data:`TASK_S`) of work, or None when every position is
        handed out."""
        left = len(self.todo) - self.handed
        if left <= 0:
            return None
        task_s = TASK_S if task_s is None else task_s
        share = math.ceil(left / (GUIDED * self.slots))
        rate = self.rate
        if rate > 0.0:
            size = max(min(int(rate * task_s), share), int(rate * MIN_TASK_S), 1)
        else:
            size = min(FIRST_BATCH, share)
        b = self.todo[self.handed:self.handed + size]
        self.handed += len(b)
        return b


def start_forkserver() -> None:
    """Start the forkserver of the LocalCluster's workers; it loads the model while this process goes on.

    Idempotent (one forkserver per process). :class:`Engine` calls it before
    it starts the LocalCluster's scheduler; a command can call it earlier, so
    that the forkserver's loading overlaps its own imports. The forkserver is
    a fork of this process (:func:`_fork_forkserver`) where the platform
    allows, else a fresh interpreter that imports the model (:mod:`.preload`).
    """
    if _fork_forkserver():
        return
    # no Dask import here: this process imports distributed (0.3 s) while the forkserver starts. The
    # environment each Nanny sets for a worker (one BLAS thread, ...) reaches the forked workers as it does
    # in Dask's own forkserver mode: the worker process sets it first thing, after the preloaded imports.
    multiprocessing.get_context("forkserver").set_forkserver_preload(PRELOAD)
    # Python 3.11's forkserver (python -c) would search the working directory first and ignore this
    # process's sys.path, so it could import another copy of a package than this process did: it gets
    # this process's path instead, and restores the environment in preload before it forks a worker.
    # It also learns the script each worker would import again (none for python -m / -c).
    names = ("PYTHONPATH", "PYTHONSAFEPATH", FORKSERVER_ENV)
    saved = {k: os.environ.get(k) for k in names}
    setup = {"script": spawn.get_preparation_data("main").get("init_main_from_path"),
             "environ": {k: saved[k] for k in names[:2]}}
    try:
        os.environ["PYTHONSAFEPATH"] = "1"  # no working directory ahead of the path below
        os.environ["PYTHONPATH"] = os.pathsep.join(os.path.abspath(p) if p else os.getcwd() for p in sys.path)
        os.environ[FORKSERVER_ENV] = json.dumps(setup)
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _fork_forkserver() -> bool:
    """Start multiprocessing's forkserver as a fork of this process; False where that is not possible.

    A spawned forkserver is a new interpreter that imports Dask and the model
    and loads the compiled kernels: about 1 s of CPU on a core the runs need,
    before the first worker exists. A fork of this process has Dask and the
    model (and, where this process ran it, the kernels) already, and serves
    the Nannies' fork requests with multiprocessing's own loop
    (``forkserver.main``), so the workers forked from it start in a few ms
    with everything loaded and never import the main script again (it is
    their ``__main__`` already).

    It is forked before any thread of the cluster's start exists, as the
    stand-in worker is (:mod:`.interim`). This fills in the three fields that
    ``ForkServer.ensure_running`` would set; a Python whose forkserver has
    other fields (3.14 adds an authentication key) gets the spawned one.
    """
    fs = getattr(forkserver, "_forkserver", None)
    fields = ("_lock", "_forkserver_pid", "_forkserver_address", "_forkserver_alive_fd")
    if not hasattr(os, "fork") or not all(hasattr(fs, f) for f in fields) or hasattr(fs, "_forkserver_authkey"):
        return False
    # before the fork, so that the forkserver and the workers it forks have it too: once, not three times
    import distributed  # noqa: F401, PLC0415 - 0.2 s; only when a LocalCluster is wanted
    with fs._lock:
        if fs._forkserver_pid is not None:
            return True  # running (one that died is spawned again by multiprocessing when next needed)
        resource_tracker.ensure_running()  # the workers share this process's, as with ensure_running
        sys.stdout.flush()  # what is buffered here would be written again by every forked worker at its exit
        sys.stderr.flush()
        with socket.socket(socket.AF_UNIX) as listener:
            address = connection.arbitrary_address("AF_UNIX")
            listener.bind(address)
            os.chmod(address, 0o600)
            listener.listen()
            alive_r, alive_w = os.pipe()  # EOF in the forkserver once this process and its workers are gone
            pid = os.fork()
            if pid == 0:
                _serve_forks(listener.fileno(), alive_r, alive_w)  # does not return
            os.close(alive_r)
        fs._forkserver_address, fs._forkserver_alive_fd, fs._forkserver_pid = address, alive_w, pid
    return True


def _serve_forks(listener_fd: int, alive_r: int, alive_w: int) -> None:
    """The forked forkserver: load what the workers need that this process may not have, then serve."""
    code = 0
    try:
        os.close(alive_w)
        warm_worker()  # the compiled kernels, if the main process had not loaded them: ~0.4 s once
        forkserver.main(listener_fd, alive_r, [])
    except SystemExit:
        pass  # the main process and all the workers are gone
    except BaseException:  # noqa: BLE001 - said on stderr; the Nannies then fail to start their workers
        traceback.print_exc()
        code = 1
    finally:
        os._exit(code)  # never the main process's atexit handlers nor its finalizers


def _local_cluster(workers: int):
    """A LocalCluster of ``workers`` single-threaded worker processes, forked from the forkserver
    (:func:`start_forkserver`, called before), and its client."""
    import dask  # noqa: PLC0415 - with dask.distributed below: 0.2-0.35 s; only when Dask is used
    from dask.distributed import Client, LocalCluster  # noqa: PLC0415 - see above

    # The first time distributed starts a worker from a forkserver, it imports numpy, pandas and lz4 here
    # only to name them in a preload list that comes after ours and is ignored: pandas alone costs this
    # process 0.25 s to import and 1-2 s at exit. Marking its list as set skips that (should the private
    # name change, the imports only cost that time again).
    sys.modules["distributed.utils"]._forkserver_preload_set = True  # imported by dask.distributed
    with dask.config.set(LOCAL_CONFIG):  # the client's settings too
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)  # ":0": the HTTP server (health, metrics) on a free port
        try:
            return cluster, Client(cluster)
        except BaseException:
            cluster.close()
            raise


class Engine:
    """A Dask client (or none, in process) with the study's batching and progress bar.

    A LocalCluster starts in the background (:meth:`start`): until its
    workers are up, a study's batches run on a stand-in worker forked from
    this process (:mod:`.interim`), on the core the start leaves free while
    the forkserver loads the model (about a second).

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
        self._client = None
        self._cluster = None
        self._starting: threading.Thread | None = None  # the LocalCluster's start, while it runs
        self._start_error: BaseException | None = None
        self._interim: Interim | None = None  # the stand-in worker while the LocalCluster starts
        #: Worker threads (tasks that run at once); the LocalCluster's workers have one each.
        self.slots = 1 if self.in_process else self.workers
        #: Epoch seconds at which the LocalCluster was up (its client connected); None before.
        self.ready_at: float | None = None
        #: Batches of the last :meth:`run_samples` or :meth:`map` (in this process or on the workers), the
        #: seconds each process spent in them, and each batch as (process id, start epoch s, seconds,
        #: CPU seconds, runs).
        self.tasks = 0
        self.busy_s: dict[int, float] = {}
        self.timeline: list[tuple[int, float, float, float, int]] = []
        self._rates: dict[str, float] = {}  # runs/s of one worker thread, by task function

    # ------------------------------------------------------------ lifetime
    def start(self) -> "Engine":
        """Connect to the scheduler (ValueError, one line, if unreachable), or start the LocalCluster.

        The LocalCluster starts in a thread of this process and :meth:`start`
        returns at once; :attr:`client` waits for it.
        """
        if self.in_process or self._client is not None or self._starting is not None:
            return self
        if self.scheduler:
            self._connect()
            return self
        try:
            self._interim = Interim(warm_worker, _timed)  # forked before any thread of the start exists
        except (ValueError, OSError):  # no fork on this platform, or no memory for it: the workers do it all
            self._interim = None
        self._starting = threading.Thread(target=self._start_local_cluster, name="explore-cluster-start",
                                          daemon=True)
        if self._interim is None:
            self._launch()
        return self

    def _launch(self) -> None:
        """Begin the LocalCluster's start (forkserver, then the start thread) unless it has begun.

        With a stand-in worker, the first study begins it once the stand-in
        has work (:meth:`_completed`), since importing Dask takes this
        process's core for 0.2 s; :attr:`client` begins it otherwise.
        """
        if self._starting is not None and self._starting.ident is None:
            start_forkserver()  # imports distributed and forks the forkserver: before the start thread exists
            self._starting.start()

    def _connect(self) -> None:
        from dask.distributed import Client  # noqa: PLC0415 - dask.distributed: 0.2-0.35 s; only when Dask is used

        try:
            self._client = Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(f"--scheduler {self.scheduler}: cannot reach the Dask scheduler ({reason})") \
                from None
        workers = self._client.scheduler_info().get("workers", {})
        self.workers = max(1, len(workers))
        self.slots = max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))
        # workers started without the preload load the kernels now, not in the first batches
        self._client.run(warm_worker)
        self.ready_at = time.time()

    def _start_local_cluster(self) -> None:
        try:
            self._cluster, self._client = _local_cluster(self.workers)
            self.ready_at = time.time()
        except BaseException as exc:  # raised again by .client, in the thread that needs the cluster
            self._start_error = exc

    @property
    def starting(self) -> bool:
        """The LocalCluster is still starting (a study's batches go to the stand-in worker meanwhile)."""
        return self._starting is not None and (self._starting.ident is None or self._starting.is_alive())

    @property
    def client(self):
        """The Dask client (None in process), once the LocalCluster is up."""
        if self._starting is not None:
            self._launch()
            self._starting.join()
            self._starting = None
            if self._start_error is not None:
                exc, self._start_error = self._start_error, None
                raise exc
        return self._client

    def _stop_interim(self) -> None:
        if self._interim is not None:
            self._interim.stop()
            self._interim = None

    def close(self) -> None:
        self._stop_interim()
        if self._starting is not None:
            if self._starting.ident is not None:  # never begun: nothing to wait for
                self._starting.join()
            self._starting = None
            self._start_error = None
        if self._client is not None:
            self._client.close()
            self._client = None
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
    def _completed(self, fn, todo: np.ndarray, payload):
        """(slice of ``todo``, ``fn(*payload(slice))``) of each batch as it finishes."""
        key = f"{fn.__module__}.{fn.__qualname__}"
        batches = Batches(np.asarray(todo), self.slots, prior_rate=self._rates.get(key, 0.0))
        self.tasks = 0
        self.busy_s = {}
        self.timeline = []

        def finished(b, span, seconds=None) -> None:
            pid, _, wall, _ = span
            batches.record(len(b), wall if seconds is None else seconds)
            self._rates[key] = batches.rate  # the next study (e.g. a Pareto generation) starts from it
            self.busy_s[pid] = self.busy_s.get(pid, 0.0) + wall
            self.timeline.append((*span, len(b)))

        def here(b):
            self.tasks += 1
            res, span = _timed(fn, *payload(b))
            finished(b, span)
            return b, res

        def receive(interim):
            b, (res, span) = interim.receive()
            self.tasks += 1
            finished(b, span, span[3])  # its rate from CPU time: at idle priority it waits for a core
            return b, res

        if self.in_process:
            while (b := batches.take()) is not None:
                yield here(b)
            return
        # A LocalCluster still starting: short batches on the stand-in worker (each run's result depends only
        # on its sample), IN_FLIGHT at a time so that it does not wait for this process between them.
        interim = self._interim if self.starting else None
        if interim is not None and Interim.payload(fn, payload(batches.todo[:0])) is None:
            interim = None  # a function that pickles by value only (a lambda): Dask's cloudpickle sends it
        redo = []  # batches the stand-in took but did not finish (it died, or the workers came first)
        running = {}
        try:
            try:
                if interim is not None and self._starting is not None and self._starting.ident is None:
                    # both cores at work from the first moment: the stand-in takes a batch while this process
                    # runs one (which gives the run rate), then about LAUNCH_S of work while this process imports
                    # Dask and forks the forkserver (:meth:`_launch`)
                    if (b := batches.take()) is not None:
                        interim.send(b, Interim.payload(fn, payload(b)))
                    if (b := batches.take()) is not None:
                        yield here(b)
                    queued = 0.0
                    while batches.rate > 0.0 and queued < LAUNCH_S and (b := batches.take(START_TASK_S)) is not None:
                        interim.send(b, Interim.payload(fn, payload(b)))
                        queued += len(b) / batches.rate
                self._launch()
                while interim is not None:
                    while (self.starting and len(interim.outstanding) < IN_FLIGHT
                           and (b := batches.take(START_TASK_S)) is not None):
                        interim.send(b, Interim.payload(fn, payload(b)))
                    if not interim.outstanding or not self.starting:
                        break
                    if interim.ready(0.01):
                        yield receive(interim)
            except InterimLost:
                redo.extend(interim.outstanding)
                interim = None
            if batches.handed == len(batches.todo) and not redo and (interim is None or not interim.outstanding):
                return
            from dask.distributed import as_completed  # noqa: PLC0415 - dask.distributed: only when Dask is used

            client = self.client
            pending = as_completed(with_results=True)

            def submit() -> None:
                b = redo.pop() if redo else batches.take()
                if b is not None:
                    fut = client.submit(_timed, fn, *payload(b), pure=False)
                    running[fut.key] = (fut, b)
                    pending.add(fut)
                    self.tasks += 1

            for _ in range(IN_FLIGHT * self.slots):
                submit()
            # the stand-in's batches, while the workers start on theirs: what it has not finished soon after
            # (at idle priority it gets no core now) the workers run again
            deadline = time.monotonic() + INTERIM_GRACE_S
            try:
                while interim is not None and interim.outstanding and interim.ready(deadline - time.monotonic()):
                    yield receive(interim)
            except InterimLost:
                pass
            if interim is not None:
                redo.extend(interim.outstanding)
            self._stop_interim()
            for _ in range(len(redo)):
                submit()
            for fut, (res, span) in pending:
                _, b = running.pop(fut.key)
                finished(b, span)
                submit()
                yield b, res
        finally:
            self._stop_interim()
            for fut, _ in running.values():
                fut.cancel()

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
        bar = tqdm(total=n, initial=int(done.sum()), desc=desc, unit="run", disable=not self.progress,
                   smoothing=0.1, leave=False)
        try:
            # run_batch looked up here, at the call: the tests count the runs through it
            for b, Yb in self._completed(run_batch, np.flatnonzero(~done), lambda b: (replace(template, X=X[b]),)):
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
        out = [None] * len(items)
        bar = tqdm(total=len(items), desc=desc, unit="run", disable=not self.progress, leave=False)
        try:
            for b, res in self._completed(_apply, np.arange(len(items)), lambda b: (fn, [items[i] for i in b])):
                for i, r in zip(b, res):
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
