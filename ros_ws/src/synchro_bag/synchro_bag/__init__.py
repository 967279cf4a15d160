"""Bag tools for recorded synchronizer runs.

Python API (the ``synchro-bag`` command is a thin layer over it)::

    from synchro_bag import open_bag, load_run, compute_metrics, analyze
    bag = open_bag("bags/baseline/run_000")     # rosbag2 directory or bare .mcap
    run = load_run(bag)                          # time series on the simulation clock
    m = compute_metrics(run)                     # t_sync, t_engaged, phases, peak_force, ...

The bag format itself (reader, CDR, writer, recovery) is ``synchro_msgs_py.bag``.
Modules: ``contract`` (which topic is which), ``run`` (a decoded run),
``metrics``, ``resim`` (the recorded commands through the model again),
``replay`` (the regression check), ``plot`` (Fig. 3 and overlays), ``play``
(republishing), ``report`` (HTML), ``recover``, ``batch`` (many bags), ``info``,
``write`` (bags from offline runs), ``cli``.
"""
from __future__ import annotations

from synchro_msgs_py.bag.reader import Bag, BagError, Series, open_bag

__all__ = ["Bag", "BagError", "Series", "open_bag", "load_run", "Run", "compute_metrics", "analyze"]


def __getattr__(name):
    # keep `import synchro_bag` light: the model and matplotlib load only when used
    if name in ("load_run", "Run"):
        from . import run  # noqa: PLC0415 - lazy attribute: keeps `import synchro_bag` light (run loads the model: 0.4 s)

        return getattr(run, name)
    if name == "compute_metrics":
        from .metrics import compute  # noqa: PLC0415 - lazy attribute, as above

        return compute
    if name == "analyze":
        from .batch import analyze  # noqa: PLC0415 - lazy attribute, as above

        return analyze
    raise AttributeError(f"module 'synchro_bag' has no attribute {name!r}")
