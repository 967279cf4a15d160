"""Child processes forked from this one instead of started from a fresh interpreter.

A lane process and its simulation node each spent about 1.5 s of CPU before doing any
work when started as ``python -m ...``: the interpreter, the imports (numpy, numba,
rclpy, the simulator) and numba's first-use set-up with the cached kernels loaded, all of
which the process that starts them has done already. :class:`ForkedProcess` forks
instead and runs the child's entry point (``synchro_controller.lane.main``,
``synchro_sim_node.simulation_node.main``) in the copy, with its own session, its own
standard streams, the environment it is given and no file descriptor of the parent's but
those it is told to keep; to its parent it looks like a ``subprocess.Popen``.

Forking is only safe in a process that has not started ROS (a DDS participant's threads
hold locks a copy would never see released) nor any Python thread of its own:
:func:`can_fork` says whether this one qualifies. (Native worker pools that imports
start and that sleep until given work -- OpenBLAS's, two of the ROS libraries' -- are
copied idle, as with ``multiprocessing``'s fork start.) Where it does not, callers
start an interpreter as before.
"""
from __future__ import annotations

import ctypes
import gc
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from typing import Callable, Mapping, Sequence

__all__ = ["ForkedProcess", "can_fork", "exit_now", "note_ros_started"]

_ros_started = False
_LIBC = ctypes.CDLL(None)


def note_ros_started() -> None:
    """This process starts ROS now (rclpy.init): no fork from here on."""
    global _ros_started
    _ros_started = True


def can_fork() -> bool:
    """True where forking is safe (see the module docstring); ``SYNCHRO_NO_FORK=1``: never."""
    if os.environ.get("SYNCHRO_NO_FORK", "") not in ("", "0") or not hasattr(os, "fork"):
        return False
    return not _ros_started and threading.active_count() == 1 and not _dds_threads()


def _dds_threads() -> bool:
    """A thread of a DDS participant runs here (Fast DDS names them ``dds.*``): ROS was
    started by someone else in this process."""
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return True  # cannot tell: do not fork
    for t in tasks:
        try:
            with open(f"/proc/self/task/{t}/comm") as f:
                if f.read().startswith("dds."):
                    return True
        except OSError:
            continue
    return False


class ForkedProcess:
    """``target(argv)`` in a forked child; its exit code is what ``target`` returns.

    Parameters
    ----------
    target : callable
        The child's entry point, called with ``argv`` (``sys.argv`` is set to it too).
    argv : sequence of str
        Its arguments, ``argv[0]`` the program name.
    env : mapping
        The child's whole environment.
    stdin, stdout : ``subprocess.PIPE`` or a file descriptor
        PIPE: a text-mode pipe, as :attr:`stdin` / :attr:`stdout` here (line-buffered).
        A descriptor: used as it is; None: ``/dev/null``.
    stderr : file descriptor, optional
        The child's standard error (None: ``/dev/null``).
    keep_fds : sequence of int
        Descriptors the child keeps open under their numbers (e.g. a domain's lock).
    """

    def __init__(self, target: Callable[[list[str]], int | None], argv: Sequence[str], *,
                 env: Mapping[str, str], stdin=None, stdout=None, stderr: int | None = None,
                 keep_fds: Sequence[int] = ()):
        if not can_fork():
            raise RuntimeError("this process cannot fork safely (ROS or a thread is running)")
        self.args = list(argv)
        self.returncode: int | None = None
        self.stdin = self.stdout = None
        child_in, parent_in = os.pipe() if stdin == subprocess.PIPE else (stdin, None)
        parent_out, child_out = os.pipe() if stdout == subprocess.PIPE else (None, stdout)
        for f in (sys.stdout, sys.stderr):  # nothing buffered here is written twice
            try:
                f.flush()
            except (AttributeError, OSError, ValueError):
                pass
        pid = os.fork()
        if pid == 0:  # the child: never returns
            _child(target, self.args, dict(env), child_in, child_out, stderr, tuple(keep_fds))
        self.pid = pid
        if parent_in is not None:
            os.close(child_in)
            self.stdin = open(parent_in, "w", buffering=1, encoding="utf-8")
        if parent_out is not None:
            os.close(child_out)
            self.stdout = open(parent_out, "r", encoding="utf-8")

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:
                self.returncode = -1 if self.returncode is None else self.returncode
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if timeout is None:
            if self.returncode is None:
                try:
                    _pid, status = os.waitpid(self.pid, 0)
                    self.returncode = os.waitstatus_to_exitcode(status)
                except ChildProcessError:
                    self.returncode = -1
            return self.returncode
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.01)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _child(target, argv, env, fd_in, fd_out, fd_err, keep) -> None:
    code = 1
    try:
        # what the parent made is never garbage here: the collector leaves it alone, so it
        # does not write to (and copy) every page it shares with the parent
        gc.freeze()
        os.setsid()  # own session: a Ctrl-C at the terminal reaches only the parent
        null = os.open(os.devnull, os.O_RDWR)
        for fd, std in ((fd_in, 0), (fd_out, 1), (fd_err, 2)):
            os.dup2(null if fd is None else fd, std)
        keep = sorted({0, 1, 2, *keep})
        for lo, hi in zip(keep, keep[1:] + [os.sysconf("SC_OPEN_MAX")]):
            os.closerange(lo + 1, hi)  # the parent's pipes to other children among them
        os.environ.clear()
        os.environ.update(env)
        for s in (signal.SIGINT, signal.SIGTERM):  # the parent's handlers are not ours
            signal.signal(s, signal.default_int_handler if s == signal.SIGINT else signal.SIG_DFL)
        sys.stdin = open(0, "r", encoding="utf-8", closefd=False)
        sys.stdout = open(1, "w", buffering=1, encoding="utf-8", closefd=False)
        sys.stderr = open(2, "w", buffering=1, encoding="utf-8", closefd=False)
        sys.argv = list(argv)
        rc = target(list(argv))
        code = rc if isinstance(rc, int) else 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # noqa: BLE001 - the child must end here, never in the parent's code
        try:
            traceback.print_exc()
        except BaseException:  # noqa: BLE001
            pass
    finally:
        exit_now(code)


def exit_now(code: int) -> None:
    """Flush Python's standard streams and C's stdio (ROS's console logging), then end the
    process without the interpreter's teardown (``os._exit``)."""
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except BaseException:  # noqa: BLE001 - a closed or broken stream: nothing to keep
            pass
    try:
        _LIBC.fflush(None)
    except BaseException:  # noqa: BLE001
        pass
    os._exit(code)
