"""Speed and accuracy of synchro_sim, printed as figures.

    .venv/bin/python benchmarks/bench_sim.py [--samples 200]

Prints, from one run:
- the baseline's real-time factor (simulated s per wall s and per CPU s, best
  of 20) on the compiled open-loop path, against the per-tick path (the
  profile called from Python at every tick) measured in the same run (target
  >= 1000x real time), and where the compiled run's CPU time goes (the
  compiled loop, the Python around it: transitions, bookkeeping, result);
- the cold start: a fresh-process ``synchro-sim run --profile paper`` against
  a bare ``import numpy, scipy.integrate, numba`` (best of 3 each; target
  within 2x), with the kernels cached by scripts/setup.sh;
- the wall and CPU time of the 200-run vibration study at one (f, A) point
  (best of 3; each run to its end: t_sync is known only at engagement), the CPU split of
  its runs between the compiled loop and Python, and the wall time of the same
  runs stopped at the first zero slip;
- the same baseline solved with scipy's solve_ivp (Radau, rtol 1e-8) on the
  same equations and events, as the accuracy (t_sync difference) and speed
  (ratio) reference;
- the CPU time of Stepper.step_to per 1 kHz tick (thread CPU time), as a
  share of one core.
"""
from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from synchro_sim import Params, Stepper, kernel, profiles, simulate
from synchro_sim.dynamics import N_ENERGY
from synchro_sim.studies import vibration_draws, vibration_point


class RadauStepper(Stepper):
    """The same DAE, phases and events, integrated by scipy's Radau instead of projected RK4."""

    rtol = 1e-8

    def _advance(self, t_target, n, recheck=False):
        if recheck:  # the force changed: force-driven events first, as the compiled path does
            self._g = self._event_values()
            if (self._g >= 0.0).any():
                self._immediate()
                return
        sys_, f, t0 = self._sys, self.force, self.t
        y0 = np.concatenate([self._q, self._v, self._e])

        def rhs(t, y):
            acc, _, pw, _ = sys_.evaluate(t, y[:5], y[5:10], f)
            return np.concatenate([y[5:10], acc, pw])

        def make_event(i):
            def ev(t, y):
                lam = sys_.evaluate(t, y[:5], y[5:10], f)[1]
                return self._spec.values(y[:5], y[5:10], lam, f)[i]
            ev.terminal, ev.direction = True, 1.0
            return ev

        events = [make_event(i) for i in range(len(self._g))]
        sol = solve_ivp(rhs, (t0, t_target), y0, method="Radau", rtol=self.rtol, atol=1e-12, events=events)
        fired = [(te[0], i, ye[0]) for i, (te, ye) in enumerate(zip(sol.t_events, sol.y_events)) if len(te)]
        if fired:
            te, i, ye = min(fired, key=lambda x: x[0])
            y, self.t = ye, float(te)
        else:
            y, self.t = sol.y[:, -1], t_target
        q, v, _ = sys_.project(self.t, y[:5], y[5:10])
        self._q, self._v, self._e = q, v, np.array(y[10:10 + N_ENERGY])
        self._eval = None
        self._g = self._event_values()
        if fired:
            target, reason = self._event_table()[i]
            self._transition(target, reason)


def run_stepper(st, prof, period=1e-3):
    k = 0
    while not st.done and k < 5000:
        st.step_to((k + 1) * period, prof(st.observation(k)))
        k += 1
    return st


class PerTick:
    """The same profile, not encodable: simulate() calls it from Python at every tick (the reference)."""

    open_loop = True

    def __init__(self, inner):
        self.inner = inner

    def __call__(self, obs):
        return self.inner(obs)


def compiled_share(fn):
    """(CPU s, of it in the compiled loop kernel.drive_ticks s, its calls, samples it recorded, in the
    stepper's transitions s) of one call of ``fn``, in thread CPU time (the machine may be shared). The
    transitions are the outermost Stepper._transition / _immediate calls (the next sub-phase's system, its
    impact, the stick-slip log); timing the calls adds about 0.3 us to each."""
    spent, calls, samples, trans = [0.0], [0], [0], [0.0]
    drive = kernel.drive_ticks
    transition, immediate = Stepper._transition, Stepper._immediate
    clock = time.thread_time
    depth = [0]

    def timed_drive(fs, ist, *a):
        n0, t0 = int(ist[kernel.IS_NREC]), clock()
        try:
            return drive(fs, ist, *a)
        finally:
            spent[0] += clock() - t0
            calls[0] += 1
            samples[0] += int(ist[kernel.IS_NREC]) - n0

    def timed(method):
        def call(self, *a):
            if depth[0]:
                return method(self, *a)
            depth[0] += 1
            t0 = clock()
            try:
                return method(self, *a)
            finally:
                trans[0] += clock() - t0
                depth[0] -= 1
        return call

    kernel.drive_ticks = timed_drive
    Stepper._transition, Stepper._immediate = timed(transition), timed(immediate)
    try:
        t0 = clock()
        fn()
        total = clock() - t0
    finally:
        kernel.drive_ticks = drive
        Stepper._transition, Stepper._immediate = transition, immediate
    return total, spent[0], calls[0], samples[0], trans[0]


