"""Problem A: simulate a run under a shift-force profile or a command stream."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .constraints import CONSTRAINTS
from .openloop import final_open_loop, run_open_loop
from .params import Params
from .profiles import Observation, Profile, SequenceProfile, encode_open_loop
from .result import SimResult, spans_from_events
from .phases import ENGAGED, LAYOUT_PHASES
from .stepper import DEFAULT_DT_MAX, Stepper
from .synchronization import final_sync_time


class _Recorder:
    """Collects one sample per tick from a stepper."""

    def __init__(self):
        self.cols = {k: [] for k in ("t", "phase", "q", "qd", "lambdas", "shift_force", "cone_torque",
                                     "cone_normal_force", "chamfer_force", "spline_torque", "drive_torque",
                                     "slip", "friction_power")}

    _ORDER = ("t", "phase", "q", "qd", "lambdas", "cone_torque", "cone_normal_force", "chamfer_force",
              "spline_torque", "drive_torque", "slip", "friction_power")

    def sample(self, st: Stepper, force: float) -> None:
        """One sample at the current state; ``force`` is the command issued there."""
        for key, value in zip(self._ORDER, st.sample_row()):
            self.cols[key].append(value)
        self.cols["shift_force"].append(force)

    def result(self, st: Stepper, commands, t_end: float, stopped_at_sync: bool = False) -> SimResult:
        c = self.cols
        arr = {k: np.asarray(v, dtype=float) for k, v in c.items() if k != "phase"}
        arr["lambdas"] = arr["lambdas"].reshape(-1, len(CONSTRAINTS))
        return _result(st, arr, list(c["phase"]), commands, t_end, stopped_at_sync)


def final_t_sync(st: Stepper) -> float | None:
    """A finished run's t_sync (SimResult.t_sync) from its stepper."""
    return final_sync_time(st.stick_log, engaged=st.phase == ENGAGED, clashed=st.clash is not None)


def _result(st: Stepper, series: dict, phase: list, commands, t_end: float, stopped_at_sync: bool) -> SimResult:
    """The run's result from its recorded series and the stepper's final state (both paths of simulate())."""
    return SimResult(
        params=st.params, phase=phase, events=list(st.events),
        phases=spans_from_events(st.events, st.t, LAYOUT_PHASES[st.params.layout][0]),
        t_sync=final_t_sync(st),
        t_engaged=st.t_engaged,
        t_first_zero_slip=st.t_first_zero_slip, stick_slip_transitions=st.stick_log.transitions,
        butted=st.butted, t_ring_passed=st.stick_log.t_released,
        clash=st.clash, energy=st.energy, commands=np.asarray(commands, dtype=float), t_end=t_end,
        timed_out=not st.done and not stopped_at_sync, stopped_at_sync=stopped_at_sync,
        reblocks=st.reblocks, **series)


def _stop_at_sync(st: Stepper) -> bool:
    """simulate(stop_at_sync=True) ends the run at a tick boundary once the cone has first stuck."""
    return st.t_first_zero_slip is not None


def _per_tick(st: Stepper, profile: Profile, period_ns: int, n_max: int, stop, rec: _Recorder | None,
              commands: list) -> None:
    """The ticks of simulate() with the profile called from Python; ``rec``: sample each tick (None: do not)."""
    k = 0
    open_loop = getattr(profile, "open_loop", False)
    while not st.done and k < n_max:
        if stop is not None and stop(st):
            break
        obs = (Observation(k, st.t, st.phase, st.phase_start, (), ()) if open_loop else st.observation(k))
        force = float(profile(obs))
        if rec is not None:
            rec.sample(st, force)
            commands.append(force)
        k += 1
        st.step_to(k * period_ns * 1e-9, force)


def tick_period_ns(control_rate_hz: float) -> int:
    """Integer-nanosecond tick period for a control rate."""
    if not (isinstance(control_rate_hz, (int, float)) and math.isfinite(control_rate_hz)
            and 1.0 <= control_rate_hz <= 1e6):
        raise ValueError(f"control rate {control_rate_hz!r} Hz is out of range [1, 1e6] Hz")
    return int(round(1e9 / control_rate_hz))


