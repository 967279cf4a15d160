"""The runs of a study: one simulation per sample, reduced to the named outputs.

:func:`run_batch` is what a Dask task executes: many samples per task, since
a task costs about 1.7 ms of scheduling on a 2-core machine and a run a few
ms. A run depends only on its sample row, so the results do not depend on
which worker computes them or in which order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import Params
from ..profiles import parse_profile
from ..simulate import final_t_sync, simulate, simulate_final

#: Output name -> unit. NaN marks "did not happen" (no synchronization, not engaged) or a
#: sample whose parameter combination is invalid.
OUTPUTS: dict[str, str] = {
    "t_sync": "s",               # start of the cone's final stick (known at engagement)
    "t_engaged": "s",            # sleeve fully engaged
    "peak_force": "N",           # largest commanded shift force of the run
    "cone_friction_work": "J",   # dry Coulomb cone friction loss (energy ledger)
    "clash": "1",                # 1 if the run clashed, else 0
}


@dataclass(frozen=True)
class RunBatch:
    """Samples ``X`` (rows; columns in the order of ``keys``) on top of ``params`` and ``profile``."""

    params: dict
    profile: str
    keys: tuple
    outputs: tuple
    X: np.ndarray
    t_end: float = 2.0


def profile_with(spec: str, settings: dict) -> str:
    """``spec`` with some ``profile.NAME`` settings replaced (paper, ramp and step profiles)."""
    if not settings:
        return spec
    kind, _, rest = spec.strip().partition(":")
    items = {}
    for item in filter(None, (x.strip() for x in rest.split(","))):
        k, _, v = item.partition("=")
        items[k.strip()] = v.strip()
    items.update({k: repr(float(v)) for k, v in settings.items()})
    return f"{kind}:" + ",".join(f"{k}={v}" for k, v in items.items())


def outputs_of(result, names) -> list[float]:
    """The named outputs of one :class:`~synchro_sim.result.SimResult`."""
    values = {
        "t_sync": math.nan if result.t_sync is None else result.t_sync,
        "t_engaged": math.nan if result.t_engaged is None else result.t_engaged,
        "peak_force": float(np.max(result.commands)) if len(result.commands) else 0.0,
        "cone_friction_work": float(result.energy["cone_friction_loss"]),
        "clash": 1.0 if result.clash is not None else 0.0,
    }
    return [values[n] for n in names]


def final_outputs_of(st, names) -> list[float]:
    """:func:`outputs_of` from the stepper of :func:`~synchro_sim.simulate.simulate_final`'s run (every output
    but ``peak_force``, which needs the commands of every tick)."""
    t_sync = final_t_sync(st)
    values = {
        "t_sync": math.nan if t_sync is None else t_sync,
        "t_engaged": math.nan if st.t_engaged is None else st.t_engaged,
        "cone_friction_work": float(st.energy["cone_friction_loss"]),
        "clash": 1.0 if st.clash is not None else 0.0,
    }
    return [values[n] for n in names]


def run_one(base: Params, profile: str, keys, outputs, row, t_end: float = 2.0) -> list[float]:
    """The outputs of one sample (all NaN when its parameter combination is invalid)."""
    model = {k: float(v) for k, v in zip(keys, row) if not k.startswith("profile.")}
    settings = {k[len("profile."):]: float(v) for k, v in zip(keys, row) if k.startswith("profile.")}
    try:
        params = base.replace(**model) if model else base
        prof = parse_profile(profile_with(profile, settings))
    except ValueError:
        return [math.nan] * len(outputs)
    # every run to its end: t_sync (the final stick) is known only at engagement
    if "peak_force" not in outputs:  # the verdict alone: no series recorded, no result built
        return final_outputs_of(simulate_final(params, prof, t_end=t_end), outputs)
    return outputs_of(simulate(params, prof, t_end=t_end), outputs)


def run_batch(batch: RunBatch) -> np.ndarray:
    """Outputs of every sample of a batch, shape (len(X), len(outputs))."""
    base = Params.from_dict(batch.params) if batch.params else Params()
    out = np.empty((len(batch.X), len(batch.outputs)))
    for i, row in enumerate(batch.X):
        out[i] = run_one(base, batch.profile, batch.keys, batch.outputs, row, batch.t_end)
    return out
