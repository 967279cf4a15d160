"""The exploration engine: batching from the run rate, warm forked workers, results independent of the workers."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import types

import numpy as np
import pyarrow.parquet as pq
import pytest

from synchro_sim.explore import Engine, RunBatch, build_study, engine as engine_mod, montecarlo, run_batch, sobol
from synchro_sim.explore.interim import Interim, InterimLost


def _drain(batches: engine_mod.Batches, seconds_per_run: float) -> list[np.ndarray]:
    """Every slice a study would take, each recorded as if its runs took ``seconds_per_run`` each."""
    out = []
    while (b := batches.take()) is not None:
        out.append(b)
        batches.record(len(b), len(b) * seconds_per_run)
    return out


def test_batches_hand_out_every_sample_once_in_order_and_shrink_towards_the_end():
    todo = np.flatnonzero(np.arange(5000) % 7 != 3)  # a resumed study: some samples already done
    per_run = 0.004
    rate = 1.0 / per_run
    slots = 2
    got = _drain(engine_mod.Batches(todo, slots), per_run)
    assert np.array_equal(np.concatenate(got), todo)
    sizes = [len(b) for b in got]
    assert sizes[0] == engine_mod.FIRST_BATCH  # no rate known yet
    # once the rate is known: about TASK_S of work, never more than 1/(GUIDED*slots) of what was left
    left = len(todo) - sizes[0]
    for s in sizes[1:]:
        assert s <= max(int(rate * engine_mod.TASK_S), int(rate * engine_mod.MIN_TASK_S))
        assert s <= max(math.ceil(left / (engine_mod.GUIDED * slots)), int(rate * engine_mod.MIN_TASK_S))
        assert s >= min(left, int(rate * engine_mod.MIN_TASK_S))
        left -= s
    assert max(sizes) == int(rate * engine_mod.TASK_S)
    # the last batches are small: the tail a worker may wait at the end is short
    assert sum(sizes[-3:]) * per_run <= 3 * engine_mod.MIN_TASK_S + 1e-12


def test_batches_follow_the_run_rate():
    """Runs 100 times cheaper give batches about 100 times larger: the cost per task stays small."""
    todo = np.arange(200_000)
    slow = [len(b) for b in _drain(engine_mod.Batches(todo, 2), 0.01)]
    fast = [len(b) for b in _drain(engine_mod.Batches(todo, 2), 0.0001)]
    assert max(slow) == int(engine_mod.TASK_S / 0.01)
    assert max(fast) == int(engine_mod.TASK_S / 0.0001)
    assert len(fast) < len(slow) / 10


def test_a_known_rate_sizes_the_first_batches_and_a_small_study_is_shared_out():
    per_run = 0.004
    prior = [len(b) for b in _drain(engine_mod.Batches(np.arange(5000), 2, prior_rate=1 / per_run), per_run)]
    assert prior[0] == int(engine_mod.TASK_S / per_run)
    # a Pareto generation of 24 runs on 2 workers, no rate known yet: no worker gets two first batches' worth
    small = [len(b) for b in _drain(engine_mod.Batches(np.arange(24), 2), per_run)]
    assert small[0] == math.ceil(24 / (engine_mod.GUIDED * 2)) and sum(small) == 24


def test_same_results_in_process_and_on_local_clusters_of_one_and_three_workers(tmp_path):
    def study(name):
        return build_study("sobol", {"vary": ["mu_cone=0.1:0.2", "cone_angle=0.105:0.14"]}, samples=16, seed=4,
                           out=str(tmp_path / name), outputs="t_sync,peak_force,clash")

    ref = sobol.run(study("ref"), Engine(in_process=True, progress=False))
    for workers in (1, 3):
        with Engine(workers=workers, progress=False) as eng:
            assert eng.slots == workers
            stand_in = eng._interim.process
            res = sobol.run(study(f"w{workers}"), eng)
            pids = set(eng.client.run(os.getpid).values())
            assert len(pids) == workers and os.getpid() not in pids
            # the study began before the cluster started: this process ran one batch (which gave the run
            # rate), the stand-in worker (forked from this process) batches if it found a free core, the
            # workers the rest; the stand-in is gone once they are up
            assert stand_in.pid not in pids
            assert {pid for pid, *_ in eng.timeline} <= pids | {stand_in.pid, os.getpid()}
            assert os.getpid() in {pid for pid, *_ in eng.timeline}
            assert not stand_in.is_alive()
            assert sum(n for *_, n in eng.timeline) == len(ref["Y"]) == len(res["Y"])  # each sample once
        assert res["Y"].tobytes() == ref["Y"].tobytes()
        assert (tmp_path / f"w{workers}" / "result.json").read_text() == (tmp_path / "ref" / "result.json").read_text()


def test_the_stand_in_worker_runs_batches_at_idle_priority_and_raises_their_errors(tmp_path):
    study = build_study("montecarlo", {"vary": ["mu_cone=uniform:0.05,0.2"]}, samples=6, seed=2,
                        out=str(tmp_path), outputs="t_sync,clash")
    X = montecarlo.draw(study)
    batch = RunBatch(study.params, study.profile, study.keys, study.outputs, X)
    stand_in = Interim(engine_mod.warm_worker, engine_mod._timed)
    try:
        assert stand_in.pid != os.getpid()
        stand_in.send("a", Interim.payload(run_batch, (batch,)))
        stand_in.send("b", Interim.payload(math.sqrt, (-1.0,)))
        item, (Y, span) = stand_in.receive()
        # CPU within wall time, to the CPU clock's accounting (a few µs: a 1 µs excess once failed this)
        assert item == "a" and span[0] == stand_in.pid and span[2] + 1e-4 >= span[3] >= 0.0
        assert Y.tobytes() == run_batch(batch).tobytes()
        assert os.sched_getscheduler(stand_in.pid) == os.SCHED_IDLE  # only CPU that nothing else wants
        with pytest.raises(ValueError, match="math domain error"):  # as it would be raised in process
            stand_in.receive()
        assert Interim.payload(lambda x: x, ()) is None  # by value only: not for the stand-in
        # a function this process gained after the fork: the stand-in cannot take the batch, which stays its
        late = types.ModuleType("explore_module_after_the_fork")
        exec("def twice(x):\n    return 2 * x\n", late.__dict__)
        sys.modules[late.__name__] = late
        try:
            stand_in.send("late", Interim.payload(late.twice, (1,)))
            with pytest.raises(InterimLost, match="cannot load the batch"):
                stand_in.receive()
            assert list(stand_in.outstanding) == ["late"]
        finally:
            del sys.modules[late.__name__]
    finally:
        stand_in.stop()
    assert not stand_in.process.is_alive()


def test_a_stand_in_worker_that_dies_loses_no_sample(tmp_path):
    def study(name):
        return build_study("montecarlo", {"vary": ["mu_cone=uniform:0.05,0.2"]}, samples=30, seed=3,
                           out=str(tmp_path / name), outputs="t_sync,clash")

    ref = montecarlo.run(study("ref"), Engine(in_process=True, progress=False))
    with Engine(workers=2, progress=False) as eng:
        eng._interim.process.kill()
        eng._interim.process.join()
        res = montecarlo.run(study("killed"), eng)
        pids = set(eng.client.run(os.getpid).values())
        assert {pid for pid, *_ in eng.timeline} <= pids
    assert res["Y"].tobytes() == ref["Y"].tobytes()
    stored = np.concatenate([pq.read_table(p).column("sample").to_numpy()
                             for p in (tmp_path / "killed" / "runs").glob("*.parquet")])
    assert sorted(stored) == list(range(30))


def test_map_keeps_the_order_of_its_items():
    items = list(range(37))
    with Engine(workers=2, progress=False) as eng:
        assert eng.map(math.sqrt, items) == [math.sqrt(x) for x in items]
    assert Engine(in_process=True, progress=False).map(math.sqrt, items) == [math.sqrt(x) for x in items]


SCRIPT = """\
import json, os, sys
from pathlib import Path

