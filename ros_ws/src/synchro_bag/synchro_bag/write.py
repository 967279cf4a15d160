"""Writing bags in the contract's terms: from an offline lockstep run, or synthetic.

This is what the tests and the benchmark record from, without a ROS graph:

* :func:`record_lockstep` drives ``synchro_sim.Stepper`` the way the lockstep
  simulation node and controller do (publish state k, get command k from the
  profile, step to t_{k+1}) and returns the message streams the node would
  publish;
* :func:`synthetic_streams` makes plausible streams of any length quickly
  (vectorized), for the decoding benchmark;
* :func:`write_bag` stores streams as a rosbag2 MCAP bag, either with the
  project's recorder writer (``synchro_msgs_py.bag.BagWriter``) or with
  the independent ``rosbags`` writer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from synchro_msgs_py.bag import cdr
from synchro_msgs_py.bag.format import TopicMetadata
from synchro_msgs_py.bag.writer import BagWriter
from synchro_msgs_py.qos import offered_profile
from synchro_msgs_py.schemas import schema_and_hash
from synchro_msgs_py.internal import INTERNAL_FIELDS
from synchro_msgs_py.joints import JOINT_NAMES
from synchro_msgs_py.phases import PHASE_CODES

from .contract import ROLE_BY_KEY
from synchro_sim.phases import PHASE_TABLE_VERSION
from synchro_sim.stepper import DEFAULT_DT_MAX
from synchro_msgs_py.conversions import internal_values
from synchro_sim import Stepper, tick_period_ns

_NS = 1_000_000_000


@dataclass
class Stream:
    """Messages of one topic: log times (ns), payloads (rows of an (N, L) array or bytes)."""

    topic: str
    msgtype: str
    log_ns: np.ndarray
    payloads: np.ndarray | list
    publish_ns: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.log_ns)

    def payload(self, i: int) -> bytes:
        p = self.payloads[i]
        return p.tobytes() if isinstance(p, np.ndarray) else p


@dataclass
class LockstepRecording:
    """What :func:`record_lockstep` returns."""

    streams: list[Stream]
    manifest: dict
    forces: np.ndarray       # command of every tick
    t: np.ndarray            # tick times, s
    q: np.ndarray            # (N, 5) state published at each tick
    qd: np.ndarray
    extra: dict = field(default_factory=dict)


def _topic(key: str) -> str:
    return ROLE_BY_KEY[key].resolved()


def _internal_row(out, phase_start: float) -> list[float]:

    return list(internal_values(out, phase_start_s=phase_start))


def record_lockstep(params, profile, *, control_rate_hz: float = 1000.0, t_end: float = 2.0,
                    dt_max: float = DEFAULT_DT_MAX, start_ns: int = 1_700_000_000 * _NS,
                    profile_spec: str = "", run: str = "run") -> LockstepRecording:
    """Run the lockstep loop offline and return the streams a recorder would store.

    Tick k (``t_k = k * period_ns``): the node publishes ``phase`` (when it
    changed), ``internal``, ``/clock`` and ``joint_states`` of state k, in that
    order; the controller answers with command k, the node steps to
    ``t_{k+1}``; the last state (when the run is done) is published too. Log times are
    ``start_ns + t_k`` plus a few microseconds per message so that they are
    strictly increasing in publication order, as a recorder on one host sees them.
    """

    period_ns = tick_period_ns(control_rate_hz)
    st = Stepper(params, dt_max=dt_max)
    js_rows, js_log, in_rows, in_log, cmd, cmd_log, ph, ph_log, clk_log = [], [], [], [], [], [], [], [], []
    ts, qs, qds = [], [], []
    last_phase = [None]

    def publish(k: int) -> None:
        t_ns = k * period_ns
        base = start_ns + t_ns
        out = st.outputs()
        ts.append(t_ns * 1e-9)
        qs.append(np.array(out.q, dtype=float))
        qds.append(np.array(out.qd, dtype=float))
        # the node's order: the phase (when it changed), internal, /clock, joint_states
        if out.phase != last_phase[0]:
            ph.append(cdr.encode_string(out.phase))
            ph_log.append(base)
            last_phase[0] = out.phase
        in_rows.append(_internal_row(out, st.phase_start))
        in_log.append(base + 10_000)
        clk_log.append(base + 20_000)
        js_rows.append((t_ns, np.array(out.q, float), np.array(out.qd, float), np.array(out.effort, float)))
        js_log.append(base + 30_000)

    # the loop of synchro_sim.simulate, with the node's publications in it
    n_max = int(math.ceil(t_end * 1e9 / period_ns))
    k = 0
    while not st.done and k < n_max:
        publish(k)
        f = float(profile(st.observation(k)))
        cmd.append(f)
        cmd_log.append(start_ns + k * period_ns + 100_000)
        k += 1
        st.step_to(k * period_ns * 1e-9, f)
    publish(k)
    stamps = np.array([r[0] for r in js_rows], dtype=np.int64)
    streams = [
        Stream(_topic("state"), cdr.JOINT_STATE, np.array(js_log, np.int64),
               cdr.encode_joint_states(stamps, JOINT_NAMES, np.array([r[1] for r in js_rows]),
                                       np.array([r[2] for r in js_rows]), np.array([r[3] for r in js_rows]))),
        Stream(_topic("internal"), cdr.FLOAT64_MULTI_ARRAY, np.array(in_log, np.int64),
               cdr.encode_float64_multi_arrays(np.array(in_rows), [",".join(INTERNAL_FIELDS)])),
        Stream(_topic("phase"), cdr.STRING, np.array(ph_log, np.int64), ph),
        Stream(_topic("command"), cdr.FLOAT64, np.array(cmd_log, np.int64), cdr.encode_float64s(cmd)),
        Stream(_topic("clock"), cdr.CLOCK, np.array(clk_log, np.int64), cdr.encode_clocks(stamps)),
    ]
    pdict = params.to_dict() if hasattr(params, "to_dict") else dict(params)
    manifest = {"campaign": "offline", "run": run, "mode": "lockstep", "profile": profile_spec,
                "parameters": pdict, "control_rate_hz": control_rate_hz, "t_end": t_end,
                "dt_max": dt_max, "phase_table_version": PHASE_TABLE_VERSION,
                "layout": pdict.get("layout", "generic")}
    return LockstepRecording(streams, manifest, np.array(cmd), np.array(ts), np.array(qs), np.array(qds))


def synthetic_streams(duration_s: float, rate_hz: float = 1000.0, *, start_ns: int = 1_700_000_000 * _NS,
                      with_clock: bool = True, seed: int = 0) -> list[Stream]:
    """Streams of a plausible run of any length, built vectorized (for benchmarks).

    The sleeve moves in, the gear speed approaches the sleeve speed, the
    phase walks through every label; values are smooth, not a simulation.
    """
    n = int(round(duration_s * rate_hz)) + 1
    period_ns = int(round(1e9 / rate_hz))
    stamps = np.arange(n, dtype=np.int64) * period_ns
    t = stamps * 1e-9
    frac = t / max(t[-1], 1e-9)
    rng = np.random.default_rng(seed)
    x_s = 9e-3 * np.clip(frac * 1.5, 0, 1)
    w_s = np.full(n, 104.7)
    w_g = 104.7 - 31.4 * np.exp(-5 * frac)
    q = np.column_stack([x_s, np.cumsum(w_s) / rate_hz, x_s * 0.5, np.cumsum(w_s) / rate_hz, np.cumsum(w_g) / rate_hz])
    qd = np.column_stack([np.gradient(x_s, t), w_s, np.gradient(x_s, t) * 0.5, w_s, w_g])
    force = 1000 * np.clip(frac * 4, 0, 1) + rng.normal(0, 1, n)
    eff = np.column_stack([force, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)])
    labels = list(PHASE_CODES)
    code_idx = np.minimum((frac * len(labels)).astype(int), len(labels) - 1)
    codes = np.array([PHASE_CODES[labels[i]] for i in range(len(labels))], dtype=float)[code_idx]
    m = len(INTERNAL_FIELDS)
    internal = np.zeros((n, m))
    internal[:, 0] = 10 * np.sin(frac * 7)
    internal[:, 5] = w_s - w_g
    internal[:, 6] = np.abs(internal[:, 0] * internal[:, 5])
    internal[:, 7] = force
    internal[:, 8] = codes
    internal[:, 9] = t
    log = start_ns + stamps
    streams = [
        Stream(_topic("state"), cdr.JOINT_STATE, log + 10_000, cdr.encode_joint_states(stamps, JOINT_NAMES, q, qd, eff)),
        Stream(_topic("internal"), cdr.FLOAT64_MULTI_ARRAY, log + 20_000,
               cdr.encode_float64_multi_arrays(internal, [",".join(INTERNAL_FIELDS)])),
        Stream(_topic("command"), cdr.FLOAT64, log[:-1] + 100_000, cdr.encode_float64s(force[:-1])),
    ]
    change = np.nonzero(np.diff(code_idx, prepend=-1))[0]
    streams.append(Stream(_topic("phase"), cdr.STRING, log[change] + 5_000,
                          [cdr.encode_string(labels[code_idx[i]]) for i in change]))
    if with_clock:
        streams.append(Stream(_topic("clock"), cdr.CLOCK, log.copy(), cdr.encode_clocks(stamps)))
    diag_idx = np.arange(0, n, int(rate_hz))
    streams.append(Stream(_topic("diagnostics"), cdr.DIAGNOSTIC_ARRAY, log[diag_idx] + 50_000,
                          [cdr.encode_diagnostic_array(int(stamps[i]), [(0, "synchro_sim", "ok", "", {"mode": "synthetic"})])
                           for i in diag_idx]))
    return streams


def _merged_order(streams: Sequence[Stream]) -> tuple[np.ndarray, np.ndarray]:
    which = np.concatenate([np.full(len(s), i, dtype=np.int64) for i, s in enumerate(streams)])
    index = np.concatenate([np.arange(len(s), dtype=np.int64) for s in streams])
    log = np.concatenate([np.asarray(s.log_ns, np.int64) for s in streams])
    order = np.argsort(log, kind="stable")
    return which[order], index[order]


def _offered_qos(topic: str) -> tuple:
    """What the simulation node offers on ``topic``, as the recorder stores it."""
    try:
        return (offered_profile(topic),)
    except KeyError:
        return ()


def write_bag(path: str | Path, streams: Sequence[Stream], manifest: Mapping[str, Any] | None = None, *,
              writer: str = "synchro", chunk_size: int | None = None) -> Path:
    """Write ``streams`` as a rosbag2 MCAP bag directory at ``path``.

    Parameters
    ----------
    writer : {"synchro", "rosbags"}
        ``synchro``: the project's recorder writer (``synchro_msgs_py.bag``),
        with the manifest as its ``synchro_manifest`` record. ``rosbags``: the
        independent ``rosbags.rosbag2.Writer`` (storage mcap, version 9); it
        carries no manifest.
    """
    path = Path(path)
    which, index = _merged_order(streams)
    if writer == "synchro":
        specs = [TopicMetadata(s.topic, s.msgtype, _offered_qos(s.topic)) for s in streams]
        kw = {} if chunk_size is None else {"chunk_size": chunk_size}
        w = BagWriter(path, topics=specs, manifest=dict(manifest or {}), schemas=schema_and_hash, **kw)
        blobs = [s.payloads.tobytes() if isinstance(s.payloads, np.ndarray) else None for s in streams]
        widths = [s.payloads.shape[1] if isinstance(s.payloads, np.ndarray) else 0 for s in streams]
        logs = [np.asarray(s.log_ns, np.int64).tolist() for s in streams]
        topics = [s.topic for s in streams]
        pubs = [None if s.publish_ns is None else np.asarray(s.publish_ns, np.int64).tolist() for s in streams]
        wr = w.write
        for si, i in zip(which.tolist(), index.tolist()):
            blob = blobs[si]
            if blob is not None:
                L = widths[si]
                data = blob[i * L:(i + 1) * L]
            else:
                data = streams[si].payloads[i]
            pub = pubs[si]
            wr(topics[si], data, logs[si][i], None if pub is None else pub[i])
        w.close(reason="offline")
        return path
    if writer == "rosbags":
        from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: PLC0415 - rosbags: only the rosbags writer (a cross-check) needs it
        from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415 - rosbags, as above

        store = get_typestore(Stores.ROS2_JAZZY)
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = [w.add_connection(s.topic, s.msgtype, typestore=store) for s in streams]
            for si, i in zip(which.tolist(), index.tolist()):
                s = streams[si]
                w.write(conns[si], int(s.log_ns[i]), s.payload(i))
        return path
    raise ValueError(f"unknown writer {writer!r} (synchro or rosbags)")

