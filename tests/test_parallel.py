"""jaxtoss.parallel: batches split over devices and processes equal the single-device results.

Flags (converged) are equal exactly; floats to float32 rounding (1e-6, relative and in m or
m/s); iteration counts within one: XLA:CPU vectorises a loop over 10 rows and one over 64
differently (e.g. where it fuses a multiply-add), so a shard can differ from the whole batch
in the last bit, and a Newton stop test at round-off level can then take one more step (2 of
2,000 points in ``experiments/bench_parallel.py``).

The device count of the CPU backend is fixed when JAX starts, so the sharded runs happen in a
fresh interpreter (``tests/_parallel_worker.py``) with
``XLA_FLAGS=--xla_force_host_platform_device_count=4``; the multi-process path runs two
processes of one ``jax.distributed`` job on this host, as a multi-node job would.
"""

from __future__ import annotations

import os
import pathlib
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxtoss import parallel

WORKER = pathlib.Path(__file__).with_name("_parallel_worker.py")
FIELDS = ("velocity", "speed", "angle", "flight_time", "converged", "landing_error",
          "iterations")
EXACT = ("converged",)


def _same(got, want, field):
    if field == "iterations":
        assert np.max(np.abs(got.astype(int) - want.astype(int))) <= 1, field
    elif field in EXACT:
        np.testing.assert_array_equal(got, want, err_msg=field)
    else:  # inf where not reached, equal there too
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=field)


