"""Helpers for tests that run ROS 2 nodes as real processes over real DDS.

Every graph a test builds lives on its own ``ROS_DOMAIN_ID`` with discovery
kept on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), so tests
running in parallel (several pytest processes, several people on one
machine) never see each other. The API is small:

``Domain()``
    Reserve a free domain id (an ``flock`` on a file in the temp directory,
    so the reservation holds across processes); ``.id``, ``.env()``,
    ``.release()``; a context manager.
``NodeProcess(argv, env)`` / ``start_sim_node(domain, **params)``
    A node in a subprocess with its output in a log file; ``.stop(sig)``
    returns ``(returncode, seconds)``, the seconds the process took to exit
    without the time it spent waiting for a CPU (see :func:`exit_seconds`);
    ``.output()`` for failure messages.
``RosClient(domain)``
    An rclpy node in this process on its own rclpy context and domain:
    ``.collect(topic, type, qos)`` keeps every message, ``.spin_until(pred,
    timeout, what)``, ``.set_parameters(node, **values)``,
    ``.get_parameters(node, *names)``, ``.sim`` (the
    :class:`~synchro_controller.sim_client.SimClient` of the simulation node: reset,
    wait for state, send force, run a profile), ``.close()``.
``wait_until(pred, timeout, what)``
    Poll a condition against a deadline (for conditions outside ROS).

Nothing here sleeps for a fixed time: every wait has a condition and a
deadline, and a timeout raises ``TimeoutError`` saying what was awaited.
"""
from __future__ import annotations

import fcntl
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from synchro_controller.sim_client import SimClient

__all__ = ["Domain", "NodeProcess", "start_sim_node", "RosClient", "wait_until", "ros_env",
           "exit_seconds", "SIM_NODE_NAME"]

#: Fully qualified name of the simulation node when started with the defaults.
SIM_NODE_NAME = "/synchro/simulation_node"

# Domain ids 1..101 keep Fast DDS's ports below the Linux ephemeral range.
_DOMAIN_RANGE = range(1, 102)


