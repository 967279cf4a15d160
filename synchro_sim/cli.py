"""``synchro-sim``: the model from the command line.

    synchro-sim params                      every parameter: default, unit, range (YAML)
    synchro-sim run [--params F] [--set K=V ...] [--profile SPEC] [--json F] [--csv F] [--plot F.png]
    synchro-sim run --repeat N --interval S [--csv F] [--plot F.png]   shift-cycle test (thermal)
    synchro-sim sweep cone|force|frequency|amplitude [--out DIR] [--samples N] [--seed S] [--jobs J]
    synchro-sim explore sobol|montecarlo|pareto [--study F.yaml] [--vary K=LOW:HIGH ...] [--samples N] ...

Bad input gives one line on stderr and exit code 2; so does an output that
cannot be written. Every output path is checked before any work, and the
outputs of a command are written atomically, together (:mod:`.outputs`).
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

from .outputs import (
    PLOT_FORMATS,
    OutputFiles,
    check_output,
    check_output_dir,
    check_outputs,
    dumps_json,
)
from .explore.command import add_explore_parser
from .params import SPEC_BY_NAME, Params, specs_yaml
from .laws import make_profile
from .profiles import ZeroOrderHold, hold_ticks
from .shiftcycle import CYCLE_COLUMNS, plot_cycle, shift_cycle
from .simulate import simulate
from .stepper import DEFAULT_DT_MAX
from .yamlio import parse_number, short_repr

#: Allowed ranges of the sweep options (inclusive).
SAMPLES_RANGE = (1, 100_000)
JOBS_RANGE = (1, 64)
SEED_RANGE = (0, 2**63 - 1)
#: Allowed simulated time of ``run --t-end``, s, and most control ticks one run may record
#: (each tick keeps about 40 samples: 1e7 ticks are some 3 GB).
T_END_RANGE = (1e-6, 1000.0)
MAX_TICKS = 10_000_000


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
            raise UsageError(f"--set expects KEY=VALUE, got {short_repr(item)}")
        key = key.strip()
        if key not in SPEC_BY_NAME:
            raise UsageError(f"--set: unknown parameter {short_repr(key)} (see 'synchro-sim params')")
        if SPEC_BY_NAME[key].is_choice:  # a string parameter (layout): its check names the allowed values
            out[key] = val.strip()
            continue
        number = parse_number(val)
        # not a number: the parameter's own check refuses it, naming the unit
        out[key] = val if number is None else number
    return out


def _check_range(option: str, value: int, bounds: tuple[int, int]) -> None:
    lo, hi = bounds
    if not lo <= value <= hi:
        raise UsageError(f"{option} {value} is out of range [{lo}, {hi}]")


def _load_params(args) -> Params:
    base = Params.from_yaml(args.params) if args.params else Params()
    changes = _parse_set(args.set)
    return Params.from_dict(changes, base=base) if changes else base


def _cmd_params(args) -> int:
    sys.stdout.write(specs_yaml())
    return 0


def _cmd_run(args) -> int:
    # every output is checked before any work: a bad path costs nothing
    if args.plot is not None:
        check_output(args.plot, "--plot", formats=PLOT_FORMATS)
    check_outputs([(args.json, "--json"), (args.csv, "--csv"), (args.plot, "--plot")])
    lo, hi = T_END_RANGE
    if not lo <= args.t_end <= hi:  # also refuses NaN
        raise UsageError(f"--t-end {args.t_end!r} s is out of range [{lo:g}, {hi:g}] s")
    if math.isfinite(args.rate) and args.t_end * args.rate > MAX_TICKS:
        raise UsageError(f"--t-end {args.t_end:g} s at --rate {args.rate:g} Hz would record "
                         f"{args.t_end * args.rate:.3g} ticks; the limit is {MAX_TICKS:g}")
    params = _load_params(args)
    profile = make_profile(args.profile)
    if args.control_rate is not None:
        # the controller at control_rate, states at rate: as the lockstep node with control_rate
        profile = ZeroOrderHold(profile, hold_ticks(args.rate, args.control_rate))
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
    with OutputFiles() as out:
        if args.json:
            out.write_text(args.json, dumps_json(res.to_json_dict(), indent=2) + "\n")
        if args.csv:
            out.write_with(args.csv, res.to_csv)
        if args.plot:
            from .plotting import performance_diagram  # noqa: PLC0415 - matplotlib costs ~0.3 s; only --plot needs it

            out.write_with(args.plot, lambda tmp: performance_diagram(
                res, tmp, title=f"Performance diagram, profile {args.profile}"))
    for path in out.written:
        print(f"wrote {path}")
    return 0 if res.feasible else 1


def _run_repeat(args, params, profile) -> int:
    """``run --repeat N --interval S``: the shift-cycle test (docs/model.md, section 11)."""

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
        Path(args.json).write_text(dumps_json({"interval": cycle.interval,
                                               "shifts": [dict(zip(CYCLE_COLUMNS, s.row())) for s in cycle.shifts]},
                                              indent=2))
        print(f"wrote {args.json}")
    return 0 if all(s.feasible for s in cycle.shifts) else 1


def _cmd_sweep(args) -> int:
    from . import studies  # noqa: PLC0415 - the studies load matplotlib (~0.5 s), which only sweeps need

    _check_range("--samples", args.samples, SAMPLES_RANGE)
    _check_range("--jobs", args.jobs, JOBS_RANGE)
    _check_range("--seed", args.seed, SEED_RANGE)
    out_dir = check_output_dir(args.out, "--out")
    csv_out = check_output(out_dir / f"{args.study}.csv", "--out", make_parents=True)
    png_out = check_output(out_dir / f"{args.study}.png", "--out", make_parents=True)
    params = _load_params(args)
    profile = make_profile(args.profile)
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
    with OutputFiles() as out:
        out.write_with(csv_out, res.to_csv)
        out.write_with(png_out, lambda tmp: studies.plot_study(res, tmp))
    print(f"{args.study} study: {len(next(iter(res.columns.values())))} rows in {time.perf_counter() - t0:.1f} s")
    print("\n".join(f"wrote {p}" for p in out.written))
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
                       help="paper | paper:rate=R,max=F | ramp:rate=R,max=F | step:force=F | table:FILE.csv, "
                            "or a closed-loop law as in campaigns: slip_scheduled:max=500,min=150 | "
                            "chamfer_limit:limit=300,base=(paper:max=600) | sleeve_pi:v_ref=0.3,base=(paper)")

    rp = sub.add_parser("run", help="simulate one run (Problem A)")
    common(rp)
    rp.add_argument("--json", metavar="OUT")
    rp.add_argument("--csv", metavar="OUT")
    rp.add_argument("--plot", metavar="OUT.png")
    rp.add_argument("--rate", type=float, default=1000.0,
                    help="tick rate, Hz: one sample per tick (the node's publish_rate); the profile is "
                         "asked every tick unless --control-rate is given")
    rp.add_argument("--control-rate", type=float, default=None, metavar="HZ",
                    help="ask the profile at this rate and hold its force in between (zero-order hold; "
                         "must divide --rate; the node's control_rate)")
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
    add_explore_parser(sub, common)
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