# runs in every process that imports this script as its main script's copy
if __name__ != "__main__":
    Path(sys.argv[1], f"imported-{os.getpid()}").write_text("")

from multiprocessing import forkserver

import synchro_sim
from synchro_sim.explore import Engine, engine


def kernels_loaded():
    import synchro_sim.kernel as k
    return (os.getpid(), sum(1 for v in vars(k).values() if getattr(v, "signatures", None)), synchro_sim.__file__,
            os.getppid())


if __name__ == "__main__":
    if sys.argv[2] == "spawned":  # where the forkserver cannot be a fork of this process
        engine._fork_forkserver = lambda: False
    with Engine(workers=2, progress=False) as eng:
        info = eng.client.run(kernels_loaded)
        squares = eng.map(abs, [-1, -2, -3])
        server = forkserver._forkserver._forkserver_pid
        with open(f"/proc/{server}/stat") as f:
            server_parent = int(f.read().rsplit(")", 1)[1].split()[1])
        with open(f"/proc/{server}/cmdline", "rb") as f:
            server_argv = f.read().decode().split(chr(0))[:-1]
        with open(f"/proc/{os.getpid()}/cmdline", "rb") as f:
            main_argv = f.read().decode().split(chr(0))[:-1]
    print(json.dumps({"workers": list(info.values()), "main": os.getpid(), "squares": squares,
                      "package": synchro_sim.__file__, "server": server, "server_parent": server_parent,
                      "server_is_a_fork": server_argv == main_argv}))
