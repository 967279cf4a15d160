"""``explore montecarlo``: output distributions under parameter tolerances, and the clash probability.

Each factor is drawn independently from its distribution (``KEY=LOW:HIGH`` and
``uniform:LOW,HIGH``: uniform; ``normal:MEAN,STD``: normal truncated to the
parameter's allowed range, so that every sample is a valid parameter set),
from one numpy generator seeded with the study's seed. The clash probability
comes with its Wilson score interval (95 %, scipy.stats.binomtest).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.stats import binomtest, truncnorm

from .engine import Engine
from .report import histograms, write_csv, write_json
from .runs import RunBatch
from .spec import Study
from .store import ResultStore

CONFIDENCE = 0.95


def draw(study: Study) -> np.ndarray:
    """The (samples, factors) sample matrix, reproducible from the seed."""
    rng = np.random.default_rng(study.seed)
    cols = []
    for f in study.factors:
        if f.dist == "normal":
            lo, hi = f.bounds
            cols.append(truncnorm.rvs((lo - f.a) / f.b, (hi - f.a) / f.b, loc=f.a, scale=f.b, size=study.samples,
                                      random_state=rng))
        else:
            cols.append(rng.uniform(f.a, f.b, study.samples))
    return np.column_stack(cols)


def clash_probability(clash: np.ndarray) -> dict:
    """Share of clashing runs with its Wilson interval, over the runs with a verdict."""
    c = clash[np.isfinite(clash)]
    n, k = int(c.size), int(np.sum(c == 1.0))
    if n == 0:
        return {"clashes": 0, "runs": 0, "p": None, "ci": [None, None], "method": "wilson"}
    ci = binomtest(k, n).proportion_ci(confidence_level=CONFIDENCE, method="wilson")
    return {"clashes": k, "runs": n, "p": k / n, "ci": [float(ci.low), float(ci.high)], "method": "wilson",
            "confidence_level": CONFIDENCE}


def statistics(y: np.ndarray) -> dict:
    ok = y[np.isfinite(y)]
    if not ok.size:
        return {"n": 0, "mean": None, "std": None, "min": None, "p05": None, "p50": None, "p95": None, "max": None}
    p05, p50, p95 = np.percentile(ok, [5, 50, 95])
    return {"n": int(ok.size), "mean": float(ok.mean()), "std": float(ok.std(ddof=1)) if ok.size > 1 else 0.0,
            "min": float(ok.min()), "p05": float(p05), "p50": float(p50), "p95": float(p95), "max": float(ok.max())}


def run(study: Study, engine: Engine, *, resume: bool = False) -> dict:
    """Run the study; write DIR/samples.csv, DIR/montecarlo.csv, DIR/result.json, DIR/montecarlo.png."""
    out = Path(study.out)
    out.mkdir(parents=True, exist_ok=True)
    outputs = study.outputs if "clash" in study.outputs else study.outputs + ("clash",)
    X = draw(study)
    store = ResultStore(out, study.fingerprint(), study.keys, outputs, resume=resume)
    template = RunBatch(study.params, study.profile, study.keys, outputs, X[:0])
    Y = engine.run_samples(template, X, store=store, desc="montecarlo")
    write_csv(out / "samples.csv", ("sample", *study.keys, *outputs),
              ([i, *map(float, X[i]), *map(float, Y[i])] for i in range(len(X))))
    stats = {o: statistics(Y[:, j]) for j, o in enumerate(outputs) if o != "clash"}
    keys = ("n", "mean", "std", "min", "p05", "p50", "p95", "max")
    write_csv(out / "montecarlo.csv", ("output", *keys), ([o, *(s[k] for k in keys)] for o, s in stats.items()))
    clash = clash_probability(Y[:, outputs.index("clash")])
    doc = {"kind": "montecarlo", "samples": len(X), "seed": study.seed, "profile": study.profile,
           "factors": {f.key: {"distribution": "uniform" if f.dist == "range" else f.dist, "a": f.a, "b": f.b}
                       for f in study.factors},
           "outputs": stats, "clash_probability": clash}
    write_json(out / "result.json", doc)
    text = (f"clash probability {clash['p']:.4f} (95 % Wilson [{clash['ci'][0]:.4f}, {clash['ci'][1]:.4f}])"
            if clash["p"] is not None else "no verdicts")
    png = histograms(out / "montecarlo.png", outputs, Y, clash_text=text)
    return {"doc": doc, "files": [out / "samples.csv", out / "montecarlo.csv", out / "result.json", png],
            "X": X, "Y": Y, "clash_text": text}


def summary(res: dict) -> str:
    doc = res["doc"]
    lines = [f"montecarlo: {doc['samples']} samples, {res['clash_text']}"]
    for o, s in doc["outputs"].items():
        if s["n"]:
            lines.append(f"  {o}: mean {s['mean']:.6g}, std {s['std']:.3g}, 5-95 % [{s['p05']:.6g}, {s['p95']:.6g}]"
                         f" over {s['n']} runs")
        else:
            lines.append(f"  {o}: no run gave a value")
    return "\n".join(lines)
