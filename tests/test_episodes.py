"""Episodes (``jaxtoss.sim.episodes``): statuses, the tray test, statistics, joining, tables.

Statistics are checked against numbers computed by hand for a small set of episodes, the
Wilson interval against the roots of its defining quadratic ``(p_hat - p)^2 = z^2 p (1 - p) /
n`` (a form the module does not use), and the Student-t intervals against ``scipy.stats``.
"""

from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxtoss import status as st
from jaxtoss.sim import episodes as ep
from jaxtoss.sim.episodes import Episodes, EpisodeStatus, Trace

Z95 = 1.959963984540054  # the normal 0.975 quantile
TRAY = (0.30, 0.40)  # across, along (Scenario().tray_size)
BOX = (0.26, 0.26)


def _episodes(n, **fields) -> Episodes:
    """n episodes where nothing exists (inf) unless given."""
    inf3 = np.full((n, 3), np.inf)
    base = dict(
        status=np.zeros(n, np.int32), landing_position=inf3, tray_position_at_landing=inf3,
        landing_error=np.full((n, 2), np.inf), in_tray=np.zeros(n, bool),
        release_position=inf3, release_velocity=inf3, planned_release_position=inf3,
        planned_release_velocity=inf3, release_time=np.full(n, np.inf),
        landing_time=np.full(n, np.inf), cycle_time=np.full(n, np.inf))
    base.update(fields)
    return Episodes(**base)


def _trace(k, t, first=0) -> Trace:
    z = np.zeros((k, t))
    return Trace(episode=np.arange(first, first + k, dtype=np.int32), time=z,
                 q=np.zeros((k, t, 14)), dq=np.zeros((k, t, 14)),
                 object_position=np.zeros((k, t, 3)),
                 object_velocity=np.zeros((k, t, 3)), target_position=np.zeros((k, t, 3)),
                 target_velocity=np.zeros((k, t, 3)), target_estimate=np.zeros((k, t, 3)),
                 beta=z, alpha=z, phase=np.zeros((k, t), np.int32))


def _wilson_by_quadratic(k, n, z=Z95):
    """Roots in p of (k/n - p)^2 = z^2 p (1 - p) / n."""
    ph = k / n
    a = 1 + z * z / n
    b = -(2 * ph + z * z / n)
    c = ph * ph
    r = np.sort(np.roots([a, b, c]).real)
    return max(r[0], 0.0), min(r[1], 1.0)


# --------------------------------------------------------------------------------------------
# Statuses.


def test_episode_status_block_and_messages():
    assert EpisodeStatus.OK == 0
    codes = [int(m) for m in EpisodeStatus if m != EpisodeStatus.OK]
    assert all(601 <= c <= 699 for c in codes) and len(set(codes)) == len(codes)
    for m in EpisodeStatus:
        if m == EpisodeStatus.OK:
            continue
        assert st.status_name(np.int32(m)) == m.name
        assert st.status_message(int(m)).startswith("episode: ")
    assert "outside the tray" in st.status_message(EpisodeStatus.MISSED_TRAY)
    assert "standby" in st.status_message(EpisodeStatus.RETREATED)
    assert set(ep.STATUS_PRECEDENCE) == set(EpisodeStatus)
    assert ep.STATUS_PRECEDENCE[-1] == EpisodeStatus.OK


# --------------------------------------------------------------------------------------------
# In the tray.


def test_in_tray_by_the_centre_and_by_the_footprint():
    e = np.array([[0.149, 0.199], [-0.149, -0.199], [0.151, 0.0], [0.0, -0.201],
                  [np.inf, np.inf], [np.nan, 0.0], [0.15, 0.2]], np.float32)
    np.testing.assert_array_equal(np.asarray(ep.in_tray(e, TRAY)),
                                  [True, True, False, False, False, False, True])
    # The footprint: 2 cm free across (0.30 - 0.26) / 2, 7 cm along (0.40 - 0.26) / 2.
    f = np.array([[0.019, 0.069], [-0.019, -0.069], [0.021, 0.0], [0.0, 0.071],
                  [0.149, 0.0], [np.inf, 0.0]])
    np.testing.assert_array_equal(np.asarray(ep.in_tray(f, TRAY, BOX)),
                                  [True, True, False, False, False, False])
    np.testing.assert_array_equal(np.asarray(ep.in_tray(f, TRAY)),
                                  [True, True, True, True, True, False])
    batch = np.stack([e[:6].reshape(2, 3, 2), f.reshape(2, 3, 2)])  # (2, 2, 3, 2)
    got = np.asarray(ep.in_tray(batch, TRAY))
    assert got.shape == (2, 2, 3)
    np.testing.assert_array_equal(got[1].ravel(), np.asarray(ep.in_tray(f, TRAY)))
    jitted = jax.jit(ep.in_tray)(jnp.asarray(f), jnp.asarray(TRAY), jnp.asarray(BOX))
    np.testing.assert_array_equal(np.asarray(jitted), np.asarray(ep.in_tray(f, TRAY, BOX)))
    for bad, name in (((np.zeros(3), TRAY, None), "landing_error"),
                      ((np.zeros(2), (0.3,), None), "tray_size"),
                      ((np.zeros(2), TRAY, (0.26, 0.26, 0.26)), "box_size")):
        with pytest.raises(ValueError, match=f"^{name}:"):
            ep.in_tray(*bad)