def simulate(params: Params | None, profile: Profile, *, control_rate_hz: float = 1000.0,
             dt_max: float = DEFAULT_DT_MAX, t_end: float = 2.0, stop_at_sync: bool = False) -> SimResult:
    """Solve Problem A for ``profile`` (zero-order hold at the control rate).

    Tick ``k`` lies at ``t_k = k * period_ns * 1e-9``; the profile sees the
    state at ``t_k`` and its force holds until ``t_{k+1}``. A lockstep node
    fed by the same profile reproduces this bit for bit. Sample ``k`` is what
    the node publishes at ``t_k``: the state and the contact forces under the
    force held until then; ``shift_force[k]`` is the command issued at ``t_k``.

    Parameters
    ----------
    params : Params or None (defaults)
    profile : callable Observation -> force in N
    control_rate_hz : float
    dt_max : float
        Largest integration substep, s.
    t_end : float
        Give up (``timed_out``) if not engaged or clashed by then, s.
    stop_at_sync : bool
        End the run at the first zero slip (``t_first_zero_slip``). Whether
        that stick lasts, and so t_sync, is known only at engagement: a run
        stopped there reports ``t_sync`` None.
    """
    params = params if params is not None else Params()
    period_ns = tick_period_ns(control_rate_hz)
    n_max = int(math.ceil(t_end * 1e9 / period_ns))
    stop = _stop_at_sync if stop_at_sync else None
    code = encode_open_loop(profile)
    if code is not None:  # the same ticks, most of them in compiled code (synchro_sim.openloop)
        st, series, phase, commands = run_open_loop(params, profile, code, period_ns=period_ns, dt_max=dt_max,
                                                    n_max=n_max, stop=stop)
        return _result(st, series, phase, commands, t_end, stop_at_sync and stop(st) and not st.done)
    st = Stepper(params, dt_max=dt_max)
    rec = _Recorder()
    commands = []
    _per_tick(st, profile, period_ns, n_max, stop, rec, commands)
    rec.sample(st, commands[-1] if commands else 0.0)
    return rec.result(st, commands, t_end, stopped_at_sync=stop_at_sync and stop(st) and not st.done)


def simulate_final(params: Params | None, profile: Profile, *, control_rate_hz: float = 1000.0,
                   dt_max: float = DEFAULT_DT_MAX, t_end: float = 2.0) -> Stepper:
    """:func:`simulate`'s run to its end, without its samples: the stepper in its final state.

    For studies that need only the verdict (:func:`final_t_sync`, ``t_engaged``,
    ``clash``, the stick-slip log): the same ticks and the same numbers, without
    building the series and the result.
    """
    params = params if params is not None else Params()
    period_ns = tick_period_ns(control_rate_hz)
    n_max = int(math.ceil(t_end * 1e9 / period_ns))
    code = encode_open_loop(profile)
    if code is not None:
        return final_open_loop(params, profile, code, period_ns=period_ns, dt_max=dt_max, n_max=n_max)
    st = Stepper(params, dt_max=dt_max)
    _per_tick(st, profile, period_ns, n_max, None, None, [])
    return st


def simulate_sequence(params: Params | None, forces: Sequence[float], *, control_rate_hz: float = 1000.0,
                      dt_max: float = DEFAULT_DT_MAX, t_end: float | None = None) -> SimResult:
    """Replay a lockstep command stream: ``forces[k]`` holds over tick k."""
    n = len(forces)
    if t_end is None:
        t_end = n * tick_period_ns(control_rate_hz) * 1e-9
    return simulate(params, SequenceProfile(forces), control_rate_hz=control_rate_hz, dt_max=dt_max, t_end=t_end)


def simulate_commands(params: Params | None, t_s: Sequence[float], forces: Sequence[float], *,
                      t_end: float | None = None, dt_max: float = DEFAULT_DT_MAX) -> SimResult:
    """Replay a timed command stream: ``forces[i]`` holds from ``t_s[i]`` to ``t_s[i+1]``.

    Zero force before the first command; the last holds until ``t_end``
    (default: the last command time). For bags recorded in real time.
    """
    params = params if params is not None else Params()
    ts = np.asarray(t_s, dtype=float)
    fs = np.asarray(forces, dtype=float)
    if ts.shape != fs.shape or ts.ndim != 1:
        raise ValueError("simulate_commands: t_s and forces must be 1-D and equally long")
    if ts.size and np.any(np.diff(ts) < 0):
        raise ValueError("simulate_commands: command times must not decrease")
    end = float(ts[-1]) if t_end is None and ts.size else float(t_end or 0.0)
    st = Stepper(params, dt_max=dt_max)
    rec = _Recorder()
    commands = []
    force = 0.0
    for ti, fi in zip(ts, fs):
        if ti > st.t:
            st.step_to(float(ti), force)
        force = float(fi)
        rec.sample(st, force)
        commands.append(force)
        if st.done:
            break
    if not st.done and end > st.t:
        st.step_to(end, force)
    rec.sample(st, force)
    return rec.result(st, commands, end)
