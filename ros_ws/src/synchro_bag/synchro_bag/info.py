"""``info``: what a bag holds -- topics, types, counts, duration, rates, the run manifest.

A topic's rate is its message count less one over the time from its own first
to its own last message (not over the whole bag).
"""
from __future__ import annotations

from synchro_msgs_py.bag.reader import Bag
from .run import manifest_text


def describe(bag: Bag) -> dict:
    """A JSON-ready description of a bag."""
    man, status = bag.manifest()
    dur = bag.duration
    topics = []
    for name, t in sorted(bag.topics.items()):
        # a topic's rate over its own span: one that starts late or stops early is not diluted
        span = bag.topic_span(name) if t.count > 1 else None
        span_s = (span[1] - span[0]) * 1e-9 if span else 0.0
        topics.append({"topic": name, "type": t.msgtype, "count": t.count,
                       "rate_hz": (t.count - 1) / span_s if span_s > 0 else None,
                       "span_s": span_s if span else None,
                       "offered_qos_profiles": t.offered_qos_profiles, "type_hash": t.type_hash})
    return {"bag": str(bag.path), "files": [str(f) for f in bag.files], "start_ns": bag.start_ns,
            "end_ns": bag.end_ns, "duration_s": dur, "message_count": bag.message_count,
            "topics": topics, "manifest": man, "status": status,
            "metadata_records": sorted(bag.metadata)}


def text(bag: Bag) -> str:
    d = describe(bag)
    lines = [f"bag:       {d['bag']}",
             f"files:     {', '.join(d['files'])}",
             f"duration:  {d['duration_s']:.3f} s  ({d['message_count']} messages)"]
    if d["status"]:
        lines.append(f"status:    {d['status'].get('status', '')} {d['status'].get('reason', '')}".rstrip())
    w = max([len(t["topic"]) for t in d["topics"]] + [5])
    wt = max([len(t["type"]) for t in d["topics"]] + [4])
    lines.append(f"{'topic'.ljust(w)}  {'type'.ljust(wt)}  {'count':>8}  {'rate Hz':>9}")
    for t in d["topics"]:
        rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.1f}"
        lines.append(f"{t['topic'].ljust(w)}  {t['type'].ljust(wt)}  {t['count']:>8}  {rate:>9}")
    if d["manifest"]:
        lines.append("manifest:")
        lines.extend("  " + ln for ln in manifest_text(d["manifest"]).splitlines())
    else:
        lines.append("manifest:  (none: not recorded by the synchro recorder)")
    return "\n".join(lines)
