"""The FR3 built with MjSpec matches the published kinematics, holds its pose, and loads from a file."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tracegen.errors import InputError
from tracegen.robots import robot_builder
from tracegen.robots.fr3 import (
    FR3_HOME_Q,
    FR3_Q_MAX,
    FR3_Q_MIN,
    FR3Builder,
    fr3_flange_pose,
    fr3_tcp_pose,
)
from tracegen.robots.mjcf import MjcfRobotBuilder, MjcfRobotNames
from tracegen.sim.config import SimConfig
from tracegen.sim.scene import new_spec


def _build(builder=None, prefix="fr3/"):
    spec = new_spec(SimConfig())
    rs = (builder or FR3Builder()).build(spec, prefix)
    model = spec.compile()
    return spec, model, mujoco.MjData(model), rs.bind(model), rs


def test_forward_kinematics_matches_the_published_dh_table():
    _, model, data, robot, rs = _build()
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, rs.flange_site)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(robot.q_min, robot.q_max)
        robot.set_q(data, q, 1.0)
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(robot.tcp_pose(data), fr3_tcp_pose(q), atol=1e-9)
        np.testing.assert_allclose(data.site_xpos[site], fr3_flange_pose(q)[:3, 3], atol=1e-9)


def test_home_pose_flange_is_where_franka_documents_it():
    # At q = 0 the FR3 flange sits at x = a4 - a5 + a7 = 0.088 m, z = 0.333 + 0.316 + 0.384 - 0.107 = 0.926 m.
    T = fr3_flange_pose(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [0.088, 0.0, 0.926], atol=1e-12)


def test_joint_limits_are_the_fr3_limits_in_radians():
    _, model, _, robot, _ = _build()
    np.testing.assert_allclose(model.jnt_range[robot.arm_joints], np.stack([FR3_Q_MIN, FR3_Q_MAX], 1))
    assert FR3_Q_MAX[3] == pytest.approx(-0.1518) and FR3_Q_MIN[5] == pytest.approx(0.5445)


def test_position_servos_hold_the_home_pose_under_gravity():
    _, model, data, robot, _ = _build()
    robot.set_q(data, np.asarray(FR3_HOME_Q), 1.0)
    for _ in range(1000):
        mujoco.mj_step(model, data)
    assert np.abs(robot.q(data) - FR3_HOME_Q).max() < 1e-3
    assert robot.gripper_width(data) == pytest.approx(0.08, abs=1e-3)


def test_user_mjcf_robot_loads_with_the_same_kinematics(tmp_path):
    spec = new_spec(SimConfig())
    rs = FR3Builder().build(spec, prefix="")
    path = tmp_path / "fr3.xml"
    path.write_text(spec.to_xml())
    names = MjcfRobotNames(
        base_body="base",
        tcp_site="tcp",
        hand_body="hand",
        finger_joints=rs.finger_joints,
        gripper_actuators=rs.gripper_actuators,
    )
    _, model, data, robot, _ = _build(MjcfRobotBuilder(path, names))
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.4])
    robot.set_q(data, q, 1.0)
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(robot.tcp_pose(data), fr3_tcp_pose(q), atol=1e-5)


def test_bad_robot_inputs_raise_one_line_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        robot_builder("fr3", str(tmp_path / "missing.xml"))
    with pytest.raises(InputError, match="unknown"):
        robot_builder("ur99")
    path = tmp_path / "fr3.xml"
    spec = new_spec(SimConfig())
    FR3Builder().build(spec, prefix="")
    path.write_text(spec.to_xml())
    with pytest.raises(InputError, match="no site named"):
        _build(MjcfRobotBuilder(path, MjcfRobotNames(tcp_site="nope")))


def test_mink_solves_ik_on_the_fr3_alone():
    mink = pytest.importorskip("mink")
    from tracegen.robots import robot_model

    alone = robot_model("fr3")
    model, rs = alone.model, alone.spec
    q_goal = np.array([0.2, -0.4, 0.1, -2.2, 0.05, 1.9, 0.6])
    target = fr3_tcp_pose(q_goal)
    config = mink.Configuration(model)
    config.update(np.concatenate([np.asarray(FR3_HOME_Q), np.zeros(model.nq - 7)]))
    task = mink.FrameTask(rs.tcp_site, "site", position_cost=1.0, orientation_cost=1.0)
    task.set_target(mink.SE3.from_matrix(target))
    for _ in range(300):
        vel = mink.solve_ik(
            config, [task], 0.05, "daqp", damping=1e-6, limits=[mink.ConfigurationLimit(model)]
        )
        config.integrate_inplace(vel, 0.05)
    reached = config.get_transform_frame_to_world(rs.tcp_site, "site").as_matrix()
    np.testing.assert_allclose(reached[:3, 3], target[:3, 3], atol=1e-3)


def test_bare_urdf_gets_servos_and_a_tcp_site(tmp_path):
    inertia = '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
    inertial = f'<inertial><mass value="1"/>{inertia}</inertial>'
    links, joints, parent = [f'<link name="base">{inertial}</link>'], [], "base"
    for i in range(1, 8):
        links.append(f'<link name="link{i}">{inertial}</link>')
        joints.append(
            f'<joint name="joint{i}" type="revolute"><parent link="{parent}"/><child link="link{i}"/>'
            f'<origin xyz="0 0 0.1" rpy="{(-1) ** i * 1.5708} 0 0"/><axis xyz="0 0 1"/>'
            '<limit lower="-2.5" upper="2.5" effort="80" velocity="2"/></joint>'
        )
        parent = f"link{i}"
    path = tmp_path / "arm.urdf"
    path.write_text('<robot name="arm">' + "".join(links + joints) + "</robot>")
    names = MjcfRobotNames(tcp_site="tcp", hand_body="link7", tcp_offset=(0.0, 0.0, 0.05))
    _, model, data, robot, rs = _build(MjcfRobotBuilder(path, names), prefix="arm/")
    assert rs.tcp_site == "arm/tcp" and model.nu == 7
    q = np.array([0.3, -0.4, 0.2, -0.5, 0.1, 0.6, 0.2])
    robot.set_q(data, q)
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert np.abs(robot.q(data) - q).max() < 0.02, "added servos hold the commanded pose"


def test_torque_actuated_models_need_and_get_replaced_servos(tmp_path):
    spec = new_spec(SimConfig())
    rs = FR3Builder().build(spec, prefix="")
    for name in rs.arm_actuators:
        spec.actuator(name).set_to_motor()
    path = tmp_path / "fr3_motors.xml"
    path.write_text(spec.to_xml())
    names = MjcfRobotNames(base_body="base", tcp_site="tcp", hand_body="hand")
    with pytest.raises(InputError, match="not a position servo"):
        _build(MjcfRobotBuilder(path, names))
    from dataclasses import replace

    _, model, data, robot, _ = _build(MjcfRobotBuilder(path, replace(names, replace_actuators=True)))
    robot.set_q(data, np.asarray(FR3_HOME_Q))
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert np.abs(robot.q(data) - FR3_HOME_Q).max() < 0.02
