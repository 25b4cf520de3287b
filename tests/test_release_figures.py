"""Fig. 10-11 app (experiments/release_figures.py): the table, and figures whose drawn data are
what the library computes (forward kinematics, the flight under scipy, the limits), and its
configuration composed from the library's structured configs."""

import importlib.util
import pathlib

import numpy as np
import pytest
import scipy_reference as ref

from jaxtoss.planning import release as R
from jaxtoss.robot import DualArm

ROOT = pathlib.Path(__file__).resolve().parents[1]
ETA = 0.0224


@pytest.fixture(scope="module")
def app():
    import sys

    sys.path.insert(0, str(ROOT / "experiments"))  # the app imports experiments/_common.py
    try:
        spec = importlib.util.spec_from_file_location(
            "release_figures", ROOT / "experiments" / "release_figures.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "experiments"))
    return module


@pytest.fixture(scope="module")
def two_states():
    robot = DualArm.default()
    q = np.asarray(R.default_start(robot), float)
    dq = 0.5 * robot.dq_max * np.sign(np.sin(np.arange(14.0)))
    _, pos = robot.object_pose(q)
    vel = np.asarray(robot.object_jacobian(q))[:3] @ dq
    check = R.check_release(q, dq, np.array([0.8, 0.0, 0.25]), ETA)
    states = [R.ReleaseState(q, dq, np.asarray(pos), vel, np.eye(3), np.zeros(3), np.bool_(ok),
                             np.float32(err), np.int32(it), np.int32(st), check)
              for ok, err, it, st in ((True, 0.01, 7, R.ReleaseStatus.FEASIBLE),
                                      (False, 0.2, 60, R.ReleaseStatus.NOT_CONVERGED))]
    states[1] = states[1]._replace(dq=-dq, velocity=-vel)  # a second, different state
    return robot, states, np.array([[0.8, 0.0, 0.25], [0.9, 0.3, 0.25]])


def _lines(ax, gid):
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


def test_table_rows(app, two_states):
    robot, states, targets = two_states
    rows = app.rows_of(targets, states, [0.01, 0.02], robot)
    assert [r["status"] for r in rows] == ["FEASIBLE", "NOT_CONVERGED"]
    np.testing.assert_allclose(rows[0]["velocity_ratio"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(rows[0]["speed"], np.linalg.norm(states[0].velocity), rtol=1e-6)
    table = app.format_table(rows)
    assert table.count("\n") == 3 and "(0.90, 0.30, 0.25)" in table


def test_fig10_draws_the_kinematics_the_flights_and_the_tolerance(app, two_states, tmp_path):
    robot, states, targets = two_states
    radius = R.ReleaseConfig().landing_tol
    fig = app.plot_configurations(robot, states, targets, ETA, tolerance_radius=radius)
    ax3, top, side = fig.axes[:3]
    for k, s in enumerate(states):
        tools = np.asarray(robot.tool_poses(s.q)[1])  # (2, 3) by the structured kinematics
        for i, arm in enumerate(robot.arms):
            (line3,) = _lines(ax3, f"arm{k}_{i}")
            pts = np.stack(line3.get_data_3d(), -1)
            np.testing.assert_allclose(pts, np.asarray(arm.link_points(s.q[7 * i:7 * i + 7])),
                                       atol=1e-6)
            np.testing.assert_allclose(pts[0], np.asarray(arm.base_position), atol=1e-12)
            np.testing.assert_allclose(pts[-1], tools[i], atol=1e-5)  # the tool point
            (line_top,) = _lines(top, f"arm{k}_{i}")
            np.testing.assert_allclose(line_top.get_xydata(), pts[:, :2], atol=1e-12)
            (line_side,) = _lines(side, f"arm{k}_{i}")
            np.testing.assert_allclose(line_side.get_xydata(), pts[:, [0, 2]], atol=1e-12)
        # The flight against scipy's integration of Eq. 8 from the drawn release.
        (flight,) = _lines(ax3, f"flight{k}")
        path = np.stack(flight.get_data_3d(), -1)
        np.testing.assert_allclose(path[0], s.position, atol=1e-6)
        _, t_land = ref.landing(s.position, s.velocity, ETA, targets[k][2])
        t_end = app.UNLANDED_FLIGHT if t_land is None else t_land
        times = np.linspace(0.0, t_end, len(path))
        np.testing.assert_allclose(path, ref.trajectory(s.position, s.velocity, ETA, times),
                                   atol=1e-4)
        if t_land is not None:
            assert abs(path[-1, 2] - targets[k][2]) < 1e-4  # ends on the landing plane
        (ring,) = _lines(top, f"tolerance{k}")
        dist = np.linalg.norm(ring.get_xydata() - targets[k][:2], axis=-1)
        np.testing.assert_allclose(dist, radius, rtol=1e-9)
        (release,) = _lines(top, f"release{k}")
        np.testing.assert_allclose(release.get_xydata()[0], np.asarray(s.position)[:2])
        (target,) = _lines(side, f"target{k}")
        np.testing.assert_allclose(target.get_xydata()[0], targets[k][[0, 2]])
        assert flight.get_linestyle() == ("-" if s.feasible else ":")
    path = app.save_figure(fig, tmp_path / "fig10.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig11_draws_the_joint_states_and_their_limits(app, two_states, tmp_path):
    robot, states, _ = two_states
    fig = app.plot_joint_states(robot, states)
    axes = np.asarray(fig.axes[:4]).reshape(2, 2)
    for i, arm in enumerate(robot.arms):
        for row, (field, lo, hi) in enumerate((("q", arm.q_min, arm.q_max),
                                               ("dq", -arm.dq_max, arm.dq_max))):
            ax = axes[row, i]
            for k, s in enumerate(states):
                (line,) = _lines(ax, f"{field}{k}_{i}")
                np.testing.assert_allclose(line.get_ydata(),
                                           np.asarray(getattr(s, field))[7 * i:7 * i + 7])
                np.testing.assert_allclose(np.round(line.get_xdata()), np.arange(1, 8))
            limits = _lines(ax, f"limit_{field}_{i}")
            levels = np.array([ln.get_ydata()[0] for ln in limits]).reshape(7, 2)
            np.testing.assert_allclose(levels[:, 0], lo)
            np.testing.assert_allclose(levels[:, 1], hi)
    path = app.save_figure(fig, tmp_path / "fig11.png")
    assert path.stat().st_size > 0


def test_config_is_composed_from_the_library(app):
    from hydra import compose, initialize_config_module

    from jaxtoss.flight.objects import TossObject

    with initialize_config_module("jaxtoss.configs", version_base="1.3"):
        cfg = compose("release_figures", overrides=["robot.left=iiwa14", "robot.right=iiwa7",
                                                    "object=small_box"])
    robot = DualArm.from_config(cfg.robot)
    assert [a.model for a in robot.arms] == ["iiwa14", "iiwa7"]
    obj = app.toss_object(cfg.object)
    assert obj == TossObject.named("small_box")
    assert cfg.release.landing_tol == R.ReleaseConfig().landing_tol
    for duplicate in ("tolerance_radius", "mass"):  # the library owns these
        assert duplicate not in cfg
