"""SimClient against a real lockstep node: its verbs do what the offline model says."""
from __future__ import annotations

import time

import numpy as np
import pytest

from rosutil import Domain, RosClient, start_sim_node

import synchro_sim
from synchro_controller.sim_client import SimClientError
from synchro_msgs_py.phases import ENGAGED
from synchro_sim.params import Params
from synchro_sim.profiles import PaperProfile

PERIOD_NS = 1_000_000


@pytest.fixture(scope="module")
def sim():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="lockstep", publish_rate=1000.0)
        client = RosClient(dom, "sim_client_test")
        try:
            s = client.sim_client(command_publisher=True)
            s.subscribe_states()
            yield s
        finally:
            client.close()
            proc.close()


def test_reset_answers_with_a_growing_count_and_the_node_clock(sim):
    t0 = time.time_ns()
    first = sim.reset(timeout=30.0)
    second = sim.reset()
    assert first is not None and second is not None
    assert second.count == first.count + 1
    assert t0 <= first.wall_time_ns <= second.wall_time_ns <= time.time_ns()


def test_wait_for_state_sees_tick_0_after_a_reset(sim):
    sim.clear_states()
    reply = sim.reset()
    tick = sim.wait_for_state(lambda t: t.source_ns >= reply.wall_time_ns, timeout=10.0)
    assert tick.t_ns == 0 and tick.phase == "1a"
    assert list(tick.joint_states.position) == pytest.approx(list(synchro_sim.Stepper(Params()).outputs().q))


def test_run_profile_is_offline_simulate(sim):
    ticks = sim.run_profile(PaperProfile(), t_end=2.0, period_ns=PERIOD_NS, timeout=60.0)
    res = synchro_sim.simulate(Params(), PaperProfile(), control_rate_hz=1000.0, t_end=2.0)
    assert ticks[-1][0].phase == ENGAGED and res.t_engaged is not None
    forces = [f for _t, f in ticks[:-1]]
    np.testing.assert_array_equal(forces, np.asarray(res.commands))
    q = np.array([list(t.joint_states.position) for t, _f in ticks])
    assert np.array_equal(q[:len(res.t)], np.asarray(res.q))
    assert [t.t_ns for t, _f in ticks] == [k * PERIOD_NS for k in range(len(ticks))]


def test_parameters_are_read_and_a_refused_one_says_why(sim):
    (r,) = sim.set_parameters({"sleeve_mass": -1.0})
    assert not r.successful and "sleeve_mass" in r.reason
    got = sim.get_parameters(["mode", "sleeve_mass"])
    assert got == {"mode": "lockstep", "sleeve_mass": Params().sleeve_mass}


def test_waiting_for_a_state_that_never_comes_times_out(sim):
    with pytest.raises(SimClientError, match="timed out"):
        sim.wait_for_state(lambda t: t.t_ns < 0, timeout=0.3, what="a negative time")
