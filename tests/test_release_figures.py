"""Fig. 10-11 app (experiments/release_figures.py): plotting helpers and table."""

import importlib.util
import pathlib

import numpy as np
import pytest

from jaxtoss.planning import release as R
from jaxtoss.robot import DualArm

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def app():
    spec = importlib.util.spec_from_file_location(
        "release_figures", ROOT / "experiments" / "release_figures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_figures_and_table_for_two_states(app, tmp_path):
    robot = DualArm.default()
    q = np.asarray(R.default_start(robot), float)
    dq = 0.5 * robot.dq_max * np.sign(np.sin(np.arange(14.0)))
    _, pos = robot.object_pose(q)
    vel = np.asarray(robot.object_jacobian(q))[:3] @ dq
    check = R.check_release(q, dq, np.array([0.8, 0.0, 0.25]), 0.0224)
    states = [R.ReleaseState(q, dq, np.asarray(pos), vel, np.eye(3), np.zeros(3), np.bool_(ok),
                             np.float32(err), np.int32(it), np.int32(st), check)
              for ok, err, it, st in ((True, 0.01, 7, R.ReleaseStatus.FEASIBLE),
                                      (False, 0.2, 60, R.ReleaseStatus.NOT_CONVERGED))]
    targets = np.array([[0.8, 0.0, 0.25], [0.9, 0.3, 0.25]])
    rows = app.rows_of(targets, states, [0.01, 0.02], robot)
    assert [r["status"] for r in rows] == ["FEASIBLE", "NOT_CONVERGED"]
    np.testing.assert_allclose(rows[0]["velocity_ratio"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(rows[0]["speed"], np.linalg.norm(vel), rtol=1e-6)
    table = app.format_table(rows)
    assert table.count("\n") == 3 and "(0.90, 0.30, 0.25)" in table
    paths = [tmp_path / "fig10.png", tmp_path / "fig11.png"]
    app.plot_configurations(robot, states, targets, 0.0224, paths[0])
    app.plot_joint_states(robot, states, paths[1])
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000
