"""A stand-in worker: a process forked from the main one that runs a study's batches while the LocalCluster starts.

A LocalCluster takes a few tenths of a second to start on a small machine
(the main process imports Dask, forks the forkserver, starts the scheduler
and the nannies, and the workers register), during which a core would be
free. :class:`Interim` puts it to work. It is forked from the main process
before the cluster's start thread exists (so it holds none of that thread's
locks), with the model already imported, takes batches over a pipe and sends
back their results, until the engine hands the rest of the study to the
workers and stops it.

It runs at idle priority (``SCHED_IDLE``, else nice 19): it takes only CPU
that nothing else wants, so it never slows the cluster's start (the
forkserver, the workers' handshakes) nor, on a loaded machine, anyone else.
A process, not a thread of the main one: a thread running the model holds
the GIL that the cluster's start needs (the start took about twice as long
that way). A run depends only on its sample, so where it ran changes no
result.
"""
from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
from collections import deque

#: Seconds to wait for the stand-in to exit before it is terminated.
STOP_TIMEOUT_S = 2.0


class InterimLost(Exception):
    """The stand-in worker is gone (killed, crashed): the batches it holds are not coming back."""


def idle_priority() -> None:
    """Run this process only on CPU time that no other process wants."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux
        os.nice(19)


def _serve(conn, parent_end, warm, call) -> None:
    """The stand-in's loop: ``call(fn, *args)`` for each pickled ``(fn, args)``; an empty message stops it."""
    parent_end.close()  # the parent's end, inherited: closed, so that the parent's exit ends recv with EOF
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's: it stops this one
    idle_priority()
    try:
        warm()  # the compiled kernels, if the main process had not loaded them yet; not in any batch's time
        while msg := conn.recv_bytes():
            try:
                fn, args = pickle.loads(msg)
            except Exception as exc:  # noqa: BLE001 - e.g. a function of the main script defined after the fork
                conn.send_bytes(pickle.dumps((None, f"cannot load the batch: {exc!r}")))
                continue
            try:
                out = (True, call(fn, *args))
            except Exception as exc:  # noqa: BLE001 - raised again in the main process, as in process
                out = (False, exc)
            try:
                data = pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL)
            except Exception as exc:  # noqa: BLE001 - an exception (or result) that does not pickle
                data = pickle.dumps((False, RuntimeError(f"stand-in worker: {exc!r}")))
            conn.send_bytes(data)
    except (EOFError, OSError):
        pass  # the main process went away
    finally:
        conn.close()


class Interim:
    """A forked stand-in worker and the batches it holds.

    Parameters
    ----------
    warm : callable
        Run once in the stand-in before its first batch (loads the compiled kernels).
    call : callable
        ``call(fn, *args)`` runs a batch (the engine's timing wrapper).
    """

    def __init__(self, warm, call):
        ctx = multiprocessing.get_context("fork")  # the model's modules, already imported here, come along
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child, self._conn, warm, call), name="explore-interim",
                                   daemon=True)
        self.process.start()
        child.close()
        self.pid = self.process.pid
        #: Items sent whose results have not come back, oldest first.
        self.outstanding: deque = deque()

    @staticmethod
    def payload(fn, args) -> bytes | None:
        """``(fn, args)`` pickled for :meth:`send`, or None if it does not pickle (e.g. a lambda)."""
        try:
            return pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, AttributeError, TypeError):
            return None

    def send(self, item, payload: bytes) -> None:
        """Hand the stand-in a batch (``payload`` from :meth:`payload`); ``item`` comes back with its result.

        :class:`InterimLost` if the stand-in is gone.
        """
        self.outstanding.append(item)  # also when the sending fails: it is the stand-in's, not done
        try:
            self._conn.send_bytes(payload)
        except OSError as exc:
            raise InterimLost(str(exc)) from None

    def ready(self, timeout_s: float) -> bool:
        """A result (or the stand-in's end) is there for :meth:`receive` (waits up to ``timeout_s``)."""
        return bool(self.outstanding) and self._conn.poll(max(timeout_s, 0.0))

    def receive(self):
        """``(item, result)`` of the oldest outstanding batch (waits for it); its exception is raised here.

        :class:`InterimLost` if the stand-in is gone: :attr:`outstanding` still holds what it did not finish.
        """
        try:
            ok, out = pickle.loads(self._conn.recv_bytes())
        except (EOFError, OSError) as exc:
            raise InterimLost(str(exc) or type(exc).__name__) from None
        if ok is None:  # it could not take the batch (which stays outstanding): the workers can
            raise InterimLost(out)
        item = self.outstanding.popleft()
        if not ok:
            raise out
        return item, out

    def stop(self) -> None:
        """Stop the stand-in and wait for it to exit; batches still outstanding are dropped."""
        if self.process.is_alive() and not self.outstanding:
            try:
                self._conn.send_bytes(b"")
            except OSError:
                pass
            self.process.join(STOP_TIMEOUT_S)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()
        self._conn.close()
        self.outstanding.clear()