# --------------------------------------------------------------------------------------------
# Intervals.


@pytest.mark.parametrize("k, n", [(2, 7), (0, 10), (10, 10), (77, 100), (67, 80), (1, 1)])
def test_wilson_interval_is_the_root_pair_of_its_quadratic(k, n):
    lo, hi = ep.wilson_interval(k, n)
    ref = _wilson_by_quadratic(k, n)
    np.testing.assert_allclose((lo, hi), ref, atol=1e-12)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    if k == 0:
        assert lo == 0.0 and hi > 0
    if k == n:
        assert hi == 1.0 and lo < 1
    # Another level: z of 0.90 two-sided.
    z90 = stats.norm.ppf(0.95)
    np.testing.assert_allclose(ep.wilson_interval(k, n, 0.90), _wilson_by_quadratic(k, n, z90),
                               atol=1e-12)


def test_wilson_interval_of_the_papers_accuracy():
    """67 of 80 within 0.05 m (Sec. 8; 83.75 %, the paper writes 77 %): 95 % interval
    [0.7416, 0.9025] by hand (centre 0.861509 / 1.048018, half 0.0843292 / 1.048018)."""
    lo, hi = ep.wilson_interval(67, 80)
    p, n, z = 67 / 80, 80, Z95
    centre = (p + z ** 2 / (2 * n)) / (1 + z ** 2 / n)
    half = z / (1 + z ** 2 / n) * math.sqrt(p * (1 - p) / n + z ** 2 / (4 * n ** 2))
    assert (lo, hi) == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert (lo, hi) == pytest.approx((0.7416, 0.9025), abs=1e-4)


@pytest.mark.parametrize("bad, name", [((1, 0), "n"), ((3, 2), "successes"),
                                       ((-1, 2), "successes"), ((1, 2, 1.0), "confidence")])
def test_wilson_interval_refuses(bad, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        ep.wilson_interval(*bad)


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 9, 19, 99, 999])
def test_t_quantile_equals_scipy(dof):
    for p in (0.9, 0.95, 0.975, 0.995):
        assert ep._t_quantile(p, dof) == pytest.approx(stats.t.ppf(p, dof), rel=1e-9)


@pytest.mark.parametrize("n", [2, 6, 30, 1000])
def test_t_interval_equals_scipy(n):
    x = np.random.default_rng(n).normal(0.03, 0.01, n)
    ref = stats.t.interval(0.95, n - 1, loc=x.mean(), scale=stats.sem(x))
    np.testing.assert_allclose(ep.t_interval(x), ref, rtol=1e-9)
    ref90 = stats.t.interval(0.90, n - 1, loc=x.mean(), scale=stats.sem(x))
    np.testing.assert_allclose(ep.t_interval(x, 0.90), ref90, rtol=1e-9)
    assert ep.t_interval([0.1]) == (-math.inf, math.inf)
    with pytest.raises(ValueError, match="^values:"):
        ep.t_interval([0.1, np.inf])
    with pytest.raises(ValueError, match="^values:"):
        ep.t_interval([])


# --------------------------------------------------------------------------------------------
# Summary, by hand.


