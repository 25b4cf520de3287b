"""jaxtoss.robot: kinematics against MuJoCo's C engine and autodiff, the grasp constraints
(Eq. 3-5), loaders, the scene, and bad input."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.linalg

from jaxtoss.resources import asset_path
from jaxtoss.robot import (
    ARM_MODELS,
    DualArm,
    box_grasp_poses,
    grasp_matrix,
    load_arm_mjcf,
    load_scene,
    make_arm,
    object_pose_from_tools,
)

MODELS = sorted(ARM_MODELS)


def random_q(rng, arm, n):
    lo, hi = np.asarray(arm.q_min), np.asarray(arm.q_max)
    return rng.uniform(lo, hi, size=(n, lo.size))


def assert_arms_equal(a, b, atol=1e-12):
    assert a.model == b.model
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol)


def mj_site(m, d, name):
    """Pose and (6, nv) Jacobian [linear; angular] of a site, from MuJoCo's C functions."""
    s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, jacr, d.site_xpos[s], m.site_bodyid[s])
    return d.site_xmat[s].reshape(3, 3).copy(), d.site_xpos[s].copy(), np.vstack([jacp, jacr])


# -- one arm against MuJoCo -------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_arm_matches_mujoco(model, x64):
    m = mujoco.MjModel.from_xml_path(str(asset_path(f"{model}.xml")))
    d = mujoco.MjData(m)
    arm = make_arm(model)
    kin = jax.jit(lambda q: (arm.flange_pose(q), arm.flange_jacobian(q), arm.tool_pose(q),
                             arm.tool_jacobian(q)))
    for q in random_q(np.random.default_rng(0), arm, 20):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        (r_f, p_f), jac_f, (r_t, p_t), jac_t = kin(jnp.asarray(q))
        assert p_f.dtype == jnp.float64
        for (r, p, jac), site in (((r_f, p_f, jac_f), "flange"), ((r_t, p_t, jac_t), "tool")):
            r_mj, p_mj, jac_mj = mj_site(m, d, site)
            np.testing.assert_allclose(r, r_mj, rtol=0, atol=1e-9)
            np.testing.assert_allclose(p, p_mj, rtol=0, atol=1e-9)
            np.testing.assert_allclose(jac, jac_mj, rtol=0, atol=1e-9)


def test_dual_arm_matches_mujoco_scene(x64):
    """Both arms placed in the scene (bases at +-0.51): world-frame tools and J_e."""
    m = mujoco.MjModel.from_xml_path(str(asset_path("dual_arm_scene.xml")))
    d = mujoco.MjData(m)
    robot = DualArm.default()
    kin = jax.jit(lambda q: (robot.tool_kinematics(q), robot.end_effector_jacobian(q)))
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = np.concatenate([random_q(rng, a, 1)[0] for a in robot.arms])
        d.qpos[:] = m.qpos0
        d.qpos[:14] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        tools, jac_e = kin(jnp.asarray(q))
        for i, side in enumerate(("left", "right")):
            r_mj, p_mj, jac_mj = mj_site(m, d, f"{side}/tool")
            np.testing.assert_allclose(tools.rotation[i], r_mj, atol=1e-9)
            np.testing.assert_allclose(tools.position[i], p_mj, atol=1e-9)
            np.testing.assert_allclose(jac_e[6 * i : 6 * i + 6], jac_mj[:, :14], atol=1e-9)


# -- autodiff, dtype, jit/vmap ----------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_jacobian_matches_autodiff(model, x64):
    arm = make_arm(model, base_position=(0.1, -0.2, 0.3),
                   base_rotation=scipy.spatial.transform.Rotation.from_euler(
                       "zyx", [0.3, -0.2, 0.5]).as_matrix())
    for fn_pose, fn_jac in ((arm.flange_pose, arm.flange_jacobian),
                            (arm.tool_pose, arm.tool_jacobian)):
        for q in random_q(np.random.default_rng(2), arm, 5):
            q = jnp.asarray(q)
            dp = jax.jacfwd(lambda x, f=fn_pose: f(x)[1])(q)  # (3, 7)
            dr = jax.jacfwd(lambda x, f=fn_pose: f(x)[0])(q)  # (3, 3, 7)
            r = fn_pose(q)[0]
            omega = jnp.einsum("ijk,lj->kil", dr, r)  # dR/dq_k R^T = skew(w_k)
            w = jnp.stack([omega[:, 2, 1], omega[:, 0, 2], omega[:, 1, 0]], axis=0)
            jac = fn_jac(q)
            np.testing.assert_allclose(jac[:3], dp, atol=1e-12)
            np.testing.assert_allclose(jac[3:], w, atol=1e-12)
            np.testing.assert_allclose(omega + jnp.swapaxes(omega, 1, 2), 0, atol=1e-12)


