"""Peers of planecal's FK and identification Jacobian for bench_kinematics.py, each written from
the robot's elementary transforms independently of models/kinematics.py: a numpy and a torch loop
over 4x4 homogeneous matrices (np.matmul / torch.matmul over the batch), the same 4x4 chain and
planecal's own generic component pass each fused by ``jax.jit`` (the Jacobian by ``jax.jacfwd``),
and pinocchio's forwardKinematics per configuration.

A step is ``(kind, axis, parameter index or None, joint index or None)``: "rot" rotates about
the frame's axis by p[index] (+ q[joint]), "move" translates along it.  The Jacobian column of a
rotation is its world axis x (tip - its origin), of a translation the world axis.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from planecal.models.kinematics import BASE_NAMES, TOOL_NAMES, Robot

PLANES = ((1, 2), (2, 0), (0, 1))


def elementary_steps(robot: Robot) -> list[tuple[str, int, int | None, int | None]]:
    """The chain as elementary steps, base first (x, y, z, then yaw, pitch, roll) to the tool."""
    names = robot.parameter_names
    steps = []
    if robot.base is not None:
        b = [names.index(n) for n in BASE_NAMES]
        steps += [
            ("move", 0, b[0], None),
            ("move", 1, b[1], None),
            ("move", 2, b[2], None),
            ("rot", 2, b[5], None),
            ("rot", 1, b[4], None),
            ("rot", 0, b[3], None),
        ]
    for i, row in enumerate(robot.layout()):
        slide = bool(robot.is_prismatic[i])
        joint = [
            ("rot", 2, row["theta"], None if slide else i),
            ("move", 2, row["d"], i if slide else None),
        ]
        rest = [("move", 0, row["a"], None), ("rot", 0, row["alpha"], None)]
        beta = [] if row["beta"] is None else [("rot", 1, row["beta"], None)]
        steps += joint + rest + beta if robot.convention == "dh" else rest[::-1] + beta + joint
    if robot.tool is not None:
        steps += [("move", k, names.index(TOOL_NAMES[k]), None) for k in range(3)]
    return steps


def _elementary(xp, kind, axis, value, m):
    """(m, 4, 4) rotations or translations by ``value`` (m,) in the array module ``xp``."""
    T = xp.zeros((m, 4, 4), dtype=value.dtype)
    idx = xp.arange(4)
    T[:, idx, idx] = 1.0
    if kind == "move":
        T[:, axis, 3] = value
    else:
        i, j = PLANES[axis]
        c, s = xp.cos(value), xp.sin(value)
        T[:, i, i], T[:, i, j], T[:, j, i], T[:, j, j] = c, -s, s, c
    return T


def matrix_chain(xp, steps, p, q, jacobian: bool):
    """Tips (m, 3) and, if ``jacobian``, dP/dp (m, 3, P) by a loop of batched 4x4 products; each
    run of constant steps between two joints is folded into one 4x4 matrix first."""
    m, params = q.shape[0], np.asarray(p, dtype=float)
    T, pending, records = xp.asarray(np.eye(4))[None], [], []

    def flush(T):
        P = np.eye(4)
        for kind, axis, k, _ in pending:
            if jacobian:
                Pt = xp.asarray(P)
                records.append(
                    (kind, k, T[:, :3, :3] @ Pt[:3, axis], T[:, :3, :3] @ Pt[:3, 3] + T[:, :3, 3])
                )
            P = P @ _elementary(np, kind, axis, params[k : k + 1], 1)[0]
        pending.clear()
        return T @ xp.asarray(P)

    for step in steps:
        kind, axis, k, joint = step
        if joint is None:
            pending.append(step)
            continue
        T = flush(T)
        if jacobian:
            records.append((kind, k, T[:, :3, axis], T[:, :3, 3]))
        T = xp.matmul(T, _elementary(xp, kind, axis, p[k] + q[:, joint], m))
    T = flush(T)
    tip = T[:, :3, 3]
    if not jacobian:
        return tip, None
    J = xp.zeros((m, 3, len(params)), dtype=q.dtype)
    for kind, k, axis, origin in records:
        J[:, :, k] = axis if kind == "move" else _cross(xp, axis, tip - origin)
    return tip, J


def _cross(xp, u, v):
    return xp.stack(
        [
            u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
            u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
            u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
        ],
        axis=1,
    )


def numpy_peer(robot: Robot):
    steps, p = elementary_steps(robot), robot.parameters
    return (
        lambda q: matrix_chain(np, steps, p, q, False)[0],
        lambda q: matrix_chain(np, steps, p, q, True),
    )


def torch_peer(robot: Robot):
    import torch

    steps, p = elementary_steps(robot), torch.as_tensor(robot.parameters)

    def run(q, jacobian):
        with torch.no_grad():
            tip, J = matrix_chain(torch, steps, p, torch.as_tensor(q), jacobian)
        return tip.numpy(), (None if J is None else J.numpy())

    return lambda q: run(q, False)[0], lambda q: run(q, True)


def jax_peer(robot: Robot, chunk: int = 131072):
    """jit-fused FK of one configuration, vmapped over the batch; the Jacobian by jacfwd in p.
    Batches run in chunks of ``chunk`` configurations (jacfwd's tangents would not fit at 1e6)."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    steps, p = elementary_steps(robot), jnp.asarray(robot.parameters)

    def single(params, qi):
        T = jnp.eye(4, dtype=qi.dtype)
        for kind, axis, k, joint in steps:
            value = params[k] + (qi[joint] if joint is not None else 0.0)
            E = jnp.eye(4, dtype=qi.dtype)
            if kind == "move":
                E = E.at[axis, 3].set(value)
            else:
                i, j = PLANES[axis]
                c, s = jnp.cos(value), jnp.sin(value)
                E = E.at[i, i].set(c).at[i, j].set(-s).at[j, i].set(s).at[j, j].set(c)
            T = T @ E
        return T[:3, 3]

    fk = jax.jit(jax.vmap(single, in_axes=(None, 0)))
    jac = jax.jit(jax.vmap(jax.jacfwd(single), in_axes=(None, 0)))

    def chunked(fn, q):
        return np.concatenate(
            [np.asarray(fn(p, q[lo : lo + chunk])) for lo in range(0, len(q), chunk)]
        )

    return lambda q: chunked(fk, q), lambda q: (chunked(fk, q), chunked(jac, q))


def jax_generic_peer(robot: Robot, chunk: int = 131072):
    """planecal's own generic forward pass (``generic_tip``, elementwise on (m,) component arrays)
    traced by ``jax.jit`` into one fused loop; the Jacobian by ``jax.jacfwd`` in p."""
    import jax
    import jax.numpy as jnp

    from planecal.models.kinematics import generic_tip

    jax.config.update("jax_enable_x64", True)
    ops, p = SimpleNamespace(cos=jnp.cos, sin=jnp.sin), jnp.asarray(robot.parameters)

    def tips(params, q):
        return jnp.stack(jnp.broadcast_arrays(*generic_tip(robot, params, q, ops)), axis=1)

    fk, jac = jax.jit(tips), jax.jit(jax.jacfwd(tips))

    def chunked(fn, q):
        return np.concatenate(
            [np.asarray(fn(p, q[lo : lo + chunk])) for lo in range(0, len(q), chunk)]
        )

    return lambda q: chunked(fk, q), lambda q: (chunked(fk, q), chunked(jac, q))


def pinocchio_peer(robot: Robot):
    """pinocchio's forwardKinematics, one configuration per call (it has no batched Python API):
    revolute joints about z placed by the folded constant transforms between them."""
    import pinocchio as pin

    from planecal.models.transforms import pose_xyz_rpy, screw

    model, parent = pin.Model(), 0
    placement = np.eye(4) if robot.base is None else pose_xyz_rpy(robot.base)
    for i in range(robot.n_joints):
        a, d, alpha, theta = robot.a[i], robot.d[i], robot.alpha[i], robot.theta[i]
        beta = screw(1, robot.beta[i]) if robot.has_beta[i] else np.eye(4)
        if robot.is_prismatic[i]:
            raise ValueError("the pinocchio peer handles revolute joints only")
        if robot.convention == "dh":
            placement = placement @ screw(2, theta)
            after = screw(2, 0.0, d) @ screw(0, alpha, a) @ beta
        else:
            placement = placement @ screw(0, alpha, a) @ beta @ screw(2, theta)
            after = screw(2, 0.0, d)
        parent = model.addJoint(parent, pin.JointModelRZ(), pin.SE3(placement), f"j{i + 1}")
        placement = after
    tool = np.append(robot.tool[:3] if robot.tool is not None else np.zeros(3), 1.0)
    point = (placement @ tool)[:3]
    data = model.createData()

    def fk(q):
        out = np.empty((len(q), 3))
        for row, qi in enumerate(q):
            pin.forwardKinematics(model, data, qi)
            out[row] = data.oMi[robot.n_joints].act(point)
        return out

    return fk
