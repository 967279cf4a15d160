"""``explore sobol``: first-order and total Sobol indices (SALib, Saltelli's scheme) per output.

The samples are SALib's Sobol'/Saltelli design: N (D + 2) runs for D factors
(``--samples N``; a power of two keeps the sequence's balance). The indices
S1 and ST come with bootstrap confidence intervals (95 %), seeded with the
study's seed plus one (SALib leaves a seed of 0 unseeded), so the same seed
gives the same numbers.
"""
from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np
from SALib.analyze import sobol as sobol_analyze
from SALib.sample import sobol as sobol_sample

from .engine import Engine
from .report import sobol_bars, write_csv, write_json
from .runs import RunBatch
from .spec import Study
from .store import ResultStore


def problem(study: Study) -> dict:
    return {"num_vars": len(study.factors), "names": list(study.keys),
            "bounds": [list(f.bounds) for f in study.factors]}


def design(study: Study) -> np.ndarray:
    """The N (D + 2) sample rows."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # run() says it once, in one line
        X = sobol_sample.sample(problem(study), study.samples, calc_second_order=False, seed=study.seed)
    return X


def indices(study: Study, Y: np.ndarray) -> dict:
    """{output: {"S1", "S1_conf", "ST", "ST_conf": lists per factor, "note": str}}."""
    prob = problem(study)
    nan = [math.nan] * len(study.factors)
    table = {}
    for j, out in enumerate(study.outputs):
        y = Y[:, j]
        if not np.all(np.isfinite(y)):
            note = f"{int(np.sum(~np.isfinite(y)))} runs without a value (e.g. no synchronization): not analysed"
            table[out] = {"S1": nan, "S1_conf": nan, "ST": nan, "ST_conf": nan, "note": note}
            continue
        if np.ptp(y) == 0.0:
            table[out] = {"S1": nan, "S1_conf": nan, "ST": nan, "ST_conf": nan,
                          "note": "constant over the samples: no variance to apportion"}
            continue
        # SALib seeds its bootstrap only for a truthy seed, so 0 would give other intervals each time
        si = sobol_analyze.analyze(prob, y, calc_second_order=False, conf_level=0.95, seed=study.seed + 1,
                                   print_to_console=False)
        table[out] = {k: [float(v) for v in si[k]] for k in ("S1", "S1_conf", "ST", "ST_conf")}
        table[out]["note"] = ""
    return table


def run(study: Study, engine: Engine, *, resume: bool = False) -> dict:
    """Run the study on ``engine`` and write DIR/sobol.csv, DIR/result.json and DIR/sobol.png."""
    out = Path(study.out)
    out.mkdir(parents=True, exist_ok=True)
    X = design(study)
    if study.samples & (study.samples - 1):
        print(f"explore sobol: note: --samples {study.samples} is not a power of 2; the Sobol' sequence keeps its "
              "balance properties only for powers of 2", file=sys.stderr)
    store = ResultStore(out, study.fingerprint(), study.keys, study.outputs, resume=resume)
    template = RunBatch(study.params, study.profile, study.keys, study.outputs, X[:0])
    Y = engine.run_samples(template, X, store=store, desc="sobol")
    table = indices(study, Y)
    rows = [(o, k, table[o]["S1"][i], table[o]["S1_conf"][i], table[o]["ST"][i], table[o]["ST_conf"][i])
            for o in study.outputs for i, k in enumerate(study.keys)]
    csv_path = write_csv(out / "sobol.csv", ("output", "parameter", "S1", "S1_conf", "ST", "ST_conf"), rows)
    doc = {"kind": "sobol", "runs": len(X), "base_samples": study.samples, "seed": study.seed,
           "factors": {f.key: list(f.bounds) for f in study.factors}, "profile": study.profile,
           "confidence_level": 0.95,
           "indices": {o: {"S1": dict(zip(study.keys, table[o]["S1"])),
                           "S1_conf": dict(zip(study.keys, table[o]["S1_conf"])),
                           "ST": dict(zip(study.keys, table[o]["ST"])),
                           "ST_conf": dict(zip(study.keys, table[o]["ST_conf"])),
                           "note": table[o]["note"]} for o in study.outputs}}
    write_json(out / "result.json", doc)
    png = sobol_bars(out / "sobol.png", study.keys, study.outputs, table, runs=len(X))
    return {"doc": doc, "files": [csv_path, out / "result.json", png], "Y": Y, "X": X}


def summary(res: dict) -> str:
    doc = res["doc"]
    lines = [f"sobol: {doc['runs']} runs"]
    for o, t in doc["indices"].items():
        if t["note"]:
            lines.append(f"  {o}: {t['note']}")
            continue
        parts = [f"{k} S1 {t['S1'][k]:.3f}±{t['S1_conf'][k]:.3f} ST {t['ST'][k]:.3f}±{t['ST_conf'][k]:.3f}"
                 for k in t["S1"]]
        lines.append(f"  {o}: " + "; ".join(parts))
    return "\n".join(lines)
