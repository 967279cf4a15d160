"""``info``: what a bag holds -- topics, types, counts, duration, rates, the run manifest.

A topic's rate is its message count less one over the time from its own first
to its own last message (not over the whole bag), on two clocks:

* wall: the log (receive) time of the recording;
* sim: simulation time, from the bag's ``/clock`` (the clock value in force at
  each log time) or, without one, the header stamps of the joint states.

They differ whenever the simulation did not run at real-time speed: a 1 kHz
lockstep run that took 2.5 s of wall time per simulated second is 1000 Hz in
sim time and 400 Hz in wall time.
"""
from __future__ import annotations

import numpy as np

from synchro_msgs_py.bag.reader import Bag

from . import contract
from .run import manifest_text, run_spans

_CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
_STAMPED_TYPE = "sensor_msgs/msg/JointState"


def sim_clock(bag: Bag) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(log times, simulation times, source topic) of the bag, ns; None without a sim clock."""
    for name, t in sorted(bag.topics.items()):
        if t.msgtype == _CLOCK_TYPE and t.count:
            s = bag.read([name])[name]
            return np.asarray(s.log_time, np.int64), np.asarray(s["clock_ns"], np.int64), name
    for name, t in sorted(bag.topics.items()):
        if t.msgtype == _STAMPED_TYPE and t.count:
            s = bag.read([name])[name]
            return np.asarray(s.log_time, np.int64), np.asarray(s["stamp_ns"], np.int64), name
    return None


def _sim_span_s(clock, span) -> float | None:
    if clock is None or span is None:
        return None
    log, sim, _src = clock
    if len(log) < 2:
        return None
    # the clock value in force at a log time: the last one logged at or before it
    i = np.clip(np.searchsorted(log, [span[0], span[1]], side="right") - 1, 0, len(log) - 1)
    return float(sim[i[1]] - sim[i[0]]) * 1e-9


def runs_of(bag: Bag) -> list[dict]:
    """The runs a bag holds (:func:`synchro_bag.run.run_spans`): number, states, stamps.

    Empty when the bag has no ``joint_states`` of the contract."""
    try:
        roles = contract.resolve_roles({n: t.msgtype for n, t in bag.topics.items()})
    except contract.ContractError:
        return []
    js = bag.read([roles["state"]])[roles["state"]]
    st = js["stamp_ns"] if len(js) else np.zeros(0, np.int64)
    out = []
    for number, a, b in run_spans(js.columns.get("run", np.zeros(0)) if len(js) else np.zeros(0), st):
        out.append({"run": number, "states": int(b - a), "t_first_s": float(st[a]) * 1e-9,
                    "t_last_s": float(st[b - 1]) * 1e-9,
                    "log_span_s": float(js.log_time[b - 1] - js.log_time[a]) * 1e-9})
    return out


def describe(bag: Bag) -> dict:
    """A JSON-ready description of a bag (its runs each on its own, under ``runs``)."""
    man, status = bag.manifest()
    dur = bag.duration
    clock = sim_clock(bag)
    topics = []
    for name, t in sorted(bag.topics.items()):
        # a topic's rate over its own span: one that starts late or stops early is not diluted
        span = bag.topic_span(name) if t.count > 1 else None
        span_s = (span[1] - span[0]) * 1e-9 if span else 0.0
        sim_s = _sim_span_s(clock, span)
        wall_hz = (t.count - 1) / span_s if span_s > 0 else None
        topics.append({"topic": name, "type": t.msgtype, "count": t.count,
                       "rate_wall_hz": wall_hz,
                       "rate_sim_hz": (t.count - 1) / sim_s if sim_s else None,
                       "rate_hz": wall_hz,  # the wall rate, under its former name
                       "span_s": span_s if span else None, "sim_span_s": sim_s,
                       "offered_qos_profiles": t.offered_qos_profiles, "type_hash": t.type_hash})
    sim_dur = _sim_span_s(clock, (bag.start_ns, bag.end_ns))
    return {"bag": str(bag.path), "files": [str(f) for f in bag.files], "start_ns": bag.start_ns,
            "end_ns": bag.end_ns, "duration_s": dur, "sim_duration_s": sim_dur,
            "sim_time_source": clock[2] if clock else None, "message_count": bag.message_count,
            "topics": topics, "runs": runs_of(bag), "manifest": man, "status": status,
            "metadata_records": sorted(bag.metadata)}


def text(bag: Bag) -> str:
    d = describe(bag)
    lines = [f"bag:       {d['bag']}",
             f"files:     {', '.join(d['files'])}",
             f"duration:  {d['duration_s']:.3f} s wall"
             + (f", {d['sim_duration_s']:.3f} s sim" if d["sim_duration_s"] is not None else "")
             + f"  ({d['message_count']} messages)"]
    if d["status"]:
        lines.append(f"status:    {d['status'].get('status', '')} {d['status'].get('reason', '')}".rstrip())
    w = max([len(t["topic"]) for t in d["topics"]] + [5])
    wt = max([len(t["type"]) for t in d["topics"]] + [4])
    src = d["sim_time_source"]
    lines.append("rates:     per second of sim time (from " + (src or "-") + ") and of wall time (log time)"
                 if src else "rates:     per second of wall time (log time); no sim clock in the bag")
    lines.append(f"{'topic'.ljust(w)}  {'type'.ljust(wt)}  {'count':>8}  {'Hz (sim)':>9}  {'Hz (wall)':>9}")
    for t in d["topics"]:
        sim = "-" if t["rate_sim_hz"] is None else f"{t['rate_sim_hz']:.1f}"
        wall = "-" if t["rate_wall_hz"] is None else f"{t['rate_wall_hz']:.1f}"
        lines.append(f"{t['topic'].ljust(w)}  {t['type'].ljust(wt)}  {t['count']:>8}  {sim:>9}  {wall:>9}")
    if len(d["runs"]) > 1 or (d["runs"] and d["runs"][0]["run"] is not None):
        lines.append(f"runs:      {len(d['runs'])}")
        for r in d["runs"]:
            name = "-" if r["run"] is None else f"run_{r['run']:06d}"
            lines.append(f"  {name}: {r['states']} states, stamps {r['t_first_s']:.3f} .. {r['t_last_s']:.3f} s "
                         f"({r['log_span_s']:.3f} s wall)")
    if d["manifest"]:
        lines.append("manifest:")
        lines.extend("  " + ln for ln in manifest_text(d["manifest"]).splitlines())
    else:
        lines.append("manifest:  (none: not recorded by the synchro recorder)")
    return "\n".join(lines)