def _hand_case() -> Episodes:
    """Seven episodes: error norms 0.02, 0.04, 0.06, 0.08, 0.15 (in the tray), 0.20 (missed
    across the belt), never landed (TIMEOUT); releases for the six that landed."""
    err = np.array([[0.012, 0.016], [0.024, -0.032], [-0.036, 0.048], [0.048, 0.064],
                    [0.09, -0.12], [0.2, 0.0], [np.inf, np.inf]])
    status = np.array([0, 0, 0, 0, 0, EpisodeStatus.MISSED_TRAY, EpisodeStatus.TIMEOUT],
                      np.int32)
    # Planned release: (0.6, 0, 0.4) at (0.8, 0, 0.6) m/s (speed 1, 36.87 deg up); actual:
    # 5 mm off, speed off by e %, direction turned up by a degrees in the x-z plane.
    e = np.array([1.0, -2.0, 0.5, 3.0, -1.5, 2.5])
    a = np.array([0.5, 1.0, 2.0, 0.25, 4.0, 1.5])
    th = np.arctan2(0.6, 0.8) + np.radians(a)
    v = (1 + e / 100)[:, None] * np.stack([np.cos(th), np.zeros(6), np.sin(th)], axis=1)
    xp = np.tile([0.6, 0.0, 0.4], (7, 1))
    vp = np.tile([0.8, 0.0, 0.6], (7, 1))
    x = xp + np.array([0.003, 0.004, 0.0])
    x[6] = vp[6] = xp[6] = np.inf  # nothing planned, nothing released in the last one
    v = np.vstack([v, np.full((1, 3), np.inf)])
    return _episodes(7, status=status, landing_error=err,
                     in_tray=np.asarray(ep.in_tray(err, TRAY)), release_position=x,
                     release_velocity=v, planned_release_position=xp,
                     planned_release_velocity=vp), e, a


def test_summarize_against_hand_computed_numbers():
    episodes, e, a = _hand_case()
    s = ep.summarize(episodes)
    assert s["count"] == 7 and s["landed"] == 6 and s["confidence"] == 0.95
    assert s["status_counts"]["OK"] == 5 and s["status_counts"]["MISSED_TRAY"] == 1
    assert s["status_counts"]["TIMEOUT"] == 1 and s["status_counts"]["NO_PLAN"] == 0
    assert sum(s["status_counts"].values()) == 7
    norms = np.array([0.02, 0.04, 0.06, 0.08, 0.15, 0.20])
    le = s["landing_error"]
    assert le["n"] == 6
    assert le["mean"] == pytest.approx(0.55 / 6)
    assert le["median"] == pytest.approx(0.07)  # (0.06 + 0.08) / 2
    assert le["p90"] == pytest.approx(0.175)  # linear: 0.15 + 0.5 (0.20 - 0.15)
    assert le["max"] == pytest.approx(0.20)
    assert le["std"] == pytest.approx(np.std(norms, ddof=1))
    sem = np.std(norms, ddof=1) / math.sqrt(6)
    half = stats.t.ppf(0.975, 5) * sem
    assert le["mean_ci"] == pytest.approx((0.55 / 6 - half, 0.55 / 6 + half), rel=1e-9)
    assert s["landing_error_x"]["mean"] == pytest.approx((0.012 + 0.024 - 0.036 + 0.048 + 0.09
                                                          + 0.2) / 6)
    assert s["landing_error_y"]["mean"] == pytest.approx((0.016 - 0.032 + 0.048 + 0.064 - 0.12)
                                                         / 6)
    # Fractions over all seven episodes (the one that never landed counts as a failure).
    w5, w10 = s["within"][0.05], s["within"][0.1]
    assert (w5["count"], w10["count"]) == (2, 4)
    assert w5["fraction"] == pytest.approx(2 / 7) and w10["fraction"] == pytest.approx(4 / 7)
    np.testing.assert_allclose(w5["ci"], _wilson_by_quadratic(2, 7), atol=1e-12)
    np.testing.assert_allclose(w10["ci"], _wilson_by_quadratic(4, 7), atol=1e-12)
    assert s["in_tray"]["count"] == 5 and s["in_tray"]["fraction"] == pytest.approx(5 / 7)
    np.testing.assert_allclose(s["in_tray"]["ci"], _wilson_by_quadratic(5, 7), atol=1e-12)
    r = s["release"]
    assert r["n"] == 6
    assert r["position_error"]["mean"] == pytest.approx(0.005)
    assert r["speed_error_percent"]["mean"] == pytest.approx(np.mean(np.abs(e)))
    assert r["speed_error_percent"]["max"] == pytest.approx(3.0)
    assert r["direction_error_deg"]["mean"] == pytest.approx(np.mean(a))
    assert r["direction_error_deg"]["median"] == pytest.approx(np.median(a))
    # Other radii and level.
    s2 = ep.summarize(episodes, radii=(0.15,), confidence=0.9)
    assert s2["within"][0.15]["count"] == 5
    np.testing.assert_allclose(s2["within"][0.15]["ci"],
                               _wilson_by_quadratic(5, 7, stats.norm.ppf(0.95)), atol=1e-12)
    import json

    json.dumps(s)  # a report can be written as it is


