"""``jaxtoss.sim.campaign``: chunked, resumable tables and the figures (Fig. 18, 22).

``simulate`` is replaced by a stand-in whose outcome is a fixed function of each episode's key
(the real one is tested in test_simulate.py / test_physics*.py), so that the table's logic is
checked exactly: chunked = one go, a resumed run simulates only what is missing, rows of
another setting are kept but not counted.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss.sim import campaign
from jaxtoss.sim import simulation as SIM
from jaxtoss.sim.episodes import Episodes
from jaxtoss.sim.scenario import Scenario


def _fake_simulate(calls):
    def simulate(scenario, *, keys, adaptation, **kw):
        calls.append(len(keys))
        u = jax.vmap(lambda k: jax.random.uniform(k, (3,)))(keys)
        n = len(keys)
        err = np.asarray(u[:, :2] - 0.5) * (0.04 if adaptation else 0.2)
        pos = np.concatenate([err, np.zeros((n, 1))], axis=1)
        inf = np.full(n, np.inf)
        status = np.where(np.linalg.norm(err, axis=1) < 0.15, 0, 601).astype(np.int32)
        return Episodes(jnp.asarray(status), pos, pos, err, status == 0, pos, pos, pos, pos,
                        inf, inf, inf, None, status == 0, inf, pos, inf, inf)
    return simulate


@pytest.fixture
def fake(monkeypatch):
    calls = []
    monkeypatch.setattr(SIM, "simulate", _fake_simulate(calls))
    return calls


def _run(path, n, chunk, speed=0.3, adaptation=True, run_id="a"):
    return campaign.run_condition(path, Scenario(), speed=speed, adaptation=adaptation,
                                  n_episodes=n, chunk_size=chunk, key=jax.random.key(1),
                                  run_id=run_id)


def test_chunks_equal_one_go_and_resume(tmp_path, fake):
    one, chunked = tmp_path / "one.csv", tmp_path / "chunked.csv"
    assert _run(one, 7, 7) == 7
    assert _run(chunked, 3, 3) == 3  # an interrupted run: the first 3 of 7 ...
    fake.clear()
    assert _run(chunked, 7, 3) == 4  # ... resumed: only the missing episodes run
    assert fake == [3, 1]
    assert _run(chunked, 7, 3) == 0 and fake == [3, 1]  # finished: nothing runs
    rows_one, rows_chunked = campaign.read_table(one), campaign.read_table(chunked)
    assert [r["episode"] for r in rows_chunked] == [str(i) for i in range(7)]
    for a, b in zip(rows_one, rows_chunked, strict=True):
        assert a == b
    # another setting (fingerprint) in the same table is not counted as done
    assert _run(chunked, 2, 2, run_id="b") == 2
    assert len(campaign.read_table(chunked)) == 9


def test_stats_and_figures(tmp_path, fake):
    path = tmp_path / "t.csv"
    for speed in (0.2, 0.3):
        for flag in (True, False):
            _run(path, 20, 10, speed=speed, adaptation=flag, run_id=f"{speed}{flag}")
    rows = campaign.read_table(path)
    stats = campaign.condition_stats(rows)
    assert [(s["speed"], s["adaptation"], s["n"]) for s in stats] == [
        (0.2, False, 20), (0.2, True, 20), (0.3, False, 20), (0.3, True, 20)]
    # the stand-in's errors: uniform on +-0.02 m with adaptation, +-0.1 m without
    with_a = [s for s in stats if s["adaptation"]]
    assert all(s["within"] == 1.0 and s["std_x"] < 0.0125 for s in with_a)
    without = [s for s in stats if not s["adaptation"]]
    assert all(s["within"] < 0.8 and s["std_x"] > 0.03 for s in without)
    x = np.array([float(r["landing_error_x"]) for r in rows
                  if r["speed"] == "0.2" and r["adaptation"] == "1"])
    assert with_a[0]["mean_x"] == pytest.approx(x.mean())
    f18 = campaign.figure_error_per_speed(rows, tmp_path / "f18.png")
    f22 = campaign.figure_error_histograms(rows, tmp_path / "f22.png")
    for f in (f18, f22):
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000


def test_bad_counts_raise(tmp_path):
    with pytest.raises(ValueError, match="chunk_size"):
        _run(tmp_path / "x.csv", 5, 0)
    with pytest.raises(ValueError, match="n_episodes"):
        _run(tmp_path / "x.csv", -1, 2)
