"""Studies (stage 7): study configs, one study into a run directory, sweeps and the verdict,
gathering and the results page.

The launcher tests run ``experiments/study.py`` as a user does (``-m``, ``submitit_local``),
with ``simulator=study_simulator.simulate`` (tests/study_simulator.py): the real episode
program compiles for 30-90 s per process here, so the jobs use a front whose numbers are
recomputed independently from the same keys. The real kinematic backend runs through the
app in the ``slow`` test.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
import study_simulator as fake
from hydra import compose, initialize_config_dir

from jaxtoss import config, sim
from jaxtoss.studies import collect, definitions, runner, shards, sweep
from jaxtoss.studies.definitions import Study, StudyError

ROOT = pathlib.Path(__file__).resolve().parents[1]
APP = ROOT / "experiments" / "study.py"
COLLECT = ROOT / "experiments" / "collect.py"
PAPER = ROOT.parent / "shared" / "reference" / "paper-results.md"


def composed(*overrides) -> Study:
    # What experiments/study.py registers (the app's group "study").
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="study", name="schema", node=config.schema(Study))
    with initialize_config_dir(str(ROOT / "configs"), version_base=None):
        cfg = compose("studies", overrides=list(overrides))
    return config.build(Study, cfg.study, where="study")


def _children_cpu() -> float:
    """CPU seconds (user + system) of this process's waited-for children."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_app(args, tmp, timeout=300):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "tests"),
                                                        os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, str(APP), *args, f"results_dir={tmp}",
                           "compilation_cache=null", "simulator=study_simulator.simulate"],
                          capture_output=True, text=True, env=env, cwd=tmp, timeout=timeout)


# --------------------------------------------------------------------------------------------
# Definitions.


def test_every_study_config_composes_and_resolves():
    names = sorted(p.stem for p in (ROOT / "configs" / "study").glob("*.yaml"))
    assert names == ["constant_speed", "objects", "perturbed", "pull_back", "sensitivity",
                     "toss_vs_place"]
    for name in names:
        s = composed(f"+study={name}")
        assert s.name == name
        definitions.resolve(s)
    s = definitions.resolve(composed("+study=constant_speed", "study.target_speed=0.15"))
    assert s.scenario.profile.speed == 0.15 and s.labels["target_speed"] == 0.15
    s = definitions.resolve(composed("+study=perturbed", "study.adaptation=false"))
    assert s.scenario.profile.kind == "sinusoid" and s.adaptation is False
    # The perturbation is the paper's (the code's defaults, not a copy in the YAML).
    assert s.scenario.profile.amplitude == sim.BeltProfile().amplitude == 0.15
    s = definitions.resolve(composed("+study=sensitivity",
                                     "study.factor=scenario.measurement_rate", "study.level=0"))
    assert s.scenario.measurement_rate == 30.0
    assert s.labels["factor_value"] == 30.0 and s.scenario.profile.speed == 0.30
    s = definitions.resolve(composed("+study=sensitivity",
                                     "study.factor=kinematic.estimator.noise_std",
                                     "study.level=3"))
    assert s.kinematic.estimator.noise_std == 0.05
    assert s.scenario.measurement_noise == sim.Scenario().measurement_noise
    s = definitions.resolve(composed("+study=objects", "study.object=small_box"))
    assert s.scenario.object.size == (0.18, 0.19, 0.18)


