"""Position-level grasp closure (jaxtoss.robot.closure): the pads' pose error, its Jacobian,
the projection onto the grasp and grasp IK, checked against finite differences and forward
kinematics."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss.robot import GRASP_ROTATIONS, DualArm, box_grasp_poses
from jaxtoss.robot import closure as C

ROBOT = DualArm.default()
WIDTH = 0.26


def _angle(r):
    """Rotation angle (degrees) of r, accurate near zero (not arccos of the trace)."""
    r = np.asarray(r, float)
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.degrees(np.arctan2(np.linalg.norm(w), 0.5 * (np.trace(r) - 1.0)))


def test_default_start_holds_the_box_exactly():
    q = C.default_start()
    rot, pos = (np.asarray(a, float) for a in ROBOT.tool_poses(q))
    assert abs(np.linalg.norm(pos[1] - pos[0]) - WIDTH) < 1e-5
    rel = GRASP_ROTATIONS[0].T @ GRASP_ROTATIONS[1]
    assert _angle(rel.T @ rot[0].T @ rot[1]) < 1e-3  # degrees
    r_des, p_des = box_grasp_poses(np.eye(3), np.array(C.DEFAULT_HOLD_POSITION), np.full(3, WIDTH))
    np.testing.assert_allclose(pos, p_des, atol=2e-5)
    np.testing.assert_allclose(rot, r_des, atol=1e-4)


def test_default_start_follows_the_box_size():
    q = C.default_start(box_size=(0.2, 0.18, 0.2))
    _, pos = ROBOT.tool_poses(q)
    assert abs(float(np.linalg.norm(pos[1] - pos[0])) - 0.18) < 1e-5


def test_relative_jacobian_is_the_rate_of_the_grasp_error(x64):
    q0 = jnp.asarray(C.default_start(), jnp.float64)
    rng = np.random.default_rng(3)
    dq = jnp.asarray(rng.standard_normal(14))

    def err(q):
        t = ROBOT.tool_kinematics(q)
        return C.grasp_error(t.rotation, t.position, WIDTH)

    h = 1e-6
    fd = (err(q0 + h * dq) - err(q0 - h * dq)) / (2 * h)
    jac = C.relative_jacobian(ROBOT.tool_kinematics(q0), WIDTH)
    np.testing.assert_allclose(jac @ dq, fd, atol=1e-7)
    # Off the manifold the position rows stay exact (the rotation rows are first order).
    q1 = q0 + 0.05 * jnp.asarray(rng.standard_normal(14))
    fd1 = (err(q1 + h * dq) - err(q1 - h * dq)) / (2 * h)
    jac1 = C.relative_jacobian(ROBOT.tool_kinematics(q1), WIDTH)
    np.testing.assert_allclose((jac1 @ dq)[:3], fd1[:3], atol=1e-7)


def test_relative_jacobian_null_space_is_rigid_motion(x64):
    """On the manifold null(J_rel) = null(J_c): the paper's Eq. 4 constraint."""
    q = jnp.asarray(C.default_start(), jnp.float64)
    gk = ROBOT.grasp_kinematics(q)
    jac = C.relative_jacobian(gk.tools, WIDTH)
    null = np.linalg.svd(np.asarray(jac))[2][6:].T
    assert np.max(np.abs(np.asarray(gk.jac_c) @ null)) < 1e-9
    assert np.linalg.matrix_rank(np.asarray(jac), tol=1e-8) == 6


@pytest.mark.parametrize("orientation", [False, True])
def test_projection_closes_a_drifted_grasp(orientation):
    q0 = np.asarray(C.default_start(), float)
    rng = np.random.default_rng(5)
    q = q0 + 0.08 * rng.standard_normal(14)  # centimetres of drift, degrees of twist
    r_des = np.eye(3, dtype=np.float32) if orientation else None
    qp = np.asarray(C.project_to_grasp(ROBOT, jnp.asarray(q, jnp.float32), WIDTH, r_des,
                                       iterations=3))
    m = C.grasp_measures(ROBOT.tool_kinematics(qp), WIDTH, np.eye(3, dtype=np.float32))
    before = C.grasp_measures(ROBOT.tool_kinematics(q), WIDTH, np.eye(3, dtype=np.float32))
    assert abs(float(before.pad_distance_error)) > 5e-3  # the perturbation did open it
    assert abs(float(m.pad_distance_error)) < 2e-5
    assert float(m.pad_offset_error) < 2e-5 and float(m.pad_rotation_error) < 1e-4
    if orientation:
        assert float(m.orientation_error) < 1e-4
    # Least joint motion: the projection moves q far less than the perturbation did.
    assert np.linalg.norm(qp - q) < np.linalg.norm(q - q0)


def test_grasp_measures_against_forward_kinematics():
    from scipy.spatial.transform import Rotation

    r_box = Rotation.from_euler("xyz", [0.02, -0.03, 0.1]).as_matrix().astype(np.float32)
    q, res = C.grasp_configuration(ROBOT, jnp.array([0.5, 0.05, 0.4]), r_box,
                                   box_size=(0.26, 0.27, 0.26))
    assert float(res) < C.GRASP_IK_TOL
    m = C.grasp_measures(ROBOT.tool_kinematics(q), WIDTH, np.eye(3, dtype=np.float32))
    np.testing.assert_allclose(float(m.pad_distance_error), 0.01, atol=2e-5)
    assert float(m.pad_rotation_error) < 1e-4
    np.testing.assert_allclose(float(m.orientation_error), np.radians(_angle(r_box)),
                               atol=1e-4)
    np.testing.assert_allclose(m.position, [0.5, 0.05, 0.4], atol=2e-5)
    np.testing.assert_allclose(m.rotation, r_box, atol=1e-4)


def test_tool_pose_ik_reports_unreachable_poses():
    r_des, p_des = box_grasp_poses(np.eye(3), np.array([2.5, 0.0, 0.3]), np.full(3, WIDTH))
    _, res = C.tool_pose_ik(ROBOT, r_des, p_des)
    assert float(res) > 0.5
    with pytest.raises(RuntimeError, match="grasp IK"):
        C.default_start(box_size=(0.26, 2.0, 0.26))
