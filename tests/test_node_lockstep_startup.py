"""What the lockstep node does before its first tick so that no run stalls: the warm-up shift
(synchro_sim_node.warm) and the middleware's event threads moved down (event_threads), in
this process and in a lockstep node process read from /proc."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from rosutil import Domain, RosClient, start_sim_node, wait_until

from sensor_msgs.msg import JointState

from synchro_msgs_py import qos as cqos
from synchro_sim import Params, Stepper
from synchro_sim.phases import ENGAGED, PHASES
from synchro_sim_node import event_threads, warm

LINUX_TASKS = Path("/proc/self/task").is_dir()


def _threads(pid="self") -> dict[int, tuple[str, int]]:
    """``{tid: (name, nice)}`` of a process's threads, from /proc (nice: field 19 of stat)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            stat = (task / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
            out[int(task.name)] = (name, int(fields[16]))
        except (OSError, ValueError):  # the thread ended meanwhile
            continue
    return out


@pytest.mark.parametrize("layout", ["generic", "modified"])
def test_warm_up_goes_through_every_sub_phase_once_per_layout(layout, monkeypatch):
    monkeypatch.setattr(warm, "_warmed", set())  # as in a fresh process
    params = Params(layout=layout)
    phases = warm.warm_shift(params, Stepper(params).dt_max, 1_000_000)
    assert phases[0] == Stepper(params).phase
    assert set(PHASES) <= set(phases), f"not entered: {sorted(set(PHASES) - set(phases))}"
    assert phases[-1] == ENGAGED
    assert warm.warm_shift(params, Stepper(params).dt_max, 1_000_000) == ()  # once per process


@pytest.mark.skipif(not LINUX_TASKS, reason="threads are found in /proc")
def test_event_threads_move_down_and_nothing_else():
    with Domain() as dom, RosClient(dom, "event_threads_client"):
        before = _threads()
        events = {t for t, (name, _n) in before.items() if name.startswith(event_threads.EVENT_THREAD_PREFIX)}
        assert events, f"no middleware event thread among {sorted(n for n, _ in before.values())}"
        assert event_threads.lower_event_threads() == len(events)
        after = _threads()
        for tid, (name, nice) in after.items():
            if tid not in before:
                continue
            want = min(19, before[tid][1] + event_threads.EVENT_THREAD_NICENESS) if tid in events else before[tid][1]
            assert nice == want, f"thread {name} ({tid}): nice {nice}, expected {want}"


def _event_nice(pid: int) -> list[int]:
    return [n for name, n in _threads(pid).values() if name.startswith(event_threads.EVENT_THREAD_PREFIX)]


@pytest.mark.skipif(not LINUX_TASKS, reason="threads are found in /proc")
@pytest.mark.parametrize("control_rate, moved", [(100.0, True), (1000.0, False)])
def test_lockstep_node_moves_its_event_threads_down_for_batches(control_rate, moved):
    """With several ticks per command (a batch published back to back) the event threads run
    EVENT_THREAD_NICENESS levels below the node's; with one tick per command, as started."""
    with Domain() as dom:
        proc = start_sim_node(dom, mode="lockstep", publish_rate=1000.0, control_rate=control_rate)
        try:
            with RosClient(dom, "lockstep_startup_client") as c:
                got = c.collect("/synchro/joint_states", JointState, cqos.STATE_QOS)
                c.sim_client(command_publisher=True)
                c.spin_until(lambda: got, 30.0, "tick 0")  # the lockstep thread is up
                main = _threads(proc.pid)[proc.pid][1]
                assert main == os.getpriority(os.PRIO_PROCESS, 0)  # the node itself as started
                want = min(19, main + event_threads.EVENT_THREAD_NICENESS) if moved else main
                wait_until(lambda: _event_nice(proc.pid) and all(n == want for n in _event_nice(proc.pid)),
                           5.0, f"the node's event threads at nice {want}")
        finally:
            proc.close()