def test_dtype_follows_input():
    arm = make_arm("iiwa14")
    r, p = arm.tool_pose(np.zeros(7, np.float32))
    assert r.dtype == p.dtype == jnp.float32
    # float64 numpy input: the default float (float32, or float64 under --x64)
    assert arm.tool_jacobian(np.zeros(7)).dtype == jnp.result_type(float)
    with jax.enable_x64(True):
        assert arm.tool_jacobian(np.zeros(7)).dtype == jnp.float64
        assert arm.tool_jacobian(jnp.zeros(7, jnp.float32)).dtype == jnp.float32
        assert DualArm.default().contact_jacobian(np.zeros(14)).dtype == jnp.float64
    # float32 stays close to float64
    q = random_q(np.random.default_rng(3), arm, 1)[0]
    r32, p32 = arm.tool_pose(q.astype(np.float32))
    with jax.enable_x64(True):
        r64, p64 = arm.tool_pose(q)
    np.testing.assert_allclose(p32, p64, atol=1e-5)
    np.testing.assert_allclose(r32, r64, atol=1e-5)


def test_jit_vmap_agree_with_eager_and_no_recompile():
    robot = DualArm.default()
    rng = np.random.default_rng(4)
    qs = np.concatenate([random_q(rng, a, 8) for a in robot.arms], axis=1).astype(np.float32)
    traces = []

    def f(robot, q):
        traces.append(1)
        g = robot.grasp_kinematics(q)
        return g.tools.position, g.jac_o, g.jac_c

    jitted = jax.jit(f)
    batched = jax.jit(jax.vmap(f, in_axes=(None, 0)))(robot, qs)
    for i, q in enumerate(qs[:3]):
        eager = f(robot, q)
        for a, b, c in zip(eager, jitted(robot, q), (x[i] for x in batched)):
            np.testing.assert_allclose(a, b, atol=1e-5)
            np.testing.assert_allclose(a, c, atol=1e-5)
    n = len(traces)
    jitted(robot, qs[0] + 0.1)
    assert len(traces) == n  # the second call with a new q does not retrace


# -- grasp (Eq. 3-5) --------------------------------------------------------------------------


def grasp_q(robot):
    """A q that holds the 0.26 m box at (0.5, 0, 0.35): damped least squares from a guess."""
    r_goal, p_goal = box_grasp_poses(np.eye(3), np.array([0.5, 0.0, 0.35]), np.full(3, 0.26))
    step = jax.jit(lambda q: _ik_step(robot, q, r_goal, p_goal))
    q = jnp.array([-0.6, 0.9, 0.0, -1.4, 0.0, 0.6, 0.0] * 2)
    q = q.at[7].set(0.6)
    for _ in range(200):
        q = step(q)
    r, p = robot.tool_poses(q)
    np.testing.assert_allclose(p, p_goal, atol=1e-8)
    np.testing.assert_allclose(r, r_goal, atol=1e-8)
    return q


def _ik_step(robot, q, r_goal, p_goal):
    tools = robot.tool_kinematics(q)
    err = []
    for i in range(2):
        rot_err = r_goal[i] @ tools.rotation[i].T
        w = 0.5 * jnp.array([rot_err[2, 1] - rot_err[1, 2], rot_err[0, 2] - rot_err[2, 0],
                             rot_err[1, 0] - rot_err[0, 1]])
        err.append(jnp.concatenate([p_goal[i] - tools.position[i], w]))
    dq = [jnp.linalg.solve(j @ j.T + 1e-6 * jnp.eye(6), e) @ j
          for j, e in zip(tools.jacobian, err)]
    return q + jnp.concatenate(dq)


