"""One recorded run in the contract's terms: time series on the simulation clock.

:func:`load_run` decodes the contract's topics of a bag and lines them up:

* states (``joint_states``): ``t`` from ``header.stamp`` (simulation time),
  ``q``/``qd``/``effort`` in ``synchro_sim.COORDINATES`` order, matched by joint name;
* the internal vector, by its own field labels, one row per state;
* the phase of every state, from the internal phase code (exact per tick) or
  else from the phase topic (a change is published just before the state of
  the tick it happened in, so it belongs to the first state logged after it;
  changes logged after the last state are dropped: their state is not in the
  bag);
* the commands, each placed at the simulation time it took effect. In a
  lockstep run the node takes the first command it receives after publishing
  state k as the command of tick k, so each state is paired with the first
  command sent after it that no earlier state took (by ``publish_time``, the
  send time: a recorder's receive order of two publishers may cross), and
  the command holds from ``t_k``. Commands no state claims -- sent before the
  node published its first state (the node ignores those), or a second one
  within a tick -- are left out and counted (``Run.commands_ignored``).
  Otherwise a command is placed at the stamp of the last state received
  before it.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from synchro_msgs_py import topics as ct
from synchro_msgs_py.bag.format import normalize_type
from synchro_sim.params import LAYOUTS, SPEC_BY_NAME

from synchro_msgs_py.bag.reader import Bag, BagError, open_bag
from synchro_msgs_py.internal import INTERNAL_FIELDS
from synchro_msgs_py.joints import COORDINATE_NAMES, JOINT_NAMES
from synchro_msgs_py.phases import PHASE_LABELS
from synchro_sim.phases import PHASE_TABLE_VERSION, current_label

from . import contract
from synchro_msgs_py.bag.reader import Series
from synchro_msgs_py.bag.format import decode_values
from synchro_msgs_py.runs import run_frame_id

#: Metadata record of the node's parameters at the start of run N (see synchro_bag.record).
PARAMETERS_RECORD_PREFIX = "synchro_parameters_"


@dataclass
class Run:
    """Decoded run. Times are simulation seconds (absolute: ``t[0]`` is the first state)."""

    bag: str
    manifest: dict
    topics: dict[str, str]             # role -> topic
    counts: dict[str, int]             # role -> message count
    t: np.ndarray                      # (N,) state times
    q: np.ndarray                      # (N, 5)
    qd: np.ndarray
    effort: np.ndarray
    internal: dict[str, np.ndarray]    # field -> (N,), empty without the internal topic
    phase: list[str]                   # (N,) label per state ("" when unknown)
    t_cmd: np.ndarray                  # (M,) time each command took effect
    force_cmd: np.ndarray              # (M,)
    mode: str                          # "lockstep", "realtime", ... or "" when unknown
    period: float                      # state period, s
    stamp_ns: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))  # (N,) header stamps
    cmd_state: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))  # (M,) state of each command
    commands_ignored: int = 0          # lockstep: commands no state claimed (left out of force_cmd)
    state_log_ns: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    cmd_log_ns: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    phase_events: list[tuple[float, str]] = field(default_factory=list)  # phase topic: (t, label)
    status: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # how the bag was read (e.g. old phase labels mapped)

    @property
    def t0(self) -> float:
        """Simulation time of the first shift-force command (the origin of reported times)."""
        return float(self.t_cmd[0]) if len(self.t_cmd) else (float(self.t[0]) if len(self.t) else 0.0)

    @property
    def name(self) -> str:
        return str(self.manifest.get("run") or Path(self.bag).name)

    def field(self, name: str) -> np.ndarray | None:
        return self.internal.get(name)

    def coord(self, name: str) -> int:
        return COORDINATE_NAMES.index(name)

    @property
    def params(self) -> dict:
        """The model parameters the run was made with (:func:`recorded_parameters`), or ``{}``."""
        return recorded_parameters(self.manifest) or {}

    @property
    def layout(self) -> str:
        """The synchronizer layout the run was made with (:func:`recorded_layout`)."""
        return recorded_layout(self.manifest)


#: Manifest fields that may hold the model parameters of a run, in order of preference:
#: the campaign runner's ``parameters`` (the model's, complete), an older ``params``, and
#: the node's parameters as a recorder reads them from the node (a ROS parameter mapping,
#: possibly as ``{ros__parameters: {...}}``, of which only the model's are kept).
PARAMETER_FIELDS = ("parameters", "params", "node_parameters")


def recorded_parameters(manifest: dict) -> dict | None:
    """The model parameters a bag's manifest records, or None when it records none.

    The one place that knows where a manifest keeps them (:data:`PARAMETER_FIELDS`).
    """
    for key in PARAMETER_FIELDS:
        val = manifest.get(key)
        if isinstance(val, dict) and isinstance(val.get("ros__parameters"), dict):
            val = val["ros__parameters"]
        if not isinstance(val, dict):
            continue
        if key == "node_parameters":
            val = {k: v for k, v in val.items() if k in SPEC_BY_NAME}
        return dict(val)
    return None


def recorded_layout(manifest: dict) -> str:
    """The synchronizer layout a bag's manifest records: its ``layout`` field, else the model
    parameter ``layout`` (:func:`recorded_parameters`), else ``generic`` -- the only layout
    there was before the parameter existed, so older bags read as what they are."""
    val = manifest.get("layout") if isinstance(manifest, dict) else None
    if not isinstance(val, str):
        val = (recorded_parameters(manifest) or {}).get("layout") if isinstance(manifest, dict) else None
    return val if isinstance(val, str) and val in LAYOUTS else "generic"


def _joint_order(names: tuple[str, ...], path) -> list[int]:
    names = tuple(names)
    want = JOINT_NAMES
    if names == want:
        return list(range(len(want)))
    for cand in (JOINT_NAMES, COORDINATE_NAMES):
        if all(n in names for n in cand):
            return [names.index(n) for n in cand]
    missing = [n for n in JOINT_NAMES if n not in names]
    raise BagError(path, f"joint_states lacks joints {missing} (has {list(names)})")


def run_spans(run_numbers: np.ndarray, stamps_ns: np.ndarray) -> list[tuple[int | None, int, int]]:
    """``(run number or None, first, end)`` state index ranges of the runs in a bag.

    A run begins where the run marker of ``joint_states`` (``header.frame_id``,
    :mod:`synchro_msgs_py.runs`; -1 when a message carries none) changes, or where the
    stamp goes back (bags from before run markers): within one span stamps never go back.
    """
    n = len(stamps_ns)
    if n == 0:
        return []
    runs = np.asarray(run_numbers, np.int64) if len(run_numbers) == n else np.full(n, -1, np.int64)
    st = np.asarray(stamps_ns, np.int64)
    cut = np.flatnonzero((runs[1:] != runs[:-1]) | (st[1:] < st[:-1])) + 1
    edges = [0, *cut.tolist(), n]
    return [(None if runs[a] < 0 else int(runs[a]), a, b) for a, b in zip(edges[:-1], edges[1:])]


def _take(s, mask: np.ndarray):
    """The messages of a Series where ``mask`` holds (per-message columns sliced, constants kept)."""

    n = len(s)
    idx = np.flatnonzero(mask)
    cols = {}
    for k, v in s.columns.items():
        if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == n:
            cols[k] = v[idx]
        elif isinstance(v, list) and len(v) == n:
            cols[k] = [v[i] for i in idx.tolist()]
        else:
            cols[k] = v
    return Series(s.topic, s.msgtype, s.log_time[idx], s.publish_time[idx], cols)


def _read(bag: Bag | str | Path):
    if not isinstance(bag, Bag):
        bag = open_bag(bag)
    try:
        roles = contract.resolve_roles({n: t.msgtype for n, t in bag.topics.items()})
    except contract.ContractError as exc:
        raise BagError(bag.path, f"not a synchronizer run: {exc}") from None
    wanted = [roles[k] for k in ("state", "command", "internal", "phase") if k in roles]
    series = bag.read(wanted)
    if len(series[roles["state"]]) == 0:
        raise BagError(bag.path, f"topic {roles['state']} has no messages")
    return bag, roles, series


def _run_manifest(bag: Bag, man: dict, number: int | None, index: int, total: int) -> dict:
    """The bag's manifest for one of its runs: the node's parameters at that run's start
    (``synchro_parameters_run_NNNNNN``, written by ``synchro-bag record``) replace the
    bag-start ones; the run is named ``<bag>#run_NNNNNN`` when the bag holds several."""

    if number is None and total == 1:
        return man
    out = dict(man)
    if number is not None:
        rec = bag.metadata.get(PARAMETERS_RECORD_PREFIX + run_frame_id(number))
        if rec:
            out.update({k: v for k, v in decode_values(rec).items() if k != "node_parameters"})
        out["run_number"] = number
    if total > 1:
        base = str(man.get("run") or Path(bag.path).name)
        out["run"] = f"{base}#{run_frame_id(number) if number is not None else f'part_{index}'}"
    return out


