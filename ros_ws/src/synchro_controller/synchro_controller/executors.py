"""Where the runs of a parallel campaign are carried out: local lanes or a Dask cluster.

Both executors take run names and give ``concurrent.futures.Future`` objects whose result
is the run's summary row (or whose exception says why the run was lost), and report the
runs in progress. They share nothing with the serial path but the lane
(:mod:`.lane`), which runs each run exactly as a serial campaign does.

``LocalLanes(jobs, args)``
    ``jobs`` lane processes on this machine, each with its own simulation node on its
    own ROS domain, all started at once; a lane that dies loses its run and is replaced
    for the next one. With a :class:`~synchro_controller.pool.LanePool` the lanes are
    the pool's, already up, and stay up after the campaign.
``DaskLanes(address, args)``
    Runs as tasks on an existing ``dask.distributed`` cluster (``--scheduler ADDRESS``).
    A task runs :func:`run_on_worker` on its worker: it keeps one lane per worker process
    (started at its first run, on a domain reserved on that machine, and kept for later
    runs and campaigns) and runs one run at a time on it, so start workers with
    ``--nthreads 1`` (more threads only wait). The
    bags are written by the workers under the output folder, which must be the same path
    on every machine (a shared file system). A worker that dies fails its run when the
    scheduler gives up on the task: at once with ``distributed.scheduler.allowed-failures``
    set to 0, otherwise after Dask has retried it on other workers that many times. Run
    the scheduler with ``distributed.scheduler.worker-saturation`` 1.0 (environment
    ``DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0``): otherwise it queues more
    tasks on a worker than it runs, and those are lost with it too.
"""
from __future__ import annotations

import concurrent.futures as cf
import queue
import threading
import uuid
from typing import Any

from .lane import Lane, LaneArgs, LaneDied

__all__ = ["LocalLanes", "DaskLanes", "run_on_worker"]


class LocalLanes:
    """``jobs`` local lanes fed from one queue (see the module docstring).

    ``pool``: take the lanes of this :class:`~synchro_controller.pool.LanePool` (warm, and
    left up at :meth:`close`) instead of starting and ending our own; a lane of the pool
    that died is replaced there.
    """

    def __init__(self, jobs: int, args: LaneArgs, *, pool=None):
        self.args = args
        self._pool = pool
        self._queue: queue.Queue = queue.Queue()
        self._running: set[str] = set()
        self._lanes: list[Lane | None] = pool.lanes if pool is not None else [None] * jobs
        self._log_root = pool.log_root if pool is not None else None
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._work, args=(i,), daemon=True, name=f"lane-{i}")
                         for i in range(len(self._lanes))]
        if pool is None:
            # every lane's process (and node) starts now, each thread then waits for its own
            for i in range(jobs):
                self._lanes[i] = self._start_lane()
        for t in self._threads:
            t.start()

    def _start_lane(self) -> Lane | None:
        try:
            return Lane(self.args, log_root=self._log_root, wait=False)
        except (OSError, RuntimeError):  # no free domain, or no process: its first run says why
            return None

    @property
    def slots(self) -> int:
        return len(self._lanes)

    def submit(self, name: str) -> cf.Future:
        f: cf.Future = cf.Future()
        self._queue.put((name, f))
        return f

    def _work(self, i: int) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                break
            name, f = item
            if not f.set_running_or_notify_cancel():
                continue
            with self._lock:
                self._running.add(name)
            try:
                lane = self._lanes[i]
                if lane is not None and not lane.alive:  # died between runs
                    self._lanes[i] = None
                    lane.close(timeout=10.0)
                if self._lanes[i] is None:
                    self._lanes[i] = Lane(self.args, log_root=self._log_root, wait=False)
                f.set_result(self._lanes[i].run(name, self.args.campaign_file, self.args.output))
            except LaneDied as exc:
                lane, self._lanes[i] = self._lanes[i], None
                if lane is not None:
                    lane.close(timeout=10.0)
                f.set_exception(exc)
            except Exception as exc:  # noqa: BLE001 - the run is lost, the campaign goes on
                f.set_exception(exc)
            finally:
                with self._lock:
                    self._running.discard(name)
        lane = self._lanes[i]
        if lane is not None and self._pool is None:
            lane.close()
            self._lanes[i] = None

    def running(self) -> set[str]:
        with self._lock:
            return set(self._running)

    def interrupt(self) -> None:
        """Cancel the runs not started; end the ones in progress as interrupted."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None and item[1].cancel():
                # no worker will take it now: mark it notified, the only cancelled state
                # concurrent.futures.wait counts as done (else the campaign waits out its deadline)
                item[1].set_running_or_notify_cancel()
        for lane in list(self._lanes):
            if lane is not None:
                lane.interrupt()

    def close(self) -> None:
        for _ in self._threads:
            self._queue.put(None)
        for t in self._threads:
            t.join()


# ---------------------------------------------------------------- Dask
_WORKER_LANE: dict[str, Any] = {}
_WORKER_LOCK = threading.Lock()


def run_on_worker(args: LaneArgs, name: str) -> dict[str, Any]:
    """A Dask task: run ``name`` on this worker process's lane (started on first use, kept
    warm for later runs and campaigns)."""
    with _WORKER_LOCK:  # one simulation node per worker process: one run at a time
        lane = _WORKER_LANE.get("lane")
        if lane is not None and (lane.args.node_key() != args.node_key() or not lane.alive):
            lane.close(timeout=10.0)  # its node is started otherwise, or it is dead
            lane = None
        if lane is None:
            lane = Lane(args)
            _WORKER_LANE["lane"] = lane
        try:
            return lane.run(name, args.campaign_file, args.output)
        except LaneDied:
            _WORKER_LANE.pop("lane", None)
            lane.close(timeout=10.0)
            raise


class DaskLanes:
    """Runs as tasks on the Dask cluster at ``address`` (see the module docstring)."""

    def __init__(self, address: str, args: LaneArgs, *, timeout: float = 30.0):
        from distributed import Client  # noqa: PLC0415 - distributed costs ~0.8 s; only --scheduler needs it

        self.args = args
        self.client = Client(address, timeout=timeout)
        self._futures: dict[str, Any] = {}

    @property
    def slots(self) -> int:
        return max(1, len(self.client.nthreads()))  # one run at a time per worker process

    def submit(self, name: str) -> cf.Future:
        out: cf.Future = cf.Future()
        out.set_running_or_notify_cancel()
        # one key prefix for every run: Dask then treats them as one group of independent
        # tasks and keeps them on the scheduler until a worker is free (queuing)
        fut = self.client.submit(run_on_worker, self.args, name, key=f"synchro-run-{uuid.uuid4().hex}",
                                 pure=False, retries=0)
        self._futures[name] = fut

        def done(f) -> None:
            try:
                out.set_result(f.result())
            except BaseException as exc:  # noqa: BLE001 - KilledWorker, a lost lane, a cancel
                out.set_exception(exc)

        fut.add_done_callback(done)
        return out

    def running(self) -> set[str]:
        try:
            keys = {k for ks in self.client.processing().values() for k in ks}
        except Exception:  # noqa: BLE001 - the scheduler went away: nothing known to run
            return set()
        return {n for n, f in self._futures.items() if f.key in keys and not f.done()}

    def interrupt(self) -> None:
        """Cancel the runs not finished (a task in progress on a worker still finishes its bag)."""
        self.client.cancel([f for f in self._futures.values() if not f.done()])

    def close(self) -> None:
        self.client.close()
