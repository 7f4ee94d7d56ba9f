import numpy as np
import pytest

from planecal.models.kinematics import (
    casadi_fk_function,
    forward_kinematics,
    forward_kinematics_torch,
    joint_jacobian,
    make_robot,
    tip_jacobian,
)
from planecal.models.robots import builtin_robots, load_robot, save_robot
from planecal.models.transforms import pose_xyz_rpy


def robot_with_beta(convention):
    """A 6-joint arm with a Hayati beta on link 3 and a tool offset, in either convention."""
    links = [
        dict(a=10, d=300, alpha=-np.pi / 2),
        dict(a=400, d=20, alpha=0.01),
        dict(a=-25, d=5, alpha=np.pi / 2, beta=0.003, theta=0.1),
        dict(a=3, d=420, alpha=-np.pi / 2),
        dict(a=1, d=2, alpha=np.pi / 2),
        dict(a=4, d=80, alpha=0.02),
    ]
    return make_robot(f"beta-{convention}", convention, links, tool=[5.0, -3.0, 150.0])


def prismatic_robot(convention):
    """A gantry-like arm: prismatic joints 1 and 3, a base transform and a full tool frame."""
    links = [
        dict(a=15, d=200, alpha=-np.pi / 2, theta=0.2),
        dict(a=300, d=10, alpha=np.pi / 2, beta=0.002),
        dict(a=5, d=-40, alpha=-np.pi / 2, theta=0.05),
        dict(a=2, d=120, alpha=0.3),
    ]
    limits = [[0, 400], [-np.pi, np.pi], [-50, 250], [-np.pi, np.pi]]
    return make_robot(
        f"prismatic-{convention}",
        convention,
        links,
        tool=[4.0, -6.0, 90.0, 0.1, -0.2, 0.3],
        joint_limits=limits,
        joint_types=["prismatic", "revolute", "prismatic", "revolute"],
        base=[100.0, -50.0, 20.0, 0.3, -0.4, 1.1],
    )


ROBOTS = [load_robot(name) for name in builtin_robots()] + [
    robot_with_beta("dh"),
    robot_with_beta("mdh"),
    prismatic_robot("dh"),
    prismatic_robot("mdh"),
]
IDS = [r.name for r in ROBOTS]


def configurations(robot, m, seed=0):
    return np.random.default_rng(seed).uniform(-np.pi, np.pi, (m, robot.n_joints))


def reference_fk(robot, q):
    """Plain 4x4 homogeneous matrices per link, one configuration at a time."""

    def rot(axis, t):
        c, s = np.cos(t), np.sin(t)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        T = np.eye(4)
        T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
        return T

    def trans(axis, v):
        T = np.eye(4)
        T[axis, 3] = v
        return T

    out = []
    for row in q:
        T = np.eye(4) if robot.base is None else pose_xyz_rpy(robot.base)
        for i, qi in enumerate(row):
            beta = rot(1, robot.beta[i]) if robot.has_beta[i] else np.eye(4)
            theta, d = (
                (robot.theta[i], robot.d[i] + qi)
                if robot.is_prismatic[i]
                else (robot.theta[i] + qi, robot.d[i])
            )
            if robot.convention == "dh":
                T = (
                    T
                    @ rot(2, theta)
                    @ trans(2, d)
                    @ trans(0, robot.a[i])
                    @ rot(0, robot.alpha[i])
                    @ beta
                )
            else:
                T = (
                    T
                    @ rot(0, robot.alpha[i])
                    @ trans(0, robot.a[i])
                    @ beta
                    @ rot(2, theta)
                    @ trans(2, d)
                )
        tool = np.append(robot.tool[:3] if robot.tool is not None else np.zeros(3), 1.0)
        out.append((T @ tool)[:3])
    return np.array(out)


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_fk_matches_homogeneous_matrices(robot):
    q = configurations(robot, 20)
    np.testing.assert_allclose(forward_kinematics(robot, q), reference_fk(robot, q), atol=1e-9)


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_analytic_jacobian_matches_central_differences(robot):
    q = configurations(robot, 15, seed=1)
    p = robot.parameters
    tips, J = tip_jacobian(robot, q)
    np.testing.assert_allclose(tips, forward_kinematics(robot, q), atol=1e-12)
    h = 1e-6
    for j in range(len(p)):
        e = np.zeros_like(p)
        e[j] = h
        fd = (forward_kinematics(robot, q, p + e) - forward_kinematics(robot, q, p - e)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], fd, atol=1e-6, err_msg=robot.parameter_names[j])


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_some_jacobian_columns_are_those_columns_of_the_whole(robot):
    """One parameter vector or one per robot: the columns asked for, the same bits, and the tips."""
    rng = np.random.default_rng(11)
    q, n = rng.uniform(-1.0, 1.0, (50, robot.n_joints)), len(robot.parameters)
    per_robot = robot.parameters[:, None] + 1e-3 * rng.standard_normal((n, 5))
    for params, owner in ((None, None), (per_robot, np.repeat(np.arange(5), 10))):
        tips, J = tip_jacobian(robot, q, params, owner)
        for columns in ([0], [1, 5, 7], list(range(0, n, 3)), [n - 1], []):
            some_tips, some = tip_jacobian(robot, q, params, owner, columns=columns)
            assert np.array_equal(some_tips, tips) and np.array_equal(some, J[:, :, columns]), (
                columns
            )


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_joint_jacobian_matches_central_differences(robot):
    """dP/dq: a revolute reading turns like theta, a prismatic one slides like d."""
    q = configurations(robot, 6, seed=8)
    _, Jq = joint_jacobian(robot, q)
    h = 1e-6
    for j in range(robot.n_joints):
        e = np.zeros(robot.n_joints)
        e[j] = h
        fd = (forward_kinematics(robot, q + e) - forward_kinematics(robot, q - e)) / (2 * h)
        np.testing.assert_allclose(Jq[:, :, j], fd, atol=1e-6, err_msg=robot.columns[j])


