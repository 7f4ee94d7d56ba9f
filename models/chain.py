"""The numpy path of forward kinematics and the identification Jacobian (the generic
component-list pass in :mod:`.kinematics` serves torch and CasADi; a property test ties the two).

The chain is a list of elementary steps, each a rotation about or a translation along one axis of
the current frame by one parameter (plus a joint reading): the base (x, y, z, yaw, pitch, roll),
per link ``Rz(theta+q) Tz(d) Tx(a) Rx(alpha) Ry(beta)`` (standard DH) or ``Rx(alpha) Tx(a)
Ry(beta) Rz(theta+q) Tz(d)`` (modified DH; a prismatic joint's reading adds to d instead of
theta), and the tool's offset.  The tip is the tool point carried from the last step to the
first, right to left: a point is three numbers where a frame is twelve, so a rotation costs a
plane rotation of two components.  The Jacobian column of a step is, in the frame after it, its
axis (a translation) or its axis crossed with the tip in that frame's coordinates (a rotation:
``e_k x p`` has two nonzero components), so it needs the rotation columns carried forward and the
points the backward pass records, and no frame origin at all.

Components stay numbers or (3, 1) arrays until a joint reading reaches them (the constant steps
fold into numbers), and every configuration runs the same elementwise steps, so a tip is the same
bits alone, in any batch, or with its parameters given as one column per configuration.
"""

from __future__ import annotations

import numpy as np

FAST_CHUNK = 4096  # configurations per pass: a pass's temporaries stay in cache
PLANES = ((1, 2), (2, 0), (0, 1))  # the components a rotation about x, y or z mixes
LINK_STEPS = {"dh": ("theta", "d", "a", "alpha", "beta"), "mdh": ("alpha", "a", "beta", "theta", "d")}
STEP_AXIS = {"theta": 2, "d": 2, "a": 0, "alpha": 0, "beta": 1}
ROTATIONS = ("theta", "alpha", "beta")