def test_a_named_factor_sets_every_one_of_its_paths():
    # The planner's choices are made twice (the standby planner and the carrying one): a
    # named factor sets both, so no episode runs half with one level and half with the other.
    default = definitions.resolve(composed("+study=sensitivity"))
    assert default.kinematic.planner.backend == "jax"
    s = definitions.resolve(composed("+study=sensitivity", "study.factor=qp_backend",
                                     "study.level=1"))
    assert s.kinematic.planner.backend == s.kinematic.carry_planner.backend == "clarabel"
    assert s.labels["factor"] == "qp_backend" and s.labels["factor_value"] == "clarabel"
    # Nothing else moved: the carrying planner keeps its own settings (faster path estimate).
    assert s.kinematic.carry_planner.motion == default.kinematic.carry_planner.motion
    assert s.kinematic.carry_planner.motion != s.kinematic.planner.motion
    s = definitions.resolve(composed("+study=sensitivity", "study.factor=map_refine",
                                     "study.level=0"))
    assert s.kinematic.planner.release.polish_iterations == 0
    assert s.kinematic.carry_planner.release.polish_iterations == 0
    assert default.kinematic.planner.release.polish_iterations == 2
    with pytest.raises(ValueError, match="factor_paths"):
        Study(factors={"a": [1]}, factor_paths={"b": ["scenario.tray_width"]})
    with pytest.raises(ValueError, match="factor_paths.a"):
        Study(factors={"a": [1]}, factor_paths={"a": []})
    with pytest.raises(StudyError, match="kinematic.planner.bakend"):
        definitions.resolve(Study(factors={"a": ["jax"]}, factor="a",
                                  factor_paths={"a": ["kinematic.planner.bakend"]}))
    with pytest.raises(StudyError, match="backend"):
        definitions.resolve(Study(factors={"a": ["cvxpy"]}, factor="a",
                                  factor_paths={"a": ["kinematic.planner.backend"]}))


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="level"):
        composed("+study=sensitivity", "study.level=4")
    with pytest.raises(ValueError, match="factor"):
        composed("+study=sensitivity", "study.factor=scenario.nonsense")
    with pytest.raises(ValueError, match="object"):
        composed("+study=objects", "study.object=piano")
    with pytest.raises(ValueError, match="n_episodes"):
        composed("+study=constant_speed", "study.n_episodes=0")
    with pytest.raises(ValueError, match="target_speed"):
        composed("+study=constant_speed", "study.target_speed=-0.1")
    bad = Study(factors={"scenario.tray_wdith": [0.3]}, factor="scenario.tray_wdith")
    with pytest.raises(StudyError, match="tray_wdith"):
        definitions.resolve(bad)
    refused = Study(factors={"scenario.measurement_noise": [-1.0]},
                    factor="scenario.measurement_noise")
    with pytest.raises(StudyError, match="measurement_noise"):
        definitions.resolve(refused)


# --------------------------------------------------------------------------------------------
# One study into a run directory.


def test_run_study_writes_its_table_and_summary_and_skips_when_finished(tmp_path):
    study = Study(name="constant_speed", n_episodes=7, seed=3, paper=("R9",))
    out = tmp_path / "run"
    rec = runner.run_study(study, out, simulate=fake.simulate)
    assert rec["state"] == "finished" and not rec["skipped"]
    # The independent reference: the same keys' errors, summarized here.
    err = fake.landing_errors(jax.random.key(3), 7)
    ref = sim.summarize(fake.simulate(sim.Scenario(), n_episodes=7, key=jax.random.key(3)))
    on_disk = json.loads((out / runner.SUMMARY_FILE).read_text())
    assert on_disk["summary"]["count"] == 7
    assert on_disk["summary"]["in_tray"]["count"] == ref["in_tray"]["count"]
    lo, hi = on_disk["summary"]["within"]["0.05"]["ci"]
    assert (lo, hi) == pytest.approx(ref["within"][0.05]["ci"])
    assert on_disk["summary"]["landing_error"]["mean"] == pytest.approx(
        float(np.mean(np.linalg.norm(err, axis=-1))), rel=1e-5)
    for k in ("backend", "device", "host", "jax_version", "date", "fingerprint"):
        assert on_disk[k], k
    assert on_disk["jax_version"] == jax.__version__
    lines = (out / runner.EPISODES_FILE).read_text().splitlines()
    head = lines[0].split(",")
    assert len(lines) == 8
    col = head.index("landing_error_x")
    xs = [float(line.split(",")[col]) for line in lines[1:]]
    np.testing.assert_allclose(xs, err[:, 0], rtol=1e-6)

    mtime = (out / runner.SUMMARY_FILE).stat().st_mtime_ns
    again = runner.run_study(study, out, simulate=fake.simulate)
    assert again["skipped"] and (out / runner.SUMMARY_FILE).stat().st_mtime_ns == mtime
    other = runner.run_study(Study(name="constant_speed", n_episodes=7, seed=4), out,
                             simulate=fake.simulate)
    assert not other["skipped"]
    assert not runner.run_study(Study(name="constant_speed", n_episodes=7, seed=4), out,
                                simulate=fake.simulate, force=True)["skipped"]
    # A re-run that fails (another setting) is recorded, and keeps the older finished run.
    def broken(*args, **kwargs):
        raise RuntimeError("deliberate")

    with pytest.raises(RuntimeError, match="deliberate"):
        runner.run_study(Study(name="constant_speed", n_episodes=7, seed=5), out,
                         simulate=broken)
    s = runner.read_summary(out)
    assert s["state"] == "failed" and s["previous"]["state"] == "finished"
    assert s["previous"]["seed"] == 4


