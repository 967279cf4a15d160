"""Loads the model and its compiled kernels on import: the preload of the exploration's worker processes.

A worker of an existing cluster takes it as ``dask worker ADDRESS --preload
synchro_sim.explore.preload``, so that it starts with the model loaded. The
LocalCluster's forkserver is a fork of the main process, with the model
already loaded (:func:`~.engine._fork_forkserver`); where that is not
possible it is a new interpreter that imports this module once, before it
forks the workers, as follows.

A process that multiprocessing starts imports the parent's main script
again, to find what the parent pickled by reference from it; a script that
imports SALib, pymoo and matplotlib costs each worker about a second that
way. A Dask worker needs nothing of it: Dask sends the functions of a main
script by value (cloudpickle). So in the forkserver, whose parent names its
script in :data:`~.engine.FORKSERVER_ENV`, the script is registered as
imported without running it, and the forked workers skip it. The parent
started the forkserver on its own module path (see
:func:`~.engine.start_forkserver`); the environment it changed for that is
restored here, before any worker is forked.
"""
import json
import multiprocessing
import os
import sys
import types

from .engine import FORKSERVER_ENV, warm_worker


def _main_script_as_imported(path: str) -> None:
    # what multiprocessing checks before it imports a script (spawn._fixup_main_from_path): __main__.__file__
    stub = types.ModuleType("__mp_main__")
    stub.__file__ = path
    sys.modules["__main__"] = sys.modules["__mp_main__"] = stub


def _forkserver_setup(setup: dict) -> None:
    for key, value in setup["environ"].items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
    if setup["script"]:
        _main_script_as_imported(setup["script"])


warm_worker()
if FORKSERVER_ENV in os.environ and multiprocessing.parent_process() is None:
    _forkserver_setup(json.loads(os.environ.pop(FORKSERVER_ENV)))
