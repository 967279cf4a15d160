"""A real Dask cluster on this machine: ``dask scheduler`` and ``dask worker`` processes.

What a user starts by hand on a cluster, started here for the benchmark and
the test that check ``--scheduler ADDRESS`` against the LocalCluster. The
scheduler listens on a free port of 127.0.0.1 and writes its address to a
scheduler file; the workers find it there.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path


def _dask_cli() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "distributed.cli.dask_scheduler"]


def _wait(predicate, timeout_s: float, what: str, procs) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{what}: a dask process exited with code {p.returncode}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what}: not ready within {timeout_s:g} s")
        time.sleep(0.05)


@contextmanager
def scheduler_with_workers(n_workers: int = 2, *, timeout_s: float = 60.0):
    """Start ``dask scheduler`` and ``n_workers`` single-threaded ``dask worker`` processes.

    The workers preload the model and its kernels (:mod:`.preload`).

    Yields the scheduler address once every worker has registered; stops
    the processes it started (by their pids) on exit.
    """
    from dask.distributed import Client  # noqa: PLC0415 - dask.distributed: 0.2-0.35 s; only when a cluster is wanted

    procs = []
    with tempfile.TemporaryDirectory(prefix="dask-localhost-") as tmp:
        sched_file = os.path.join(tmp, "scheduler.json")
        log = open(os.path.join(tmp, "log.txt"), "wb")
        cli = _dask_cli()
        try:
            procs.append(subprocess.Popen(cli + ["scheduler", "--host", "127.0.0.1", "--port", "0",
                                                 "--no-dashboard", "--scheduler-file", sched_file],
                                          stdout=log, stderr=log))
            _wait(lambda: os.path.exists(sched_file) and os.path.getsize(sched_file) > 0, timeout_s,
                  "dask scheduler", procs)
            address = json.loads(Path(sched_file).read_text())["address"]
            for _ in range(n_workers):
                procs.append(subprocess.Popen(cli + ["worker", "--scheduler-file", sched_file, "--nthreads", "1",
                                                     "--no-dashboard", "--host", "127.0.0.1",
                                                     "--preload", "synchro_sim.explore.preload"],
                                              stdout=log, stderr=log))
            with Client(address, timeout=timeout_s) as client:
                client.wait_for_workers(n_workers, timeout=timeout_s)
            yield address
        finally:
            for p in reversed(procs):
                p.terminate()
            for p in reversed(procs):
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            log.close()
