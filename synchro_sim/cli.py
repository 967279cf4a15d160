"""``synchro-sim``: the model from the command line.

    synchro-sim params                      every parameter: default, unit, range (YAML)
    synchro-sim run [--params F] [--set K=V ...] [--profile SPEC] [--json F] [--csv F] [--plot F.png]
    synchro-sim run --repeat N --interval S [--csv F] [--plot F.png]   shift-cycle test (thermal)
    synchro-sim sweep cone|force|frequency|amplitude [--out DIR] [--samples N] [--seed S] [--jobs J]

Bad input gives one line on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import yaml

from .params import SPEC_BY_NAME, Params, specs_yaml
from .profiles import parse_profile
from .stepper import DEFAULT_DT_MAX


class UsageError(Exception):
    """Bad command-line input: reported on one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage block
        raise UsageError(f"{self.prog}: {message}")


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return n


def _parse_set(items) -> dict:
    out = {}
    for item in items or ():
        key, eq, val = item.partition("=")
        if not eq:
            raise UsageError(f"--set expects KEY=VALUE, got {item!r}")
        key = key.strip()
        if key not in SPEC_BY_NAME:
            raise UsageError(f"--set: unknown parameter {key!r} (see 'synchro-sim params')")
        try:
            value = yaml.safe_load(val)
        except yaml.YAMLError:
            value = val
        out[key] = value
    return out


def _load_params(args) -> Params:
    base = Params.from_yaml(args.params) if args.params else Params()
    changes = _parse_set(args.set)
    return Params.from_dict(changes, base=base) if changes else base


def _cmd_params(args) -> int:
    sys.stdout.write(specs_yaml())
    return 0


def _cmd_run(args) -> int:
    from .simulate import simulate

    params = _load_params(args)
    profile = parse_profile(args.profile)
    if args.repeat is not None:
        return _run_repeat(args, params, profile)
    if args.interval is not None:
        raise UsageError("--interval S goes with --repeat N (the shift-cycle test)")
    t0 = time.perf_counter()
    res = simulate(params, profile, control_rate_hz=args.rate, dt_max=args.dt, t_end=args.t_end)
    wall = time.perf_counter() - t0
    print(res.phase_table())
    print(res.summary())
    print(f"simulated {res.t[-1]:.3f} s in {wall * 1e3:.1f} ms wall")
    if args.json:
        Path(args.json).write_text(json.dumps(res.to_json_dict(), indent=2))
        print(f"wrote {args.json}")
    if args.csv:
        res.to_csv(args.csv)
        print(f"wrote {args.csv}")
    if args.plot:
        from .plotting import performance_diagram

        performance_diagram(res, args.plot, title=f"Performance diagram, profile {args.profile}")
        print(f"wrote {args.plot}")
    return 0 if res.feasible else 1


def _run_repeat(args, params, profile) -> int:
    """``run --repeat N --interval S``: the shift-cycle test (docs/model.md, section 9)."""
    from .shiftcycle import CYCLE_COLUMNS, plot_cycle, shift_cycle

    if args.interval is None:
        raise UsageError("--repeat needs --interval S (seconds from one shift's start to the next)")

    csv_path = Path(args.csv or "shift_cycle.csv")
    try:
        fh = open(csv_path, "w", newline="")
    except OSError as exc:
        raise UsageError(f"cannot write {str(csv_path)!r}: {exc.strerror or exc}") from None
    with fh:  # row by row: an interrupted cycle keeps its shifts
        out = csv.writer(fh)
        out.writerow(CYCLE_COLUMNS)

        def progress(shift, res):
            out.writerow(shift.csv_row())
            fh.flush()
            th = res.thermal
            t_sync = "-" if res.t_sync is None else f"{res.t_sync * 1e3:.2f} ms"
            print(f"shift {shift.index}/{args.repeat}: t_sync {t_sync}, ring {th.temperature_start:.2f} -> "
                  f"{th.temperature_end:.2f} K above oil, {th.friction_work_per_area * 1e-6:.4f} J/mm^2", flush=True)

        cycle = shift_cycle(params, profile, args.repeat, args.interval, progress=progress,
                            control_rate_hz=args.rate, dt_max=args.dt, t_end=args.t_end)
    print(f"wrote {csv_path}")
    print(f"wrote {plot_cycle(cycle, args.plot or csv_path.with_suffix('.png'))}")
    if args.json:
        Path(args.json).write_text(json.dumps({"interval": cycle.interval,
                                               "shifts": [dict(zip(CYCLE_COLUMNS, s.row())) for s in cycle.shifts]},
                                              indent=2))
        print(f"wrote {args.json}")
    return 0 if all(s.feasible for s in cycle.shifts) else 1


