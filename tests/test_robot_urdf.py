"""jaxtoss.robot URDF loader and kinematics against pytorch-kinematics (the ``urdf`` extra).

Skipped only where the extra is not installed; an installed but broken torch or
pytorch-kinematics fails the import here instead of being skipped.
"""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss.resources import asset_path
from jaxtoss.robot import ARM_MODELS, load_arm_mjcf, load_arm_urdf, make_arm

if importlib.util.find_spec("torch") is None or importlib.util.find_spec(
        "pytorch_kinematics") is None:
    pytest.skip("the urdf extra (torch, pytorch-kinematics) is not installed",
                allow_module_level=True)

import pytorch_kinematics as pk  # noqa: E402
import torch  # noqa: E402

MODELS = sorted(ARM_MODELS)


def float64_chain(path, end):
    """A pytorch-kinematics serial chain in float64.

    pytorch-kinematics 0.10 converts each URDF origin's rpy to a quaternion in float32
    (``urdf._convert_transform``); we redo that conversion with its own functions in float64
    so that the reference is accurate to round-off, and keep everything else (tree, FK,
    Jacobian) as the library builds it.
    """
    from pytorch_kinematics import transforms as tf
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    text = path.read_text()
    chain = pk.build_chain_from_urdf(text)
    origins = {j.name: j.origin for j in URDF.from_xml_string(text).joints}
    stack = [chain._root]
    while stack:
        frame = stack.pop()
        stack.extend(frame.children)
        if frame.link.offset is not None:
            frame.link.offset = frame.link.offset.to("cpu", dtype=torch.float64)
        o = origins.get(frame.joint.name)
        if o is not None:
            rpy = torch.tensor(o.rpy, dtype=torch.float64)
            frame.joint.offset = tf.Transform3d(
                rot=tf.quaternion_from_euler(rpy, "sxyz"),
                pos=torch.tensor(o.xyz, dtype=torch.float64),
                dtype=torch.float64,
            )
    chain = pk.Chain(chain._root, dtype=torch.float64)
    return pk.SerialChain(chain, end, dtype=torch.float64)


@pytest.mark.parametrize("model", MODELS)
def test_urdf_loader_equals_builtin_and_mjcf(model):
    arm = load_arm_urdf(asset_path(f"{model}.urdf"))
    for other in (make_arm(model), load_arm_mjcf(asset_path(f"{model}.xml"))):
        assert arm.model == other.model
        for x, y in zip(jax.tree.leaves(arm), jax.tree.leaves(other), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_kinematics_match_pytorch_kinematics(model, x64):
    path = asset_path(f"{model}.urdf")
    arm = make_arm(model)
    lo, hi = np.asarray(arm.q_min), np.asarray(arm.q_max)
    qs = np.random.default_rng(0).uniform(lo, hi, size=(32, 7))
    kin = jax.jit(jax.vmap(lambda q: (arm.flange_pose(q), arm.flange_jacobian(q),
                                      arm.tool_pose(q), arm.tool_jacobian(q))))
    (r_f, p_f), jac_f, (r_t, p_t), jac_t = kin(jnp.asarray(qs))
    th = torch.tensor(qs, dtype=torch.float64)
    for end, r, p, jac in (("flange", r_f, p_f, jac_f), ("tool", r_t, p_t, jac_t)):
        chain = float64_chain(path, end)
        pose = chain.forward_kinematics(th).get_matrix().numpy()
        jac_ref = chain.jacobian(th).numpy()
        np.testing.assert_allclose(r, pose[:, :3, :3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(p, pose[:, :3, 3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(jac, jac_ref, rtol=0, atol=1e-9)


def test_pytorch_kinematics_own_parser_is_float32_accurate(x64):
    """The unmodified library agrees to its float32 parse (documents why we rebuild)."""
    arm = make_arm("iiwa14")
    chain = pk.build_serial_chain_from_urdf(
        asset_path("iiwa14.urdf").read_text(), "tool"
    ).to(dtype=torch.float64)
    q = np.linspace(-1, 1, 7)
    pose = chain.forward_kinematics(torch.tensor(q)).get_matrix().numpy()[0]
    np.testing.assert_allclose(arm.tool_pose(q)[1], pose[:3, 3], atol=1e-6)


# -- malformed URDFs --------------------------------------------------------------------------


def _joint(name, parent, child, kind="revolute", limit=True):
    lim = '<limit lower="-1" upper="1" velocity="1" effort="10"/>' if limit else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>{lim}</joint>'
    )


def _urdf(tmp_path, joints, name="bad.urdf"):
    links = {f"link_{i}" for i in range(9)} | {"flange", "tool", "side"}
    body = "".join(f'<link name="{n}"/>' for n in sorted(links))
    path = tmp_path / name
    path.write_text(f'<robot name="iiwa7">{body}{"".join(joints)}</robot>')
    return path


def _serial(limit_on=range(1, 8)):
    joints = [_joint(f"j{i}", f"link_{i - 1}", f"link_{i}", limit=i in limit_on)
              for i in range(1, 8)]
    return joints + [_joint("jf", "link_7", "flange", "fixed", False)]


def test_small_serial_urdf_loads(tmp_path):
    arm = load_arm_urdf(_urdf(tmp_path, _serial()))
    np.testing.assert_allclose(arm.joint_translation[:, 2], 0.1)
    np.testing.assert_allclose(arm.flange_translation, [0, 0, 0.1])
    np.testing.assert_allclose(arm.q_max, 1.0)
    assert float(arm.tool_length) == pytest.approx(0.115)  # no tool link: the default


def test_branched_urdf_raises(tmp_path):
    joints = _serial() + [_joint("extra", "link_3", "side", "fixed", False)]
    with pytest.raises(ValueError, match="not a serial chain"):
        load_arm_urdf(_urdf(tmp_path, joints))


def test_urdf_without_limits_raises(tmp_path):
    with pytest.raises(ValueError, match="lacks joint limits"):
        load_arm_urdf(_urdf(tmp_path, _serial(limit_on=range(1, 7))))
    joints = _serial()
    joints[2] = joints[2].replace('lower="-1" upper="1" ', "")
    with pytest.raises(ValueError, match="lacks joint limits"):
        load_arm_urdf(_urdf(tmp_path, joints))


def test_urdf_wrong_joint_count_raises(tmp_path):
    with pytest.raises(ValueError, match="7 revolute"):
        load_arm_urdf(_urdf(tmp_path, _serial()[1:]))


def test_urdf_missing_or_corrupt_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="gone.urdf"):
        load_arm_urdf(tmp_path / "gone.urdf")
    bad = tmp_path / "corrupt.urdf"
    bad.write_text("<robot name='x'><link name=")
    with pytest.raises(ValueError, match="corrupt.urdf"):
        load_arm_urdf(bad)
