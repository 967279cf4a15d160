"""The ``synchro-sim explore`` subcommand: flags and study file to a study run on Dask.

    synchro-sim explore sobol|montecarlo|pareto [--study FILE.yaml] [--vary KEY=LOW:HIGH ...]
        [--profile SPEC] [--outputs a,b] [--samples N] [--seed S] [--out DIR]
        [--scheduler ADDRESS | --workers N] [--resume] [--params F] [--set K=V ...]
        [--objectives a,b] [--generations G]

Flags override the study file. Everything is checked before the first run.
"""
from __future__ import annotations

import sys
import time

from ..params import Params
from .engine import Engine, start_forkserver
from .spec import KINDS, build_study, load_study_file


def add_explore_parser(sub, common) -> None:
    """Register ``explore`` on the subparsers ``sub``; ``common`` adds --params, --set and --profile."""
    ep = sub.add_parser("explore", help="design exploration on Dask: Sobol, Monte Carlo, Pareto (NSGA-II)")
    ep.add_argument("kind", choices=KINDS)
    common(ep)
    ep.set_defaults(profile=None, fn=_cmd_explore)  # None: the study file's profile (or paper)
    ep.add_argument("--study", metavar="FILE.yaml", help="study file: vary, profile, outputs, samples, seed, ...")
    ep.add_argument("--vary", action="append", metavar="KEY=SPEC",
                    help="KEY=LOW:HIGH, KEY=uniform:LOW,HIGH or KEY=normal:MEAN,STD (units of 'synchro-sim params'); "
                         "KEY may be profile.NAME")
    ep.add_argument("--outputs", metavar="A,B", help="t_sync, t_engaged, peak_force, cone_friction_work, clash")
    ep.add_argument("--samples", metavar="N",
                    help="sobol: base samples N (N (D + 2) runs); montecarlo: samples; pareto: population")
    ep.add_argument("--seed", metavar="S")
    ep.add_argument("--out", metavar="DIR", help="folder for the results (default out/explore-KIND)")
    ep.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")
    ep.add_argument("--workers", metavar="N", help="LocalCluster worker processes (default: the cores)")
    ep.add_argument("--resume", action="store_true", help="continue a study in DIR without re-running finished samples")
    ep.add_argument("--objectives", metavar="A,B", help="pareto: outputs to minimize (default t_sync,peak_force)")
    ep.add_argument("--generations", metavar="G", help="pareto: NSGA-II generations (default 10)")


def _base_overrides(doc: dict, args) -> dict:
    """The base parameters that differ from the defaults: study file, then --params, then --set."""
    from ..cli import _parse_set  # noqa: PLC0415 - import cycle: synchro_sim.cli imports this module; its KEY=VALUE parser

    base = Params.from_dict(doc.get("params") or {}) if isinstance(doc.get("params") or {}, dict) else None
    if base is None:
        raise ValueError(f"study file: params must be a mapping, got {doc.get('params')!r}")
    if args.params:
        base = Params.from_yaml(args.params, base=base)
    changes = _parse_set(args.set)
    if changes:
        base = Params.from_dict(changes, base=base)
    default = Params().to_dict()
    return {k: v for k, v in base.to_dict().items() if v != default[k]}


def _cmd_explore(args) -> int:
    doc = load_study_file(args.study) if args.study else {}
    doc["params"] = _base_overrides(doc, args)
    study = build_study(args.kind, doc, vary=args.vary, profile=args.profile, outputs=args.outputs,
                        samples=args.samples, seed=args.seed, out=args.out, scheduler=args.scheduler,
                        workers=args.workers, objectives=args.objectives, generations=args.generations)
    if study.scheduler is None:
        start_forkserver()  # the LocalCluster's workers load the model meanwhile (about 1 s)
    # the study modules pull in SALib, pymoo, pyarrow and Dask (about 1.5 s): only for this command
    from . import montecarlo, pareto, sobol  # noqa: PLC0415 - about 1.5 s (above); only this command

    module = {"sobol": sobol, "montecarlo": montecarlo, "pareto": pareto}[study.kind]
    t0 = time.perf_counter()
    with Engine(scheduler=study.scheduler, workers=study.workers) as engine:  # unreachable: ValueError, exit 2
        print(f"explore {study.kind}: {', '.join(f.text() for f in study.factors)} on {engine.where}",
              file=sys.stderr)
        res = module.run(study, engine, resume=args.resume)
    wall = time.perf_counter() - t0
    print(module.summary(res))
    n = len(res["X"])
    print(f"{n} runs in {wall:.1f} s ({n / wall:.0f} runs/s, including the cluster start)")
    for f in res["files"]:
        print(f"wrote {f}")
    return 0