def ros_env(domain_id: int, base: Optional[dict] = None) -> dict:
    """A copy of ``base`` (default ``os.environ``) set up for a private local graph."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Domain:
    """A ``ROS_DOMAIN_ID`` reserved for this process until :meth:`release`."""

    def __init__(self) -> None:
        lock_dir = Path(tempfile.gettempdir())
        ids = list(_DOMAIN_RANGE)
        random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(ids)
        for i in ids:
            fh = open(lock_dir / f"synchro-ros-domain-{i}.lock", "w")
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                continue
            self.id = i
            self._fh = fh
            return
        raise RuntimeError("no free ROS_DOMAIN_ID in 1..101")

    def env(self, base: Optional[dict] = None) -> dict:
        """Environment for a subprocess on this domain (see :func:`ros_env`)."""
        return ros_env(self.id, base)

    def release(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> "Domain":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _run_delay_ns(path: str) -> Optional[int]:
    """Nanoseconds the task waited on a run queue (runnable, not running), from ``schedstat``."""
    try:
        return int(Path(path).read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None


def exit_seconds(proc: subprocess.Popen, sig: int, timeout: float) -> Optional[float]:
    """Send ``sig`` to ``proc`` and return how long it took to exit, in seconds, without the
    time its main thread waited for a CPU; ``None`` if it is still running after ``timeout``
    s (it is not reaped here: :meth:`subprocess.Popen.wait` after this). What remains is
    its own work and waits, plus however late we notice the exit (never less).

    An exit-time bound is about the process (it must not wait on a timeout or a thread);
    on a loaded machine the wall clock also counts the time the scheduler kept it off the
    CPU. The kernel counts that per thread (``run_delay`` in
    ``/proc/<pid>/schedstat``, readable until the exited process is reaped).
    """
    child = f"/proc/{proc.pid}/schedstat"
    d_child = _run_delay_ns(child)
    t0 = time.monotonic()
    proc.send_signal(sig)
    deadline = t0 + timeout
    last_child = d_child
    while True:
        try:
            state = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            state = "Z"  # reaped elsewhere: gone
        now = time.monotonic()
        last_child = _run_delay_ns(child) or last_child
        if state == "Z":
            break
        if now >= deadline:
            return None
        time.sleep(0.002)
    wall = now - t0
    if d_child is not None and last_child is not None:
        wall -= (last_child - d_child) * 1e-9
    return max(0.0, wall)


def wait_until(pred: Callable[[], Any], timeout: float, what: str = "condition",
               interval: float = 0.01) -> Any:
    """Return ``pred()`` once it is truthy; ``TimeoutError`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


class NodeProcess:
    """A ROS node (or any command) run as a subprocess, output to a log file.

    Parameters
    ----------
    argv : list of str
        Command line.
    env : dict
        Environment, normally ``Domain.env()``.
    """

    def __init__(self, argv: list[str], env: dict) -> None:
        self.argv = list(argv)
        self._log = tempfile.NamedTemporaryFile("w+", prefix="rosnode-", suffix=".log", delete=False)
        self.proc = subprocess.Popen(self.argv, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
        self.returncode: Optional[int] = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        """Everything the process wrote so far (stdout and stderr)."""
        try:
            return Path(self._log.name).read_text(errors="replace")
        except OSError:
            return ""

    def wait(self, timeout: float) -> int:
        """Wait for the process to end on its own; ``TimeoutError`` otherwise."""
        try:
            self.returncode = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{self.argv[:3]} still running after {timeout:g} s") from None
        return self.returncode

    def stop(self, sig: int = signal.SIGINT, timeout: float = 5.0) -> tuple[int, float]:
        """Send ``sig``, wait up to ``timeout`` s (then SIGKILL); return ``(returncode, seconds)``
        (:func:`exit_seconds`: the exit's own time, not the load's)."""
        if self.proc.poll() is not None:
            self.returncode = self.proc.returncode
            return self.returncode, 0.0
        seconds = exit_seconds(self.proc, sig, timeout)
        if seconds is None:
            self.proc.kill()
            seconds = math.inf
        self.returncode = self.proc.wait()
        return self.returncode, seconds

    def close(self) -> None:
        """Stop if still running (SIGINT, then SIGKILL) and remove the log file."""
        self.stop()
        self._log.close()
        try:
            os.unlink(self._log.name)
        except OSError:
            pass

    def __enter__(self) -> "NodeProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _param_arg(name: str, value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    else:
        text = str(value)
    return f"{name}:={text}"


def start_sim_node(domain: Domain, *, params_file: Optional[str] = None, ros_args: tuple = (),
                   **params: Any) -> NodeProcess:
    """Start ``python -m synchro_sim_node`` on ``domain`` with ``-p name:=value`` per keyword."""
    argv = [sys.executable, "-m", "synchro_sim_node", "--ros-args"]
    if params_file:
        argv += ["--params-file", str(params_file)]
    for name, value in params.items():
        argv += ["-p", _param_arg(name, value)]
    argv += list(ros_args)
    return NodeProcess(argv, domain.env())


class RosClient:
    """A test-side rclpy node on its own context, in ``domain``.

    Parameters
    ----------
    domain : Domain or int
        Domain to join.
    name : str
        Node name.
    events : bool
        Use rclpy's (experimental) EventsExecutor: a callback costs a
        fraction of the SingleThreadedExecutor's (for benchmarks and
        tight lockstep loops).
    """

    def __init__(self, domain, name: str = "test_client", events: bool = False) -> None:

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read by rcl at init
        domain_id = domain if isinstance(domain, int) else domain.id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        if events:

            self.executor = EventsExecutor(context=self.context)
        else:
            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._sims: dict = {}
        self._closed = False

    def collect(self, topic: str, msg_type, qos, callback: Optional[Callable] = None) -> list:
        """Subscribe and return the list every message is appended to (then ``callback(msg)``)."""
        received: list = []

        def _cb(msg):
            received.append(msg)
            if callback is not None:
                callback(msg)

        self.node.create_subscription(msg_type, topic, _cb, qos)
        return received

    def spin_once(self, timeout: float = 0.01) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def spin_until(self, pred: Callable[[], Any], timeout: float, what: str = "condition") -> Any:
        """Spin until ``pred()`` is truthy and return it; ``TimeoutError`` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            value = pred()
            if value:
                return value
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=min(0.05, left))

    def spin_for(self, seconds: float) -> None:
        """Keep processing callbacks for ``seconds`` (an observation window, not a wait)."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(0.05, left))

    def sim_client(self, node_name: str = SIM_NODE_NAME, **kw):
        """The :class:`SimClient` of the simulation node ``node_name`` on this node (one per name).

        Its ``shift_force`` publisher is made on the first ``send_force`` unless
        ``command_publisher=True`` is passed (a lockstep node starts ticking once it
        sees one).
        """

        client = self._sims.get(node_name)
        if client is None:
            ns, _, name = node_name.rpartition("/")
            kw.setdefault("command_publisher", False)
            client = SimClient(self.node, namespace=ns or "/", sim_node=node_name,
                               executor=self.executor, **kw)
            self._sims[node_name] = client
        return client

    @property
    def sim(self):
        """:meth:`sim_client` of the default simulation node."""
        return self.sim_client()

    def set_parameters(self, node_name: str = SIM_NODE_NAME, timeout: float = 10.0, **values):
        """Set parameters of a remote node; returns the list of ``SetParametersResult``."""
        return self.sim_client(node_name).set_parameters(values, timeout)

    def get_parameters(self, node_name: str = SIM_NODE_NAME, *names: str, timeout: float = 10.0):
        """Values of parameters of a remote node, as Python values, in ``names`` order."""
        got = self.sim_client(node_name).get_parameters(names, timeout)
        return [got[n] for n in names]

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True

        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "RosClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def diagnostics_values(array_msg, name: Optional[str] = None) -> Optional[dict]:
    """``{key: value}`` (plus ``_level`` and ``_message``) of a DiagnosticArray's status ``name``.

    ``name=None`` takes the first status. ``None`` when the status is absent.
    """
    for st in array_msg.status:
        if name is None or st.name == name:
            d = {kv.key: kv.value for kv in st.values}
            d["_level"] = int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level)
            d["_message"] = st.message
            return d
    return None


__all__.append("diagnostics_values")
