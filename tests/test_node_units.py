"""The node's ROS-free parts: deadline pacing with catch-up, command hand-over, loop statistics."""
from __future__ import annotations

import ctypes
import math
import sys
import threading

import numpy as np
import pytest

from synchro_sim_node.command_buffer import SAFE_FORCE, CommandBuffer
from synchro_sim_node.diagnostics import LoopStats, percentiles
from synchro_sim_node.pacing import DeadlinePacer, set_timer_slack
from synchro_sim_node.sequence_gaps import SequenceGaps


class FakeClock:
    """Monotonic ns clock that ``sleep`` advances (plus an injected oversleep)."""

    def __init__(self):
        self.now = 1_000_000_000
        self.oversleep = []  # extra ns per sleep call, consumed in order

    def __call__(self):
        return self.now

    def sleep(self, s):
        self.now += int(round(s * 1e9)) + (self.oversleep.pop(0) if self.oversleep else 0)


def test_pacer_keeps_absolute_deadlines_and_catches_up():
    clk = FakeClock()
    p = DeadlinePacer(1_000_000, clock=clk, sleep=clk.sleep)
    t0 = p.t0_ns
    ticks = [p.wait() for _ in range(3)]
    assert [t.index for t in ticks] == [1, 2, 3]
    assert all(t.deadline_ns == t0 + t.index * 1_000_000 and t.missed == 0 for t in ticks)
    clk.oversleep = [3_500_000]  # wake 3.5 ms late
    t = p.wait()
    assert (t.index, t.missed, t.lateness_ns) == (7, 3, 3_500_000)
    t = p.wait()  # back on the original grid: no drift
    assert (t.index, t.deadline_ns, t.missed) == (8, t0 + 8_000_000, 0)


def test_pacer_wait_returns_none_on_stop():
    stop = threading.Event()
    stop.set()
    assert DeadlinePacer(1_000_000).wait(stop) is None
    with pytest.raises(ValueError):
        DeadlinePacer(0)


def test_command_policy_and_counters():
    now = [0]
    b = CommandBuffer(5000.0, 100, clock=lambda: now[0])
    assert b.current() == (SAFE_FORCE, True)  # nothing received yet: safe value
    assert b.offer(10.0) == 10.0
    assert b.offer(math.nan) is None and b.offer(math.inf) is None and b.offer(-math.inf) is None
    assert b.current() == (10.0, False)  # last valid kept
    assert b.offer(-3.0) == 0.0
    assert b.offer(1e9) == 5000.0
    b.set_limits(max_force=100.0)
    assert b.offer(150.0) == 100.0
    c = b.counters()
    assert (c.received, c.accepted, c.refused_nonfinite, c.clamped_negative, c.clamped_high) == (7, 4, 3, 1, 2)


def test_watchdog_trips_once_and_recovers():
    now = [0]
    b = CommandBuffer(5000.0, 100, clock=lambda: now[0])
    b.offer(50.0)
    now[0] = 100
    assert b.current() == (50.0, False)
    now[0] = 101
    assert b.peek() == (SAFE_FORCE, True)
    assert b.counters().watchdog_trips == 0  # peek does not count
    assert b.current() == (SAFE_FORCE, True)
    assert b.current() == (SAFE_FORCE, True)
    assert b.counters().watchdog_trips == 1
    b.offer(60.0)
    assert b.current() == (60.0, False)
    b.set_limits(timeout_ns=0)  # disabled
    now[0] = 10**12
    assert b.current() == (60.0, False)


def test_loop_stats_real_time_factor_and_percentiles():
    s = LoopStats(1_000_000)
    s.start(0, 0)
    for k in range(1, 1001):
        late = 900_000 if k == 500 else 10_000
        s.record(k * 1_000_000 + late, late, 1 if k == 500 else 0, 50_000, k * 1_000_000, 5_000)
    snap = s.snapshot()
    assert snap.ticks == 1000 and snap.missed == 1 and snap.late == 1
    assert snap.lateness.p50 == pytest.approx(10e-6) and snap.lateness.max == pytest.approx(900e-6)
    assert snap.cpu.p50 == pytest.approx(50e-6) and snap.cpu_physics.p50 == pytest.approx(5e-6)
    assert snap.real_time_factor == pytest.approx(1.0, abs=1e-4)