class Chain:
    """One robot's steps at parameters ``p`` (one vector, or one column per configuration of the
    pass): ``(rotates, axis, parameter index, constant (cos, sin) or length, joint)``; ``joint``
    is the revolute joint's row in :meth:`joint_trig` for a turning step, the reading's column for
    a sliding one, else None."""

    def __init__(self, robot, p: np.ndarray):
        rows, is_prismatic = robot.layout(), robot.is_prismatic
        self.revolute = np.flatnonzero(~is_prismatic)
        theta = p[[r["theta"] for r in rows]][self.revolute]
        self.theta = theta[:, None] if p.ndim == 1 else theta  # (n_revolute, 1 or m)
        self.steps, self.joint_steps = [], []

        def add(rotates, axis, index, joint=None):
            value = p[index]
            self.steps.append((rotates, axis, index, (np.cos(value), np.sin(value)) if rotates else value, joint))

        if robot.base is not None:
            b = robot.base_index()
            for axis, offset in ((0, 0), (1, 1), (2, 2)):
                add(False, axis, b + offset)
            for axis, offset in ((2, 5), (1, 4), (0, 3)):  # yaw, pitch, roll: Rz Ry Rx
                add(True, axis, b + offset)
        revolute_row = 0
        for i, (row, prismatic) in enumerate(zip(rows, is_prismatic)):
            for field in LINK_STEPS[robot.convention]:
                if row[field] is None:
                    continue
                joint = None
                if field == ("d" if prismatic else "theta"):  # the step the joint reading enters
                    joint = i if prismatic else revolute_row
                    self.joint_steps.append(len(self.steps))
                add(field in ROTATIONS, STEP_AXIS[field], row[field], joint)
            revolute_row += int(not prismatic)
        self.tool_rotation = []
        if robot.tool is not None:
            t = robot.tool_index()
            for axis in range(3):
                add(False, axis, t + axis)
            self.tool_rotation = list(range(t + 3, t + len(robot.tool)))  # moves no tip: zero columns

    def joint_trig(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin (n_revolute, m) of each revolute joint's theta + q."""
        angles = q[:, self.revolute].T + self.theta
        return np.cos(angles), np.sin(angles)

    def _motion(self, step, q, trig):
        """A step's (cos, sin) or length: constant, or with the joint reading (m,)."""
        rotates, _, _, constant, joint = step
        if joint is None:
            return constant
        return (trig[0][joint], trig[1][joint]) if rotates else q[:, joint] + constant

    def tips(self, q: np.ndarray, trig=None, points: list | None = None) -> list:
        """The tip's components (each (m,) or a float) for the (m, n) readings ``q``; ``trig``:
        :meth:`joint_trig` of ``q`` where the caller has it; ``points``, if given, receives per
        step the tip in the frame after that step (the backward pass then updates no array in
        place)."""
        trig = self.joint_trig(q) if trig is None else trig
        point = [0.0, 0.0, 0.0]
        for step in reversed(self.steps):
            if points is not None:
                points.append(point)
                point = list(point)
            rotates, axis, _, _, _ = step
            motion = self._motion(step, q, trig)
            if rotates:
                i, j = PLANES[axis]
                point[i], point[j] = _rotate(point[i], point[j], *motion)
            else:
                point[axis] = point[axis] + motion if points is not None else _add(point[axis], motion)
        if points is not None:
            points.reverse()
        return point

    def columns_into(self, q: np.ndarray, tips: np.ndarray, outputs: dict[int, np.ndarray]) -> None:
        """Tips (m, 3) and the Jacobian column of each step ``s`` in ``outputs`` into
        ``outputs[s]`` (3, m)."""
        trig, points = self.joint_trig(q), []
        for k, component in enumerate(self.tips(q, trig, points)):
            tips[:, k] = component
        frame = list(np.eye(3)[:, :, None])  # the current frame's x, y, z columns, (3, 1) or (3, m)
        for s, step in enumerate(self.steps[:max(outputs) + 1]):
            rotates, axis, _, _, _ = step
            if rotates:
                i, j = PLANES[axis]
                c, sn = self._motion(step, q, trig)
                frame[i], frame[j] = frame[i] * c + frame[j] * sn, frame[j] * c - frame[i] * sn
            out = outputs.get(s)
            if out is None:
                continue
            if not rotates:
                out[:] = frame[axis]
                continue
            p = points[s]  # e_axis x p = p_i e_j - p_j e_i, in the frame after the step
            np.multiply(frame[j], p[i], out=out)
            out -= frame[i] * p[j]


def _is_zero(x) -> bool:
    return isinstance(x, float) and x == 0.0


def _add(x, y):
    """``x + y``, in place where ``x`` is an array of this pass's own."""
    if isinstance(x, np.ndarray):
        x += y
        return x
    return x + y


def _rotate(u, v, c, s):
    """``(u c - v s, u s + v c)``, skipping the products of components still exactly zero."""
    if _is_zero(v):
        return (0.0, 0.0) if _is_zero(u) else (u * c, u * s)
    if _is_zero(u):
        return v * -s, v * c
    return u * c - v * s, u * s + v * c


def tips_into(chain: Chain, q: np.ndarray, tips: np.ndarray) -> None:
    """Tip positions of the (m, n) readings ``q`` into ``tips`` (m, 3)."""
    for k, component in enumerate(chain.tips(q)):
        tips[:, k] = component


def jacobian_into(chain: Chain, q: np.ndarray, tips: np.ndarray, J: np.ndarray) -> None:
    """Tips (m, 3) and the identification Jacobian into ``J`` (n_params, 3, m)."""
    chain.columns_into(q, tips, {s: J[step[2]] for s, step in enumerate(chain.steps)})
    J[chain.tool_rotation] = 0.0


def joint_jacobian_into(chain: Chain, q: np.ndarray, tips: np.ndarray, Jq: np.ndarray) -> None:
    """Tips (m, 3) and dP/dq into ``Jq`` (n_joints, 3, m): a joint reading enters as its step."""
    chain.columns_into(q, tips, dict(zip(chain.joint_steps, Jq)))
