"""synchro-sim explore: bad input, determinism across engines, resume, and the figures of each study."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from synchro_sim import Params, profiles, simulate
from synchro_sim.cli import main
from synchro_sim.explore import Engine, build_study, engine as engine_mod
from synchro_sim.explore import montecarlo, pareto, sobol
from synchro_sim.explore.localhost import scheduler_with_workers
from synchro_sim.explore.runs import profile_with
from synchro_sim.explore.spec import load_study_file


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "synchro_sim.cli", "explore", *argv], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("argv,match", [
    (["sobol", "--vary", "wheel_size=1:2"], "unknown parameter 'wheel_size'"),
    (["montecarlo", "--vary", "layout=0:1"], "--vary layout: a choice (generic, modified), not a number"),
    (["sobol", "--vary", "mu_cone=0.2:0.2"], "empty or inverted range"),
    (["sobol", "--vary", "mu_cone=0.2:0.1"], "empty or inverted range"),
    (["sobol", "--vary", "mu_cone=0.1:3"], "leaves the allowed range [0, 1]"),
    (["montecarlo", "--vary", "mu_cone=gauss:0.17,0.01"], "unknown distribution 'gauss'"),
    (["montecarlo", "--vary", "mu_cone=normal:0.17,-0.01"], "standard deviation must be > 0"),
    (["montecarlo", "--vary", "mu_cone=normal:0.17"], "normal needs two numbers"),
    (["sobol", "--vary", "mu_cone=normal:0.17,0.01"], "needs a range"),
    (["montecarlo", "--vary", "mu_cone=0.1:0.2", "--samples", "0"], "--samples must be an integer >= 1"),
    (["montecarlo", "--vary", "mu_cone=0.1:0.2", "--outputs", "t_sync,speed"], "unknown output 'speed'"),
    (["pareto", "--vary", "profile.speed=1:2"], "unknown setting of profile paper"),
    (["sobol"], "nothing to vary"),
    (["montecarlo", "--vary", "mu_cone=0.1:0.2", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach"),
    (["montecarlo", "--study", "/does/not/exist.yaml"], "cannot read study file"),
])
def test_bad_input_is_refused_in_one_line_before_any_work(argv, match, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["explore", *argv, "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], lines
    assert not (out / "runs").exists()  # nothing ran


def test_bad_input_from_a_fresh_process_exits_2_without_traceback(tmp_path):
    proc = _cli("montecarlo", "--vary", "mu_cone=0.3:0.1", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "inverted range" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_study_file_and_flags(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("vary:\n  mu_cone: normal:0.17,0.01\n  chamfer_angle: 1.0:1.1\nsamples: 12\nseed: 3\n"
                 "profile: ramp:rate=3000,max=500\nparams: {gear_inertia: 0.25}\n")

    s = build_study("montecarlo", load_study_file(f), samples="20")
    assert s.samples == 20 and s.seed == 3 and s.profile == "ramp:rate=3000,max=500"
    assert [(x.key, x.dist) for x in s.factors] == [("mu_cone", "normal"), ("chamfer_angle", "range")]
    assert s.params == {"gear_inertia": 0.25}
    f.write_text("vary: {mu_cone: '0.1:0.2'}\nsamplez: 3\n")
    with pytest.raises(ValueError, match="unknown key 'samplez'"):
        load_study_file(f)


def test_profile_settings_are_factors():
    assert profile_with("paper", {"max": 500.0}) == "paper:max=500.0"
    assert profile_with("ramp:rate=3000,max=600", {"max": 450.0}) == "ramp:rate=3000,max=450.0"
    prof = profiles.parse_profile(profile_with("paper:rate=4000", {"max": 700.0}))
    assert (prof.rate, prof.max) == (4000.0, 700.0)


def _mc(tmp_path, name, **kw):
    return build_study("montecarlo", {"vary": ["mu_cone=uniform:0.02,0.2", "chamfer_angle=normal:1.05,0.05"]},
                       samples=kw.pop("samples", 24), seed=7, out=str(tmp_path / name),
                       outputs="t_sync,peak_force,clash", **kw)


def test_montecarlo_clash_probability_and_outputs_match_independent_runs(tmp_path):
    study = _mc(tmp_path, "mc")
    res = montecarlo.run(study, Engine(in_process=True, progress=False))
    X, Y = res["X"], res["Y"]
    # the chamfer angle is drawn from the truncated normal, mu uniform
    assert np.all((X[:, 0] >= 0.02) & (X[:, 0] <= 0.2))
    # each sample re-simulated here gives the stored outputs
    for i in (0, 5, 17):
        r = simulate(Params(mu_cone=X[i, 0], chamfer_angle=X[i, 1]), profiles.PaperProfile())
        assert Y[i, 2] == (1.0 if r.clash is not None else 0.0)
        assert Y[i, 1] == max(r.commands)
        assert (math.isnan(Y[i, 0]) and r.t_sync is None) or Y[i, 0] == r.t_sync
    doc = json.loads((tmp_path / "mc" / "result.json").read_text())
    k, n = int(Y[:, 2].sum()), len(Y)
    assert 0 < k < n  # low cone friction clashes, high does not
    z = 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    cp = doc["clash_probability"]
    assert cp["clashes"] == k and cp["p"] == pytest.approx(p)
    assert cp["ci"] == pytest.approx([centre - half, centre + half], rel=1e-9)
    finite = Y[np.isfinite(Y[:, 0]), 0]
    assert doc["outputs"]["t_sync"]["mean"] == pytest.approx(finite.mean(), rel=1e-12)
    assert (tmp_path / "mc" / "montecarlo.png").read_bytes()[:4] == b"\x89PNG"
    rows = (tmp_path / "mc" / "samples.csv").read_text().splitlines()
    assert len(rows) == n + 1 and rows[0].split(",")[:3] == ["sample", "mu_cone", "chamfer_angle"]


def test_same_seed_same_results_in_process_and_on_a_local_cluster(tmp_path):
    a = montecarlo.run(_mc(tmp_path, "a"), Engine(in_process=True, progress=False))
    with Engine(workers=2, progress=False) as eng:
        b = montecarlo.run(_mc(tmp_path, "b"), eng)
    assert a["X"].tobytes() == b["X"].tobytes() and a["Y"].tobytes() == b["Y"].tobytes()
    assert (tmp_path / "a" / "result.json").read_text() == (tmp_path / "b" / "result.json").read_text()


def test_results_stream_to_parquet_and_resume_runs_only_the_missing(tmp_path, monkeypatch):
    # batches of a share of what is left, however fast a run is (the least work per batch would make
    # fast runs one batch)
    monkeypatch.setattr(engine_mod, "MIN_TASK_S", 0.0)
    study = _mc(tmp_path, "r", samples=30)
    full = montecarlo.run(study, Engine(in_process=True, progress=False))
    parts = sorted((tmp_path / "r" / "runs").glob("*.parquet"))
    assert len(parts) > 2
    stored = np.concatenate([pq.read_table(p).column("sample").to_numpy() for p in parts])
    assert sorted(stored) == list(range(30))
    # an interrupted study: two batches lost
    lost = sum(pq.read_table(p).num_rows for p in parts[1:3])
    for p in parts[1:3]:
        p.unlink()
    ran = []
    real = engine_mod.run_batch

    def counting(batch):
        ran.append(len(batch.X))
        return real(batch)

    monkeypatch.setattr(engine_mod, "run_batch", counting)
    again = montecarlo.run(study, Engine(in_process=True, progress=False), resume=True)
    assert sum(ran) == lost
    assert again["Y"].tobytes() == full["Y"].tobytes()
    # another study in the same folder is not mixed in
    other = build_study("montecarlo", {"vary": ["mu_cone=0.1:0.2"]}, samples=5, out=str(tmp_path / "r"))
    with pytest.raises(ValueError, match="another study"):
        montecarlo.run(other, Engine(in_process=True, progress=False), resume=True)


def test_sobol_finds_the_parameter_that_matters_and_the_one_that_does_not(tmp_path):
    # spring_radius enters no force law: its indices are exactly zero
    study = build_study("sobol", {"vary": ["mu_cone=0.12:0.22", "spring_radius=0.02:0.06"]}, samples=16, seed=1,
                        out=str(tmp_path / "s"), outputs="t_sync")
    res = sobol.run(study, Engine(in_process=True, progress=False))
    assert len(res["X"]) == 16 * (2 + 2)
    idx = res["doc"]["indices"]["t_sync"]
    assert idx["ST"]["spring_radius"] == 0.0 and idx["S1"]["spring_radius"] == 0.0
    assert idx["S1"]["mu_cone"] > 0.8 and idx["ST"]["mu_cone"] > 0.8
    # the same seed (0 included) gives the same confidence intervals
    again = sobol.run(build_study("sobol", {"vary": ["mu_cone=0.12:0.22", "spring_radius=0.02:0.06"]}, samples=16,
                                  seed=0, out=str(tmp_path / "s0"), outputs="t_sync"), Engine(in_process=True, progress=False))
    assert again["X"].tobytes() != res["X"].tobytes()
    third = sobol.run(build_study("sobol", {"vary": ["mu_cone=0.12:0.22", "spring_radius=0.02:0.06"]}, samples=16,
                                  seed=0, out=str(tmp_path / "s1"), outputs="t_sync"), Engine(in_process=True, progress=False))
    assert third["doc"] == again["doc"]
    rows = (tmp_path / "s" / "sobol.csv").read_text().splitlines()
    assert rows[0] == "output,parameter,S1,S1_conf,ST,ST_conf" and len(rows) == 3
    assert (tmp_path / "s" / "sobol.png").stat().st_size > 1000


def _dominates(a, b):
    return np.all(a <= b) and np.any(a < b)


def test_pareto_front_is_non_dominated_and_clash_free(tmp_path):
    study = build_study("pareto", {"vary": ["cone_angle=0.09:0.2", "profile.max=250:900"]}, samples=8,
                        generations=3, seed=2, out=str(tmp_path / "p"))
    res = pareto.run(study, Engine(in_process=True, progress=False))
    doc = res["doc"]
    assert doc["evaluations"] == len(res["X"]) and doc["front"]
    Y = res["Y"]
    o = list(study.outputs)
    feasible = (Y[:, o.index("clash")] == 0) & np.isfinite(Y[:, o.index("t_sync")])
    F = Y[feasible][:, [o.index("t_sync"), o.index("peak_force")]]
    for d in doc["front"]:
        f = np.array([d["outputs"]["t_sync"], d["outputs"]["peak_force"]])
        assert d["outputs"]["clash"] == 0.0
        assert not any(_dominates(g, f) for g in F)
        # the stored design gives these outputs when run again
        r = simulate(Params(cone_angle=d["x"]["cone_angle"]), profiles.PaperProfile(max=d["x"]["profile.max"]))
        assert r.t_sync == d["outputs"]["t_sync"]
    assert (tmp_path / "p" / "pareto.png").stat().st_size > 1000


def test_cli_runs_a_study_and_writes_its_files(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["explore", "montecarlo", "--vary", "mu_cone=0.15:0.2", "--samples", "6", "--workers", "1",
                 "--out", str(out), "--outputs", "t_sync,t_engaged,cone_friction_work"]) == 0
    text = capsys.readouterr().out
    assert "clash probability 0.0000" in text and "6 runs in" in text
    doc = json.loads((out / "result.json").read_text())
    assert set(doc["outputs"]) == {"t_sync", "t_engaged", "cone_friction_work"}
    assert doc["outputs"]["cone_friction_work"]["min"] > 0


def test_real_scheduler_and_two_workers_give_the_local_cluster_results(tmp_path):
    study = lambda name: _mc(tmp_path, name, samples=16)  # noqa: E731
    with Engine(workers=2, progress=False) as eng:
        local = montecarlo.run(study("local"), eng)
    with scheduler_with_workers(2) as address:
        with Engine(scheduler=address, progress=False) as eng:
            assert eng.workers == 2
            remote = montecarlo.run(study("remote"), eng)
    assert local["Y"].tobytes() == remote["Y"].tobytes()
    assert (tmp_path / "local" / "result.json").read_text() == (tmp_path / "remote" / "result.json").read_text()