def _cmd_sweep(args) -> int:
    from . import studies

    params = _load_params(args)
    profile = parse_profile(args.profile)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.study == "cone":
        res = studies.cone_study(params, profile, jobs=args.jobs)
    elif args.study == "force":
        res = studies.force_study(params, jobs=args.jobs)
    elif args.study == "frequency":
        res = studies.frequency_study(params, profile, amplitude=args.amplitude or 5.0, samples=args.samples,
                                      seed=args.seed, jobs=args.jobs)
    else:
        res = studies.amplitude_study(params, profile, frequency=args.frequency or 100.0, samples=args.samples,
                                      seed=args.seed, jobs=args.jobs)
    csv_path = res.to_csv(out / f"{args.study}.csv")
    png_path = studies.plot_study(res, out / f"{args.study}.png")
    print(f"{args.study} study: {len(next(iter(res.columns.values())))} rows in {time.perf_counter() - t0:.1f} s")
    print(f"wrote {csv_path}\nwrote {png_path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="synchro-sim", description="Generic synchronizer model (Irfan, Berbyuk, Johansson 2015).")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    sp = sub.add_parser("params", help="print every parameter with default, unit and range (YAML)")
    sp.set_defaults(fn=_cmd_params)

    def common(p):
        p.add_argument("--params", metavar="FILE", help="YAML file of parameters (plain or ROS params file)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override one parameter (SI units)")
        p.add_argument("--profile", default="paper", metavar="SPEC",
                       help="paper | paper:rate=R,max=F | ramp:rate=R,max=F | step:force=F | table:FILE.csv")

    rp = sub.add_parser("run", help="simulate one run (Problem A)")
    common(rp)
    rp.add_argument("--json", metavar="OUT")
    rp.add_argument("--csv", metavar="OUT")
    rp.add_argument("--plot", metavar="OUT.png")
    rp.add_argument("--rate", type=float, default=1000.0, help="control (profile) rate, Hz")
    rp.add_argument("--dt", type=float, default=DEFAULT_DT_MAX, help="largest integration substep, s")
    rp.add_argument("--t-end", type=float, default=2.0, help="give up after this simulated time, s")
    rp.add_argument("--repeat", type=_positive_int, metavar="N",
                    help="shift-cycle test: N shifts, each from the thermal state the last one left; "
                         "--csv/--plot/--json then hold one row per shift (default shift_cycle.csv and "
                         "shift_cycle.png)")
    rp.add_argument("--interval", type=float, metavar="S", help="with --repeat: seconds from one shift's start to the next")
    rp.set_defaults(fn=_cmd_run)

    wp = sub.add_parser("sweep", help="the sensitivity studies of section 4")
    wp.add_argument("study", choices=("cone", "force", "frequency", "amplitude"))
    common(wp)
    wp.add_argument("--out", default="out/studies", help="folder for the CSV and PNG")
    wp.add_argument("--samples", type=int, default=200, help="random phase shifts per point (vibration studies)")
    wp.add_argument("--seed", type=int, default=0)
    wp.add_argument("--jobs", type=int, default=1, help="worker processes")
    wp.add_argument("--amplitude", type=float, help="frequency study: vibration amplitude, rad/s (default 5)")
    wp.add_argument("--frequency", type=float, help="amplitude study: vibration frequency, Hz (default 100)")
    wp.set_defaults(fn=_cmd_sweep)
    return ap


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return args.fn(args)
    except (UsageError, ValueError) as exc:
        print(f"synchro-sim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("synchro-sim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
