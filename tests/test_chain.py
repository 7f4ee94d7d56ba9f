"""The numpy chain of elementary steps (models/chain.py) against the generic forward pass on
rotation columns (which torch and CasADi run) on random robots of every structure: positions
against the generic pass on numpy, Jacobians against torch autograd through it."""

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from planecal.models.kinematics import (
    forward_kinematics,
    forward_kinematics_torch,
    generic_tip,
    joint_jacobian,
    make_robot,
    tip_jacobian,
    tip_jacobian_along,
)

STRUCTURES = list(itertools.product(("dh", "mdh"), (None, 3, 6), (False, True)))


def random_robot(convention, tool_size, with_base, seed):
    """1-7 links with random lengths and angles, random joint types and Hayati betas."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 8))
    links = [
        dict(
            a=rng.normal(0, 300),
            d=rng.normal(0, 300),
            alpha=rng.uniform(-np.pi, np.pi),
            theta=rng.uniform(-np.pi, np.pi),
            beta=rng.normal(0, 0.1) if rng.random() < 0.4 else None,
        )
        for _ in range(n)
    ]
    types = ["prismatic" if rng.random() < 0.3 else "revolute" for _ in range(n)]
    limits = [[-400, 400] if t == "prismatic" else [-np.pi, np.pi] for t in types]
    tool = (
        None
        if tool_size is None
        else np.concatenate([rng.normal(0, 100, 3), rng.uniform(-1, 1, 3)])[:tool_size]
    )
    base = (
        np.concatenate([rng.normal(0, 500, 3), rng.uniform(-np.pi, np.pi, 3)])
        if with_base
        else None
    )
    return make_robot(
        "random", convention, links, tool=tool, joint_limits=limits, joint_types=types, base=base
    )


def readings(robot, m, seed):
    low, high = robot.joint_bounds
    return np.random.default_rng(seed).uniform(low, high, (m, robot.n_joints))


def generic_jacobians(robot, q):
    """dP/dp (m, 3, n_params) and dP/dq (m, 3, n) by torch autograd through the generic pass."""
    import torch

    p, qt = torch.tensor(robot.parameters), torch.tensor(q)
    jacobian = torch.autograd.functional.jacobian
    by_p = jacobian(lambda v: forward_kinematics_torch(robot, qt, v), p, vectorize=True)
    by_q = jacobian(lambda v: forward_kinematics_torch(robot, v, p).sum(0), qt, vectorize=True)
    return by_p.numpy(), by_q.numpy().transpose(1, 0, 2)


@pytest.mark.parametrize("convention, tool_size, with_base", STRUCTURES)
def test_chain_equals_generic_pass(convention, tool_size, with_base):
    for seed in range(4):
        robot = random_robot(convention, tool_size, with_base, seed)
        q = readings(robot, 9, seed)
        scale = 1e-12 * (1.0 + np.abs(robot.parameters[robot.is_length]).sum())
        tips, J = tip_jacobian(robot, q)
        components = generic_tip(
            robot, robot.parameters, q, SimpleNamespace(cos=np.cos, sin=np.sin)
        )
        generic = np.stack(np.broadcast_arrays(*components), axis=1)
        generic_J, generic_Jq = generic_jacobians(robot, q)
        np.testing.assert_allclose(tips, generic, rtol=0, atol=scale)
        np.testing.assert_allclose(J, generic_J, rtol=0, atol=scale)
        np.testing.assert_array_equal(forward_kinematics(robot, q), tips)
        joint_tips, Jq = joint_jacobian(robot, q)
        np.testing.assert_array_equal(joint_tips, tips)
        np.testing.assert_allclose(Jq, generic_Jq, rtol=0, atol=scale)


def test_chunks_single_rows_and_per_configuration_parameters_agree():
    """Batches over several passes give each configuration the same bits as alone, and one
    parameter column per configuration the same bits as the shared vector."""
    from planecal.models.chain import FAST_CHUNK

    robot = random_robot("mdh", 6, True, seed=11)
    q = readings(robot, 2 * FAST_CHUNK + 3, seed=12)
    tips, J = tip_jacobian(robot, q)
    columns = np.repeat(robot.parameters[:, None], len(q), axis=1)
    for got in (tip_jacobian(robot, q, columns), joint_jacobian(robot, q, columns)):
        np.testing.assert_array_equal(got[0], tips)
    np.testing.assert_array_equal(tip_jacobian(robot, q, columns)[1], J)
    for i in (0, FAST_CHUNK - 1, FAST_CHUNK, 2 * FAST_CHUNK + 2):
        tip_i, J_i = tip_jacobian(robot, q[i : i + 1])
        np.testing.assert_array_equal(tips[i], tip_i[0])
        np.testing.assert_array_equal(J[i], J_i[0])


@pytest.mark.parametrize(
    "convention, tool_size, with_base", [("dh", 6, True), ("mdh", 3, False), ("dh", None, False)]
)
def test_one_column_per_robot_gives_each_robot_its_own_bits(convention, tool_size, with_base):
    """Parameters as one column per robot with each configuration's ``owner`` (the steps no joint
    reading reaches run once per robot, then are spread): every configuration the same bits as
    its robot alone, across passes."""
    from planecal.models.chain import FAST_CHUNK

    rng = np.random.default_rng(5)
    robot = random_robot(convention, tool_size, with_base, seed=3)
    columns = robot.parameters[:, None] * (1 + 1e-3 * rng.normal(size=(len(robot.parameters), 4)))
    q = readings(robot, FAST_CHUNK + 7, seed=6)
    owner = rng.integers(0, 4, len(q))
    per_robot = [
        forward_kinematics(robot, q, columns, owner),
        *tip_jacobian(robot, q, columns, owner),
        *joint_jacobian(robot, q, columns, owner),
    ]
    for r in range(4):
        mine = owner == r
        alone = [
            forward_kinematics(robot, q[mine], columns[:, r]),
            *tip_jacobian(robot, q[mine], columns[:, r]),
            *joint_jacobian(robot, q[mine], columns[:, r]),
        ]
        for got, expected in zip(per_robot, alone):
            np.testing.assert_array_equal(got[mine], expected)


def test_joint_trig_by_angle_addition_is_accurate_to_rounding():
    """cos and sin of theta + q by angle addition from cos q, sin q are within 2.5 units of 2^-53
    of the exact values (cos and sin of the rounded sum theta + q are up to 256 off for readings
    in degrees taken as radians, |q| <= 400): on a full turn, two, such readings, and sums next
    to a zero of the cosine, where a swapped or sign-flipped term is off by about 1."""
    mpmath = pytest.importorskip("mpmath")
    from planecal.models.chain import Chain, Readings

    mpmath.mp.prec = 120
    rng = np.random.default_rng(21)
    for limit in (np.pi, 2 * np.pi, 400.0):
        for theta in rng.uniform(-np.pi, np.pi, 6):
            q = np.concatenate(
                [rng.uniform(-limit, limit, 40), np.pi / 2 - theta + rng.uniform(-1e-9, 1e-9, 10)]
            )
            robot = make_robot("one", "dh", [dict(a=100.0, d=0.0, alpha=0.0, theta=theta)])
            cos, sin = Chain(robot, robot.parameters).joint_trig(Readings.with_trig(q[:, None]))
            angles = [mpmath.mpf(theta) + mpmath.mpf(v) for v in q]
            tolerance = 2.5 * 2.0**-53
            np.testing.assert_allclose(
                cos[0], [float(mpmath.cos(a)) for a in angles], rtol=0, atol=tolerance
            )
            np.testing.assert_allclose(
                sin[0], [float(mpmath.sin(a)) for a in angles], rtol=0, atol=tolerance
            )


@pytest.mark.parametrize("convention, tool_size, with_base", [("dh", 6, True), ("mdh", 3, False)])
def test_carried_trig_gives_the_same_bits_through_chunks(convention, tool_size, with_base):
    """Readings carrying their trig (computed once for all rows) give every pass, chunk and
    subset the same bits as plain readings, whose trig each pass computes itself: shared and
    per-robot parameters, a non-zero theta, prismatic joints, a subset of touches."""
    from planecal.models.chain import FAST_CHUNK, Readings
    from planecal.models.data import TouchSet

    rng = np.random.default_rng(8)
    robot = random_robot(convention, tool_size, with_base, seed=9)
    assert robot.theta[~robot.is_prismatic].all() and robot.is_prismatic.any()
    q = readings(robot, FAST_CHUNK + 11, seed=10)
    columns = robot.parameters[:, None] * (1 + 1e-3 * rng.normal(size=(len(robot.parameters), 3)))
    for args in ((), (columns, rng.integers(0, 3, len(q)))):

        def passes(r, args=args):
            return [
                forward_kinematics(robot, r, *args),
                *tip_jacobian(robot, r, *args),
                *joint_jacobian(robot, r, *args),
            ]

        for plain, carried in zip(passes(q), passes(Readings.with_trig(q))):
            np.testing.assert_array_equal(plain, carried)
    touches = TouchSet(np.array(["A"] * len(q)), q)
    assert touches.readings.cos is not None
    index = rng.permutation(len(q))[: FAST_CHUNK + 3]
    part = touches.subset(index)
    assert part.readings.q is part.q
    np.testing.assert_array_equal(
        tip_jacobian(robot, part.readings)[1], tip_jacobian(robot, q[index])[1]
    )
    with pytest.raises(ValueError):
        touches.q[0, 0] = 1.0  # read-only: the trig it carries stays its own
    before = forward_kinematics(robot, touches.readings)
    q[:] += 0.5  # the caller reuses the array it gave: the set holds its own copy
    np.testing.assert_array_equal(forward_kinematics(robot, touches.readings), before)
    np.testing.assert_array_equal(touches.q + 0.5, q)


@pytest.mark.parametrize("convention, tool_size, with_base", STRUCTURES)
def test_jacobian_along_directions_is_the_contracted_jacobian(convention, tool_size, with_base):
    """The chain's Jacobian along one direction per configuration (the frame carried as its
    components along it) equals contracting the full tip Jacobian, to rounding, with the same
    tips: shared parameters, and per-robot columns across passes."""
    from planecal.models.chain import FAST_CHUNK

    rng = np.random.default_rng(31)
    for seed in range(2):
        robot = random_robot(convention, tool_size, with_base, seed)
        q = readings(robot, FAST_CHUNK + 5, seed)
        directions = rng.normal(size=(len(q), 3))
        scale = 1e-13 * (1.0 + np.abs(robot.parameters[robot.is_length]).sum())
        columns = robot.parameters[:, None] * (
            1 + 1e-3 * rng.normal(size=(len(robot.parameters), 3))
        )
        for args in ((), (columns, rng.integers(0, 3, len(q)))):
            tips, J = tip_jacobian(robot, q, *args)
            along_tips, along = tip_jacobian_along(robot, q, directions, *args)
            np.testing.assert_array_equal(along_tips, tips)
            np.testing.assert_allclose(
                along, np.einsum("mkp,mk->pm", J, directions), rtol=0, atol=scale
            )
