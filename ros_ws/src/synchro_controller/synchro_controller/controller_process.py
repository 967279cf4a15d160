"""An outside controller command of one campaign run: started, watched, stopped.

The command runs in the campaign file's folder, in its own session (a Ctrl-C at the
terminal reaches only the runner, which stops it), with this environment added:

``ROS_DOMAIN_ID``
    the domain of the run's simulation node (the runner's own);
``SYNCHRO_NAMESPACE``
    the node's namespace, e.g. ``/synchro`` (its topics are ``<ns>/shift_force``, ...);
``SYNCHRO_PARENT_PID``
    the runner's pid (a controller may exit when it is gone, as the simulation node does);
``SYNCHRO_COMMAND_READERS``
    ``2``: the readers of ``shift_force`` in the run (the node and the runner's recorder).
    DDS matches each side on its own, so the runner cannot see when the command's
    publisher has matched them; a controller should wait until its publisher's
    subscription count reaches this before it subscribes to the states (the runner
    starts the run once it sees those subscriptions), or its first commands may miss the
    recorder.

A first word ``python`` (or ``python3``) is this interpreter, so the command sees the same
packages as the runner. Its stdout and stderr go to ``stdout.log`` and ``stderr.log`` in
the run's log folder, ``<output>/logs/<campaign>/<run>/``: beside the bags, not in them, so
bag tools only ever see bags in ``<output>/<campaign>/``.

It is stopped with SIGINT, then SIGTERM, then SIGKILL, each after ``stop_timeout`` s.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from synchro_msgs_py.side_channels import PARENT_PID_ENV

from .campaign import ControllerSpec

__all__ = ["ControllerProcess", "NAMESPACE_ENV", "READERS_ENV"]

#: Environment variable that carries the simulation node's namespace to the command.
NAMESPACE_ENV = "SYNCHRO_NAMESPACE"
#: ... and how many readers of shift_force the run has (see the module docstring).
READERS_ENV = "SYNCHRO_COMMAND_READERS"


class ControllerProcess:
    """One run's controller command (see the module docstring)."""

    def __init__(self, spec: ControllerSpec, *, log_dir: Path, namespace: str, cwd: str | Path):
        argv = list(spec.command)
        if argv[0] in ("python", "python3"):
            argv[0] = sys.executable
        self.argv = argv
        self.spec = spec
        self.log_dir = Path(log_dir)
        self.namespace = "/" + namespace.strip("/")
        self.cwd = str(cwd)
        self.proc: subprocess.Popen | None = None
        self.stopped_by = ""  # "exited", "SIGINT", "SIGTERM" or "SIGKILL"

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env.setdefault("ROS_DOMAIN_ID", "0")
        env[NAMESPACE_ENV] = self.namespace
        env[PARENT_PID_ENV] = str(os.getpid())
        env[READERS_ENV] = "2"
        env["PYTHONUNBUFFERED"] = "1"
        with open(self.log_dir / "stdout.log", "ab") as out, open(self.log_dir / "stderr.log", "ab") as err:
            try:
                self.proc = subprocess.Popen(self.argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                             cwd=self.cwd, env=env, start_new_session=True)
            except OSError as exc:
                raise OSError(f"cannot start the controller command {self.spec.text!r}: {exc}") from None

    @property
    def exited(self) -> bool:
        return self.proc is not None and self.proc.poll() is not None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def stop(self) -> str:
        """SIGINT, then SIGTERM, then SIGKILL, each after ``stop_timeout`` s; returns what ended it."""
        p = self.proc
        if p is None:
            return ""
        if p.poll() is not None:
            self.stopped_by = self.stopped_by or "exited"
            return self.stopped_by
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            try:
                p.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                p.wait(None if sig == signal.SIGKILL else self.spec.stop_timeout)
                self.stopped_by = sig.name
                break
            except subprocess.TimeoutExpired:
                continue
        return self.stopped_by