def test_release_accuracy_signed_and_missing():
    episodes, e, a = _hand_case()
    acc = ep.release_accuracy(episodes)
    np.testing.assert_allclose(acc.position_error[:6], 0.005, atol=1e-12)
    np.testing.assert_allclose(acc.speed_error_percent[:6], e, atol=1e-9)
    np.testing.assert_allclose(acc.direction_error_deg[:6], a, atol=1e-9)
    assert all(np.isposinf(x[6]) for x in acc)
    # A planned velocity of zero has no speed or direction error: inf, not NaN, no warning;
    # the position error is still there.
    zero = episodes._replace(planned_release_velocity=np.zeros((7, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        acc0 = ep.release_accuracy(zero)
        s = ep.summarize(zero)
    assert np.all(np.isposinf(acc0.speed_error_percent))
    assert np.all(np.isposinf(acc0.direction_error_deg))
    np.testing.assert_allclose(acc0.position_error[:6], 0.005, atol=1e-12)
    assert s["release"]["n"] == 6 and s["release"]["speed_error_percent"]["n"] == 0


def test_summarize_without_landings_or_releases():
    s = ep.summarize(_episodes(3, status=np.full(3, EpisodeStatus.RETREATED, np.int32)))
    assert s["landed"] == 0 and s["landing_error"]["mean"] is None and s["release"] is None
    assert s["within"][0.05]["fraction"] == 0.0 and s["within"][0.05]["ci"][0] == 0.0
    assert s["status_counts"]["RETREATED"] == 3


def test_summarize_refuses_bad_input():
    with pytest.raises(ValueError, match="^episodes:"):
        ep.summarize(_episodes(0))
    with pytest.raises(ValueError, match="landing_error"):
        ep.summarize(_episodes(3, landing_error=np.zeros((3, 3))))
    with pytest.raises(ValueError, match="^radii:"):
        ep.summarize(_episodes(3), radii=(-0.05,))
    with pytest.raises(ValueError, match="^confidence:"):
        ep.summarize(_episodes(3), confidence=95)


# --------------------------------------------------------------------------------------------
# Pytrees, joining, tables.


def test_episodes_is_a_pytree_through_jit():
    base = _episodes(4)
    out = jax.jit(lambda x: x)(base)
    assert isinstance(out, Episodes) and out.trace is None
    # one leaf per array field; trace and the physics outcomes (None on this backend) have none
    present = [f for f in Episodes._fields if getattr(base, f) is not None]
    assert len(present) >= 12 and "trace" not in present
    assert len(jax.tree.leaves(out)) == len(present)
    traced = jax.jit(lambda x: x)(base._replace(trace=_trace(2, 5)))
    assert isinstance(traced.trace, Trace) and traced.trace.q.shape == (2, 5, 14)


def test_concatenate_episodes_joins_fields_and_renumbers_traces():
    a = _episodes(3, status=np.array([0, 601, 0], np.int32), release_time=np.arange(3.0),
                  trace=_trace(1, 5, first=2))
    b = _episodes(2, status=np.array([604, 0], np.int32), release_time=np.arange(2.0) + 10)
    c = _episodes(2, release_time=np.arange(2.0) + 20, trace=_trace(2, 5, first=0))
    j = ep.concatenate_episodes([a, b, c])
    np.testing.assert_array_equal(np.asarray(j.status), [0, 601, 0, 604, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(j.release_time), [0, 1, 2, 10, 11, 20, 21])
    assert j.landing_position.shape == (7, 3)
    np.testing.assert_array_equal(np.asarray(j.trace.episode), [2, 5, 6])
    assert j.trace.q.shape == (3, 5, 14)
    assert ep.concatenate_episodes([a, b]).trace.episode.tolist() == [2]
    assert ep.concatenate_episodes([b, b]).trace is None
    assert ep.summarize(j)["count"] == 7
    with pytest.raises(ValueError, match="^parts:"):
        ep.concatenate_episodes([])
    with pytest.raises(ValueError, match=r"^parts\[1\]:"):
        ep.concatenate_episodes([a, {"status": 1}])
    with pytest.raises(ValueError, match="^trace:"):
        ep.concatenate_episodes([a, c._replace(trace=_trace(1, 6))])


def test_as_columns_one_row_per_episode():
    episodes, _, _ = _hand_case()
    cols = ep.as_columns(episodes)
    assert all(len(v) == 7 for v in cols.values())
    assert cols["status_name"].tolist() == ["OK"] * 5 + ["MISSED_TRAY", "TIMEOUT"]
    np.testing.assert_allclose(cols["landing_error_norm"][:6],
                               [0.02, 0.04, 0.06, 0.08, 0.15, 0.2])
    assert np.isposinf(cols["landing_error_norm"][6])
    assert {"landing_error_x", "landing_error_y", "release_velocity_z", "cycle_time",
            "in_tray"} <= set(cols)
    assert "landing_error_z" not in cols and "trace" not in cols