def test_grasp_matrix_maps_contact_wrenches():
    rng = np.random.default_rng(5)
    p = rng.normal(size=(2, 3))
    p_o = rng.normal(size=3)
    f = rng.normal(size=(2, 6))
    g = np.asarray(grasp_matrix(jnp.asarray(p), jnp.asarray(p_o)))
    force = f[0, :3] + f[1, :3]
    torque = sum(f[i, 3:] + np.cross(p[i] - p_o, f[i, :3]) for i in range(2))
    np.testing.assert_allclose(g @ f.ravel(), np.concatenate([force, torque]), atol=1e-5)


def test_object_jacobian_gives_object_twist(x64):
    robot = DualArm.default()
    q = grasp_q(robot)
    g = robot.grasp_kinematics(q)
    twist = np.array([0.3, -0.2, 0.5, 0.4, -0.7, 0.2])
    # each arm tracks the rigid motion of the object with its own (6, 7) Jacobian
    tool_twists = np.asarray(g.grasp).T @ twist
    dq = np.concatenate(
        [np.linalg.pinv(np.asarray(g.tools.jacobian[i])) @ tool_twists[6 * i : 6 * i + 6]
         for i in range(2)]
    )
    np.testing.assert_allclose(g.jac_o @ dq, twist, atol=1e-10)
    np.testing.assert_allclose(g.jac_c @ dq, 0, atol=1e-10)
    # independent check: central finite differences of the object frame along dq
    h = 1e-6
    (r1, p1), (r0, p0) = robot.object_pose(q + h * dq), robot.object_pose(q - h * dq)
    np.testing.assert_allclose((p1 - p0) / (2 * h), twist[:3], atol=1e-7)
    w = (r1 - r0) / (2 * h) @ g.object_rotation.T
    np.testing.assert_allclose([w[2, 1], w[0, 2], w[1, 0]], twist[3:], atol=1e-7)
    # a motion that squeezes the box violates the constraint
    squeeze = np.zeros(12)
    squeeze[1], squeeze[7] = -0.1, 0.1
    dq_bad = np.concatenate(
        [np.linalg.pinv(np.asarray(g.tools.jacobian[i])) @ squeeze[6 * i : 6 * i + 6]
         for i in range(2)]
    )
    assert np.linalg.norm(g.jac_c @ dq_bad) > 0.05


def test_null_space_motion_keeps_tools_rigid(x64):
    """Integrate dq = N N^T u (N: null space of J_c) with RK4: relative tool pose is fixed."""
    robot = DualArm.default()
    q = np.asarray(grasp_q(robot))
    jac_c = jax.jit(robot.contact_jacobian)
    # a joint velocity that moves the held object, plus a random part
    g = robot.grasp_kinematics(q)
    u = np.linalg.pinv(np.asarray(g.jac_o)) @ np.array([0.2, -0.15, 0.15, 0.3, -0.2, 0.2])
    u += 0.3 * np.random.default_rng(6).normal(size=14)

    def rate(q):
        n = scipy.linalg.null_space(np.asarray(jac_c(q)), rcond=1e-9)
        assert n.shape[1] == 8  # 14 joints - 6 constrained directions
        return n @ (n.T @ u)

    def relative(q):
        r, p = robot.tool_poses(q)
        return np.asarray(r[0].T @ r[1]), np.asarray(r[0].T @ (p[1] - p[0]))

    rel0, (r_start, p_start) = relative(q), robot.object_pose(q)
    dt = 0.005
    for _ in range(200):  # 1 s
        k1 = rate(q)
        k2 = rate(q + dt / 2 * k1)
        k3 = rate(q + dt / 2 * k2)
        k4 = rate(q + dt * k3)
        q = q + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rel1, (r_end, p_end) = relative(q), robot.object_pose(q)
    np.testing.assert_allclose(rel1[0], rel0[0], atol=1e-9)
    np.testing.assert_allclose(rel1[1], rel0[1], atol=1e-9)
    assert np.linalg.norm(p_end - p_start) > 0.05  # the pair did move
    assert np.linalg.norm(r_end - r_start) > 0.05