def load_runs(bag: Bag | str | Path) -> list[Run]:
    """Every run of a bag, each on its own (see :func:`run_spans`); no series mixes two runs.

    A run of the bag without any command (e.g. the node's run from its start, before the
    controller's reset) never started and is left out, unless it is the only one.
    Commands belong to the run whose first state was sent last before them; the other
    topics (published before the state of their tick) to the run whose last state is the
    first sent after them (send times: the messages' ``publish_time``, the DDS source
    timestamp the recorder keeps).

    Raises
    ------
    BagError
        As :func:`load_run`.
    """
    bag, roles, series = _read(bag)
    js = series[roles["state"]]
    spans = run_spans(js.columns.get("run", np.zeros(0)), js["stamp_ns"])
    marks = _run_marks(bag)
    never = np.iinfo(np.int64).max
    # by send time (as the lockstep pairing in _build): the node sends a tick's other topics
    # before its state, a controller its command after the state it answers
    sent = js.publish_time
    first = np.array([sent[a] for _n, a, _b in spans], np.int64)
    last = np.array([sent[b - 1] for _n, _a, b in spans], np.int64)
    out, problems = [], []
    for i, (number, a, b) in enumerate(spans):
        # a later run's marker (the latched run topic, sent before any of its states) ends
        # this run for the topics that may lag behind the states (e.g. a --per-run bag)
        later = [t for n, t in marks if number is not None and n > number and t > first[i]]
        cut = min(later) if later else never
        if len(spans) == 1 and cut == never:
            man, status = bag.manifest()
            return [_build(bag, roles, series, _run_manifest(bag, man, number, 0, 1), status, 0, 1)]
        lo_cmd = first[i]
        hi_cmd = min(first[i + 1] if i + 1 < len(spans) else never, cut)
        lo_other = last[i - 1] if i else np.iinfo(np.int64).min
        part = {}
        for role, topic in roles.items():
            s = series.get(topic)
            if s is None:
                continue
            if role == "state":
                m = np.zeros(len(s), bool)
                m[a:b] = True
            elif role == "command":
                m = (s.publish_time >= (lo_cmd if len(spans) > 1 else np.iinfo(np.int64).min)) & (
                    s.publish_time < hi_cmd)
            else:
                m = (s.publish_time > lo_other) & (s.publish_time <= last[i]) & (s.publish_time < cut)
            part[topic] = _take(s, m)
        man, status = bag.manifest()
        try:
            out.append(_build(bag, roles, part, _run_manifest(bag, man, number, i, len(spans)), status,
                              i, len(spans)))
        except BagError as exc:
            problems.append(exc)
    if not out:
        raise problems[0]
    return out