def test_loop_stats_percentiles_are_numpys_over_the_newest_window():
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 101, 4096):
        v = rng.integers(0, 10**9, n)
        p = percentiles(v)
        assert (p.p50, p.p99, p.max, p.n) == (*np.percentile(v.astype(float), [50, 99]), v.max(), n)
    assert math.isnan(percentiles([]).p50)
    # a ring of 16 ticks: after 40 records it holds the newest 16
    s = LoopStats(1_000_000, window=16)
    s.start(0, 0)
    lateness = rng.integers(0, 400_000, 40)
    for k, late in enumerate(lateness, start=1):
        s.record(k * 1_000_000 + int(late), int(late), 0, 1000 * k, k * 1_000_000, None)
    snap = s.snapshot()
    newest = lateness[-16:].astype(float)
    assert snap.lateness.n == 16 and snap.lateness.p99 == pytest.approx(np.percentile(newest, 99) * 1e-9)
    assert snap.cpu.max == pytest.approx(40_000e-9) and snap.cpu_physics.n == 0
    assert snap.ticks == 40 and snap.period.n == 16


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl timer slack is Linux")
def test_set_timer_slack_sets_the_calling_threads_slack_only():
    prctl = ctypes.CDLL(None).prctl
    PR_GET_TIMERSLACK = 30
    before = prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    seen = []

    def loop_thread():
        seen.append(set_timer_slack(2_000))
        seen.append(prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))

    t = threading.Thread(target=loop_thread)
    t.start()
    t.join()
    assert seen == [True, 2_000]
    assert prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0) == before  # this thread's is untouched


def test_forget_drops_the_held_command_and_extra_commands_are_counted():
    now = [0]
    b = CommandBuffer(5000.0, 10**9, clock=lambda: now[0])
    b.offer(300.0)
    assert b.current() == (300.0, False)
    b.forget()   # a simulation reset: the safe value until a new command, not a trip
    assert b.current() == (SAFE_FORCE, True) and b.last_valid == SAFE_FORCE
    assert b.age_ns() is None
    b.count_extra(4)
    c = b.counters()
    assert (c.received, c.accepted, c.extra, c.watchdog_trips) == (5, 1, 4, 0)
    b.offer(20.0)
    assert b.current() == (20.0, False)


def _take(gaps, batch):
    for seq in batch:
        gaps.note(seq)
    gaps.end_batch()


def test_sequence_gaps_count_what_a_keep_last_queue_drops():
    depth = 4
    published = list(range(1, 31))
    # a keep-last queue of `depth` taken now and then: what it holds at each take is the newest
    g = SequenceGaps(depth)
    taken, prev = [], 0
    for upto in (3, 11, 12, 25, 30):  # samples published so far at each take
        batch = published[prev:upto][-depth:]  # since the last take, the newest `depth`
        prev = upto
        taken += batch
        _take(g, batch)
    assert len(taken) < len(published)
    assert g.lost + len(taken) == len(published)
    # the first take overflowed too: the samples before the first one taken were dropped
    g = SequenceGaps(depth)
    _take(g, [7, 8, 9, 10])
    _take(g, [12])
    assert g.lost == 6 + 1
    # a first take shorter than the queue: the numbers before it were published before the
    # subscription matched (never meant for it), not lost
    g = SequenceGaps(depth)
    _take(g, [40, 41])
    _take(g, [44])
    assert g.lost == 2


def test_sequence_gaps_restart_and_second_publisher():
    g = SequenceGaps(10)
    _take(g, [1, 2, 5])
    _take(g, [1, 2])  # a restarted publisher: its numbers start again, nothing lost in between
    assert g.lost == 2 and g.suspended == 0
    single = [False]
    g = SequenceGaps(10, lambda: single[0])
    _take(g, [1, 3])
    assert (g.lost, g.suspended) == (0, 1)
    _take(g, [None, 0])  # unknown numbers are ignored
    single[0] = True
    _take(g, [6])
    assert (g.lost, g.suspended) == (2, 1)