def test_prismatic_parameters_and_units():
    robot = prismatic_robot("dh")
    names = robot.parameter_names
    assert names[-12:] == [
        "tool_x",
        "tool_y",
        "tool_z",
        "tool_roll",
        "tool_pitch",
        "tool_yaw",
        "base_x",
        "base_y",
        "base_z",
        "base_roll",
        "base_pitch",
        "base_yaw",
    ]
    length = dict(zip(names, robot.is_length))
    assert length["d1"] and length["base_z"] and length["tool_z"]
    assert not (length["base_yaw"] or length["tool_roll"] or length["theta1"])
    _, J = tip_jacobian(robot, configurations(robot, 3))
    np.testing.assert_array_equal(
        J[:, :, names.index("tool_roll")], 0.0
    )  # a point probe has no orientation
    with pytest.raises(ValueError, match="prismatic joint needs joint limits"):
        make_robot("p", "dh", [dict(a=0, d=0, alpha=0)], joint_types=["prismatic"])


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_numpy_torch_casadi_agree(robot):
    q = configurations(robot, 25, seed=2)
    reference = forward_kinematics(robot, q)
    np.testing.assert_allclose(forward_kinematics_torch(robot, q).numpy(), reference, atol=1e-9)
    fk = casadi_fk_function(robot)
    np.testing.assert_allclose(
        np.array(fk.map(len(q))(robot.parameters, q.T)).T, reference, atol=1e-9
    )


def test_torch_autograd_agrees_with_analytic_jacobian():
    import torch

    robot = robot_with_beta("mdh")
    q = configurations(robot, 4, seed=3)
    p = torch.tensor(robot.parameters, requires_grad=True)
    auto = torch.autograd.functional.jacobian(
        lambda v: forward_kinematics_torch(robot, q, v), p
    ).numpy()
    np.testing.assert_allclose(auto, tip_jacobian(robot, q)[1], atol=1e-9)


def test_vectorised_fk_equals_row_by_row():
    robot = load_robot("puma560-paper")
    q = configurations(robot, 7, seed=4)
    rows = np.vstack([forward_kinematics(robot, row[None]) for row in q])
    np.testing.assert_array_equal(forward_kinematics(robot, q), rows)


@pytest.mark.parametrize("robot", ROBOTS, ids=IDS)
def test_robot_file_round_trip_is_lossless(robot, tmp_path):
    save_robot(robot, tmp_path / "robot.yaml")
    loaded = load_robot(tmp_path / "robot.yaml")
    assert loaded.parameter_names == robot.parameter_names
    np.testing.assert_array_equal(loaded.parameters, robot.parameters)
    assert (loaded.convention, loaded.angle_unit, loaded.length_unit) == (
        robot.convention,
        robot.angle_unit,
        robot.length_unit,
    )
    assert loaded.joint_types == tuple(np.where(robot.is_prismatic, "prismatic", "revolute"))
    np.testing.assert_allclose(loaded.joint_bounds, robot.joint_bounds, rtol=1e-15)


def test_paper_puma_folds_the_probe_into_link_6():
    robot = load_robot("puma560-paper")
    assert len(robot.parameter_names) == 24 and robot.tool is None
    values = dict(zip(robot.parameter_names, robot.parameters))
    assert values["a6"] == 5.0 and values["d6"] == pytest.approx(56.25 + 302.34)
    assert values["a3"] == -20.32 and values["d4"] == 433.07 and values["d2"] == 149.09
    np.testing.assert_allclose(robot.alpha, [-np.pi / 2, 0, np.pi / 2, -np.pi / 2, np.pi / 2, 0])


def test_craig_and_paper_puma_are_the_same_arm():
    """The same joint readings put the probe at the same place on both PUMA models: their tips
    differ by one rigid motion of the base frame (a proper rotation, no mirror)."""
    q = configurations(load_robot("puma560-paper"), 200, seed=5)
    a, b = (forward_kinematics(load_robot(n), q) for n in ("puma560-paper", "puma560-craig"))
    a0, b0 = a - a.mean(0), b - b.mean(0)
    U, _, Vt = np.linalg.svd(b0.T @ a0)
    rotation = (U @ Vt).T
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(b0 @ rotation.T, a0, atol=1e-9)


def test_chunked_passes_equal_single_passes():
    """Large inputs run in chunks of configurations; per-configuration parameters follow them."""
    from planecal.models.kinematics import CHUNK

    robot = robot_with_beta("dh")
    q = configurations(robot, 2 * CHUNK + 5, seed=6)
    params = robot.parameters[:, None] + np.random.default_rng(7).normal(
        0, 1e-3, (len(robot.parameters), len(q))
    )
    tips, J = tip_jacobian(robot, q, params)
    np.testing.assert_array_equal(tips, forward_kinematics(robot, q, params))
    for i in (0, CHUNK - 1, CHUNK, 2 * CHUNK + 4):
        tip_i, J_i = tip_jacobian(robot, q[i : i + 1], params[:, i])
        np.testing.assert_allclose(tips[i], tip_i[0], atol=1e-12)
        np.testing.assert_allclose(J[i], J_i[0], atol=1e-12)
