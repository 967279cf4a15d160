"""The phase spans of a result are ordinary PhaseSpan objects (they are built without PhaseSpan's __init__)."""
from __future__ import annotations

import dataclasses
import pickle

import pytest

from synchro_sim import Params, profiles, simulate
from synchro_sim.result import PhaseSpan, spans_from_events


@pytest.mark.parametrize("params", [Params(), Params(mu_cone=0.02), Params(layout="modified")],
                         ids=["engaged", "clash", "modified"])
def test_spans_are_the_spans_phase_span_builds(params):
    r = simulate(params, profiles.PaperProfile())
    first = "1c" if params.layout == "modified" else "1a"
    expect, current, start = [], first, 0.0  # the definition: each span runs from one event to the next
    for e in r.events:
        expect.append(PhaseSpan(current, start, e.t))
        current, start = e.after, e.t
    spans = spans_from_events(r.events, r.t[-1], first)
    assert r.phases == spans == expect and current in ("engaged", "clash")
    for got, want in zip(spans, expect):
        assert type(got) is PhaseSpan and repr(got) == repr(want) and hash(got) == hash(want)
        assert dataclasses.astuple(got) == (want.name, want.t_start, want.t_end)
        assert got.duration == want.t_end - want.t_start
        assert pickle.loads(pickle.dumps(got)) == want
        with pytest.raises(dataclasses.FrozenInstanceError):
            got.name = "x"


def test_an_unfinished_run_ends_with_its_current_sub_phase():
    r = simulate(Params(), profiles.StepProfile(force=5.0), t_end=0.05)
    assert r.timed_out
    last = r.phases[-1]
    assert last == PhaseSpan(r.events[-1].after if r.events else "1a", r.events[-1].t if r.events else 0.0, r.t[-1])
