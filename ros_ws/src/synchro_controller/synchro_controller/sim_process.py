"""A simulation node started by the controller, in its own session, watching its parent
(started as ``python -m synchro_sim_node``, or forked from this process: :mod:`.forked`)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Callable, Sequence

from synchro_msgs_py.side_channels import PARENT_PID_ENV
from synchro_sim import Params, Stepper
from synchro_sim_node import simulation_node, warm

from .forked import ForkedProcess, can_fork

#: Where a campaign keeps its simulation node's log and pid file (hidden: the bag tools skip it).
SIDE_DIR = ".simulation_node"


def warm_node_kernels(period_ns: int) -> None:
    """Load the compiled kernels a simulation node steps with (numba's set-up and the cached
    kernels: most of a node's start-up CPU), so that nodes forked from here on start with
    them loaded."""
    params = Params()
    # the node's own warm-up (a whole shift and the compiled message fill), done here once: a
    # node forked from here finds it done and starts at once
    warm.warm_shift(params, Stepper(params).dt_max, period_ns)


class SimProcess:
    """``python -m synchro_sim_node`` for one campaign; its log and pid file in the hidden
    folder ``out_dir/.simulation_node/`` (nothing but bags and the summaries beside them)."""

    def __init__(self, out_dir: Path, *, namespace: str, mode: str, publish_rate: float,
                 control_rate: float | None = None, sim_args: Sequence[str] = (), log: Callable[[str], None] = print,
                 owner_check_wait: float | None = None, fork: bool = False):
        """``owner_check_wait``: the node's look for another owner of its topics, s (None: the
        node's default). 0 only on a ROS domain reserved for this node (see :mod:`.domains`).
        ``fork``: fork the node from this process where that is safe (:mod:`.forked`;
        warm the simulator's kernels first, so the node starts with them loaded)."""
        self.out_dir = out_dir
        self.log_dir = out_dir / SIDE_DIR
        own = [] if owner_check_wait is None else ["-p", f"owner_check_wait:={float(owner_check_wait)!r}"]
        self.argv = [sys.executable, "-m", "synchro_sim_node", "--ros-args",
                     "-r", f"__ns:=/{namespace}",
                     "-p", f"mode:={mode}", "-p", f"publish_rate:={publish_rate!r}",
                     "-p", f"control_rate:={(publish_rate if control_rate is None else control_rate)!r}",
                     *own, *sim_args]  # the user's --sim-arg last: it wins
        self.log = log
        self.fork = fork
        self.proc: subprocess.Popen | ForkedProcess | None = None

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / "simulation_node.log", "ab")
        forked = self.fork and can_fork()
        self.log(f"starting the simulation node{' (forked)' if forked else ''}: {' '.join(self.argv[1:])}")
        # Own session: a Ctrl-C reaches only us, and we stop the node after closing the
        # bag. PARENT_PID_ENV: the node goes too if we are killed outright. (No
        # preexec_fn: code run between fork and exec is unsafe once DDS threads exist.)
        env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())})
        if forked:  # the node's main in a copy of this process: no interpreter start or imports
            self.proc = ForkedProcess(simulation_node.main, ["synchro_sim_node", *self.argv[3:]], env=env,
                                      stdout=log.fileno(), stderr=log.fileno())
        else:
            self.proc = subprocess.Popen(self.argv, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True, env=env)
        log.close()
        (self.log_dir / "simulation_node.pid").write_text(f"pid {self.proc.pid}\n")

    def ask_to_stop(self) -> None:
        """SIGINT to the node, without waiting: it shuts down while we do (then :meth:`stop`)."""
        p = self.proc
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGINT)

    def stop(self) -> None:
        p = self.proc
        if p is None or p.poll() is not None:
            return
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    @property
    def dead(self) -> bool:
        return self.proc is not None and self.proc.poll() is not None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.returncode
