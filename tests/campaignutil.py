"""Helpers for the campaign tests: run ``synchro-controller``, read its bags and summaries.

Bags are read with ``rosbags`` (an independent, strict CDR reader); nothing here uses the
package under test to read what it wrote.
"""
from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
JS, CMD = "/synchro/joint_states", "/synchro/shift_force"

#: Summary fields that depend on the wall clock (diagnostics come at a wall-clock rate) or on
#: the node's history (its reset count; a bag's message counts include a tick 0 repeated
#: when an outside controller missed the first): everything else must be equal between a
#: serial and a parallel campaign, and the run's states in the bags are compared apart.
VOLATILE = ("wall_time", "sim_per_wall", "resets", "recorder_max_queue", "recorder_blocked",
            "bag_messages", "recorded_messages", "recorder_counts", "recorder_gaps")


def write_campaign(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


def controller(env: dict, campaign: Path, out: Path, *extra: str, timeout: float = 300.0):
    """``python -m synchro_controller --campaign ...``: (returncode, stdout+stderr)."""
    p = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(campaign),
                        "--output", str(out), "--no-progress", *extra], env=env,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout)
    return p.returncode, p.stdout


def bag_topics(bag: Path) -> dict[str, list]:
    """Decoded messages per topic, in file order."""
    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=TS) as r:
        for c, _t, raw in r.messages():
            out.setdefault(c.topic, []).append(r.deserialize(raw, c.msgtype))
    return out


def last_run_states(bag: Path) -> list[tuple]:
    """Positions of every state of the bag's last run (by the run number in ``frame_id``;
    a run started again after an unanswered tick 0 leaves that tick 0 before it)."""
    js = bag_topics(bag)[JS]
    last = js[-1].header.frame_id
    return [tuple(float(x) for x in m.position) for m in js if m.header.frame_id == last]


def run_states(bag: Path, ticks: int) -> tuple[list[tuple], list[float]]:
    """(positions of the run's first ``ticks`` states, the commands in the bag's order)."""
    cmds = [float(m.data) for m in bag_topics(bag).get(CMD, [])]
    return last_run_states(bag)[:ticks], cmds


def summary(out: Path, campaign: str) -> tuple[list[dict], list[dict]]:
    """(summary.json rows, summary.csv rows) of a campaign."""
    js = json.loads((out / campaign / "summary.json").read_text())["runs"]
    with open(out / campaign / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return js, rows


def stable(row: dict) -> dict:
    """A summary row without its wall-clock fields (:data:`VOLATILE`)."""
    return {k: v for k, v in row.items() if k not in VOLATILE}