def run_of_run_message(raw: bytes) -> int | None:
    """The number a raw (CDR) ``std_msgs/UInt32`` of the ``run`` topic carries."""
    if len(raw) < 8:
        return None
    return struct.unpack_from("<I" if raw[1] & 1 else ">I", raw, 4)[0]


def _run_marks(bag: Bag) -> list[tuple[int, int]]:
    """``(run number, send time ns)`` of every message on the contract's run topic."""
    topic = next((t for t, info in bag.topics.items() if t.rsplit("/", 1)[-1] == ct.RUN
                  and normalize_type(info.msgtype) == ct.topic_spec(ct.RUN).type), None)
    if topic is None:
        return []
    out = []
    for m in bag.iter_raw([topic]):
        n = run_of_run_message(m.data)
        if n is not None:
            out.append((n, int(m.publish_time)))
    return out


def load_run(bag: Bag | str | Path) -> Run:
    """Decode a bag that holds one run into a :class:`Run` (:func:`load_runs` for any bag).

    Raises
    ------
    BagError
        Unreadable bag, missing contract topics, a contract topic of another type, or a
        bag that holds several runs that started (name them with :func:`load_runs`).
    """
    runs = load_runs(bag)
    if len(runs) > 1:
        raise BagError(runs[0].bag, f"holds {len(runs)} runs ({', '.join(r.name for r in runs)}): "
                                    f"take them one by one")
    return runs[0]