"""


@pytest.mark.parametrize("server", ["forked", "spawned"])
def test_local_cluster_workers_start_with_the_kernels_loaded_and_skip_the_main_script(tmp_path, server):
    marks = tmp_path / "marks"
    marks.mkdir()
    (tmp_path / "scripts").mkdir()
    script = tmp_path / "scripts" / "study.py"
    script.write_text(SCRIPT)
    # a working directory with another package of the same name, which this script does not import
    decoy = tmp_path / "cwd" / "synchro_sim"
    decoy.mkdir(parents=True)
    (decoy / "__init__.py").write_text(f"open({str(marks / 'decoy-imported')!r}, 'w').close()\n")
    proc = subprocess.run([sys.executable, str(script), str(marks), server], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path / "cwd")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert doc["squares"] == [1, 2, 3]
    assert len(doc["workers"]) == 2
    # the workers are forked from the forkserver, which is a fork of the main process (no new interpreter)
    # where that is possible, else a new interpreter started by multiprocessing
    assert doc["server_is_a_fork"] == (server == "forked")
    assert doc["server_parent"] == doc["main"]
    for pid, loaded, package, parent in doc["workers"]:
        assert pid != doc["main"] and parent == doc["server"]
        assert loaded > 0  # compiled before the first task: the forkserver ran a simulation
        assert package == doc["package"]  # the workers run the package this process imported
    # no worker ran the script's module code again, nor imported the package of the working directory
    assert sorted(p.name for p in marks.iterdir()) == []


def test_resume_on_a_local_cluster_runs_only_the_missing_samples(tmp_path):
    def study():
        return build_study("montecarlo", {"vary": ["mu_cone=uniform:0.05,0.2"]}, samples=40, seed=9,
                           out=str(tmp_path / "r"), outputs="t_sync,clash")

    with Engine(workers=2, progress=False) as eng:
        full = montecarlo.run(study(), eng)
        parts = sorted((tmp_path / "r" / "runs").glob("*.parquet"))
        assert len(parts) == eng.tasks > 2
        lost = parts[1:3]
        n_lost = sum(pq.read_table(p).num_rows for p in lost)
        for p in lost:
            p.unlink()
        again = montecarlo.run(study(), eng, resume=True)
        assert sum(eng.busy_s.values()) > 0 and eng.tasks >= 1
    assert again["Y"].tobytes() == full["Y"].tobytes()
    stored = np.concatenate([pq.read_table(p).column("sample").to_numpy()
                             for p in (tmp_path / "r" / "runs").glob("*.parquet")])
    assert sorted(stored) == list(range(40))  # every sample once: the lost ones again, the others not
    assert len(stored) == 40 and n_lost > 0
