"""``synchro-controller --campaign FILE``: validate a campaign, run it, exit with its outcome.

``--jobs N`` runs up to N runs at once on this machine, ``--scheduler ADDRESS`` runs them
on a Dask cluster (:mod:`.parallel`, :mod:`.executors`); ``--resume`` carries on with an
existing output, re-running only what is missing (:mod:`.resume`).

Exit codes: 0 campaign done; 1 a run failed; 2 bad command line or campaign file, or
output that exists (nothing is run then); 3 a write error (a full disk) ended the
campaign (one line naming the path and the OS error); 128 + N interrupted by signal N.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from .campaign import CampaignError, load_campaign
from .executors import DaskLanes, LocalLanes
from .forked import exit_now
from .lane import LaneArgs
from .parallel import ParallelCampaign
from .resume import plan_resume
from .runner import DEFAULT_SIM_NODE, CampaignRunner, RunFailed
from .stop_flag import StopFlag

#: Allowed --jobs (inclusive).
JOBS_RANGE = (1, 64)

__all__ = ["main", "console_main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="synchro-controller",
        description="Run a campaign of shift-force profiles against the synchronizer simulation "
                    "node and record every run as a rosbag2 (Jazzy, MCAP) bag.")
    ap.add_argument("--campaign", required=True, metavar="FILE", help="campaign YAML file")
    ap.add_argument("--output", default="bags", metavar="DIR",
                    help="root of the bags (default: bags); runs go to DIR/<campaign>/<run>/")
    ap.add_argument("--connect", action="store_true",
                    help="use a simulation node that is already running (default: start one)")
    ap.add_argument("--namespace", default="synchro", help="namespace of the simulation node")
    ap.add_argument("--sim-node", default=DEFAULT_SIM_NODE,
                    help="name of the simulation node (default: simulation_node)")
    ap.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                    help="extra --ros-args argument for a started node (repeatable), "
                         "e.g. --sim-arg=-p --sim-arg=dt_max:=0.0005")
    ap.add_argument("--validate", action="store_true",
                    help="only validate the campaign file and list its runs")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--startup-timeout", type=float, default=60.0,
                    help="seconds to wait for the simulation node (default: 60)")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="runs at once, each with its own simulation node on its own ROS domain "
                         f"(default 1: one after another; {JOBS_RANGE[0]}..{JOBS_RANGE[1]})")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="run the runs as tasks on the Dask cluster of this scheduler, e.g. "
                         "tcp://host:8786 (the output folder must be shared by every worker)")
    ap.add_argument("--resume", action="store_true",
                    help="carry on with an existing output: re-run only the runs not complete")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: ``synchro-controller`` / ``ros2 run synchro_controller controller``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv:  # ros2 run may append ROS arguments; they are not ours
        argv = argv[:argv.index("--ros-args")]
    args = build_parser().parse_args(argv)
    try:
        campaign = load_campaign(args.campaign)
    except CampaignError as exc:
        print(f"synchro-controller: invalid campaign: {exc}", file=sys.stderr)
        return 2
    if args.validate:
        print(f"{args.campaign}: campaign {campaign.name!r} is valid: {len(campaign.runs)} run(s), "
              f"mode {campaign.mode}, {campaign.publish_rate:g} Hz")
        for r in campaign.runs:
            print(f"  {r.name}: {r.profile_text}; parameters {r.parameters or '{}'}; "
                  f"end {list(r.end.stop_on)} / timeout {r.end.timeout:g} s")
        return 0
    if not JOBS_RANGE[0] <= args.jobs <= JOBS_RANGE[1]:
        print(f"synchro-controller: --jobs {args.jobs} is out of range [{JOBS_RANGE[0]}, {JOBS_RANGE[1]}]",
              file=sys.stderr)
        return 2
    parallel = args.jobs > 1 or args.scheduler is not None
    if args.jobs > 1 and args.scheduler is not None:
        print("synchro-controller: --jobs and --scheduler are alternatives (the cluster's workers "
              "set the parallelism)", file=sys.stderr)
        return 2
    if parallel and args.connect:
        print("synchro-controller: --connect runs against one node; --jobs/--scheduler start "
              "one node per lane", file=sys.stderr)
        return 2
    log = lambda s: print(s, flush=True)
    prior, todo = [], list(campaign.runs)
    if args.resume:
        try:
            prior, todo = plan_resume(campaign, args.output)
        except (ValueError, OSError) as exc:
            print(f"synchro-controller: {exc}", file=sys.stderr)
            return 2
        log(f"resume: {len(prior)} run(s) complete, {len(todo)} to run")
        if not todo:
            return 0
    stop = StopFlag().install()
    runner = CampaignRunner(campaign, output=args.output, connect=args.connect,
                            namespace=args.namespace, sim_node=args.sim_node,
                            progress=not args.no_progress, stop=stop, sim_args=args.sim_arg,
                            startup_timeout=args.startup_timeout, log=log, runs=todo, prior_rows=prior,
                            fork_node=True)
    existing = [] if args.resume else runner.existing_outputs()
    if existing:
        stop.restore()
        print(f"synchro-controller: refusing to overwrite existing output of campaign "
              f"{campaign.name!r}: " + ", ".join(str(p) for p in existing)
              + " (choose another --output, remove them, or --resume)", file=sys.stderr)
        return 2
    try:
        if parallel:
            return _run_parallel(args, campaign, todo, prior, stop, log)
        runner.start_node()  # forked from this process where that is safe, before ROS starts here
        rc = runner.run()
        if runner.error_line:
            print(f"synchro-controller: {runner.error_line}", file=sys.stderr)
        return rc
    except CampaignError as exc:
        print(f"synchro-controller: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"synchro-controller: {exc}", file=sys.stderr)
        return 1
    finally:
        stop.restore()


def _run_parallel(args, campaign, todo, prior, stop, log) -> int:
    lane_args = LaneArgs(campaign_file=str(Path(args.campaign).resolve()), campaign_name=campaign.name,
                         output=str(Path(args.output).resolve()), namespace=args.namespace,
                         sim_args=tuple(args.sim_arg), startup_timeout=args.startup_timeout)
    if args.scheduler is not None:
        try:
            executor = DaskLanes(args.scheduler, lane_args)
        except (OSError, TimeoutError, ValueError) as exc:
            print(f"synchro-controller: cannot reach the Dask scheduler {args.scheduler}: {exc}",
                  file=sys.stderr)
            return 2
    else:
        executor = LocalLanes(args.jobs, lane_args)
    return ParallelCampaign(campaign, executor, output=args.output, todo=todo, prior_rows=prior,
                            progress=not args.no_progress, log=log, stop=stop).run()


def console_main() -> None:
    """Console entry point (and ``python -m synchro_controller``): :func:`main`, then exit
    without the interpreter's teardown.

    By then the campaign has closed its bags, written its summaries and ended its
    processes; Python's finalization would only tear down the objects of numba, LLVM and
    rclpy, which took 0.4-0.6 s of a campaign's wall time here. An exception takes the
    ordinary way out.
    """
    exit_now(main())


if __name__ == "__main__":
    console_main()
