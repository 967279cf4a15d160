"""``synchro-bag``: the command line over the bag tools.

Exit codes: 0 success; 1 a check failed (``replay`` beyond tolerance); 3 ``record``
stopped by a write error (a full disk: one line with the path and the OS error); 2 bad
input (a missing, truncated or corrupt bag, a bag without the contract's
topics, a topic of an unexpected type, a bad option). With several bags, the
good ones are still processed and each bad one gets one line on stderr. A bag
that fails in a way nobody foresaw gets ``<path>: internal error: <what>`` and
counts as bad input too (exit 2), without stopping the rest of the batch.

Output files (``-o``, ``--json``, ``--csv``) are checked before any bag is
read (a path that cannot be written: one line, exit 2) and written
atomically, so a failure leaves no partial or temporary file
(:mod:`synchro_sim.outputs`). ``compare`` writes nothing when one of its bags
is bad; ``analyze`` and ``report`` cover the good bags and list the bad ones
(exit 2).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from synchro_msgs_py.bag.format import BagExistsError
from synchro_msgs_py.bag.reader import BagError, open_bag
from synchro_sim.params import LAYOUTS
from synchro_sim.outputs import (
    PLOT_FORMATS,
    OutputError,
    OutputFiles,
    check_output,
    check_outputs,
    dumps_json,
)

# the light subcommands; the ones that load ROS, matplotlib or scipy import on use
from . import batch, info, recover, replay
from .batch import expand, is_bag, problem
from .run import load_runs

EXIT_OK, EXIT_CHECK, EXIT_INPUT = 0, 1, 2


def _err(msg: str) -> None:
    print(f"synchro-bag: error: {msg}", file=sys.stderr)


def _cmd_info(a) -> int:

    rc = EXIT_OK
    out = []
    for p in expand(a.bags):
        try:
            with open_bag(p) as bag:
                if a.json:
                    out.append(info.describe(bag))
                else:
                    print(info.text(bag))
                    print()
        except Exception as exc:  # noqa: BLE001 - BagError or a bug: one line, the other bags go on
            _err(problem(p, exc))
            rc = EXIT_INPUT
    if a.json:
        print(dumps_json(out, indent=2, default=str))
    return rc


def _cmd_analyze(a) -> int:

    check_outputs([(a.json, "--json"), (a.csv, "--csv")])
    outs = batch.analyze(a.bags)
    for o in outs:
        if o.error:
            _err(o.error)
    good = [o for o in outs if o.metrics is not None]
    if good and not a.quiet:
        print(batch.table(good))
    with OutputFiles() as files:
        if a.json:
            files.write_with(a.json, lambda tmp: batch.write_json(outs, tmp))
        if a.csv:
            files.write_with(a.csv, lambda tmp: batch.write_csv(outs, tmp))
    for path in files.written:
        print(f"metrics: {path}", file=sys.stderr)
    return EXIT_INPUT if any(o.error for o in outs) else EXIT_OK


def _load_runs(paths) -> tuple[list, bool]:

    runs, bad = [], False
    for p in expand(paths):
        try:
            if p.is_dir() and not is_bag(p):
                raise BagError(p, "no bag found in this directory (no metadata.yaml or .mcap file)")
            for run in load_runs(p):  # each run of a bag on its own
                runs.append(run)
                for note in run.notes:
                    print(f"synchro-bag: note: {p}: {note}", file=sys.stderr)
        except Exception as exc:  # noqa: BLE001 - one line per bad bag, the others go on
            _err(problem(p, exc))
            bad = True
    return runs, bad


def _cmd_plot(a) -> int:
    from . import plot  # noqa: PLC0415 - matplotlib: 0.35 s at start; only plot and compare need it

    check_output(a.output, "-o", make_parents=True, formats=PLOT_FORMATS)
    runs, bad = _load_runs([a.bag])
    if not runs:
        return EXIT_INPUT
    # a bag of several runs: one diagram per run, OUT_run_NNNNNN.png (never one across runs)
    out = Path(a.output)
    for run in runs:
        num = run.manifest.get("run_number")
        dest = out if len(runs) == 1 else out.with_name(f"{out.stem}_run_{int(num):06d}{out.suffix}" if num is not None
                                                        else f"{out.stem}_{runs.index(run)}{out.suffix}")
        path = plot.save(plot.diagram(run, title=a.title), dest)
        print(f"diagram: {path}")
    return EXIT_INPUT if bad else EXIT_OK


def _cmd_compare(a) -> int:
    from . import plot  # noqa: PLC0415 - matplotlib: 0.35 s at start; only plot and compare need it

    check_output(a.output, "-o", make_parents=True, formats=PLOT_FORMATS)
    runs, bad = _load_runs(a.bags)
    if bad or not runs:  # an overlay that silently lacks a run would mislead: write nothing
        return EXIT_INPUT
    path = plot.save(plot.overlay(runs, title=a.title or f"{len(runs)} runs"), a.output)
    print(f"overlay of {len(runs)} runs: {path}")
    return EXIT_INPUT if bad else EXIT_OK


def _cmd_replay(a) -> int:

    if a.json:
        check_output(a.json, "--json")
    params = None
    if a.params:
        try:
            params = replay.load_params(a.params)
        except (OSError, ValueError) as exc:  # the message names the file
            _err(str(exc) if a.params in str(exc) else f"{a.params}: {exc}")
            return EXIT_INPUT
    rc = EXIT_OK
    results = []

    for p in expand(a.bags):
        try:
            replayed = [replay.replay(run, tolerance=a.tolerance, params=params) for run in load_runs(p)]
        except replay.ReplayError as exc:
            _err(str(exc))
            rc = EXIT_INPUT
            continue
        except Exception as exc:  # noqa: BLE001 - BagError or a bug: one line, the other bags go on
            _err(problem(p, exc))
            rc = EXIT_INPUT
            continue
        for r in replayed:  # each run of a bag on its own
            results.append(r)
            print(r.text())
            if not r.ok:
                rc = max(rc, EXIT_CHECK) if rc != EXIT_INPUT else rc
    if a.json:
        with OutputFiles() as files:
            files.write_text(a.json, dumps_json([r.to_dict() for r in results], indent=2) + "\n")
    return rc


def _cmd_play(a) -> int:
    from . import play  # noqa: PLC0415 - rclpy: 0.05-0.1 s at start; only play needs it

    try:
        stats = play.play(a.bag, rate=a.rate, topics=a.topics or None, loop=a.loop, start_delay=a.delay,
                          wait_for_subscribers=a.wait_subscribers, max_loops=a.loops,
                          progress=not a.quiet, start_offset=a.start_offset, remap=play.parse_remaps(a.remap),
                          clock_hz=a.clock, notice=lambda line: print(f"synchro-bag: {line}", file=sys.stderr))
    except (BagError, play.PlayError) as exc:
        _err(str(exc))
        return EXIT_INPUT
    except KeyboardInterrupt:
        return EXIT_OK
    if not a.quiet:
        print(stats.text())
    return EXIT_OK


def _cmd_report(a) -> int:
    from . import report  # noqa: PLC0415 - matplotlib: 0.35 s at start; only report needs it

    check_output(a.output, "-o", make_parents=True)
    try:
        res = report.build(a.campaign, a.output, sweep=a.sweep)
    except BagError as exc:
        _err(str(exc))
        return EXIT_INPUT
    for e in res.errors:
        _err(e)
    print(f"report of {len(res.runs)} runs: {res.path}")
    return EXIT_INPUT if res.errors or not res.runs else EXIT_OK


def _cmd_recover(a) -> int:

    rc = EXIT_OK
    for p in a.bags:
        try:
            print(recover.recover(p, keep_original=not a.no_keep, force=a.force))
        except recover.RecoverError as exc:
            _err(str(exc))
            rc = EXIT_INPUT
    return rc


def _cmd_record(a) -> int:
    from . import record  # noqa: PLC0415 - rclpy: 0.05-0.1 s at start; only record needs it

    try:
        opts = record.RecordOptions(
            output=a.output, namespace=a.namespace, topics=tuple(a.topics), all_topics=a.all,
            regex=a.regex, exclude=a.exclude, per_run=a.per_run, max_duration_s=a.max_duration,
            max_bag_size_mib=a.max_bag_size)
    except ValueError as exc:
        _err(str(exc))
        return EXIT_INPUT
    say = (lambda _line: None) if a.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    try:
        res = record.record(opts, say=say)
    except BagExistsError as exc:
        _err(str(exc))
        return EXIT_INPUT
    except OSError as exc:  # the output cannot even be opened (a full disk, no permission)
        _err(f"cannot write {exc.filename or opts.output}: {exc.strerror or exc}")
        return record.EXIT_WRITE_ERROR
    if res.write_error is not None:
        e = res.write_error
        _err(f"cannot write {e.filename or res.bags[-1]}: {e.strerror or e}; recording stopped, "
             f"the bag keeps its complete chunks (synchro-bag recover {res.bags[-1]} once there is room)")
        return record.EXIT_WRITE_ERROR
    if not a.quiet:
        print(res.text())
    return EXIT_OK


def _cmd_live(a) -> int:
    from . import live  # noqa: PLC0415 - rclpy and foxglove: 0.1 s at start; only live needs them

    try:
        stats = live.run(live.LiveOptions(namespace=a.namespace, host=a.host, port=a.port,
                                          topics=tuple(a.topics or ()), wait_s=a.wait, backlog=a.backlog))
    except live.LiveError as exc:
        _err(str(exc))
        return EXIT_INPUT
    print(stats.text(), flush=True)
    return EXIT_OK


def _cmd_calibrate(a) -> int:
    from .calibrate import command  # noqa: PLC0415 - scipy and matplotlib: 0.6 s at start; only calibrate needs them

    try:
        return command(a)
    except ValueError as exc:  # CalibrationError, an unreadable bag, bad parameters
        _err(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        return EXIT_INPUT


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="synchro-bag",
        description="Look at, analyse, re-simulate and replay recorded synchronizer runs "
                    "(rosbag2 directories, mcap or sqlite3 storage, or bare .mcap files; a folder stands for every bag in it).")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="topics, types, counts, duration, rates and the run manifest")
    p.add_argument("bags", nargs="+", metavar="BAG")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("analyze", help="per-run metrics as a table, CSV and JSON")
    p.add_argument("bags", nargs="+", metavar="BAG")
    p.add_argument("--json", metavar="OUT", help="write the metrics as a JSON list, one object per bag")
    p.add_argument("--csv", metavar="OUT", help="write the metrics as CSV, one row per bag")
    p.add_argument("-q", "--quiet", action="store_true", help="no table on stdout")
    p.set_defaults(func=_cmd_analyze)

    p = sub.add_parser("plot", help="the performance diagram (Fig. 3) of one run")
    p.add_argument("bag", metavar="BAG")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png")
    p.add_argument("--title")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("compare", help="overlay several runs on one diagram")
    p.add_argument("bags", nargs="+", metavar="BAG")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png")
    p.add_argument("--title")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("replay", help="re-simulate the recorded commands offline and report the state deviation")
    p.add_argument("bags", nargs="+", metavar="BAG")
    p.add_argument("--tolerance", type=float, default=None,
                   help="max allowed deviation (default 1e-9 for lockstep bags; realtime bags are only reported)")
    p.add_argument("--json", metavar="OUT", help="write the deviations as JSON")
    p.add_argument("--params", metavar="FILE",
                   help="model parameters instead of the recorded ones: YAML as `synchro-sim run --params` "
                        "reads, or the table `synchro-sim params` prints with its defaults edited; needed "
                        "for a bag without its run manifest (e.g. converted to sqlite3)")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("play", help="republish a bag's topics with their original timing")
    p.add_argument("bag", metavar="BAG")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    p.add_argument("-l", "--loop", action="store_true", help="start again at the end (until Ctrl-C)")
    p.add_argument("--loops", type=int, default=None, help="with --loop: stop after this many passes")
    p.add_argument("--delay", type=float, default=0.0, help="seconds to wait after creating the publishers")
    p.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber on every topic before starting")
    p.add_argument("--clock", nargs="?", type=float, const=40.0, default=None, metavar="HZ",
                   help="publish /clock from the bag time at HZ (default 40) when the bag records none")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="start S seconds into the bag")
    p.add_argument("--remap", nargs="+", action="extend", default=[], metavar="FROM:=TO",
                   help="publish the recorded topic FROM as TO (absolute names)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_play)

    p = sub.add_parser("report", help="self-contained HTML report of a campaign folder")
    p.add_argument("campaign", metavar="CAMPAIGN_DIR")
    p.add_argument("-o", "--output", required=True, metavar="OUT.html")
    p.add_argument("--sweep", metavar="PARAM", help="the swept parameter (default: found from the runs)")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("recover", help="rebuild a bag whose recorder was killed (complete chunks are kept)")
    p.add_argument("bags", nargs="+", metavar="BAG_DIR")
    p.add_argument("--force", action="store_true", help="rebuild even a complete bag")
    p.add_argument("--no-keep", action="store_true", help="do not keep the damaged file as .orig")
    p.set_defaults(func=_cmd_recover)

    p = sub.add_parser("record", help="record the simulation node's topics (as ros2 bag record does)")
    p.add_argument("topics", nargs="*", metavar="TOPIC", help="more topics to record (besides the contract's)")
    p.add_argument("-o", "--output", type=Path, default=None, metavar="DIR",
                   help="bag directory (default rosbag2_<date>-<time>); never overwritten")
    p.add_argument("--namespace", default="synchro", help="namespace of the simulation node (default synchro)")
    p.add_argument("--all", action="store_true", help="every topic on the graph of an installed type")
    p.add_argument("--regex", metavar="RE", help="also the topics whose name matches RE")
    p.add_argument("--exclude", metavar="RE", help="leave out the topics whose name matches RE")
    p.add_argument("--per-run", action="store_true",
                   help="one bag per run: DIR/run_000/, run_001/, ... each starting at its reset")
    p.add_argument("--max-duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--max-bag-size", type=float, metavar="MiB",
                   help="split the bag into numbered files of about this size")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("live", help="watch and drive the running simulation in Foxglove (WebSocket bridge)")
    p.add_argument("--namespace", default="synchro", help="namespace of the simulation node (default synchro)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, this host only)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 picks a free one)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these contract topics")
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="wait up to S seconds for the simulation node (default 10)")
    p.add_argument("--backlog", type=int, default=1024, metavar="N",
                   help="messages buffered per client before the oldest is dropped (default 1024)")
    p.set_defaults(func=_cmd_live)

    p = sub.add_parser("calibrate", help="fit model parameters to recorded runs (bags or t,F_s,slip[,x_s] CSV)")
    p.add_argument("recordings", nargs="+", metavar="BAG|CSV")
    p.add_argument("--fit", required=True, metavar="KEY[,KEY...]", help="parameters to fit, e.g. mu_cone,gear_splash_loss")
    p.add_argument("--layout", choices=LAYOUTS, help="synchronizer layout of CSV recordings (default generic; "
                                                     "a bag's is the one it records)")
    p.add_argument("--bounds", action="append", metavar="KEY=LOW:HIGH", help="search range of a fitted parameter")
    p.add_argument("--json", metavar="OUT", help='write {"fitted", "ci", "rms", "correlation"}')
    p.add_argument("--plot", metavar="OUT.png", help="measured against simulated shift force and speed difference")
    p.set_defaults(func=_cmd_calibrate)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = parser()
    try:
        a = ap.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on a bad option already
        return int(exc.code or 0)
    try:
        return a.func(a)
    except OutputError as exc:  # an output path that cannot be written: one line
        _err(str(exc))
        return EXIT_INPUT
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. piped into head
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