def test_box_grasp_poses_round_trip():
    rot = scipy.spatial.transform.Rotation.from_euler("xyz", [0.2, -0.4, 1.0]).as_matrix()
    centre, size = np.array([0.5, 0.1, 0.3]), np.array([0.2, 0.3, 0.2])
    r, p = box_grasp_poses(jnp.asarray(rot), jnp.asarray(centre), jnp.asarray(size))
    np.testing.assert_allclose(np.linalg.norm(p[0] - p[1]), 0.3, atol=1e-6)
    # each pad's z axis points into the box, towards the other pad
    np.testing.assert_allclose(r[0][:, 2], (p[1] - p[0]) / 0.3, atol=1e-6)
    np.testing.assert_allclose(r[1][:, 2], (p[0] - p[1]) / 0.3, atol=1e-6)
    np.testing.assert_allclose(p[0], centre + rot[:, 1] * 0.15, atol=1e-6)  # left on +y
    r_o, p_o = object_pose_from_tools(r, p)
    np.testing.assert_allclose(r_o, rot, atol=1e-6)
    np.testing.assert_allclose(p_o, centre, atol=1e-6)


# -- loaders, config, scene -------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_mjcf_loader_equals_builtin(model):
    assert_arms_equal(load_arm_mjcf(asset_path(f"{model}.xml")), make_arm(model))


def test_scene_arms_equal_default_and_config_swaps():
    assert_arms_equal(DualArm.from_mjcf().left, DualArm.default().left)
    assert_arms_equal(DualArm.from_mjcf().right, DualArm.default().right)
    swapped = DualArm.from_mjcf(load_scene("iiwa14", "iiwa7"))
    cfg = {"left": "iiwa14", "right": "iiwa7"}
    for a, b in zip(swapped.arms, DualArm.from_config(cfg).arms):
        assert_arms_equal(a, b)
    assert swapped.left.model == "iiwa14"
    np.testing.assert_allclose(swapped.left.base_position, [0, 0.51, 0])


def test_robot_config_is_the_one_source_of_the_layout():
    import dataclasses

    from omegaconf import OmegaConf

    from jaxtoss import config
    from jaxtoss.robot import DEFAULT_BASE_POSITIONS, DEFAULT_TOOL_LENGTH, RobotConfig

    cfg = RobotConfig()
    assert hash(cfg) and [f.name for f in dataclasses.fields(cfg)] == [
        "left", "right", "base_positions", "tool_length"]  # the keys of the Hydra group
    for a, b in zip(DualArm.from_config(cfg).arms, DualArm.default().arms, strict=True):
        assert_arms_equal(a, b)
    assert cfg.base_positions == DEFAULT_BASE_POSITIONS and cfg.tool_length == DEFAULT_TOOL_LENGTH
    # A Hydra node of the structured config (lists, not tuples), with an override merged in.
    node = OmegaConf.merge(OmegaConf.structured(config.schema(RobotConfig)),
                           OmegaConf.from_dotlist(["base_positions=[[0,0.6,0],[0,-0.6,0]]",
                                                  "tool_length=0.2"]))
    robot = DualArm.from_config(node)
    np.testing.assert_allclose(robot.left.base_position, [0, 0.6, 0])
    np.testing.assert_allclose([float(a.tool_length) for a in robot.arms], [0.2, 0.2])
    built = config.build(RobotConfig, node, where="robot")
    assert built.base_positions == ((0.0, 0.6, 0.0), (0.0, -0.6, 0.0))
    for bad, name in (({"left": "ur5"}, "left"), ({"base_positions": [[0, 0, 0]]},
                                                    "base_positions"),
                      ({"tool_length": -1.0}, "tool_length"), ({"arm": "iiwa7"}, "arm")):
        with pytest.raises(ValueError, match=name):
            DualArm.from_config(bad)


def test_scene_layout_and_mjx():
    from mujoco import mjx

    m = load_scene()
    mjx.put_model(m)  # MJX accepts every geom pair and option of the scene
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site("target").xpos, [0.75, 2.0, 0.25])
    np.testing.assert_allclose(d.body("box").xpos, [0.42, 0.0, 0.23])
    d.ctrl[:] = 0
    d.ctrl[m.actuator("belt").id] = -0.3
    for _ in range(250):  # 0.5 s: box stays on the pallet, the tray runs at belt speed
        mujoco.mj_step(m, d)
    assert abs(d.body("box").xpos[2] - 0.23) < 2e-3
    np.testing.assert_allclose(d.qvel[m.joint("tray_slide").dofadr[0]], -0.3, atol=1e-3)