def _run(*args, env=None, timeout=300):
    full = dict(os.environ, JAX_PLATFORMS="cpu", **(env or {}))
    return subprocess.Popen([sys.executable, str(WORKER), *args], env=full,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait(proc, timeout=1200):
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("parallel") / "devices.npz"
    _wait(_run("devices", str(out),
               env={"XLA_FLAGS": "--xla_force_host_platform_device_count=4"}))
    return dict(np.load(out))


@pytest.mark.parametrize("devices", ["four", "three"])
def test_sharded_shooting_equals_one_device(sharded, devices):
    for f in FIELDS:
        _same(sharded[f"{devices}_{f}"], sharded[f"one_{f}"], f)
    # The batch really holds solved points and the bad row.
    assert sharded["one_converged"].sum() > 20
    assert not sharded["one_converged"][5]


def test_sharded_two_stage_equals_one_device(sharded):
    for f in FIELDS:
        _same(sharded[f"two_stage_four_{f}"], sharded[f"two_stage_one_{f}"], f)
    assert sharded["two_stage_one_converged"].shape == (9,)
    assert not sharded["two_stage_four_converged"][5]  # straight above: on any device


def test_sharded_release_states_equal_one_device(sharded):
    """Release states of 5 targets (one out of reach) on 4 devices and on one: the kernel of
    the workspace labels."""
    for k in ("feasible", "status"):
        np.testing.assert_array_equal(sharded[f"release_four_{k}"], sharded[f"release_one_{k}"])
    it = sharded["release_four_iterations"].astype(int) - sharded["release_one_iterations"]
    assert np.max(np.abs(it)) <= 1
    for k in ("q", "dq", "position", "velocity"):
        np.testing.assert_allclose(sharded[f"release_four_{k}"], sharded[f"release_one_{k}"],
                                   rtol=1e-4, atol=1e-4, err_msg=k)
    assert sharded["release_one_feasible"].sum() >= 2
    assert not sharded["release_one_feasible"][4]


def test_sharded_episodes_equal_one_device(sharded):
    """Five closed-loop episodes (estimator, 10 Hz re-plans, controller) on 4 devices and on
    one: the same statuses and release ticks, the same landings to float32 rounding."""
    for k in ("status", "release_time"):
        np.testing.assert_array_equal(sharded[f"episodes_four_{k}"],
                                      sharded[f"episodes_one_{k}"], err_msg=k)
    for k in ("landing_error", "release_position", "release_velocity", "cycle_time"):
        np.testing.assert_allclose(sharded[f"episodes_four_{k}"], sharded[f"episodes_one_{k}"],
                                   rtol=1e-4, atol=1e-4, err_msg=k)
    assert sharded["episodes_one_status"].shape == (5,)
    assert np.all(sharded["episodes_one_status"] == 0)


@pytest.mark.parametrize("devices", ["four", "three"])
def test_sharded_em_equals_one_device(sharded, devices):
    """One weighted EM fit (2,003 points in 9 chunks of 250, padded to 12 on 4 devices and
    to 9 on 3; 2 restarts of a fixed 25 iterations) with its chunks split over the devices:
    the k-means++ seeding is the one-device seeding, and the fit equals it to float32
    summation-order rounding (the per-device sums are added in another order)."""
    one, many = (lambda k: sharded[f"em_one_{k}"]), (lambda k: sharded[f"em_{devices}_{k}"])
    np.testing.assert_allclose(many("init_means"), one("init_means"), rtol=1e-5, atol=1e-5)
    for k in ("means", "covariances", "weights", "log_likelihood", "from_means",
              "from_log_likelihood"):
        np.testing.assert_allclose(many(k), one(k), rtol=2e-5, atol=2e-5, err_msg=k)
    assert int(many("n_iter")) == int(one("n_iter")) == 25
    # EM moved the parameters from its initialisation (the comparison is not of two copies
    # of the seeding), and the two restarts ended in different places.
    assert np.max(np.abs(one("means") - one("init_means"))) > 1e-2
    assert abs(float(np.diff(one("log_likelihood"))[0])) > 1e-4


def test_shard_apply_pads_and_replicates(sharded):
    a = np.arange(10.0).reshape(5, 2)
    np.testing.assert_array_equal(sharded["apply"], 3.0 * a.sum(axis=1))


def test_two_processes_of_one_job_merge_to_the_single_process_result(tmp_path, sharded):
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    procs = [_run("process", str(tmp_path / f"p{i}.npz"), env={
        "JAXTOSS_COORDINATOR": f"localhost:{port}", "JAXTOSS_NUM_PROCESSES": "2",
        "JAXTOSS_PROCESS_ID": str(i)}) for i in range(2)]
    for p in procs:
        _wait(p)
    parts = [dict(np.load(tmp_path / f"p{i}.npz")) for i in range(2)]
    assert [int(p["index"]) for p in parts] == [0, 1]
    assert all(int(p["count"]) == 2 for p in parts)
    assert int(parts[0]["stop"]) == int(parts[1]["start"])
    merged = parallel.merge_shards([{f: p[f"part_{f}"] for f in FIELDS} for p in parts])
    for f in FIELDS:
        _same(merged[f], sharded[f"one_{f}"], f)


def test_process_slices_partition_the_batch():
    for n in (0, 1, 7, 10, 33):
        for k in (1, 2, 3, 8):
            rows = [parallel.process_slice(n, i, k) for i in range(k)]
            covered = np.concatenate([np.arange(n)[r] for r in rows])
            np.testing.assert_array_equal(covered, np.arange(n))
            sizes = [r.stop - r.start for r in rows]
            assert max(sizes) - min(sizes) <= 1


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="devices"):
        parallel.device_list(0)
    with pytest.raises(ValueError, match="devices"):
        parallel.device_list(10_000)
    with pytest.raises(ValueError, match="devices"):
        parallel.device_list([])
    with pytest.raises(ValueError, match="leading size"):
        parallel.shard_apply(lambda a, b: a, (np.zeros(3), np.zeros(4)))
    with pytest.raises(ValueError, match="batched"):
        parallel.shard_apply(lambda: 0, ())
    with pytest.raises(ValueError, match="process_slice"):
        parallel.process_slice(5, 2, 2)
    with pytest.raises(ValueError, match="num_processes"):
        parallel.initialize_distributed("localhost:1")
    assert parallel.initialize_distributed() is False  # one process: nothing to start


def test_use_cpu_cores_gives_one_device_per_core_before_jax_starts():
    """In a fresh process: 3 CPU devices when asked before any JAX operation, a warning and
    no change once JAX has started; here (JAX started) it only warns."""
    code = ("import warnings, jax; from jaxtoss import parallel\n"
            "n = parallel.use_cpu_cores(3)\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    m = parallel.use_cpu_cores(2)\n"
            "print(n, m, len(w), len(jax.local_devices()))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["3", "3", "1", "3"], out.stdout
    cpus = len(jax.devices("cpu"))  # JAX has started in this process (else it starts now)
    with pytest.warns(RuntimeWarning, match="started already"):
        assert parallel.use_cpu_cores("auto") == cpus
    for bad in (0, -1, 1.5, True, "all"):
        with pytest.raises(ValueError, match="cpu_devices"):
            parallel.use_cpu_cores(bad)