def test_a_study_split_over_processes_merges_to_the_single_process_run(tmp_path):
    """Three shards (run out of order, as processes finish) merge into the single process's
    episodes.csv and statistics: the same keys per episode, the rows in process order."""
    study = Study(name="constant_speed", n_episodes=7, seed=3)
    one = runner.run_study(study, tmp_path / "one", simulate=fake.simulate)
    out = tmp_path / "split"
    states = [runner.run_study(study, out, simulate=fake.simulate, shard=(i, 3))["state"]
              for i in (2, 0, 1)]
    assert states == ["shard_done", "shard_done", "finished"]
    assert sorted(p.name for p in out.glob(shards.SHARD_GLOB)) == [
        shards.shard_name(i, 3) for i in range(3)]
    assert (out / runner.EPISODES_FILE).read_text() == \
        (tmp_path / "one" / runner.EPISODES_FILE).read_text()
    merged = runner.read_summary(out)
    assert merged["shards"] == 3 and merged["state"] == "finished"
    assert merged["summary"] == runner.read_summary(tmp_path / "one")["summary"]
    assert merged["fingerprint"] == one["fingerprint"]
    # Finished: any process of a re-run skips it.
    assert runner.run_study(study, out, simulate=fake.simulate, shard=(1, 3))["skipped"]
    # The last process died before merging: collect merges the complete shards.
    late = tmp_path / "late"
    for i in range(2):
        runner.run_study(study, late, simulate=fake.simulate, shard=(i, 2))
    (late / runner.EPISODES_FILE).unlink()
    runner._write_json(late / runner.SUMMARY_FILE, {**merged, "state": "running"})
    (row,) = collect.gather([late])
    assert runner.read_summary(late)["state"] == "finished"
    assert (late / runner.EPISODES_FILE).read_text() == \
        (tmp_path / "one" / runner.EPISODES_FILE).read_text()
    # A simulate without keys= cannot run a shard; shards of two process counts do not merge.
    def no_keys(scenario, *, n_episodes=1, key=None, progress=None, **kw):
        return fake.simulate(scenario, n_episodes=n_episodes, key=key)

    with pytest.raises(StudyError, match="keys"):
        runner.run_study(Study(name="constant_speed", n_episodes=4, seed=1), tmp_path / "nk",
                         simulate=no_keys, shard=(0, 2))
    bad = tmp_path / "bad"
    runner.run_study(study, bad, simulate=fake.simulate, shard=(0, 2))
    runner.run_study(study, bad, simulate=fake.simulate, shard=(0, 3), force=True)
    with pytest.raises(ValueError, match="process counts"):
        shards.merge_shards(bad)