def test_scene_box_size():
    m = load_scene(box_size=(0.16, 0.18, 0.2), box_mass=1.0)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    np.testing.assert_allclose(d.qpos[14:17], [0.42, 0.0, 0.2])
    np.testing.assert_allclose(m.geom("box").size, [0.08, 0.09, 0.1])
    np.testing.assert_allclose(m.body("box").mass, 1.0)


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "q", [np.zeros(6), np.zeros((2, 7)), np.array([0, 0, np.nan, 0, 0, 0, 0]), "abc"]
)
def test_arm_bad_q_raises(q):
    arm = make_arm("iiwa7")
    for fn in (arm.flange_pose, arm.flange_jacobian, arm.tool_pose, arm.tool_jacobian):
        with pytest.raises(ValueError, match="q"):
            fn(q)


@pytest.mark.parametrize("q", [np.zeros(7), np.zeros((3, 14)), np.full(14, np.inf)])
def test_dual_arm_bad_q_raises(q):
    robot = DualArm.default()
    for fn in (robot.tool_poses, robot.object_jacobian, robot.contact_jacobian):
        with pytest.raises(ValueError, match="q"):
            fn(q)
    if np.shape(q) != (14,):
        with pytest.raises(ValueError, match="q"):
            jax.jit(robot.tool_poses)(q)  # shapes are checked at trace time too


def test_bad_construction_raises():
    with pytest.raises(ValueError, match="model"):
        make_arm("iiwa9")
    with pytest.raises(ValueError, match="base_position"):
        make_arm("iiwa7", base_position=(0, 0))
    with pytest.raises(ValueError, match="base_positions"):
        DualArm.default(base_positions=[[0, 0, 0]])
    with pytest.raises(ValueError, match="left"):
        load_scene("ur5")


def test_mjcf_missing_or_corrupt_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.xml"):
        load_arm_mjcf(tmp_path / "nothere.xml")
    bad = tmp_path / "corrupt.xml"
    bad.write_text("<mujoco><worldbody><body name='a'>")
    with pytest.raises(ValueError, match="corrupt.xml"):
        load_arm_mjcf(bad)
    with pytest.raises(ValueError, match="corrupt.xml"):
        DualArm.from_mjcf(bad)
    arm_text = asset_path("iiwa7.xml").read_text()
    no_vel = tmp_path / "novel.xml"
    no_vel.write_text(arm_text.replace('name="dq_max"', 'name="other"'))
    with pytest.raises(ValueError, match="velocity limits"):
        load_arm_mjcf(no_vel)
    tilted = tmp_path / "tilted.xml"
    tilted.write_text(arm_text.replace('<joint axis="0 0 1"', '<joint axis="0 1 0"'))
    with pytest.raises(ValueError, match="axis must be z"):
        load_arm_mjcf(tilted)
    with pytest.raises(FileNotFoundError, match="iiwa99.xml"):
        asset_path("iiwa99.xml")


def test_link_points_follow_the_kinematics():
    robot = DualArm.default()
    q = np.random.default_rng(5).uniform(-1.0, 1.0, 14)
    _, tools = robot.tool_poses(q)
    for i, arm in enumerate(robot.arms):
        qi = q[7 * i:7 * i + 7]
        pts = np.asarray(arm.link_points(qi))
        assert pts.shape == (10, 3)
        np.testing.assert_allclose(pts[0], arm.base_position, atol=1e-6)
        np.testing.assert_allclose(pts[-1], tools[i], atol=1e-5)  # the pad point
        _, p_f = arm.flange_pose(qi)  # base frame; the bases face +x
        np.testing.assert_allclose(pts[-2], np.asarray(arm.base_position) + p_f, atol=1e-5)
        # Joints 1 and 2 sit on the base's z axis whatever q is (setup.md joint origins).
        z2 = float(np.sum(np.asarray(arm.joint_translation)[:2, 2]))
        np.testing.assert_allclose(pts[2], np.asarray(arm.base_position) + [0, 0, z2], atol=1e-6)