def best_times(fn, repeat):
    """(best wall s, best thread CPU s) of ``repeat`` calls of ``fn``."""
    walls, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpus.append(time.thread_time() - c0)
        walls.append(time.perf_counter() - t0)
    return min(walls), min(cpus)


def cold_start(repeat=3):
    """Best wall of a fresh ``synchro-sim run --profile paper`` and of the bare imports, s."""
    exe = os.path.join(os.path.dirname(sys.executable), "synchro-sim")
    run = [exe, "run", "--profile", "paper"] if os.path.exists(exe) else \
        [sys.executable, "-m", "synchro_sim.cli", "run", "--profile", "paper"]
    bare = [sys.executable, "-c", "import numpy, scipy.integrate, numba"]
    walls = {"run": [], "bare": []}
    for _ in range(repeat):
        for name, cmd in (("bare", bare), ("run", run)):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=name == "bare", capture_output=True)
            walls[name].append(time.perf_counter() - t0)
    return min(walls["run"]), min(walls["bare"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200)
    args = ap.parse_args(argv)
    p = Params()
    simulate(p, profiles.PaperProfile())  # load the compiled kernel
    # the first full collection of the process walks the ~165 000 objects the imports and the kernels'
    # loading left (tens of ms): it belongs to no run, so it is made here, not in a timed section
    gc.collect()

    wall, cpu = best_times(lambda: simulate(p, profiles.PaperProfile()), 20)
    res = simulate(p, profiles.PaperProfile())
    sim_t = res.t_engaged
    print(f"baseline: t_sync {res.t_sync * 1e3:.4f} ms, t_engaged {sim_t * 1e3:.4f} ms, "
          f"wall {wall * 1e3:.3f} ms -> {sim_t / wall:.0f}x faster than real time, CPU {cpu * 1e3:.3f} ms -> "
          f"{sim_t / cpu:.0f}x (best of 20; compiled open-loop path; target >= 1000x)")
    wall_tick, cpu_tick = best_times(lambda: simulate(p, PerTick(profiles.PaperProfile())), 5)
    print(f"  per-tick path (profile called from Python): wall {wall_tick * 1e3:.2f} ms -> "
          f"{sim_t / wall_tick:.0f}x real time; the compiled path is {wall_tick / wall:.1f}x faster "
          f"({cpu_tick / cpu:.1f}x in CPU time)")

    # where the compiled run's time goes: the compiled loop, and the Python around it
    total, compiled, calls, n_compiled, trans = min(compiled_share(lambda: simulate(p, profiles.PaperProfile()))
                                                    for _ in range(20))
    print(f"  of one compiled run ({total * 1e3:.3f} ms CPU, instrumented, best of 20): {n_compiled} of "
          f"{len(res.t)} samples in the compiled loop, {calls} calls, {compiled * 1e3:.3f} ms; the rest "
          f"{(total - compiled) * 1e3:.3f} ms is Python: {trans * 1e3:.3f} ms in the stepper's transitions "
          f"({len(res.events)} phase events; the next sub-phase's system, its impact), "
          f"{(total - compiled - trans) * 1e3:.3f} ms the stretches' bookkeeping, the stepper and the result")

    run_s, bare_s = cold_start()
    print(f"cold start: fresh-process 'synchro-sim run --profile paper' {run_s:.2f} s, bare 'import numpy, "
          f"scipy.integrate, numba' {bare_s:.2f} s -> {run_s / bare_s:.2f}x (target <= 2x; best of 3)")

    phases, teeth = vibration_draws(args.samples, 0, p.engaging_pitch)

    def study(n=args.samples):
        return vibration_point(p, profiles.PaperProfile(), 100.0, 5.0, phases[:n], teeth[:n], progress=False)
    study(10)  # the first runs of a point assemble its shared systems
    gc.collect()  # (as above: nothing left from the baseline and the cold start is collected in the runs)
    wall_vib = cpu_vib = float("inf")
    for _ in range(3):  # best of 3 (the machine may be shared)
        t0, c0 = time.perf_counter(), time.thread_time()
        out = study()
        cpu_vib, wall_vib = min(cpu_vib, time.thread_time() - c0), min(wall_vib, time.perf_counter() - t0)
    ts = out["t_sync"]
    print(f"vibration study, {args.samples} phase shifts and tooth phases at f = 100 Hz, A = 5 rad/s, every run "
          f"to its end: {wall_vib:.3f} s wall, {cpu_vib:.3f} s CPU (best of 3, one process, "
          f"{cpu_vib / args.samples * 1e3:.2f} ms CPU per run; target <= 0.2 s), mean t_sync {np.nanmean(ts) * 1e3:.3f} ms, std {np.nanstd(ts) * 1e3:.3f} ms, "
          f"engaged {out['engaged'].mean():.2f}, clash {out['clash'].mean():.2f}")
    # the same split for the first 50 runs: besides its phase events, a vibrating run's cone sticks and slips
    # and its chamfer contacts open and close, each a transition in Python
    total, compiled, calls, _, trans = min(compiled_share(lambda: study(50)) for _ in range(3))
    counts = []
    for ph, tooth in zip(phases[:50], teeth[:50]):
        r = simulate(p.replace(vibration_frequency=100.0, vibration_amplitude=5.0, vibration_phase=float(ph),
                               engaging_tooth_phase=float(tooth)), profiles.PaperProfile())
        counts.append((len(r.events), r.stick_slip_transitions))
    n_events, n_stick_slip = np.mean(counts, axis=0)
    print(f"  per run (CPU, instrumented, best of 3 x 50 runs): {total / 50 * 1e3:.3f} ms, of it the compiled loop "
          f"{compiled / 50 * 1e3:.3f} ms in {calls / 50:.1f} calls and Python {(total - compiled) / 50 * 1e3:.3f} ms: "
          f"{trans / 50 * 1e3:.3f} ms in the stepper's transitions ({n_events:.0f} phase events and "
          f"{n_stick_slip:.0f} stick-slip transitions per run), {(total - compiled - trans) / 50 * 1e3:.3f} ms the "
          f"stretches' bookkeeping, the stepper and the outcome")
    t0 = time.perf_counter()
    vibration_point(p, profiles.PaperProfile(), 100.0, 5.0, phases, teeth, progress=False, jobs=2)
    print(f"  same on a Dask LocalCluster of 2 workers: {time.perf_counter() - t0:.2f} s wall, including the "
          f"cluster start and the workers' kernel loading")
    t0 = time.perf_counter()
    for ph in phases:
        simulate(p.replace(vibration_amplitude=5.0, vibration_phase=float(ph)), profiles.PaperProfile(),
                 stop_at_sync=True)
    wall_first = time.perf_counter() - t0
    print(f"  the same runs stopped at the first zero slip (what the study timed before t_sync needed the "
          f"whole run): {wall_first:.2f} s wall")

    t0 = time.perf_counter()
    ref = run_stepper(RadauStepper(p, dt_max=1e-3), profiles.PaperProfile())
    wall_ref = time.perf_counter() - t0
    rel = abs(res.t_sync - ref.t_sync) / ref.t_sync
    print(f"reference solve_ivp Radau rtol 1e-8: t_sync {ref.t_sync * 1e3:.4f} ms, t_engaged "
          f"{ref.t_engaged * 1e3:.4f} ms, wall {wall_ref:.2f} s")
    print(f"  t_sync difference {rel * 100:.5f} % (target <= 0.1 %); projected RK4 is {wall_ref / wall:.0f}x "
          f"faster than the Radau reference")

    st = Stepper(p)
    prof = profiles.PaperProfile()
    cpu = []
    k = 0
    while not st.done:
        f = prof(st.observation(k))
        c0 = time.thread_time_ns()
        st.step_to((k + 1) * 1e-3, f)
        st.outputs()
        cpu.append(time.thread_time_ns() - c0)
        k += 1
    cpu = np.array(cpu) / 1e3
    print(f"step_to + outputs at 1 kHz: CPU per tick mean {cpu.mean():.1f} us, p99 {np.percentile(cpu, 99):.1f} us "
          f"-> {cpu.mean() / 10:.2f} % of one core (target <= 20 %)")


if __name__ == "__main__":
    main()
