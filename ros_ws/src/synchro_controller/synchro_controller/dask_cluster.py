"""A local Dask cluster as separate processes: one ``dask scheduler``, N ``dask worker``.

For trying ``--scheduler`` on one machine, the tests and the benchmark: the processes are
the ones a real cluster runs (started with the ``dask`` command of this environment),
on loopback, with one thread per worker (one run at a time per worker, see
:mod:`.executors`). ``allowed_failures`` sets the scheduler's
``distributed.scheduler.allowed-failures`` (0: a task whose worker dies fails at once).
The scheduler's ``worker-saturation`` is 1.0: a worker holds only the task it runs, so a
worker that dies loses that run alone, and the others wait on the scheduler for whichever
worker is free first.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from distributed import Client

__all__ = ["LocalDaskCluster"]


class LocalDaskCluster:
    """``with LocalDaskCluster(2) as c: ... c.address ...``; ``kill_worker(i)`` kills one outright."""

    def __init__(self, workers: int = 2, *, nanny: bool = False, allowed_failures: int | None = None,
                 timeout: float = 60.0):
        self.n = workers
        self.nanny = nanny
        self.timeout = timeout
        self.env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION="1.0")
        if allowed_failures is not None:
            self.env["DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES"] = str(allowed_failures)
        self.dir = Path(tempfile.mkdtemp(prefix="synchro-dask-"))
        self.dask = str(Path(sys.executable).with_name("dask"))
        self.scheduler: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []
        self.address = ""

    def _spawn(self, argv: list[str], log: str) -> subprocess.Popen:
        with open(self.dir / log, "ab") as f:
            return subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=self.env, cwd=self.dir)

    def _wait(self, pred, what: str):
        deadline = time.monotonic() + self.timeout
        while True:
            value = pred()
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {self.timeout:g} s waiting for {what} (logs in {self.dir})")
            time.sleep(0.1)

    def start(self) -> "LocalDaskCluster":
        sched_file = self.dir / "scheduler.json"
        self.scheduler = self._spawn([self.dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                      "--no-dashboard", "--scheduler-file", str(sched_file)], "scheduler.log")

        def address():
            try:
                return json.loads(sched_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                return None

        self.address = self._wait(address, "the dask scheduler")
        for i in range(self.n):
            self.workers.append(self._spawn(
                [self.dask, "worker", self.address, "--nthreads", "1", "--name", f"w{i}", "--no-dashboard",
                 "--nanny" if self.nanny else "--no-nanny"], f"worker-{i}.log"))

        with Client(self.address, timeout=self.timeout) as client:
            self._wait(lambda: len(client.scheduler_info()["workers"]) >= self.n, f"{self.n} dask workers")
        return self

    def kill_worker(self, i: int) -> None:
        """SIGKILL worker ``i`` (a machine lost)."""
        self.workers[i].send_signal(signal.SIGKILL)
        self.workers[i].wait()

    def stop(self) -> None:
        for p in [*self.workers, self.scheduler]:
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in [*self.workers, self.scheduler]:
            if p is None:
                continue
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def __enter__(self) -> "LocalDaskCluster":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