def _build(bag: Bag, roles: dict, series: dict, man: dict, status: dict, _index: int, _total: int) -> Run:
    js = series[roles["state"]]
    if len(js) == 0:
        raise BagError(bag.path, f"topic {roles['state']} has no messages")
    order = _joint_order(js["name"], bag.path)
    stamps = js["stamp_ns"]
    t = stamps * 1e-9
    q = js["position"][:, order]
    qd = js["velocity"][:, order]
    eff = js["effort"][:, order]
    state_log = js.log_time
    n = len(t)
    period = float(np.median(np.diff(t))) if n > 1 else 0.0

    internal: dict[str, np.ndarray] = {}
    if "internal" in roles and len(series[roles["internal"]]):
        s = series[roles["internal"]]
        labels = s["labels"]
        names = tuple(labels[0].split(",")) if labels and "," in labels[0] else INTERNAL_FIELDS
        data = s["data"]
        if data.shape[1] != len(names):
            names = INTERNAL_FIELDS if data.shape[1] == len(INTERNAL_FIELDS) else tuple(
                f"f{i}" for i in range(data.shape[1]))
        if len(s) == n:
            rows = data
        else:  # a dropped message somewhere: pair each state with the last internal vector before it
            idx = np.clip(np.searchsorted(s.log_time, state_log, side="right") - 1, 0, len(s) - 1)
            rows = data[idx]
        internal = {nm: rows[:, i].copy() for i, nm in enumerate(names)}

    # a phase change goes out before the state of the tick it happened in (the node publishes
    # phase, internal, /clock, joint_states), so an event belongs to the first state logged
    # after it; one logged after the last state belongs to a state the bag does not hold
    phase_events: list[tuple[float, str]] = []
    ev_state: list[int] = []
    if "phase" in roles and len(series[roles["phase"]]):
        s = series[roles["phase"]]
        idx = np.searchsorted(state_log, s.log_time, side="left")
        for i, lab in zip(idx.tolist(), s["data"]):
            if i < n:
                ev_state.append(i)
                phase_events.append((float(t[i]), lab))
    if "phase_code" in internal:
        codes = internal["phase_code"]
        phase = [PHASE_LABELS.get(int(c), "") if math.isfinite(c) else "" for c in codes.tolist()]
    else:
        phase = [""] * n
        cur, j = "", 0
        for i in range(n):
            while j < len(ev_state) and ev_state[j] <= i:
                cur = phase_events[j][1]
                j += 1
            phase[i] = cur

    phase, phase_events, notes = _current_phase_labels(man, phase, phase_events)
    mode = str(man.get("mode", "") or "")
    c = series[roles["command"]]
    if len(c) == 0:
        raise BagError(bag.path, f"topic {roles['command']} has no messages: the run never started "
                                 f"(times are measured from the first shift-force command)")
    cmd_log = c.log_time
    force = np.asarray(c["data"], float)
    ignored = 0
    if mode == "lockstep" or (not mode and len(c) in (n - 1, n)):
        # paired on the publishers' send times (DDS source timestamps, one host clock): a
        # command answers a state the controller received, so it was sent after it, whatever
        # order a recorder in a third process took them in (its receive times may cross)
        state_of, cmd_of = lockstep_pairs(js.publish_time, c.publish_time)
        ignored = len(c) - len(cmd_of)
        cmd_log, force = cmd_log[cmd_of], force[cmd_of]
        t_cmd = t[state_of]
        if not mode:
            mode = "lockstep?"
    else:
        state_of = np.clip(np.searchsorted(state_log, cmd_log, side="right") - 1, 0, None)
        t_cmd = t[state_of]
    counts = {k: (len(series[v]) if v in series else bag.topics[v].count) for k, v in roles.items()}
    return Run(bag=str(bag.path), manifest=man, topics=roles, counts=counts, t=t, q=q, qd=qd, effort=eff,
               internal=internal, phase=phase, t_cmd=np.asarray(t_cmd, float), force_cmd=force,
               mode=mode, period=period, stamp_ns=np.asarray(stamps, np.int64), cmd_state=state_of.astype(np.int64),
               commands_ignored=int(ignored), state_log_ns=state_log, cmd_log_ns=cmd_log,
               phase_events=phase_events, status=status, notes=notes)


def _current_phase_labels(man: dict, phase: list[str], events: list[tuple[float, str]]):
    """Labels as today's phase table names them.

    A manifest without ``phase_table_version`` was written before the table had
    a version (table 1); a bag without a manifest (another recorder) is taken
    as it is.
    """
    if not man:
        return phase, events, []
    try:
        version = int(man.get("phase_table_version", 1))
    except (TypeError, ValueError):
        version = 1
    if version >= PHASE_TABLE_VERSION:
        return phase, events, []
    note = (f"recorded with phase table {version} (3a blocker release, 3b free flight, 3c engaging chamfers); "
            "read as today's labels: 3a and 3b -> 3a, 3c -> 3b")
    return ([current_label(lab, version) for lab in phase],
            [(t, current_label(lab, version)) for t, lab in events], [note])


def lockstep_pairs(state_log: np.ndarray, cmd_log: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(state index, command index) of each lockstep command, both increasing.

    State i takes the first command logged after it that no earlier state has
    taken; a state with no command left after it takes none (the last state of
    a finished run). Every command not taken is one the node ignored.
    """
    if not len(state_log) or not len(cmd_log):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    first = np.searchsorted(cmd_log, state_log, side="right")  # first command after each state
    i = np.arange(len(state_log))
    # j_i = max(first_i, j_{i-1} + 1): with u_i = j_i - i that is a running maximum
    j = np.maximum.accumulate(first - i) + i
    keep = j < len(cmd_log)
    return i[keep].astype(np.int64), j[keep].astype(np.int64)


def manifest_text(man: dict) -> str:
    """Readable YAML of a manifest."""
    return yaml.safe_dump(man, sort_keys=False, default_flow_style=False).rstrip()