def test_processes_that_finish_together_merge_once(tmp_path):
    """Both processes of a job see both shards when they finish together: one merges, the
    other leaves it (CI once failed when both wrote summary.json through one temp file)."""
    import os
    import threading

    study = Study(name="constant_speed", n_episodes=6, seed=2)
    runner.run_study(study, tmp_path / "one", simulate=fake.simulate)
    out = tmp_path / "split"
    for i in range(2):
        runner.run_study(study, out, simulate=fake.simulate, shard=(i, 2))
    (out / runner.EPISODES_FILE).unlink()
    fp = runner.read_summary(out)["fingerprint"]
    # A merge in progress (the lock held): this process leaves it to that one.
    lock = out / shards.MERGE_LOCK
    lock.write_text("12345")
    assert shards.merge_shards(out, count=2, fingerprint=fp) is None
    assert not (out / runner.EPISODES_FILE).exists()
    # A dead merger's lock is broken.
    old = lock.stat().st_mtime - 2 * shards.STALE_LOCK_SECONDS
    os.utime(lock, (old, old))
    assert shards.merge_shards(out, count=2, fingerprint=fp)["state"] == "finished"
    assert not lock.exists()
    # Eight mergers at once: no error, the tables are the single process's.
    errors, barrier = [], threading.Barrier(8)

    def merge():
        barrier.wait()
        try:
            shards.merge_shards(out, count=2, fingerprint=fp)
        except Exception as e:  # noqa: BLE001 (the test collects every failure)
            errors.append(e)

    threads = [threading.Thread(target=merge) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert (out / runner.EPISODES_FILE).read_text() == \
        (tmp_path / "one" / runner.EPISODES_FILE).read_text()
    assert list(out.glob("*.tmp")) == [] and not lock.exists()


def test_two_processes_of_one_job_run_one_study_through_the_app(tmp_path):
    """The multi-node path on one host: two processes of one jax.distributed job (as two
    SLURM tasks would be) run the app on one study; the merged run equals one process's."""
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "tests"),
                                                        os.environ.get("PYTHONPATH", "")]),
               JAX_PLATFORMS="cpu", JAXTOSS_COORDINATOR=f"localhost:{port}",
               JAXTOSS_NUM_PROCESSES="2")
    args = [sys.executable, str(APP), "+study=constant_speed", "study.n_episodes=9",
            f"results_dir={tmp_path / 'job'}", "compilation_cache=null",
            "simulator=study_simulator.simulate"]
    procs = [subprocess.Popen(args, env=dict(env, JAXTOSS_PROCESS_ID=str(i)), cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), \
        [f"process {i} exit {p.returncode}: ...{o[-3000:]}" for i, (p, o) in
         enumerate(zip(procs, outs, strict=True))]
    assert any("process 1 of 2" in o for o in outs), outs
    (tmp_path / "single").mkdir()
    single = run_app(["+study=constant_speed", "study.n_episodes=9"], tmp_path / "single")
    assert single.returncode == 0, single.stderr
    (job,) = (tmp_path / "job").rglob(runner.SUMMARY_FILE)
    (ref,) = (tmp_path / "single").rglob(runner.SUMMARY_FILE)
    assert json.loads(job.read_text())["shards"] == 2
    assert (job.parent / runner.EPISODES_FILE).read_text() == \
        (ref.parent / runner.EPISODES_FILE).read_text()


def test_a_backend_simulate_rejects_is_a_clear_failure(tmp_path):
    backend = "mjx" if "mjx" not in sim.BACKENDS else "no_such_backend"
    with pytest.raises(StudyError, match=f"backend '{backend}'.*offers"):
        runner.run_study(Study(n_episodes=2), tmp_path, backend=backend,
                         simulate=fake.simulate)
    s = runner.read_summary(tmp_path)
    assert s["state"] == "failed" and backend in s["error"]


def test_toss_vs_place_fails_until_the_physics_backend_gives_it(tmp_path):
    study = composed("+study=toss_vs_place")
    # A simulate without a strategy argument (the kinematic front of this version).
    with pytest.raises(StudyError, match="strategy"):
        runner.run_study(study, tmp_path / "a", simulate=fake.simulate)
    assert runner.read_summary(tmp_path / "a")["state"] == "failed"
    assert not (tmp_path / "a" / runner.EPISODES_FILE).exists()
    # With a strategy argument but no joint torques: still no numbers, and it says why.
    with pytest.raises(StudyError, match="energy"):
        runner.run_study(study, tmp_path / "b", simulate=fake.simulate_with_strategy)
    assert not (tmp_path / "b" / runner.EPISODES_FILE).exists()
    # The toss strategy alone needs nothing more.
    toss = Study(strategy="toss", n_episodes=2)
    assert definitions.missing_capabilities(toss, fake.simulate) == {}


def test_physics_factors_reach_the_physics_backend_and_the_kinematic_one_refuses(tmp_path):
    study = composed("+study=sensitivity", "study.factor=physics.perturb.eta", "study.level=2",
                     "study.n_episodes=2")
    setting = definitions.resolve(study)
    assert setting.physics.perturb.eta == pytest.approx(0.2)
    assert setting.labels["factor_value"] == pytest.approx(0.2)
    seen = {}

    def simulate(scenario, *, physics=None, strategy="toss", **kwargs):
        seen["physics"] = physics
        return fake.simulate(scenario, **kwargs)

    rec = runner.run_study(study, tmp_path / "mujoco", backend="mujoco", simulate=simulate)
    assert rec["state"] == "finished" and seen["physics"].perturb.eta == pytest.approx(0.2)
    with pytest.raises(StudyError, match="physics backend"):
        runner.run_study(study, tmp_path / "kinematic", simulate=simulate)
    assert not (tmp_path / "kinematic" / runner.EPISODES_FILE).exists()
    # The default physics run on the kinematic backend (nothing to refuse).
    plain = composed("+study=sensitivity", "study.n_episodes=2")
    assert runner.run_study(plain, tmp_path / "plain", simulate=simulate)["state"] == "finished"
    # A factor whose levels are names: the drag law.
    drag = composed("+study=sensitivity", "study.factor=physics.drag", "study.level=1",
                    "study.n_episodes=2")
    setting = definitions.resolve(drag)
    assert setting.physics.drag == "mujoco" and setting.labels["factor_value"] == "mujoco"
    assert runner.run_study(drag, tmp_path / "drag", backend="mujoco",
                            simulate=simulate)["state"] == "finished"
    assert seen["physics"].drag == "mujoco"
    with pytest.raises(StudyError, match="drag"):  # a name the setting refuses
        definitions.resolve(Study(name="sensitivity", factors={"physics.drag": ["vacuum"]},
                                  factor="physics.drag", level=0))
    with pytest.raises(ValueError, match="numbers or names"):
        Study(name="sensitivity", factors={"physics.drag": [None]})


def test_an_object_the_shipped_models_do_not_cover_is_reported(tmp_path):
    rec = runner.run_study(composed("+study=objects", "study.object=bottles_pack"), tmp_path,
                           simulate=fake.simulate)
    assert rec["outcome"] == "not_covered" and "workspace" in rec["reason"]
    covered = definitions.resolve(composed("+study=objects", "study.object=paper_box"))
    assert runner.coverage(covered) is None


# --------------------------------------------------------------------------------------------
# The sweep's verdict.


def _job(root, name, overrides, summary):
    d = root / name
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    if summary is not None:
        (d / runner.SUMMARY_FILE).write_text(json.dumps(summary))
    return d


def test_the_guard_fails_a_sweep_with_any_bad_job(tmp_path, capsys):
    _job(tmp_path, "a", ["study.seed=0"], {"state": "finished"})
    old = _job(tmp_path, "old", ["study.seed=9"], {"state": "failed", "error": "old"})
    past = time.time() - 3600
    os.utime(old / ".hydra" / "overrides.yaml", (past, past))
    started = time.time() - 60
    guard = sweep.SweepGuard()
    guard.started = started

    class Cfg:
        class hydra:  # noqa: N801 (the shape of a composed config)
            class sweep:  # noqa: N801
                dir = str(tmp_path)

    guard.on_multirun_end(Cfg)  # the old sweep's failed job is not this sweep's
    assert "all 1 jobs finished" in capsys.readouterr().out
    _job(tmp_path, "b", ["study.seed=1"], {"state": "failed", "error": "ValueError: boom"})
    _job(tmp_path, "c", ["study.seed=2"], None)
    _job(tmp_path, "d", ["study.seed=3"], {"state": "running"})
    with pytest.raises(SystemExit) as e:
        guard.on_multirun_end(Cfg)
    assert e.value.code == sweep.FAILED_EXIT
    err = capsys.readouterr().err
    assert "[study.seed=1]" in err and "boom" in err
    assert "[study.seed=2]" in err and "[study.seed=3]" in err and "3 of 4" in err
    assert "study.seed=0]" not in err
    states = {v.path.name: v.state for v in sweep.check_sweep(tmp_path)}
    assert states == {"a": "finished", "b": "failed", "c": "missing", "d": "running",
                      "old": "failed"}


# --------------------------------------------------------------------------------------------
# Launchers: a 2 x 2 multirun through submitit_local, a re-run, a failing job.


def test_submitit_local_2x2_sweep_collects_skips_and_fails_loudly(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    cpu0 = _children_cpu()
    grid = ["-m", "hydra/launcher=submitit_local", "+study=constant_speed",
            "study.seed=0,1", "study.target_speed=0.2,0.3", "study.n_episodes=5"]
    p = run_app(grid, tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "all 4 jobs finished" in p.stdout
    sweep_dir = tmp_path / "constant_speed" / "kinematic"
    jobs = sweep.job_dirs(sweep_dir)
    assert len(jobs) == 4
    for job in jobs:
        s = runner.read_summary(job)
        assert s["state"] == "finished" and s["summary"]["count"] == 5
        seed = s["seed"]
        ref = fake.landing_errors(jax.random.key(seed), 5)
        assert s["summary"]["landing_error"]["mean"] == pytest.approx(
            float(np.mean(np.linalg.norm(ref, axis=-1))), rel=1e-5)
    # Collect: one row per job, the page beside the paper's R9.
    page, table = tmp_path / "results.md", tmp_path / "results.csv"
    c = subprocess.run([sys.executable, str(COLLECT), str(tmp_path), "--page", str(page),
                        "--table", str(table), "--figures", str(tmp_path / "fig")],
                       capture_output=True, text=True, timeout=60)
    assert c.returncode == 0, c.stderr
    rows = collect.gather([tmp_path])
    assert len(rows) == 4 and {r["target_speed"] for r in rows} == {0.2, 0.3}
    text = page.read_text()
    assert text.count("| 0.20 m/s |") == 2 and text.count("| 0.30 m/s |") == 2
    if PAPER.is_file():
        assert collect.paper_results(PAPER)["R9"]["figure"] in text
    assert (tmp_path / "fig" / "results_constant_speed.png").stat().st_size > 1000
    # A re-run (basic launcher, same jobs) skips every finished job.
    mtimes = {j: (j / runner.SUMMARY_FILE).stat().st_mtime_ns for j in jobs}
    p = run_app(grid[:1] + grid[2:], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.count("finished already") == 4
    assert all((j / runner.SUMMARY_FILE).stat().st_mtime_ns == m for j, m in mtimes.items())
    # One deliberately failing job (n_episodes=0) fails the sweep and is named.
    p = run_app(["-m", "hydra/launcher=submitit_local", "+study=constant_speed",
                 "study.seed=5", "study.n_episodes=2,0"], tmp_path)
    assert p.returncode != 0
    assert "study.n_episodes=0" in p.stderr and "n_episodes" in p.stderr
    # The jobs ran the test simulator, not the episode program: under 200 s of CPU for every
    # process it started (4 jobs, 3 sweeps, collect; 34 s measured on a quiet machine, over
    # 120 s once at load 6, where JAX's threads spin), while the real program's compilation
    # alone takes 60-90 s a job (over 240 s for the 4).
    assert _children_cpu() - cpu0 < 200


# --------------------------------------------------------------------------------------------
# The results page.


def test_results_page_quotes_the_paper_and_keeps_the_newest_run(tmp_path):
    base = {"state": "finished", "outcome": "ran", "study": "perturbed", "section": "7.2",
            "paper": ["R10", "R11"], "backend": "kinematic", "device": "cpu (cpu)",
            "host": "x (2 cores)", "jax_version": jax.__version__, "n_episodes": 4,
            "fingerprint": "f1", "setting": {"target_speed": 0.3, "adaptation": False}}
    ep = fake.simulate(sim.Scenario(), n_episodes=4, key=jax.random.key(0))
    summary = json.loads(json.dumps(sim.summarize(ep), default=float))
    for name, date, fp in (("old", "2026-01-01T00:00:00", "f1"),
                           ("new", "2026-02-01T00:00:00", "f1"),
                           ("other", "2026-01-15T00:00:00", "f2")):
        (tmp_path / name).mkdir()
        rec = dict(base, date=date, fingerprint=fp, summary=summary, where=name)
        if fp == "f2":
            rec["setting"] = {"target_speed": 0.3, "adaptation": True}
        (tmp_path / name / runner.SUMMARY_FILE).write_text(json.dumps(rec))
    rows = collect.gather([tmp_path])
    assert len(rows) == 2
    assert [r["adaptation"] for r in rows] == [True, False]
    assert rows[1]["path"].endswith("new") and rows[1]["date"].startswith("2026-02")
    n_in = summary["in_tray"]["count"]
    assert rows[0]["in_tray"] == pytest.approx(n_in / 4)
    paper = {"R10": {"what": "no adaptation", "figure": "25% (5/20) within 0.10 m",
                     "where": "7.2.1"},
             "R11": {"what": "with adaptation", "figure": "90% within 0.10 m", "where": "7.2.2"}}
    text = collect.results_page(rows, paper, paper_source="paper-results.md",
                                paper_refs={"toss_vs_place": ["R10"]})
    assert "> **R10** (no adaptation, Sec. 7.2.1): 25% (5/20) within 0.10 m" in text
    assert "adaptation off, 0.3 m/s | 4 |" in text and "adaptation on, 0.3 m/s | 4 |" in text
    lo, hi = summary["in_tray"]["ci"]
    assert f"{100 * n_in / 4:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]" in text
    assert "not run yet" in text  # the experiments without runs say so


def test_toss_against_place_compares_cycle_time_and_energy_per_speed(tmp_path):
    def summary(cycle, energy):
        ep = fake.simulate(sim.Scenario(), n_episodes=3, key=jax.random.key(0))
        ep = ep._replace(cycle_time=np.asarray(cycle, float), energy=np.asarray(energy, float),
                         rests_in_tray=np.ones(3, bool), impact_speed=np.ones(3),
                         landing_gap=np.zeros((3, 3)), sim_time=np.ones(3))
        return json.loads(json.dumps(sim.summarize(ep), default=float))

    runs = {("toss", 0.3): ([4.0, 4.2, 4.4], [300, 320, 340]),
            ("place", 0.3): ([5.0, 5.0, 5.0], [400, 400, 400]),
            ("toss", 0.2): ([4.0, 4.0, np.inf], [300, 300, np.inf])}  # one not back: left out
    for (strategy, speed), (cycle, energy) in runs.items():
        d = tmp_path / f"{strategy}{speed}"
        d.mkdir()
        rec = {"state": "finished", "outcome": "ran", "study": "toss_vs_place",
               "paper": ["R12"], "backend": "mujoco", "n_episodes": 3, "date": "2026-12-20",
               "fingerprint": d.name, "summary": summary(cycle, energy),
               "setting": {"target_speed": speed, "strategy": strategy}}
        (d / runner.SUMMARY_FILE).write_text(json.dumps(rec))
    rows = collect.gather([tmp_path])
    toss2 = next(r for r in rows if r["strategy"] == "toss" and r["target_speed"] == 0.2)
    assert toss2["cycle_time_s"] == pytest.approx(4.0) and toss2["energy_j"] == 300
    pairs = collect.strategy_comparison(rows)
    assert [p["speed"] for p in pairs] == [0.3]  # 0.2 has no place run
    assert pairs[0]["cycle"] == pytest.approx(4.2 / 5.0 - 1)
    assert pairs[0]["energy"] == pytest.approx(320 / 400 - 1)
    text = collect.results_page(rows, {})
    assert "| 0.30 | 4.20 [3.70, 4.70] | 5.00 [5.00, 5.00] | -16.0% |" in text
    assert "energy -20.0%" in text and "100% / 100%" in text


# --------------------------------------------------------------------------------------------
# The real kinematic backend through the app.


@pytest.mark.slow
def test_one_real_kinematic_episode_through_the_app(tmp_path):
    env = dict(os.environ)
    p = subprocess.run([sys.executable, str(APP), "+study=constant_speed",
                        "study.n_episodes=1", "batch_size=1", f"results_dir={tmp_path}"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / "constant_speed" / "kinematic" / "study.n_episodes=1"
    s = runner.read_summary(out)
    assert s["state"] == "finished" and s["backend"] == "kinematic"
    lines = (out / runner.EPISODES_FILE).read_text().splitlines()
    row = dict(zip(lines[0].split(","), lines[1].split(",")))
    assert s["summary"]["in_tray"]["count"] == int(row["in_tray"])
    assert s["summary"]["status_counts"][row["status_name"]] == 1


def test_collect_keeps_the_earlier_tables_rows_for_settings_not_rerun(tmp_path):
    """``merge_rows``: a re-run replaces its setting's row (another episode count, same
    setting and backend), the earlier table's other rows stay, with their types after a round
    trip through the CSV; a file that is not a results table is refused."""
    ep = fake.simulate(sim.Scenario(), n_episodes=4, key=jax.random.key(0))
    summary = json.loads(json.dumps(sim.summarize(ep), default=float))
    base = {"state": "finished", "outcome": "ran", "study": "constant_speed", "section": "7.1",
            "backend": "mujoco", "date": "2026-01-01", "summary": summary}
    for name, speed, n in (("a", 0.1, 4), ("b", 0.2, 4)):
        (tmp_path / "old" / name).mkdir(parents=True)
        rec = dict(base, fingerprint=name, n_episodes=n,
                   setting={"target_speed": speed, "adaptation": True, "belt": "constant"})
        (tmp_path / "old" / name / runner.SUMMARY_FILE).write_text(json.dumps(rec))
    table = tmp_path / "results.csv"
    collect.write_table(collect.gather([tmp_path / "old"]), table)
    earlier = collect.read_table(table)
    assert [r["target_speed"] for r in earlier] == [0.1, 0.2]
    assert earlier[0]["adaptation"] is True and earlier[0]["n_episodes"] == 4
    assert earlier[0]["in_tray"] == pytest.approx(summary["in_tray"]["fraction"])
    (tmp_path / "new").mkdir()
    rec = dict(base, fingerprint="a100", date="2026-02-01", n_episodes=4,
               setting={"target_speed": 0.1, "adaptation": True, "belt": "constant"})
    (tmp_path / "new" / runner.SUMMARY_FILE).write_text(json.dumps(rec))
    rows, kept = collect.merge_rows(collect.gather([tmp_path / "new"]), earlier)
    assert kept == 1 and [r["target_speed"] for r in rows] == [0.1, 0.2]
    assert rows[0]["date"] == "2026-02-01" and rows[1]["date"] == "2026-01-01"
    kinematic = dict(earlier[0], backend="kinematic")  # another backend: not the same setting
    _, kept = collect.merge_rows(collect.gather([tmp_path / "new"]), [kinematic])
    assert kept == 1
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a results table"):
        collect.read_table(tmp_path / "bad.csv")
    assert collect.read_table(tmp_path / "missing.csv") == []
