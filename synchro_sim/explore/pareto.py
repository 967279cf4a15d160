"""``explore pareto``: NSGA-II (pymoo) over design parameters, objectives minimized, subject to no clash.

pymoo's ask-and-tell loop: each generation's designs are asked of NSGA-II,
run as one batch of samples on the engine, and told back as objective
values F and one inequality constraint G <= 0 (G = -1/2 for a run that
synchronized and engaged without a clash, +1/2 otherwise). The population
has ``--samples`` members and runs ``--generations`` generations; with the
same seed the same designs are asked, so ``--resume`` reuses the stored
generations.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.evaluator import Evaluator
from pymoo.core.problem import Problem
from pymoo.problems.static import StaticProblem

from .engine import Engine
from .report import front_plot, write_csv, write_json
from .runs import RunBatch
from .spec import Study
from .store import ResultStore

#: Objective value given to a design without a value (it is infeasible through G anyway).
_MISSING = 1e9


def _objectives(study: Study, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F (objectives, finite), G (constraint) and the feasibility of each row of outputs ``Y``."""
    cols = [study.outputs.index(o) for o in study.objectives]
    F = Y[:, cols]
    clash = Y[:, study.outputs.index("clash")]
    feasible = (clash == 0.0) & np.all(np.isfinite(F), axis=1)
    G = np.where(feasible, -0.5, 0.5).reshape(-1, 1)
    return np.where(np.isfinite(F), F, _MISSING), G, feasible


def run(study: Study, engine: Engine, *, resume: bool = False) -> dict:
    """Run NSGA-II; write DIR/pareto.csv (the non-dominated set), DIR/result.json and DIR/pareto.png."""
    out = Path(study.out)
    out.mkdir(parents=True, exist_ok=True)
    lo = np.array([f.a for f in study.factors])
    hi = np.array([f.b for f in study.factors])
    problem = Problem(n_var=len(study.factors), n_obj=len(study.objectives), n_ieq_constr=1, xl=lo, xu=hi)
    algorithm = NSGA2(pop_size=study.samples)
    algorithm.setup(problem, termination=("n_gen", study.generations), seed=study.seed, verbose=False)
    store = ResultStore(out, study.fingerprint(), study.keys, study.outputs, resume=resume)
    template = RunBatch(study.params, study.profile, study.keys, study.outputs, np.zeros((0, len(study.keys))))
    all_X, all_Y = [], []
    gen = 0
    while algorithm.has_next():
        pop = algorithm.ask()
        X = pop.get("X")
        Y = engine.run_samples(template, X, store=store, group=f"gen{gen:04d}",
                               desc=f"pareto generation {gen + 1}/{study.generations}")
        F, G, _ = _objectives(study, Y)
        Evaluator().eval(StaticProblem(problem, F=F, G=G), pop)
        algorithm.tell(infills=pop)
        all_X.append(X)
        all_Y.append(Y)
        gen += 1
    X_all, Y_all = np.vstack(all_X), np.vstack(all_Y)
    F_all, _, feasible = _objectives(study, Y_all)
    res = algorithm.result()
    # the non-dominated feasible designs (pymoo's optimum set), as run
    opt = res.opt
    X_front = opt.get("X") if opt is not None and len(opt) else np.zeros((0, len(study.keys)))
    cv = opt.get("CV").ravel() if opt is not None and len(opt) else np.zeros(0)
    X_front = X_front[cv <= 0.0]
    rows = []
    for x in X_front:
        i = int(np.flatnonzero(np.all(X_all == x, axis=1))[0])
        rows.append((x, Y_all[i]))
    rows.sort(key=lambda r: tuple(r[1][study.outputs.index(o)] for o in study.objectives))
    write_csv(out / "pareto.csv", (*study.keys, *study.outputs), ([*map(float, x), *map(float, y)] for x, y in rows))
    front_F = (np.array([[y[study.outputs.index(o)] for o in study.objectives] for _, y in rows])
               if rows else np.zeros((0, len(study.objectives))))
    doc = {"kind": "pareto", "algorithm": "NSGA-II (pymoo)", "population": study.samples,
           "generations": gen, "evaluations": len(X_all), "feasible_evaluations": int(feasible.sum()),
           "seed": study.seed, "profile": study.profile, "objectives": list(study.objectives),
           "constraint": "no clash, synchronized and engaged",
           "factors": {f.key: [f.a, f.b] for f in study.factors},
           "front": [{"x": dict(zip(study.keys, map(float, x))), "outputs": dict(zip(study.outputs, map(float, y)))}
                     for x, y in rows]}
    write_json(out / "result.json", doc)
    png = front_plot(out / "pareto.png", study.objectives, F_all, feasible, front_F)
    return {"doc": doc, "files": [out / "pareto.csv", out / "result.json", png], "X": X_all, "Y": Y_all}


def summary(res: dict) -> str:
    doc = res["doc"]
    lines = [f"pareto: {doc['evaluations']} designs over {doc['generations']} generations, "
             f"{doc['feasible_evaluations']} without a clash, {len(doc['front'])} on the front"]
    for d in doc["front"][:5]:
        xs = ", ".join(f"{k}={v:.4g}" for k, v in d["x"].items())
        fs = ", ".join(f"{k}={d['outputs'][k]:.4g}" for k in doc["objectives"])
        lines.append(f"  {xs} -> {fs}")
    if len(doc["front"]) > 5:
        lines.append(f"  ... {len(doc['front']) - 5} more in pareto.csv")
    return "\n".join(lines)
