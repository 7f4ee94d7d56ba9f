"""The numpy fast path of the chain (models/chain.py) against the generic component-list pass
(which one parameter vector per configuration selects) on random robots of every structure."""

import itertools

import numpy as np
import pytest

from planecal.models.kinematics import forward_kinematics, joint_jacobian, make_robot, tip_jacobian

STRUCTURES = list(itertools.product(("dh", "mdh"), (None, 3, 6), (False, True)))


def random_robot(convention, tool_size, with_base, seed):
    """1-7 links with random lengths and angles, random joint types and Hayati betas."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 8))
    links = [dict(a=rng.normal(0, 300), d=rng.normal(0, 300), alpha=rng.uniform(-np.pi, np.pi),
                  theta=rng.uniform(-np.pi, np.pi), beta=rng.normal(0, 0.1) if rng.random() < 0.4 else None)
             for _ in range(n)]
    types = ["prismatic" if rng.random() < 0.3 else "revolute" for _ in range(n)]
    limits = [[-400, 400] if t == "prismatic" else [-np.pi, np.pi] for t in types]
    tool = None if tool_size is None else np.concatenate([rng.normal(0, 100, 3), rng.uniform(-1, 1, 3)])[:tool_size]
    base = np.concatenate([rng.normal(0, 500, 3), rng.uniform(-np.pi, np.pi, 3)]) if with_base else None
    return make_robot("random", convention, links, tool=tool, joint_limits=limits, joint_types=types, base=base)


def readings(robot, m, seed):
    low, high = robot.joint_bounds
    return np.random.default_rng(seed).uniform(low, high, (m, robot.n_joints))


@pytest.mark.parametrize("convention, tool_size, with_base", STRUCTURES)
def test_fast_path_equals_generic_pass(convention, tool_size, with_base):
    for seed in range(4):
        robot = random_robot(convention, tool_size, with_base, seed)
        q = readings(robot, 9, seed)
        per_configuration = np.repeat(robot.parameters[:, None], len(q), axis=1)  # the generic pass
        scale = 1e-12 * max(1.0, robot.reach + np.abs(robot.parameters[robot.base_index():][:3]).sum())
        tips, J = tip_jacobian(robot, q)
        generic_tips, generic_J = tip_jacobian(robot, q, per_configuration)
        np.testing.assert_allclose(tips, generic_tips, rtol=0, atol=scale)
        np.testing.assert_allclose(J, generic_J, rtol=0, atol=scale)
        np.testing.assert_array_equal(forward_kinematics(robot, q), tips)
        joint_tips, Jq = joint_jacobian(robot, q)
        generic_joint_tips, generic_Jq = joint_jacobian(robot, q, per_configuration)
        np.testing.assert_array_equal(joint_tips, tips)
        np.testing.assert_allclose(Jq, generic_Jq, rtol=0, atol=scale)


def test_fast_path_chunks_and_single_rows_agree():
    """Batches over several chunks give each configuration the same tip bits as alone."""
    from planecal.models.chain import FAST_CHUNK

    robot = random_robot("mdh", 6, True, seed=11)
    q = readings(robot, 2 * FAST_CHUNK + 3, seed=12)
    tips, J = tip_jacobian(robot, q)
    for i in (0, FAST_CHUNK - 1, FAST_CHUNK, 2 * FAST_CHUNK + 2):
        tip_i, J_i = tip_jacobian(robot, q[i:i + 1])
        np.testing.assert_array_equal(tips[i], tip_i[0])
        np.testing.assert_allclose(J[i], J_i[0], rtol=0, atol=1e-12 * robot.reach)
